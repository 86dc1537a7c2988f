"""Mission store and the mission protocol, over a real loopback UDP link on a sim clock.

Ground sides: a second ``open_link`` driving MISSION_ITEM_INT transfers by hand, and
pymavlink's own ``mavutil`` connection with ``mavwp.MAVWPLoader`` items (legacy
MISSION_ITEM) loaded from a QGC WPL 110 file, uploaded the way MAVProxy does it.
"""

from __future__ import annotations

import math

import pytest

from flight_sw import mission as mission_mod
from flight_sw import radio as radio_mod
from flight_sw.mission import MissionItem, MissionStore, validate_item
from flight_sw.params import ParamStore
from flight_sw.radio import RadioLink
from flight_sw.types import Mode, Telemetry
from protocols.link import open_link
from protocols.mavlink import dialect

d = dialect()
DT_US = 4000
GCS_SYS, GCS_COMP = 255, 190
MISSION_MSGS = {"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM",
                "MISSION_ITEM_INT", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "STATUSTEXT", "COMMAND_ACK",
                "SAILPLANE_EVENT"}


class StubVehicle:
    mode = Mode.GLIDE

    def telemetry(self) -> Telemetry:
        return Telemetry(time_us=0, mode=self.mode, estimate=None)

    def command(self, command, params, time_us):
        return d.MAV_RESULT_UNSUPPORTED, ""


