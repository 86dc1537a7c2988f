"""flight_sw.radio over a real loopback UDP link, on a simulated clock.

The vehicle side is a :class:`RadioLink` polled with a sim time the test advances
(4 ms per poll, the HIL step); the ground side is a second ``open_link`` with the
ground station's ids. Everything asserted crossed the wire.
"""

from __future__ import annotations

import math
import struct

import pytest

from flight_sw import mission as mission_mod
from flight_sw import params as params_mod
from flight_sw import radio as radio_mod
from flight_sw.mission import MissionStore
from flight_sw.params import Param, ParamStore
from flight_sw.radio import RadioLink
from flight_sw.types import Estimate, Mode, SensorFault, Telemetry
from protocols.link import open_link
from protocols.mavlink import dialect

d = dialect()
DT_US = 4000  # one 250 Hz HIL step
GCS_SYS, GCS_COMP = 255, 190

TEST_PARAMS = (
    Param("TST_GAIN", 0.5, "", 0.0, 2.0, "A float tunable."),
    Param("TST_COUNT", 3, "", 0, 10, "An integer tunable.", integer=True),
)

LAT0, LON0 = math.radians(18.4), math.radians(77.5)  # Jezero-ish, Mars-local


def estimate(time_us: int = 0) -> Estimate:
    return Estimate(
        time_us=time_us, quat=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.1, -0.05, math.radians(90.0)),
        rates_body_rad_s=(0.01, 0.02, 0.03), pos_ned_m=(0.0, 0.0, -1800.0), vel_ned_m_s=(0.0, 40.0, 1.5),
        lat_rad=LAT0, lon_rad=LON0, alt_m=1800.0, airspeed_m_s=41.0, density_kg_m3=0.0137,
        dynamic_pressure_pa=11.5, wind_ned_m_s=(3.0, -4.0, 0.0), wind_gradient_per_s=0.023,
        wind_gradient_sigma_per_s=0.002, load_factor=1.0, wind_sigma_m_s=0.5, total_energy_j=4.1e4,
        energy_rate_w=-12.0, aligned=True, nav_valid=True, position_sigma_m=5.0)


class FakeVehicle:
    """Deterministic stand-in for the flight-software core."""

    def __init__(self) -> None:
        self.mode = Mode.GLIDE
        self.home = True
        self.calls: list[tuple[int, tuple[float, ...], int]] = []
        self.fail_telemetry = False

    def telemetry(self) -> Telemetry:
        if self.fail_telemetry:
            raise RuntimeError("estimator exploded")
        home = (LAT0, LON0, 1750.0) if self.home else (None, None, None)
        return Telemetry(time_us=0, mode=self.mode, estimate=estimate(), home_lat_rad=home[0],
                         home_lon_rad=home[1], home_alt_m=home[2], cycle_index=7, cycle_phase=0.25,
                         planned_gain_j=120.0, measured_gain_j=95.0)

    def command(self, command: int, params: tuple[float, ...], time_us: int) -> tuple[int, str]:
        self.calls.append((command, params, time_us))
        if command == d.MAV_CMD_SAILPLANE_SET_MODE:
            if params[0] in tuple(Mode):
                self.mode = Mode(int(params[0]))
                return d.MAV_RESULT_ACCEPTED, ""
            return d.MAV_RESULT_DENIED, f"mode {params[0]:g} unknown"
        if command == d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING:
            return d.MAV_RESULT_IN_PROGRESS, ""
        if command == d.MAV_CMD_DO_REPOSITION:
            return d.MAV_RESULT_ACCEPTED, ""
        if command == d.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            raise RuntimeError("guidance not ready")
        return d.MAV_RESULT_UNSUPPORTED, ""


