"""MAVSDK (``mavsdk.asyncio``, 4.x) as the ground station of flight_sw.radio, on loopback.

The RadioLink listens on ``udp:127.0.0.1:<any>`` and is polled by a background thread
with a simulation clock running 10x faster than the wall clock (as in lockstep, where
the plant sets the pace); MAVSDK connects with ``udpout://127.0.0.1:<port>``. MAVSDK's
own timeouts are wall-clock and a few seconds, so every await is bounded.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem as RawItem

from flight_sw import mission as mission_mod
from flight_sw import radio as radio_mod
from flight_sw.mission import MissionStore
from flight_sw.params import Param, ParamStore
from flight_sw.radio import RadioLink
from flight_sw.types import Estimate, Mode, Telemetry
from protocols.link import open_link
from protocols.mavlink import dialect

d = dialect()
SIM_SPEEDUP = 10.0
STEP_TIMEOUT_S = 20.0  # wall clock, per MAVSDK call

TEST_PARAMS = (
    Param("TST_GAIN", 0.5, "", 0.0, 2.0, "A float tunable."),
    Param("TST_COUNT", 3, "", 0, 10, "An integer tunable.", integer=True),
)


class CoreStub:
    """Deterministic flight-software core: a fixed estimate, mode changes by command."""

    def __init__(self) -> None:
        self.mode = Mode.GLIDE
        self.commands: list[int] = []

    def telemetry(self) -> Telemetry:
        est = Estimate(
            time_us=0, quat=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0), rates_body_rad_s=(0.0, 0.0, 0.0),
            pos_ned_m=(0.0, 0.0, -1800.0), vel_ned_m_s=(40.0, 0.0, 1.0), lat_rad=math.radians(18.4),
            lon_rad=math.radians(77.5), alt_m=1800.0, airspeed_m_s=40.0, density_kg_m3=0.0137,
            dynamic_pressure_pa=11.0, wind_ned_m_s=(0.0, 0.0, 0.0), wind_gradient_per_s=0.0,
            wind_gradient_sigma_per_s=0.0, load_factor=1.0, aligned=True, nav_valid=True)
        return Telemetry(time_us=0, mode=self.mode, estimate=est, home_lat_rad=math.radians(18.4),
                         home_lon_rad=math.radians(77.5), home_alt_m=1800.0)

    def command(self, command: int, params: tuple[float, ...], time_us: int) -> tuple[int, str]:
        self.commands.append(command)
        if command == d.MAV_CMD_SAILPLANE_SET_MODE and params[0] in tuple(Mode):
            self.mode = Mode(int(params[0]))
            return d.MAV_RESULT_ACCEPTED, ""
        return d.MAV_RESULT_UNSUPPORTED, ""


class SimDriver:
    """Polls the radio from a thread, sim time = SIM_SPEEDUP x wall time since start."""

    def __init__(self, radio: RadioLink) -> None:
        self.radio = radio
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.error: BaseException | None = None

    def _run(self) -> None:
        t0 = time.monotonic()
        try:
            while not self._stop.is_set():
                self.radio.poll(int((time.monotonic() - t0) * SIM_SPEEDUP * 1e6))
                self._stop.wait(0.001)
        except BaseException as exc:  # surfaced by the test
            self.error = exc

    def __enter__(self) -> SimDriver:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)


async def bounded(coro):
    return await asyncio.wait_for(coro, STEP_TIMEOUT_S)


def test_mavsdk_finds_the_autopilot_sets_params_moves_missions_and_changes_mode():
    params = ParamStore(TEST_PARAMS + radio_mod.PARAMS + mission_mod.PARAMS)
    store = MissionStore(params)
    core = CoreStub()
    link = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
    radio = RadioLink(link, params, core, store)
    items = [RawItem(i, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, d.MAV_CMD_NAV_WAYPOINT, int(i == 0), 1,
                     0.0, 300.0, 0.0, float("nan"), round((18.4 + 0.02 * i) * 1e7), round(77.5e7), 1500.0 - 50 * i,
                     d.MAV_MISSION_TYPE_MISSION) for i in range(5)]

    async def ground() -> dict:
        out: dict = {}
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpout://127.0.0.1:{link.local_port}")
            system = await mavsdk.first_autopilot(timeout_s=STEP_TIMEOUT_S)
            assert system is not None, "MAVSDK did not find the autopilot"
            out["vehicle"] = await system.vehicle_type()
            out["autopilot"] = await system.autopilot_type()

            param = ParamAsync(system)
            everything = await bounded(param.get_all_params())
            out["ints"] = {p.name: p.value for p in everything.int_params}
            out["floats"] = {p.name: p.value for p in everything.float_params}
            await bounded(param.set_param_float("TST_GAIN", 1.5))
            await bounded(param.set_param_int("TST_COUNT", 7))
            out["count_read_back"] = await bounded(param.get_param_int("TST_COUNT"))

            mission = MissionRawAsync(system)
            await bounded(mission.upload_mission(items))
            out["downloaded"] = await bounded(mission.download_mission())

            direct = MavlinkDirectAsync(system)
            fields = {"target_system": 1, "target_component": 1, "command": d.MAV_CMD_SAILPLANE_SET_MODE,
                      "confirmation": 0, "param1": int(Mode.SOAR), "param2": 0, "param3": 0, "param4": 0,
                      "param5": 0, "param6": 0, "param7": 0}
            ack = await bounded(direct.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(fields))))
            out["ack"] = json.loads(ack.fields_json)
        return out

    try:
        with SimDriver(radio) as driver:
            out = asyncio.run(asyncio.wait_for(ground(), 90.0))
        assert driver.error is None
    finally:
        link.close()

    assert out["vehicle"] == Vehicle.FIXED_WING and out["autopilot"] == Autopilot.GENERIC
    # Every declared parameter, typed as declared (INT32 byte-wise, REAL32).
    assert set(out["ints"]) == {p.name for p in params.declarations() if p.integer}
    assert set(out["floats"]) == {p.name for p in params.declarations() if not p.integer}
    assert out["ints"]["MIS_RETRIES"] == 5 and out["floats"]["RAD_LOSS_S"] == pytest.approx(5.0)
    assert params["TST_GAIN"] == 1.5 and params["TST_COUNT"] == 7 and out["count_read_back"] == 7
    # The mission went up (MISSION_ITEM_INT) and came back unchanged.
    assert [(it.x, it.y, it.z) for it in store.items] == [(it.x, it.y, it.z) for it in items]
    assert [(it.seq, it.x, it.z, it.command) for it in out["downloaded"]] == \
        [(it.seq, it.x, it.z, it.command) for it in items]
    assert radio.stats.mission.uploads_ok == 1 and radio.stats.mission.uploads_failed == 0
    # The mode change was acknowledged and executed once.
    assert out["ack"]["command"] == d.MAV_CMD_SAILPLANE_SET_MODE and out["ack"]["result"] == d.MAV_RESULT_ACCEPTED
    assert core.mode == Mode.SOAR and core.commands.count(d.MAV_CMD_SAILPLANE_SET_MODE) == 1
    # MAVSDK's discovery asked for the autopilot version (REQUEST_MESSAGE 512 or 520).
    assert radio.stats.tx_by_type.get("AUTOPILOT_VERSION", 0) >= 1
    assert radio.stats.handler_errors == 0