class Rig:
    def __init__(self, overrides=None) -> None:
        self.params = ParamStore(radio_mod.PARAMS + mission_mod.PARAMS, overrides)
        self.store = MissionStore(self.params)
        self.vlink = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
        self.ground = open_link(f"udp:127.0.0.1:{self.vlink.local_port}", listen=False,
                                source_system=GCS_SYS, source_component=GCS_COMP)
        self.radio = RadioLink(self.vlink, self.params, StubVehicle(), self.store)
        self.now_us = 0
        self.ground.mav.heartbeat_send(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def close(self) -> None:
        self.ground.close()
        self.vlink.close()

    def step(self, n: int = 1) -> list:
        """Poll n times; the ground's mission-related messages as (sim time sent, msg)."""
        out = []
        for _ in range(n):
            self.radio.poll(self.now_us)
            out += [(self.now_us, m) for m in self.ground.recv(0.0) if m.get_type() in MISSION_MSGS]
            self.now_us += DT_US
        return out

    def run(self, sim_s: float) -> list:
        out = self.step(int(sim_s * 1e6 / DT_US))
        got = self.ground.recv(0.05)
        return out + [(self.now_us, m) for m in got if m.get_type() in MISSION_MSGS]

    def wait(self, mtype: str, sim_s: float = 1.0):
        for _ in range(int(sim_s * 1e6 / DT_US)):
            for t, m in self.step():
                if m.get_type() == mtype:
                    return m
        raise AssertionError(f"no {mtype} within {sim_s} s of sim time")


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def waypoints(n: int = 5, lat0_deg: float = 18.4, lon0_deg: float = 77.5) -> list[MissionItem]:
    return [MissionItem(seq=i, frame=d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=d.MAV_CMD_NAV_WAYPOINT,
                        current=int(i == 0), param2=250.0 if i == 2 else 0.0,
                        x=round((lat0_deg + 0.02 * i) * 1e7), y=round(lon0_deg * 1e7), z=1500.0 - 50 * i)
            for i in range(n)]


def upload_int(rig: Rig, items: list[MissionItem], drop_seq: set[int] = frozenset(), *,
               encode=lambda item: item.to_int_message(1, 1), statustexts: list[str] | None = None):
    """Ground-side upload loop; returns (final MISSION_ACK, every request seen). ``encode`` makes
    the MISSION_ITEM_INT sent for an item; STATUSTEXTs seen go to ``statustexts``."""
    rig.ground.mav.mission_count_send(1, 1, len(items), d.MAV_MISSION_TYPE_MISSION)
    requests, dropped = [], set()
    for _ in range(5000):
        for t, m in rig.step():
            if m.get_type() == "MISSION_REQUEST_INT":
                requests.append((t, m.seq))
                if m.seq in drop_seq and m.seq not in dropped:
                    dropped.add(m.seq)
                    continue
                rig.ground.send(encode(items[m.seq]))
            elif m.get_type() == "MISSION_ACK":
                return m, requests
            elif m.get_type() == "STATUSTEXT" and statustexts is not None:
                statustexts.append(m.text)
    raise AssertionError("upload never finished")


def download(rig: Rig, legacy: bool = False) -> list:
    rig.ground.mav.mission_request_list_send(1, 1, d.MAV_MISSION_TYPE_MISSION)
    count = rig.wait("MISSION_COUNT").count
    items = []
    for seq in range(count):
        if legacy:
            rig.ground.mav.mission_request_send(1, 1, seq, d.MAV_MISSION_TYPE_MISSION)
            items.append(rig.wait("MISSION_ITEM"))
        else:
            rig.ground.mav.mission_request_int_send(1, 1, seq, d.MAV_MISSION_TYPE_MISSION)
            items.append(rig.wait("MISSION_ITEM_INT"))
    rig.ground.mav.mission_ack_send(1, 1, d.MAV_MISSION_ACCEPTED, d.MAV_MISSION_TYPE_MISSION)
    rig.step(2)
    return items


# -- the store ---------------------------------------------------------------------


def test_store_set_current_and_acceptance_radius():
    params = ParamStore(mission_mod.PARAMS)
    store = MissionStore(params, waypoints(3))
    assert store.version == 1 and store.current_seq == 0 and store.opaque_id() != 0
    assert store.set_current(2) and store.current_seq == 2
    assert not store.set_current(3) and not store.set_current(-1) and store.current_seq == 2
    assert store.acceptance_radius_m(store.items[2]) == 250.0  # NAV_WAYPOINT param2
    assert store.acceptance_radius_m(store.items[1]) == params["MIS_ACC_RAD"] == 200.0
    item = store.items[1]
    assert item.lat_rad == pytest.approx(math.radians(18.42)) and item.alt_m == 1450.0 and item.relative_alt
    with pytest.raises(ValueError, match="seq"):
        store.set_items(waypoints(3)[1:])
    assert len(store) == 3
    store.clear()
    assert store.items == () and store.version == 2 and store.opaque_id() == 0


@pytest.mark.parametrize("change,result", [
    (dict(command=21), "MAV_MISSION_UNSUPPORTED"),  # NAV_LAND: a sailplane on Mars does not land
    (dict(frame=d.MAV_FRAME_LOCAL_NED), "MAV_MISSION_UNSUPPORTED_FRAME"),
    (dict(x=910_000_000), "MAV_MISSION_INVALID_PARAM5_X"),
    (dict(y=-1_800_000_001), "MAV_MISSION_INVALID_PARAM6_Y"),
    (dict(z=float("nan")), "MAV_MISSION_INVALID_PARAM7"),
    (dict(param1=float("inf")), "MAV_MISSION_INVALID_PARAM1"),
    (dict(param2=-5.0), "MAV_MISSION_INVALID_PARAM2"),
    (dict(param4=float("nan")), "MAV_MISSION_ACCEPTED"),  # NaN = default yaw
])
def test_validate_item(change, result):
    from dataclasses import replace

    code, reason = validate_item(replace(waypoints(1)[0], **change))
    assert code == getattr(d, result)
    assert bool(reason) == (result != "MAV_MISSION_ACCEPTED")


# -- upload, download, clear, current ----------------------------------------------


def test_upload_five_items_with_mission_item_int_then_download_them(rig):
    items = waypoints(5)
    ack, requests = upload_int(rig, items)
    assert ack.type == d.MAV_MISSION_ACCEPTED and (ack.target_system, ack.target_component) == (GCS_SYS, GCS_COMP)
    assert [s for _, s in requests] == [0, 1, 2, 3, 4]
    assert [it.x for it in rig.store.items] == [it.x for it in items] and len(rig.store) == 5
    assert rig.radio.stats.mission.uploads_ok == 1
    current = rig.wait("MISSION_CURRENT")  # announced at once on change
    assert (current.seq, current.total, current.mission_state) == (0, 5, d.MISSION_STATE_NOT_STARTED)

    got = download(rig)
    assert [(m.seq, m.x, m.y, m.z, m.command, m.frame) for m in got] == \
        [(i.seq, i.x, i.y, i.z, i.command, i.frame) for i in items]
    assert [m.current for m in got] == [1, 0, 0, 0, 0]
    assert rig.radio.stats.mission.downloads_ok == 1


def test_set_current_by_message_and_by_command_and_refusals(rig):
    upload_int(rig, waypoints(5))
    rig.step(2)
    rig.ground.mav.mission_set_current_send(1, 1, 3)
    assert rig.wait("MISSION_CURRENT").seq == 3 and rig.store.current_seq == 3
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 1, 0, 0, 0, 0, 0, 0)
    msgs = rig.run(0.05)
    assert [m.result for _, m in msgs if m.get_type() == "COMMAND_ACK"] == [d.MAV_RESULT_ACCEPTED]
    assert [m.seq for _, m in msgs if m.get_type() == "MISSION_CURRENT"] == [1]
    rig.ground.mav.mission_set_current_send(1, 1, 9)
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 7, 0, 0, 0, 0, 0, 0)
    msgs = rig.run(0.05)
    assert [m.result for _, m in msgs if m.get_type() == "COMMAND_ACK"] == [d.MAV_RESULT_DENIED]
    assert len([m for _, m in msgs if m.get_type() == "STATUSTEXT" and "refused" in m.text]) == 2
    assert [m.event_id for _, m in msgs if m.get_type() == "SAILPLANE_EVENT"] == \
        [mission_mod.MISSION_SET_CURRENT_REFUSED.id] * 2
    assert rig.store.current_seq == 1 and rig.radio.stats.mission.set_current_refused == 2