class Rig:
    """A RadioLink on udp:127.0.0.1:0 and a ground link talking to it."""

    def __init__(self, overrides: dict[str, float] | None = None, extra_params: tuple[Param, ...] = ()) -> None:
        self.params = ParamStore(TEST_PARAMS + radio_mod.PARAMS + mission_mod.PARAMS + extra_params, overrides)
        self.vehicle = FakeVehicle()
        self.store = MissionStore(self.params)
        self.vlink = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
        self.ground = open_link(f"udp:127.0.0.1:{self.vlink.local_port}", listen=False,
                                source_system=GCS_SYS, source_component=GCS_COMP)
        self.radio = RadioLink(self.vlink, self.params, self.vehicle, self.store)
        self.now_us = 0
        self.heartbeat()

    def close(self) -> None:
        self.ground.close()
        self.vlink.close()

    def heartbeat(self) -> None:
        self.ground.mav.heartbeat_send(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE)

    def step(self, n: int = 1, dt_us: int = DT_US) -> list:
        """Poll the radio n times, advancing sim time; return what the ground received."""
        out = []
        for _ in range(n):
            self.radio.poll(self.now_us)
            self.now_us += dt_us
            out += [(self.now_us - dt_us, m) for m in self.ground.recv(0.0)]
        return out

    def drain(self) -> list:
        out = []
        while True:
            got = self.ground.recv(0.05)
            if not got:
                return out
            out += [(self.now_us, m) for m in got]

    def run(self, sim_s: float, dt_us: int = DT_US) -> list:
        msgs = self.step(int(round(sim_s * 1e6 / dt_us)), dt_us)
        return msgs + self.drain()

    def wait(self, mtype: str, pred=lambda m: True, sim_s: float = 2.0):
        for _ in range(int(sim_s * 1e6 / DT_US)):
            for _, m in self.step():
                if m.get_type() == mtype and pred(m):
                    return m
        for _, m in self.drain():
            if m.get_type() == mtype and pred(m):
                return m
        raise AssertionError(f"no {mtype} within {sim_s} s of sim time")

    def command(self, command: int, *params: float, confirmation: int = 0, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        self.ground.mav.command_long_send(target[0], target[1], command, confirmation, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command)


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def of_type(msgs, mtype):
    return [m for _, m in msgs if m.get_type() == mtype]


def texts(msgs) -> list[str]:
    """STATUSTEXTs with their chunks joined."""
    out, chunks = [], {}
    for m in of_type(msgs, "STATUSTEXT"):
        if m.id == 0:
            out.append(m.text)
            continue
        chunks.setdefault(m.id, []).append(m.text)
        if len(m._text_raw.rstrip(b"\0")) < 50:
            out.append("".join(chunks.pop(m.id)))
    return out


# -- heartbeat and streams ---------------------------------------------------------


def test_heartbeat_announces_a_fixed_wing_autopilot_that_is_always_armed(rig):
    hb = rig.wait("HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == d.MAV_TYPE_FIXED_WING and hb.autopilot == d.MAV_AUTOPILOT_GENERIC
    assert hb.custom_mode == Mode.GLIDE
    assert hb.base_mode & d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == d.MAV_STATE_ACTIVE
    rig.vehicle.mode = Mode.SAFE
    hb = rig.wait("HEARTBEAT", sim_s=1.5)
    assert hb.custom_mode == Mode.SAFE and hb.system_status == d.MAV_STATE_CRITICAL
    assert hb.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize("dt_us", [DT_US, 40_000])
def test_heartbeat_is_1_hz_of_simulation_time_whatever_the_poll_rate(rig, dt_us):
    msgs = rig.run(10.0, dt_us)
    times = [t for t, m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(times) == 10
    assert [b - a for a, b in zip(times, times[1:])] == [1_000_000] * 9


def test_default_streams_carry_the_estimate(rig):
    msgs = rig.run(1.0)
    att = of_type(msgs, "ATTITUDE")
    assert len(att) == 10  # RAD_ATT_HZ 10
    assert att[0].roll == pytest.approx(0.1) and att[0].yaw == pytest.approx(math.pi / 2)
    assert [b.time_boot_ms - a.time_boot_ms for a, b in zip(att, att[1:])] == [100] * 9
    pos = of_type(msgs, "GLOBAL_POSITION_INT")[0]
    assert pos.lat == round(18.4e7) and pos.lon == round(77.5e7)
    assert pos.alt == 1_800_000 and pos.relative_alt == 50_000 and pos.vy == 4000 and pos.hdg == 9000
    vfr = of_type(msgs, "VFR_HUD")[0]
    assert vfr.airspeed == pytest.approx(41.0) and vfr.groundspeed == pytest.approx(40.0)
    assert vfr.climb == pytest.approx(-1.5) and vfr.heading == 90
    wind = of_type(msgs, "WIND_COV")[0]
    assert (wind.wind_x, wind.wind_y) == (pytest.approx(3.0), pytest.approx(-4.0))
    soar = of_type(msgs, "SOARING_STATUS")[0]
    assert soar.mode == Mode.GLIDE and soar.wind_gradient == pytest.approx(0.023) and soar.cycle_index == 7
    sys_status = of_type(msgs, "SYS_STATUS")[0]
    assert sys_status.onboard_control_sensors_health & d.MAV_SYS_STATUS_AHRS
    assert of_type(msgs, "HOME_POSITION")  # first one at t = 0
    hl2 = of_type(msgs, "HIGH_LATENCY2")[0]
    assert hl2.type == d.MAV_TYPE_FIXED_WING and hl2.custom_mode == Mode.GLIDE
    assert hl2.airspeed == 205 and hl2.windspeed == 25 and hl2.heading == 45


def test_set_message_interval_changes_a_rate_and_minus_one_disables_it(rig):
    ack = rig.command(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_ATTITUDE, 50_000)
    assert ack.result == d.MAV_RESULT_ACCEPTED
    att = of_type(rig.run(2.0), "ATTITUDE")
    assert 39 <= len(att) <= 41
    gaps_ms = [b.time_boot_ms - a.time_boot_ms for a, b in zip(att, att[1:])]
    assert all(46 <= g <= 54 for g in gaps_ms)  # on the 4 ms poll grid: jitter of one poll, no drift
    assert (att[-1].time_boot_ms - att[0].time_boot_ms) / len(gaps_ms) == pytest.approx(50, abs=0.2)

    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_GET_MESSAGE_INTERVAL, 0, d.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
    assert rig.wait("MESSAGE_INTERVAL").interval_us == 50_000

    assert rig.command(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_ATTITUDE, -1).result == d.MAV_RESULT_ACCEPTED
    rig.run(0.1)
    assert of_type(rig.run(2.0), "ATTITUDE") == []

    assert rig.command(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_ATTITUDE, 0).result == d.MAV_RESULT_ACCEPTED
    assert 19 <= len(of_type(rig.run(2.0), "ATTITUDE")) <= 21  # back to RAD_ATT_HZ

    rig.params.set("RAD_ATT_HZ", 0.0)  # the parameter is the default, read live
    rig.run(0.1)
    assert of_type(rig.run(1.0), "ATTITUDE") == []


@pytest.mark.parametrize("args", [(9999, 100_000), (d.MAVLINK_MSG_ID_ATTITUDE, -5), (d.MAVLINK_MSG_ID_ATTITUDE, 10),
                                  (d.MAVLINK_MSG_ID_ATTITUDE, 1.5e5 + 0.5), (float("nan"), 100_000)])
def test_set_message_interval_with_bad_arguments_is_denied(rig, args):
    assert rig.command(d.MAV_CMD_SET_MESSAGE_INTERVAL, *args).result == d.MAV_RESULT_DENIED
    assert rig.radio.stats.commands_by_result[d.MAV_RESULT_DENIED] == 1


def test_request_message_sends_one_shots_after_the_ack(rig):
    rig.run(0.1)
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_REQUEST_MESSAGE, 0, d.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    msgs = rig.run(0.02)
    names = [m.get_type() for _, m in msgs if m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION")]
    assert names == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    ver = of_type(msgs, "AUTOPILOT_VERSION")[0]
    for cap in ("MISSION_INT", "MAVLINK2", "PARAM_ENCODE_BYTEWISE", "COMMAND_INT"):
        assert ver.capabilities & getattr(d, f"MAV_PROTOCOL_CAPABILITY_{cap}"), cap
    assert not ver.capabilities & d.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST

    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_REQUEST_MESSAGE, 0, d.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
    home = rig.wait("HOME_POSITION")
    assert home.latitude == round(18.4e7) and home.altitude == 1_750_000
    # the superseded MAV_CMD_GET_HOME_POSITION (MAVProxy sends it on connect): the same answer
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    msgs = rig.run(0.02)
    assert [m.result for m in of_type(msgs, "COMMAND_ACK")] == [d.MAV_RESULT_ACCEPTED]
    assert of_type(msgs, "HOME_POSITION")[0].altitude == 1_750_000

    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)
    msgs = rig.run(0.02)
    assert of_type(msgs, "COMMAND_ACK")[0].result == d.MAV_RESULT_ACCEPTED
    assert of_type(msgs, "AUTOPILOT_VERSION")[0].capabilities & d.MAV_PROTOCOL_CAPABILITY_MISSION_INT

    assert rig.command(d.MAV_CMD_REQUEST_MESSAGE, 12345).result == d.MAV_RESULT_DENIED
    rig.vehicle.home = False
    assert rig.command(d.MAV_CMD_REQUEST_MESSAGE, d.MAVLINK_MSG_ID_HOME_POSITION).result == d.MAV_RESULT_TEMPORARILY_REJECTED


def test_ping_is_answered_to_its_sender(rig):
    rig.ground.mav.ping_send(123456789, 42, 0, 0)
    pong = rig.wait("PING")
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (123456789, 42, GCS_SYS, GCS_COMP)


# -- parameters --------------------------------------------------------------------


def decode_value(msg) -> float:
    if msg.param_type == d.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
    return msg.param_value


def param_set_int(rig, name: str, value: int) -> None:
    as_float = struct.unpack("<f", struct.pack("<i", value))[0]
    rig.ground.mav.param_set_send(1, 1, name.encode(), as_float, d.MAV_PARAM_TYPE_INT32)


def test_param_list_is_complete_with_count_and_index(rig):
    rig.ground.mav.param_request_list_send(1, 1)
    values = of_type(rig.run(0.2), "PARAM_VALUE")
    n = len(rig.params)
    assert n == len(TEST_PARAMS) + len(radio_mod.PARAMS) + len(mission_mod.PARAMS)
    assert sorted(v.param_index for v in values) == list(range(n))
    assert {v.param_count for v in values} == {n}
    for v in values:
        decl = rig.params.by_index(v.param_index)
        assert v.param_id == decl.name
        assert decode_value(v) == pytest.approx(decl.default)
        assert v.param_type == (d.MAV_PARAM_TYPE_INT32 if decl.integer else d.MAV_PARAM_TYPE_REAL32)


def test_param_read_by_id_and_by_index(rig):
    rig.ground.mav.param_request_read_send(1, 1, b"RAD_LOSS_S", -1)
    v = rig.wait("PARAM_VALUE")
    assert v.param_id == "RAD_LOSS_S" and v.param_value == 5.0 and v.param_index == rig.params.index("RAD_LOSS_S")
    rig.ground.mav.param_request_read_send(1, 1, b"", 1)
    v = rig.wait("PARAM_VALUE")
    assert v.param_id == "TST_COUNT" and decode_value(v) == 3 and v.param_index == 1


def test_param_set_in_range_is_stored_and_echoed(rig):
    rig.ground.mav.param_set_send(1, 1, b"TST_GAIN", 1.25, d.MAV_PARAM_TYPE_REAL32)
    v = rig.wait("PARAM_VALUE")
    assert (v.param_id, v.param_value) == ("TST_GAIN", 1.25) and rig.params["TST_GAIN"] == 1.25
    param_set_int(rig, "TST_COUNT", 7)
    v = rig.wait("PARAM_VALUE")
    assert decode_value(v) == 7 and rig.params["TST_COUNT"] == 7.0
    assert rig.radio.stats.param_sets_ok == 2


@pytest.mark.parametrize("name,value,ptype", [
    ("TST_GAIN", 2.5, d.MAV_PARAM_TYPE_REAL32),  # above max
    ("TST_GAIN", float("nan"), d.MAV_PARAM_TYPE_REAL32),
    ("TST_COUNT", 11, d.MAV_PARAM_TYPE_INT32),  # above max, byte-wise
    ("TST_COUNT", 2.5, d.MAV_PARAM_TYPE_REAL32),  # not an integer
    ("TST_GAIN", 1, d.MAV_PARAM_TYPE_INT32),  # wrong type for a REAL32
])
def test_param_set_out_of_range_is_refused_with_the_old_value(rig, name, value, ptype):
    old = rig.params[name]
    if ptype == d.MAV_PARAM_TYPE_INT32:
        param_set_int(rig, name, int(value))
    else:
        rig.ground.mav.param_set_send(1, 1, name.encode(), value, ptype)
    msgs = rig.run(0.05)
    (v,) = of_type(msgs, "PARAM_VALUE")
    assert v.param_id == name and decode_value(v) == old and rig.params[name] == old
    assert any("refused" in t for t in texts(msgs)) and rig.radio.events.counts["PARAM_SET_REFUSED"] == 1
    assert rig.radio.stats.param_sets_refused == 1


def test_unknown_parameter_is_explained_and_counted(rig):
    rig.ground.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, d.MAV_PARAM_TYPE_REAL32)
    rig.ground.mav.param_request_read_send(1, 1, b"NOPE", -1)
    rig.ground.mav.param_request_read_send(1, 1, b"", 999)
    msgs = rig.run(0.05)
    assert of_type(msgs, "PARAM_VALUE") == []
    assert len([t for t in texts(msgs) if "unknown" in t]) == 3
    assert rig.radio.stats.param_unknown == 3 == rig.radio.events.counts["PARAM_UNKNOWN"]
    assert [m.event_id for m in of_type(msgs, "SAILPLANE_EVENT")
            if m.event_id != radio_mod.LINK_UP.id] == [params_mod.PARAM_UNKNOWN.id] * 3


def test_a_parameter_changed_onboard_is_announced(rig):
    rig.params.set("TST_GAIN", 0.75)
    v = rig.wait("PARAM_VALUE")
    assert (v.param_id, v.param_value) == ("TST_GAIN", 0.75)


# -- commands ----------------------------------------------------------------------


def test_unknown_command_is_unsupported(rig):
    assert rig.command(d.MAV_CMD_NAV_LAND).result == d.MAV_RESULT_UNSUPPORTED
    assert rig.radio.stats.commands_by_result == {d.MAV_RESULT_UNSUPPORTED: 1}


def test_vehicle_command_gets_the_vehicles_result_and_the_heartbeat_follows(rig):
    ack = rig.command(d.MAV_CMD_SAILPLANE_SET_MODE, Mode.SOAR)
    assert ack.result == d.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYS, GCS_COMP)
    assert rig.vehicle.calls[-1][0] == d.MAV_CMD_SAILPLANE_SET_MODE
    assert rig.wait("HEARTBEAT", sim_s=1.5).custom_mode == Mode.SOAR
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_SAILPLANE_SET_MODE, 0, 99, 0, 0, 0, 0, 0, 0)
    msgs = rig.run(0.05)
    assert of_type(msgs, "COMMAND_ACK")[0].result == d.MAV_RESULT_DENIED
    assert "mode 99 unknown" in texts(msgs)[0]


