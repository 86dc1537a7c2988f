"""A MAVSDK ground station against the real flight software flying the real plant.

Plant and flight software run as processes in lockstep (as fast as they go, several times
real time); MAVSDK (``mavsdk.asyncio``) connects to the flight software's radio port on
loopback. MAVSDK's own timeouts are wall-clock, so every await is bounded in wall time;
the vehicle's timers are in sim time. Ground truth comes from Zenoh ``sim/truth``.
"""

from __future__ import annotations

import asyncio
import json
import math

import pytest

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem as RawItem

from flight_sw.app import all_params
from protocols.mavlink import dialect

d = dialect()
WALL_S = 30.0  # per MAVSDK call
RADIUS_M = 3_389_500.0
ACCEPT_M = 200.0


async def bounded(coro, timeout_s: float = WALL_S):
    return await asyncio.wait_for(coro, timeout_s)


async def wait_mode(direct: MavlinkDirectAsync, mode: int, timeout_s: float) -> None:
    async def watch():
        async for msg in direct.subscribe_message("HEARTBEAT"):
            if json.loads(msg.fields_json)["custom_mode"] == mode:
                return
    await bounded(watch(), timeout_s)


async def command(direct: MavlinkDirectAsync, cmd: int, *params: float) -> dict:
    p = list(params) + [0.0] * (7 - len(params))
    fields = {"target_system": 1, "target_component": 1, "command": cmd, "confirmation": 0,
              **{f"param{i + 1}": p[i] for i in range(7)}}
    ack = await bounded(direct.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(fields))))
    return json.loads(ack.fields_json)