def test_clear_all_empties_the_mission(rig):
    upload_int(rig, waypoints(5))
    rig.ground.mav.mission_clear_all_send(1, 1, d.MAV_MISSION_TYPE_MISSION)
    assert rig.wait("MISSION_ACK").type == d.MAV_MISSION_ACCEPTED
    assert rig.store.items == ()
    assert rig.wait("MISSION_CURRENT").mission_state == d.MISSION_STATE_NO_MISSION
    rig.ground.mav.mission_request_list_send(1, 1, d.MAV_MISSION_TYPE_MISSION)
    assert rig.wait("MISSION_COUNT").count == 0


def test_item_reached_is_broadcast(rig):
    upload_int(rig, waypoints(5))
    rig.radio.notify_mission_item_reached(2)
    assert rig.wait("MISSION_ITEM_REACHED").seq == 2


def test_lost_final_ack_is_repeated_when_the_ground_repeats_the_last_item(rig):
    items = waypoints(3)
    upload_int(rig, items)
    rig.ground.send(items[2].to_int_message(1, 1))
    assert rig.wait("MISSION_ACK").type == d.MAV_MISSION_ACCEPTED
    assert rig.radio.stats.mission.uploads_ok == 1


# -- retries and errors ------------------------------------------------------------


def test_lost_item_is_re_requested_after_the_timeout_in_sim_time(rig):
    ack, requests = upload_int(rig, waypoints(5), drop_seq={2})
    assert ack.type == d.MAV_MISSION_ACCEPTED and len(rig.store) == 5
    seqs = [s for _, s in requests]
    assert seqs == [0, 1, 2, 2, 3, 4]
    (t_first, _), (t_again, _) = [r for r in requests if r[1] == 2]
    assert t_again - t_first == pytest.approx(1.5e6, abs=DT_US)  # MIS_ITEM_TMO_S of sim time
    assert rig.radio.stats.mission.item_rerequests == 1


def test_exhausted_retries_cancel_the_upload_and_keep_the_old_mission(rig):
    old = waypoints(2, lat0_deg=10.0)
    upload_int(rig, old)
    rig.ground.mav.mission_count_send(1, 1, 5, d.MAV_MISSION_TYPE_MISSION)
    msgs = rig.run(1.5 * 7)
    requests = [(t, m.seq) for t, m in msgs if m.get_type() == "MISSION_REQUEST_INT"]
    assert [s for _, s in requests] == [0] * 6  # the first request and MIS_RETRIES = 5 more
    gaps = {b[0] - a[0] for a, b in zip(requests, requests[1:])}
    assert all(abs(g - 1.5e6) <= DT_US for g in gaps)
    acks = [m for _, m in msgs if m.get_type() == "MISSION_ACK"]
    assert [a.type for a in acks] == [d.MAV_MISSION_OPERATION_CANCELLED]
    assert [it.x for it in rig.store.items] == [it.x for it in old]
    stats = rig.radio.stats.mission
    assert stats.uploads_timed_out == 1 and stats.uploads_failed == 1 and stats.uploads_ok == 1