def test_command_int_reaches_the_vehicle_in_degrees(rig):
    rig.ground.mav.command_int_send(1, 1, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, d.MAV_CMD_DO_REPOSITION, 0, 0,
                                    -1, 0, 300.0, float("nan"), 184_000_000, 775_000_000, 120.0)
    ack = rig.wait("COMMAND_ACK")
    assert ack.command == d.MAV_CMD_DO_REPOSITION and ack.result == d.MAV_RESULT_ACCEPTED
    command, params, time_us = rig.vehicle.calls[-1]
    assert params[4:] == (pytest.approx(18.4), pytest.approx(77.5), 120.0) and time_us >= 0
    rig.ground.mav.command_int_send(1, 1, 0, d.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 9999, 1000, 0, 0, 0, 0, 0)
    assert rig.wait("COMMAND_ACK").result == d.MAV_RESULT_DENIED


def test_command_that_raises_fails_cleanly(rig):
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0)
    msgs = rig.run(0.05)
    assert of_type(msgs, "COMMAND_ACK")[0].result == d.MAV_RESULT_FAILED
    assert any("guidance not ready" in t for t in texts(msgs))
    assert rig.command(d.MAV_CMD_SAILPLANE_SET_MODE, Mode.LOITER).result == d.MAV_RESULT_ACCEPTED


