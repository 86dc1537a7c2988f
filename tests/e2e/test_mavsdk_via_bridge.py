"""Interactive profile: MAVSDK on the ground bridge reaches the vehicle through the plant's
link emulator and Zenoh (plant + flight software + bridge as ``sailplane up`` starts them)."""

from __future__ import annotations

import asyncio
import socket

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.plugins.mission_raw import MissionItem as RawItem

from gcs.up import Stack
from protocols.mavlink import dialect

d = dialect()
WALL_S = 30.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def bounded(coro, timeout_s: float = WALL_S):
    return await asyncio.wait_for(coro, timeout_s)


def test_mavsdk_on_the_bridge_sets_a_parameter_and_uploads_a_mission(tmp_path):
    port = free_udp_port()
    stack = Stack(tmp_path, "interactive", 600.0, False, [f"udp:127.0.0.1:{port}"])
    items = [RawItem(i, d.MAV_FRAME_GLOBAL_INT, d.MAV_CMD_NAV_WAYPOINT, int(i == 0), 1, 0.0, 200.0, 0.0,
                     float("nan"), round((-5.38 + 0.02 * i) * 1e7), round(137.8e7), 1500.0,
                     d.MAV_MISSION_TYPE_MISSION) for i in range(4)]

    async def ground() -> dict:
        out = {}
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=WALL_S)
            assert system is not None, "MAVSDK saw no vehicle through the bridge"
            out["vehicle"] = await system.vehicle_type()
            param = ParamAsync(system)
            await bounded(param.set_param_float("GD_LOIT_RAD", 2000.0))
            out["radius"] = await bounded(param.get_param_float("GD_LOIT_RAD"))
            mission = MissionRawAsync(system)
            await bounded(mission.upload_mission(items))
            out["downloaded"] = await bounded(mission.download_mission())
        return out

    try:
        stack.start()
        out = asyncio.run(asyncio.wait_for(ground(), 180.0))
    finally:
        stack.stop()
    assert out["vehicle"] == Vehicle.FIXED_WING
    assert out["radius"] == 2000.0
    assert [(i.x, i.y) for i in out["downloaded"]] == [(i.x, i.y) for i in items]
    # everything went through the emulated link: the plant counted it both ways
    plant = stack.plant.last_event("finished")
    radio = plant["radio"]
    assert radio["profile"] == "interactive"
    for direction in ("down", "up"):
        link = radio[direction]
        assert link["delivered_frames"] > 0
        assert link["offered_frames"] - link["delivered_frames"] - link["in_flight_frames"] \
            - link["queue_frames"] == link["dropped_frames"]
    assert radio["io"]["down_published"] > 0 and radio["io"]["up_written"] > 0
