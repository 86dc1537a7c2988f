"""Rate groups: the radio's services at SCH_RADIO_HZ in sim time, answers at once, step timing."""

from __future__ import annotations

import pytest

from flight_sw import rate_groups
from flight_sw.events import EventDef, Severity
from flight_sw.rate_groups import AnswerTimes, GcPauses, RateGroup
from protocols.mavlink import dialect

from test_radio import DT_US, Rig

d = dialect()


def test_a_group_runs_on_its_interval_grid_and_again_when_time_goes_back():
    g = RateGroup()
    ran = []
    for now in range(0, 100_000, 4000):  # 250 Hz steps, a 50 Hz group
        if g.due(now):
            g.ran(now, 20_000)
            ran.append(now)
    assert ran == [0, 20_000, 40_000, 60_000, 80_000]
    assert not g.due(96_000) and g.due(100_000)
    assert g.due(4000)  # a new run (time went backwards) starts the grid again
    g.ran(4000, 0)
    assert g.due(4000)  # interval 0: every call


def _rig(**params: float) -> Rig:
    return Rig({"RAD_ATT_HZ": 0, "RAD_POS_HZ": 0, "RAD_VFR_HZ": 0, **params}, extra_params=rate_groups.PARAMS)


def test_the_services_run_at_sch_radio_hz_and_the_streams_keep_their_rates():
    rig = _rig(SCH_RADIO_HZ=10, RAD_HB_HZ=1)
    try:
        got = rig.run(4.0)  # 1000 polls
        polls = rig.radio.stats.service_polls
        # 10 Hz over 4 s, plus the polls that received a frame (the ground's first heartbeat)
        assert 40 <= polls <= 42, polls
        heartbeats = [t for t, m in got if m.get_type() == "HEARTBEAT"]
        assert len(heartbeats) == 4
    finally:
        rig.close()
    # a stream faster than the group: the group runs at the stream's rate, and it gets it
    rig = _rig(SCH_RADIO_HZ=10, RAD_ATT_HZ=50)
    try:
        got = rig.run(2.0)
        attitude = [t for t, m in got if m.get_type() == "ATTITUDE"]
        assert 99 <= len(attitude) <= 101, len(attitude)
        assert 99 <= rig.radio.stats.service_polls <= 102
    finally:
        rig.close()


def test_a_command_is_answered_in_the_poll_it_arrives_between_the_groups_runs():
    rig = _rig(SCH_RADIO_HZ=1)
    try:
        rig.run(1.5)  # the group ran at 0 s and 1 s: the next run is at 2 s
        before = rig.radio.stats.service_polls
        rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_REQUEST_MESSAGE, 0, d.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                         0, 0, 0, 0, 0, 0)
        answered_at = None
        for _ in range(50):
            polled_at = rig.now_us
            for _, m in rig.step():
                if m.get_type() == "COMMAND_ACK":
                    answered_at = polled_at
            if answered_at is not None:
                break
        assert answered_at is not None and answered_at < 2_000_000
        assert rig.radio.stats.service_polls > before  # the frame's poll ran the services
    finally:
        rig.close()


def test_an_event_goes_down_in_the_poll_after_it_is_logged():
    rig = _rig(SCH_RADIO_HZ=1)
    try:
        rig.run(1.5)
        rig.radio.events.emit(EventDef(0x01F0, "TEST_EVENT", Severity.NOTICE, "a test event"), rig.now_us)
        got = rig.step()
        assert [m.text for _, m in got if m.get_type() == "STATUSTEXT"] == ["a test event"]
    finally:
        rig.close()


def test_answer_times_give_the_quantiles_of_what_was_added():
    times = AnswerTimes()
    assert times.summary() == {"count": 0, "mean": 0.0, "p50": 0.0, "p99": 0.0, "max": 0.0, "longest": []}
    for k in range(1, 1001):
        times.add(k * 1e-6)  # 1 .. 1000 us
    s = times.summary()
    assert s["count"] == 1000 and s["max"] == pytest.approx(1000.0)
    assert s["mean"] == pytest.approx(500.5, rel=1e-3)
    assert s["p50"] == pytest.approx(500.0, rel=0.06)  # a bin's upper edge: within 6 %
    assert s["p99"] == pytest.approx(990.0, rel=0.06)
    assert s["longest"] == []  # no stamps given


def test_answer_times_name_the_longest_steps_by_their_sim_time():
    times = AnswerTimes()
    for k in range(1000):
        times.add((300 + (k * 7919) % 1000) * 1e-6, k * 4000)  # 300 .. 1299 us, shuffled
    times.add(0.0452, 4_000_000)
    assert times.summary()["longest"] == [[4.0, 45200.0]] + [
        [round(k * 0.004, 3), round(us, 1)] for us, k in sorted(
            ((300 + (k * 7919) % 1000, k) for k in range(1000)), reverse=True)[:4]]


def test_the_round_robin_gives_the_recent_items_in_turn_one_an_interval():
    from flight_sw.rate_groups import RoundRobin

    rr = RoundRobin()
    items = ["a", "b", "c"]
    assert rr.take(0, 100, items) is None  # the first is due one interval on
    got = [rr.take(t, 100, items) for t in range(50, 1000, 50)]
    assert [g for g in got if g is not None] == ["a", "b", "c", "a", "b", "c", "a", "b", "c"]
    assert got[:3] == [None, "a", None]  # at 100, 200, ...: one an interval
    assert rr.take(5000, 100, items) == "a"  # late: one item, not the missed ones bunched
    assert rr.take(5050, 100, items) is None and rr.take(5100, 100, items) == "b"
    rr.stop()
    assert rr.take(6000, 100, items) is None and rr.take(6100, 100, items) == "c"
    assert rr.take(6200, 100, []) is None  # nothing to repeat: the time still passes


def test_gc_pauses_count_each_collection_by_generation_while_installed():
    import gc

    pauses = GcPauses()
    pauses.install()
    pauses.install()  # once only
    try:
        gc.collect(2)
        gc.collect(0)
    finally:
        pauses.remove()
    gc.collect(2)  # not counted: removed
    s = pauses.summary()
    assert s["collections"][2] == 1 and s["collections"][0] >= 1
    assert 0.0 < s["max_ms"][2] <= s["total_ms"][2] and s["max_ms"][0] <= s["total_ms"][0]