def test_in_progress_command_is_finished_later(rig):
    ack = rig.command(d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, 1, 0.01, 1500, 2000)
    assert ack.result == d.MAV_RESULT_IN_PROGRESS
    assert rig.radio.command_progress(d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, 40)
    assert rig.wait("COMMAND_ACK").progress == 40
    assert rig.radio.command_finished(d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, d.MAV_RESULT_ACCEPTED)
    assert rig.wait("COMMAND_ACK").result == d.MAV_RESULT_ACCEPTED
    assert not rig.radio.command_finished(d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, d.MAV_RESULT_ACCEPTED)


def test_retransmitted_command_is_acknowledged_but_not_executed_twice(rig):
    rig.command(d.MAV_CMD_SAILPLANE_SET_MODE, Mode.LOITER)
    ack = rig.command(d.MAV_CMD_SAILPLANE_SET_MODE, Mode.LOITER, confirmation=1)
    assert ack.result == d.MAV_RESULT_ACCEPTED
    assert len(rig.vehicle.calls) == 1 and rig.radio.stats.commands_duplicate == 1


def test_messages_for_another_system_or_component_are_ignored_and_counted(rig):
    rig.ground.mav.command_long_send(7, 1, d.MAV_CMD_SAILPLANE_SET_MODE, 0, Mode.SOAR, 0, 0, 0, 0, 0, 0)
    rig.ground.mav.param_set_send(1, 100, b"TST_GAIN", 1.0, d.MAV_PARAM_TYPE_REAL32)
    msgs = rig.run(0.05)
    assert of_type(msgs, "COMMAND_ACK") == [] and of_type(msgs, "PARAM_VALUE") == []
    assert rig.vehicle.calls == [] and rig.params["TST_GAIN"] == 0.5
    assert rig.radio.stats.wrong_target == 2