def test_mavsdk_flies_the_vehicle_through_the_ground_link(stack):
    st = stack("cruise", 900.0, fsw_params=("DEP_CTRL_S=0",), radio_listen=True)
    port = st.radio_port

    async def ground() -> dict:
        out: dict = {}
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = await mavsdk.first_autopilot(timeout_s=WALL_S)
            assert system is not None, "MAVSDK found no autopilot"
            out["vehicle"] = await system.vehicle_type()
            direct = MavlinkDirectAsync(system)
            await wait_mode(direct, d.SAILPLANE_MODE_GLIDE, 60.0)

            telemetry = TelemetryAsync(system)

            async def first_valid(getter, field):
                while True:  # MAVSDK answers NaN until its first decoded message
                    value = await getter()
                    if math.isfinite(getattr(value, field)):
                        return value
                    await asyncio.sleep(0.05)

            async def settled_attitude():
                while True:  # heading converges in turns and with time: judge it after 60 s
                    att = await first_valid(telemetry.attitude_euler, "roll_deg")
                    if att.timestamp_us >= 60_000_000:
                        return att
                    await asyncio.sleep(0.05)

            att = await bounded(settled_attitude(), 120.0)
            pos = await bounded(first_valid(telemetry.position, "latitude_deg"))

            async def stamped_position():
                # the same GLOBAL_POSITION_INT MAVSDK decodes, with its time_boot_ms (sim time)
                async for msg in direct.subscribe_message("GLOBAL_POSITION_INT"):
                    fields = json.loads(msg.fields_json)
                    if fields["time_boot_ms"] >= 60_000:
                        return fields

            out["stamped_position"] = await bounded(stamped_position())
            out["position"] = (pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m)
            out["attitude"] = (att.roll_deg, att.pitch_deg, att.yaw_deg, att.timestamp_us)
            out["truth_at_position"] = st.truth[-1]

            param = ParamAsync(system)
            everything = await bounded(param.get_all_params())
            out["param_names"] = {p.name for p in everything.float_params} | {p.name for p in everything.int_params}
            await bounded(param.set_param_float("GD_LOIT_RAD", 500.0))
            out["loiter_radius"] = await bounded(param.get_param_float("GD_LOIT_RAD"))

            # five waypoints zig-zagging ahead of the vehicle (north), 2.7 km apart, laid out from
            # its reported position: turns of 44 deg, as a 35 deg bank on Mars turns in ~700 m
            lat0, lon0 = math.radians(pos.latitude_deg), math.radians(pos.longitude_deg)
            legs = [(2500.0, 0.0), (5000.0, 1000.0), (7500.0, 0.0), (10000.0, 1000.0), (12500.0, 0.0)]
            out["waypoints"] = []
            items = []
            for seq, (north, east) in enumerate(legs):
                lat = math.degrees(lat0 + north / RADIUS_M)
                lon = math.degrees(lon0 + east / (RADIUS_M * math.cos(lat0)))
                out["waypoints"].append((lat, lon))
                items.append(RawItem(seq, d.MAV_FRAME_GLOBAL_INT, d.MAV_CMD_NAV_WAYPOINT, int(seq == 0), 1,
                                     0.0, ACCEPT_M, 0.0, float("nan"), round(lat * 1e7), round(lon * 1e7),
                                     1500.0, d.MAV_MISSION_TYPE_MISSION))
            mission = MissionRawAsync(system)
            await bounded(mission.upload_mission(items))
            out["downloaded"] = await bounded(mission.download_mission())
            out["start_ack"] = await command(direct, d.MAV_CMD_MISSION_START, 0, 4)
            await wait_mode(direct, d.SAILPLANE_MODE_MISSION, WALL_S)
            # the vehicle loiters at the end of its mission
            await wait_mode(direct, d.SAILPLANE_MODE_LOITER, 300.0)
            out["mode_ack"] = await command(direct, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_GLIDE)
            await wait_mode(direct, d.SAILPLANE_MODE_GLIDE, WALL_S)
            out["bad_mode_ack"] = await command(direct, d.MAV_CMD_SAILPLANE_SET_MODE, 42)
        return out

    out = asyncio.run(asyncio.wait_for(ground(), 600.0))

    assert out["vehicle"] == Vehicle.FIXED_WING
    # position and attitude as MAVSDK decoded them agree with ground truth
    truth = out["truth_at_position"]
    lat, lon, alt = out["position"]
    north = (math.radians(lat) - st.origin[0]) * RADIUS_M
    east = (math.radians(lon) - st.origin[1]) * RADIUS_M * math.cos(st.origin[0])
    # truth moved on while MAVSDK answered (the stack runs faster than real time): 300 m
    assert math.hypot(north - truth.north_m, east - truth.east_m) < 300.0
    assert abs(alt - truth.altitude_m) < 40.0
    # time-matched: within the estimator's position bound (README: ~10 m) plus truth sampling
    gp = out["stamped_position"]
    t = st.truth_at(gp["time_boot_ms"] * 1e-3)
    assert abs(t.time_s - gp["time_boot_ms"] * 1e-3) < 0.05
    north = (math.radians(gp["lat"] * 1e-7) - st.origin[0]) * RADIUS_M
    east = (math.radians(gp["lon"] * 1e-7) - st.origin[1]) * RADIUS_M * math.cos(st.origin[0])
    assert math.hypot(north - t.north_m, east - t.east_m) < 15.0
    assert abs(gp["alt"] * 1e-3 - t.altitude_m) < 10.0
    roll, pitch, yaw, stamp_us = out["attitude"]
    t = st.truth_at(stamp_us * 1e-6)
    assert abs(t.time_s - stamp_us * 1e-6) < 0.05
    assert abs(roll - math.degrees(t.roll_rad)) < 3.0 and abs(pitch - math.degrees(t.pitch_rad)) < 3.0
    assert abs((yaw - math.degrees(t.yaw_rad) + 180) % 360 - 180) < 5.0
    # parameters: the whole table, and a set that took
    assert out["param_names"] == {p.name for p in all_params()}
    assert out["loiter_radius"] == pytest.approx(500.0)
    # the mission came back as it went up, started on command and was flown
    assert [(it.x, it.y) for it in out["downloaded"]] == [(round(a * 1e7), round(b * 1e7)) for a, b in out["waypoints"]]
    assert out["start_ack"]["result"] == d.MAV_RESULT_ACCEPTED
    track = st.truth_track()
    reached_at = []
    for lat_wp, lon_wp in out["waypoints"]:
        wn = (math.radians(lat_wp) - st.origin[0]) * RADIUS_M
        we = (math.radians(lon_wp) - st.origin[1]) * RADIUS_M * math.cos(st.origin[0])
        distances = [(math.hypot(s.north_m - wn, s.east_m - we), s.time_s) for s in track]
        closest, when = min(distances)
        assert closest <= ACCEPT_M, f"waypoint missed by {closest:.0f} m"
        reached_at.append(when)
    assert reached_at == sorted(reached_at)  # in order
    assert max(s.load_factor for s in track) <= 2.0
    # mode changes by command, acknowledged; a bad one refused
    assert out["mode_ack"]["result"] == d.MAV_RESULT_ACCEPTED
    assert out["bad_mode_ack"]["result"] == d.MAV_RESULT_DENIED
