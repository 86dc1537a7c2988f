"""Ground-station mission uploads against the running flight software (plant + flight software
processes, the ground on the radio's UDP port): pymavlink's own mission tool (mavwp + mavutil,
legacy MISSION_ITEM) uploading a QGC WPL 110 file unmodified, and MISSION_ITEM_INT the way
MAVProxy's ``wp load`` and QGroundControl send it, in every global frame, then flown."""

import math
import time

import pytest

from pymavlink import mavutil, mavwp

WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-5.400000\t137.800000\t1800.000000\t1
1\t0\t3\t16\t0\t300\t0\t0\t-5.370000\t137.800000\t1500.000000\t1
2\t0\t3\t16\t0\t0\t0\t0\t-5.370000\t137.830000\t1450.000000\t1
3\t0\t3\t19\t60\t0\t500\t0\t-5.400000\t137.830000\t1400.000000\t1
4\t0\t3\t20\t0\t0\t0\t0\t0.000000\t0.000000\t0.000000\t1
"""


def test_mavwp_uploads_a_mission_file_to_the_running_flight_software(stack, tmp_path):
    st = stack("cruise", 600.0, fsw_params=("DEP_CTRL_S=0",), radio_listen=True)
    path = tmp_path / "mission.txt"
    path.write_text(WPL)
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(path)) == 5
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{st.radio_port}", source_system=255)
    try:
        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert gcs.wait_heartbeat(timeout=30) is not None
        gcs.waypoint_count_send(loader.count())
        ack, deadline = None, time.monotonic() + 60  # wall-clock guard for the test only
        while ack is None and time.monotonic() < deadline:
            m = gcs.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True,
                               timeout=1.0)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                ack = m
            else:
                gcs.mav.send(loader.wp(m.seq))
        assert ack is not None and ack.type == mavutil.mavlink.MAV_MISSION_ACCEPTED
        # read it back: the count and the positions are what the file said
        gcs.waypoint_request_list_send()
        count = gcs.recv_match(type="MISSION_COUNT", blocking=True, timeout=30)
        assert count is not None and count.count == 5
        got = []
        for seq in range(5):
            gcs.mav.mission_request_int_send(1, 1, seq)
            item = gcs.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=30)
            assert item is not None and item.seq == seq
            got.append(item)
        gcs.mav.mission_ack_send(1, 1, mavutil.mavlink.MAV_MISSION_ACCEPTED)
        assert [round(i.x * 1e-7, 5) for i in got] == [-5.4, -5.37, -5.37, -5.4, 0.0]
        assert [i.command for i in got] == [16, 16, 16, 19, 20]
    finally:
        gcs.close()


MARS_RADIUS_M = 3_389_500.0
#: One waypoint per global frame a ground station may send, north of the cruise scenario's
#: release point (-5.4, 137.8; heading north at 45 m/s): MAV_FRAME_GLOBAL (above the areoid),
#: GLOBAL_RELATIVE_ALT (above home, the release point), GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT.
#: Frames 0 and 3 are what MAVProxy's "wp load" of a QGC WPL 110 file and QGroundControl send.
FRAMED_WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t-5.370000\t137.800000\t1700.000000\t1
1\t0\t3\t16\t0\t0\t0\t0\t-5.350000\t137.810000\t-150.000000\t1
2\t0\t5\t16\t0\t0\t0\t0\t-5.330000\t137.800000\t1600.000000\t1
3\t0\t6\t16\t0\t0\t0\t0\t-5.310000\t137.810000\t-250.000000\t1
"""


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    dn = math.radians(lat2 - lat1) * MARS_RADIUS_M
    de = math.radians(lon2 - lon1) * MARS_RADIUS_M * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


def _mavproxy_item_int(wp):
    """MAVProxy 1.8's ``wp_to_mission_item_int`` (``wp load`` with wp_use_mission_int, its
    default): the file's frame unchanged, ``int(degrees * 1e7)`` for an item with a location."""
    return mavutil.mavlink.MAVLink_mission_item_int_message(
        wp.target_system, wp.target_component, wp.seq, wp.frame, wp.command, wp.current, wp.autocontinue,
        wp.param1, wp.param2, wp.param3, wp.param4, int(wp.x * 1.0e7), int(wp.y * 1.0e7), wp.z, wp.mission_type)