def test_a_bad_item_fails_the_upload_and_keeps_the_old_mission(rig):
    upload_int(rig, waypoints(2))
    bad = waypoints(3)
    bad[1] = MissionItem(seq=1, frame=d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=21, x=0, y=0, z=10.0)
    ack, _ = upload_int(rig, bad)
    assert ack.type == d.MAV_MISSION_UNSUPPORTED and len(rig.store) == 2
    assert rig.radio.stats.mission.uploads_failed == 1


def test_out_of_sequence_item_is_dropped_and_the_expected_one_re_requested(rig):
    items = waypoints(3)
    rig.ground.mav.mission_count_send(1, 1, 3, d.MAV_MISSION_TYPE_MISSION)
    assert rig.wait("MISSION_REQUEST_INT").seq == 0
    rig.ground.send(items[2].to_int_message(1, 1))
    assert rig.wait("MISSION_REQUEST_INT").seq == 0
    rig.ground.send(items[0].to_int_message(1, 1))
    assert rig.wait("MISSION_REQUEST_INT").seq == 1
    assert rig.store.items == ()  # nothing replaced before the end


@pytest.mark.parametrize("send,expect", [
    (lambda g: g.mav.mission_count_send(1, 1, 3, d.MAV_MISSION_TYPE_FENCE), d.MAV_MISSION_UNSUPPORTED),
    (lambda g: g.mav.mission_count_send(1, 1, 5000, d.MAV_MISSION_TYPE_MISSION), d.MAV_MISSION_NO_SPACE),
    (lambda g: g.mav.mission_request_int_send(1, 1, 4, d.MAV_MISSION_TYPE_MISSION), d.MAV_MISSION_INVALID_SEQUENCE),
    (lambda g: g.send(waypoints(1)[0].to_int_message(1, 1)), d.MAV_MISSION_ERROR),  # no upload under way
])
def test_bad_mission_requests_get_an_error_ack(rig, send, expect):
    send(rig.ground)
    assert rig.wait("MISSION_ACK").type == expect
    assert rig.store.items == () and rig.radio.stats.mission.refused == 1


def test_fence_and_rally_downloads_are_empty(rig):
    upload_int(rig, waypoints(2))
    rig.ground.mav.mission_request_list_send(1, 1, d.MAV_MISSION_TYPE_FENCE)
    assert rig.wait("MISSION_COUNT").count == 0


# -- pymavlink's own tools: mavwp and the legacy MISSION_ITEM ----------------------


WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t18.400000\t77.500000\t1800.000000\t1
1\t0\t3\t16\t0\t300\t0\t0\t18.420000\t77.510000\t1500.000000\t1
2\t0\t3\t16\t0\t0\t0\t0\t18.440000\t77.520000\t1450.000000\t1
3\t0\t3\t19\t60\t0\t500\t0\t18.460000\t77.530000\t1400.000000\t1
4\t0\t3\t16\t0\t0\t0\t0\t18.480000\t77.540000\t1350.000000\t1
5\t0\t3\t20\t0\t0\t0\t0\t0.000000\t0.000000\t0.000000\t1
"""


def test_mavwp_uploads_a_qgc_wpl_file_unmodified(rig, tmp_path):
    from pymavlink import mavutil, mavwp

    path = tmp_path / "mission.txt"
    path.write_text(WPL)
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(path)) == 6
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.vlink.local_port}", source_system=255)
    try:
        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.waypoint_count_send(loader.count())  # MAVProxy's "wp load"
        ack = None
        for _ in range(5000):
            rig.radio.poll(rig.now_us)
            rig.now_us += DT_US
            while (m := gcs.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                                       blocking=False)) is not None:
                if m.get_type() == "MISSION_ACK":
                    ack = m
                else:
                    gcs.mav.send(loader.wp(m.seq))
            if ack is not None:
                break
        assert ack is not None and ack.type == mavutil.mavlink.MAV_MISSION_ACCEPTED
    finally:
        gcs.close()
    items = rig.store.items
    assert len(items) == 6
    assert items[1].frame == d.MAV_FRAME_GLOBAL_RELATIVE_ALT and items[1].relative_alt  # stored as sent
    # MISSION_ITEM carries degrees as float32: ~1e-6 deg (6 cm on Mars) is all it can hold.
    assert items[1].x == pytest.approx(184_200_000, abs=50) and items[1].y == pytest.approx(775_100_000, abs=50)
    assert items[1].z == 1500.0
    assert items[0].frame == d.MAV_FRAME_GLOBAL and items[0].x == pytest.approx(184_000_000, abs=50)
    assert rig.store.acceptance_radius_m(items[1]) == 300.0
    assert items[3].command == d.MAV_CMD_NAV_LOITER_TIME and items[3].param3 == 500.0

    # Read back the legacy way: MISSION_REQUEST is answered with MISSION_ITEM in degrees.
    back = download(rig, legacy=True)
    assert [round(m.x, 5) for m in back] == [18.4, 18.42, 18.44, 18.46, 18.48, 0.0]
    assert [m.frame for m in back] == [0, 3, 3, 3, 3, 3]
    saver = mavwp.MAVWPLoader()
    for m in back:
        saver.add(m)
    out = tmp_path / "back.txt"
    saver.save(str(out))
    assert out.read_text().splitlines()[0] == "QGC WPL 110" and len(out.read_text().splitlines()) == 7


def mission_item_int(item, frame: int):
    """The MISSION_ITEM_INT MAVProxy (``wp_use_mission_int``, its default) or QGroundControl sends:
    the frame of the file unchanged, latitude/longitude as degE7 integers whatever the frame."""
    return d.MAVLink_mission_item_int_message(1, 1, item.seq, frame, item.command, item.current, item.autocontinue,
                                              item.param1, item.param2, item.param3, item.param4, item.x, item.y,
                                              item.z, d.MAV_MISSION_TYPE_MISSION)


@pytest.mark.parametrize("frame,relative", [
    (d.MAV_FRAME_GLOBAL, False),
    (d.MAV_FRAME_GLOBAL_RELATIVE_ALT, True),
    (d.MAV_FRAME_GLOBAL_INT, False),
    (d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, True),
])
def test_mission_item_int_in_every_global_frame_is_accepted_and_downloaded_as_sent(rig, frame, relative):
    items = waypoints(3)
    ack, _ = upload_int(rig, items, encode=lambda item: mission_item_int(item, frame))
    assert ack.type == d.MAV_MISSION_ACCEPTED
    assert [(it.frame, it.x, it.y, it.z) for it in rig.store.items] == [(frame, i.x, i.y, i.z) for i in items]
    assert all(it.is_global and it.relative_alt == relative for it in rig.store.items)
    got = download(rig)
    assert [(m.frame, m.x, m.y, m.z) for m in got] == [(frame, i.x, i.y, i.z) for i in items]


@pytest.mark.parametrize("frame", [d.MAV_FRAME_GLOBAL_TERRAIN_ALT, d.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT])
def test_terrain_frames_are_refused_with_the_reason(rig, frame):
    texts: list[str] = []
    ack, _ = upload_int(rig, waypoints(2), encode=lambda item: mission_item_int(item, frame), statustexts=texts)
    assert ack.type == d.MAV_MISSION_UNSUPPORTED_FRAME
    assert any("no terrain model" in t for t in texts) and rig.store.items == ()


def test_altitude_above_the_areoid_of_absolute_and_relative_items():
    absolute = MissionItem(seq=0, frame=d.MAV_FRAME_GLOBAL_INT, command=d.MAV_CMD_NAV_WAYPOINT, z=1800.0)
    relative = MissionItem(seq=1, frame=d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=d.MAV_CMD_NAV_WAYPOINT, z=-300.0)
    assert absolute.alt_amsl_m(2000.0) == absolute.alt_amsl_m(None) == 1800.0
    assert relative.alt_amsl_m(2000.0) == 1700.0 and relative.alt_amsl_m(None) is None