# -- robustness and link -----------------------------------------------------------


def test_garbage_is_counted_and_the_radio_keeps_working(rig):
    good = d.MAVLink_ping_message(1, 2, 0, 0).pack(rig.ground.mav)
    rig.ground.send_bytes(b"\x00\x01garbage\xfd\x09\x00")
    rig.ground.send_bytes(good[:-3])  # truncated frame
    rig.ground.send_bytes(bytes([good[0] ^ 0]) + good[1:-1] + bytes([good[-1] ^ 0xFF]))  # bad CRC
    rig.run(0.05)
    assert rig.radio.stats.rx_bad >= 3
    rig.ground.mav.ping_send(5, 6, 0, 0)
    assert rig.wait("PING").seq == 6


def test_a_failing_telemetry_source_is_counted_not_fatal(rig):
    rig.vehicle.fail_telemetry = True
    msgs = rig.run(1.0)
    assert rig.radio.stats.handler_errors > 0
    assert len([t for t in texts(msgs) if "estimator exploded" in t]) == 1  # counted always, told once per s
    rig.vehicle.fail_telemetry = False
    assert rig.wait("HEARTBEAT", sim_s=1.5)


def test_link_is_lost_after_rad_loss_s_of_sim_time_without_ground_heartbeat(rig):
    rig.step()
    t0 = rig.now_us - DT_US
    assert rig.radio.link_ok(rig.now_us)
    loss_us = int(rig.params["RAD_LOSS_S"] * 1e6)
    rig.step((loss_us - (rig.now_us - t0)) // DT_US)
    assert rig.radio.link_ok(rig.now_us - DT_US)
    rig.step(2)
    assert not rig.radio.link_ok(rig.now_us)
    assert rig.radio.stats.link_losses == 1
    rig.heartbeat()
    rig.step()
    assert rig.radio.link_ok(rig.now_us)


@pytest.mark.parametrize("pause", [0, 1])
def test_with_rad_dl_pause_the_streams_stop_while_the_link_is_lost_and_events_still_go(pause):
    """An outage on a deep-space link: with RAD_DL_PAUSE = 1 nothing periodic goes into the
    radio's queue while the link is lost (blackout-2h: 24,838 stale frames queued ahead of the
    fresh statuses), nor do the repetitions of events and command statuses (the re-run: 3,724
    status and 1,502 event repeats from the 2-h outage arrived ahead of the fresh status, 1,216 s
    late); a new event still goes, once, and everything resumes with the link. With 0, as before."""
    from flight_sw import tlm_plan

    rig = Rig({"RAD_DL_PAUSE": pause}, extra_params=tlm_plan.PARAMS)
    try:
        assert of_type(rig.run(1.0), "HEARTBEAT")  # in contact: the streams go
        loss_s = rig.params["RAD_LOSS_S"]
        rig.run(loss_s + 0.2)  # no ground heartbeat: the link is lost
        assert not rig.radio.link_ok(rig.now_us)
        repeats = rig.radio.stats.event_repeats
        rig.radio.events.emit(radio_mod.LINK_UP, rig.now_us)  # any event: it still goes down
        lost = rig.run(12.0)  # RAD_EVT_HZ 0.2: two repetitions were due
        periodic = [m for _, m in lost if m.get_type() in ("HEARTBEAT", "SYS_STATUS", "ATTITUDE", "VFR_HUD")]
        assert bool(periodic) == (not pause)
        events = of_type(lost, "SAILPLANE_EVENT")
        assert events and (len(events) == 1) == bool(pause), len(events)
        assert (rig.radio.stats.event_repeats == repeats) == bool(pause)
        rig.heartbeat()  # the link returns
        back = rig.run(12.0)
        assert of_type(back, "HEARTBEAT") and len(of_type(back, "SAILPLANE_EVENT")) >= 2  # repeats resume
    finally:
        rig.close()


@pytest.mark.parametrize("budget_bps", [32000.0, 2000.0])
def test_record_files_get_what_the_telemetry_plan_leaves_unused(tmp_path, budget_bps):
    """REC_FD_BPS = 0: the record files may use the telemetry plan's unused rate plus half its
    margin. On relay (32 kbit/s at a pass's edge) the plan uses 11.2 of 24 kbit/s: with half
    the margin alone (4 kbit/s, 0.48 MB over a sol's 960 s of passes) a sol's 0.6 MB of records
    did not fit. On dte (2 kbit/s) the plan fills its 1.5 kbit/s: half the margin, as before."""
    from flight_sw import tlm_plan
    from flight_sw.radio import records

    rig = Rig({"RAD_DL_BPS": budget_bps}, extra_params=tlm_plan.PARAMS + records.PARAMS)
    try:
        svc = rig.radio.attach_records(tmp_path)
        plan = rig.radio.plan
        spare = plan.usable_bps - plan.bps
        assert plan.usable_bps == pytest.approx(0.75 * budget_bps) and spare >= 0.0
        assert svc._rate_bps() == pytest.approx(spare + budget_bps * 0.25 / 2)
        if budget_bps > 10000:
            assert svc._rate_bps() > 3 * budget_bps * 0.25 / 2, plan.table()  # far more than half the margin
        rig.params.set("REC_FD_BPS", 1234.0)
        assert svc._rate_bps() == 1234.0  # set: as set
    finally:
        rig.close()


def test_a_vehicle_heartbeat_does_not_count_as_the_ground(rig):
    rig.step()
    rig.ground.mav.heartbeat_send(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, 0, 0, 0)
    rig.step()
    assert rig.radio.stats.ground_heartbeats == 1


def test_long_status_text_is_chunked():
    link_msgs = []

    class _Link:
        class stats:
            rx_bad = 0

        def send(self, msg):
            link_msgs.append(msg)

        def recv(self, timeout_s):
            return []

    params = ParamStore(radio_mod.PARAMS + mission_mod.PARAMS)
    radio = RadioLink(_Link(), params, FakeVehicle(), MissionStore(params))
    radio.status_text(d.MAV_SEVERITY_INFO, "x" * 120)
    assert [(m.id, m.chunk_seq, len(m.text)) for m in link_msgs] == [(1, 0, 50), (1, 1, 50), (1, 2, 20)]


# -- standard modes: CURRENT_MODE, MAV_CMD_DO_SET_STANDARD_MODE ------------------------


def test_current_mode_is_sent_on_every_change_and_at_half_a_hertz(rig):
    msgs = rig.run(4.0)
    periodic = of_type(msgs, "CURRENT_MODE")
    assert len(periodic) == 2  # RAD_CMODE_HZ 0.5 over 4 s of sim time
    assert {(m.custom_mode, m.standard_mode) for m in periodic} == {(Mode.GLIDE, d.MAV_STANDARD_MODE_CRUISE)}
    rig.run(1.0)  # t = 5 s: between two periodic ones
    rig.vehicle.mode = Mode.SAFE  # an onboard change (link loss): announced at once, no standard mode fits
    [m] = of_type(rig.step(1) + rig.drain(), "CURRENT_MODE")
    assert (m.custom_mode, m.standard_mode, m.intended_custom_mode) == (Mode.SAFE, 0, 0)  # 0: nothing commanded


def test_do_set_standard_mode_sets_the_mode_that_fits_and_fails_otherwise(rig):
    ack = rig.command(d.MAV_CMD_DO_SET_STANDARD_MODE, d.MAV_STANDARD_MODE_ORBIT)
    assert ack.result == d.MAV_RESULT_ACCEPTED
    assert rig.vehicle.calls[-1][:2] == (d.MAV_CMD_SAILPLANE_SET_MODE, (float(Mode.LOITER),) + (0.0,) * 6)
    m = rig.wait("CURRENT_MODE")  # the change, at once
    assert (m.custom_mode, m.standard_mode, m.intended_custom_mode) == (Mode.LOITER, d.MAV_STANDARD_MODE_ORBIT,
                                                                        Mode.LOITER)
    calls = len(rig.vehicle.calls)
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_DO_SET_STANDARD_MODE, 0, d.MAV_STANDARD_MODE_POSITION_HOLD,
                                     0, 0, 0, 0, 0, 0)
    msgs = rig.run(0.1)
    [ack] = of_type(msgs, "COMMAND_ACK")
    assert ack.result == d.MAV_RESULT_FAILED  # the spec's answer to a standard mode not supported
    assert len(rig.vehicle.calls) == calls  # never reached the vehicle
    assert "standard mode 1 not supported" in " ".join(texts(msgs))


def test_sys_status_clears_the_health_bit_of_each_failed_device(rig):
    """The health monitor's verdict (Estimate.sensor_faults): present and enabled as ever,
    the failed devices' health bits cleared, the others kept."""
    from dataclasses import replace

    healthy = rig.vehicle.telemetry()
    faults = SensorFault.AIRSPEED | SensorFault.BARO
    rig.vehicle.telemetry = lambda: replace(healthy, estimate=replace(healthy.estimate, sensor_faults=faults))
    s = rig.wait("SYS_STATUS")
    present = s.onboard_control_sensors_present
    assert s.onboard_control_sensors_enabled == present
    for bit in (d.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE, d.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE):
        assert present & bit and not s.onboard_control_sensors_health & bit
    for bit in (d.MAV_SYS_STATUS_SENSOR_3D_GYRO, d.MAV_SYS_STATUS_SENSOR_3D_ACCEL, d.MAV_SYS_STATUS_SENSOR_GPS):
        assert s.onboard_control_sensors_health & bit