@pytest.mark.timeout(300)
def test_mission_item_int_in_frames_0_3_5_6_is_accepted_and_flown(stack, tmp_path):
    path = tmp_path / "framed.txt"
    path.write_text(FRAMED_WPL)
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(path)) == 4
    waypoints = [(loader.wp(i).x, loader.wp(i).y) for i in range(4)]
    assert [loader.wp(i).frame for i in range(4)] == [0, 3, 5, 6]
    st = stack("cruise", 420.0, fsw_params=("DEP_CTRL_S=0",), radio_listen=True)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{st.radio_port}", source_system=255)
    mav = mavutil.mavlink

    def beat() -> None:
        gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(types: list[str]):
        """Next message of these types; answers each vehicle HEARTBEAT (1 Hz of sim time) with ours."""
        while time.monotonic() < deadline:
            m = gcs.recv_match(type=types + ["HEARTBEAT"], blocking=True, timeout=1.0)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT":
                beat()
                if "HEARTBEAT" not in types:
                    continue
            return m
        raise AssertionError(f"no {types} before the wall-clock guard")

    deadline = time.monotonic() + 240  # wall-clock guard for the test only
    try:
        beat()
        while (hb := recv(["HEARTBEAT"])).custom_mode != 1:  # SAILPLANE_MODE_GLIDE
            pass
        gcs.mav.mission_count_send(1, 1, loader.count(), mav.MAV_MISSION_TYPE_MISSION)
        while (m := recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])).get_type() != "MISSION_ACK":
            assert m.get_type() == "MISSION_REQUEST_INT"  # we advertise MISSION_INT: asked the _INT way
            gcs.mav.send(_mavproxy_item_int(loader.wp(m.seq)))
        assert m.type == mav.MAV_MISSION_ACCEPTED, m
        gcs.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3,
                                  0, 0, 0, 0, 0)  # SAILPLANE_MODE_MISSION
        while (ack := recv(["COMMAND_ACK"])).command != mav.MAV_CMD_DO_SET_MODE:
            pass
        assert ack.result == mav.MAV_RESULT_ACCEPTED, ack

        position = None
        reached: dict[int, tuple[float, float]] = {}  # seq -> (distance m of the estimate, sim s)
        current: set[int] = set()
        while len(reached) < len(waypoints):
            m = recv(["GLOBAL_POSITION_INT", "MISSION_CURRENT", "MISSION_ITEM_REACHED"])
            if m.get_type() == "GLOBAL_POSITION_INT":
                position = (m.lat * 1e-7, m.lon * 1e-7, m.time_boot_ms * 1e-3)
            elif m.get_type() == "MISSION_CURRENT":
                current.add(m.seq)
            elif position is not None:
                lat, lon = waypoints[m.seq]
                reached[m.seq] = (_distance_m(position[0], position[1], lat, lon), position[2])
    finally:
        gcs.close()
    assert current >= {0, 1, 2, 3}, current  # MISSION_CURRENT advanced through every item
    # the estimate at MISSION_ITEM_REACHED: inside the 200 m acceptance radius plus one position report
    assert all(dist_m < 260 for dist_m, _ in reached.values()), reached
    # and the plant's truth at that sim time (north/east of the first truth sample, the release point)
    assert st.origin is not None
    lat0, lon0 = st.origin
    for seq, (_, t_s) in reached.items():
        truth = st.truth_at(t_s)
        lat, lon = waypoints[seq]
        north = (math.radians(lat) - lat0) * MARS_RADIUS_M
        east = (math.radians(lon) - lon0) * MARS_RADIUS_M * math.cos(lat0)
        assert math.hypot(truth.north_m - north, truth.east_m - east) < 300, (seq, t_s, truth)
