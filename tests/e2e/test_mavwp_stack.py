"""pymavlink's own mission tool (mavwp + mavutil, the MAVProxy 'wp load' loop) against the
running flight software, uploading a QGC WPL 110 file unmodified."""

import time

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
