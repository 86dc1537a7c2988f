"""flight_sw.command_queue: the deep-space command rules, pure logic on a simulated clock."""

from __future__ import annotations

import pytest

from flight_sw import command_queue as cq
from flight_sw.command_queue import CommandQueue, Reason, State, TimeReference
from flight_sw.params import ParamStore
from protocols.mavlink import dialect

d = dialect()
DT_US = 4000
ABS, REL = TimeReference.ABSOLUTE_SIM_TIME, TimeReference.RELATIVE_TO_RECEIPT
SET_MODE = d.MAV_CMD_SAILPLANE_SET_MODE
P0 = (0.0,) * 7


class Executor:
    def __init__(self) -> None:
        self.calls: list[tuple[int, tuple[float, ...], int]] = []

    def __call__(self, command, params, now_us):
        self.calls.append((command, params, now_us))
        if command == SET_MODE:
            return d.MAV_RESULT_ACCEPTED, ""
        if command == d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING:
            return d.MAV_RESULT_IN_PROGRESS, ""
        if command == d.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            raise RuntimeError("guidance not ready")
        return d.MAV_RESULT_UNSUPPORTED, f"command {command} not supported"


def make(**overrides):
    ex = Executor()
    return CommandQueue(ParamStore(cq.PARAMS, overrides), ex), ex


def run(q, start_us, end_us):
    """Poll every HIL step in [start, end); returns the changes."""
    out = []
    for t in range(start_us, end_us, DT_US):
        out += q.poll(t)
    return out


def mode(m):
    return (float(m),) + (0.0,) * 6


def test_repeats_of_a_seq_execute_once_and_report_the_status_again():
    q, ex = make()
    first = q.receive(7, SET_MODE, mode(2), 0, ABS, 1000)
    assert [s.state for s in first] == [State.RECEIVED]
    assert [s.state for s in q.poll(1000)] == [State.EXECUTED]
    for t in (2000, 50_000, 10_000_000):
        again = q.receive(7, SET_MODE, mode(2), 0, ABS, t)
        assert [(s.seq, s.state) for s in again] == [(7, State.EXECUTED)]
        assert q.poll(t) == []
    assert len(ex.calls) == 1 and ex.calls[0] == (SET_MODE, mode(2), 1000)
    assert q.stats.duplicates == 3 and q.stats.executed == 1 and q.last_executed_seq == 7


def test_a_repeat_while_still_queued_is_not_scheduled_twice():
    q, ex = make()
    q.receive(1, SET_MODE, mode(1), 1_000_000, REL, 0)
    q.receive(1, SET_MODE, mode(1), 1_000_000, REL, 500_000)  # would be 1.5 s if it counted
    q.receive(1, SET_MODE, mode(3), 1_000_000, REL, 600_000)  # same seq, other content
    assert q.pending == 1
    run(q, 0, 3_000_000)
    assert [c[2] for c in ex.calls] == [1_000_000]
    assert q.stats.seq_conflicts == 1


def test_time_tags_run_at_their_sim_time_in_order_even_if_received_out_of_order():
    q, ex = make()
    t0 = 10_000_000
    q.receive(3, SET_MODE, mode(3), t0 + 3_000_000, ABS, t0)  # absolute, latest
    q.receive(1, SET_MODE, mode(1), 1_000_000, REL, t0)  # relative: t0 + 1 s
    q.receive(2, SET_MODE, mode(2), t0 + 2_000_000, ABS, t0)
    q.receive(4, SET_MODE, mode(4), 2_000_000, REL, t0 + 1)  # ties with seq 2 (+1 us)
    assert q.pending == 4 and all(s.state == State.RECEIVED for s in q.recent(10))
    changes = run(q, t0, t0 + 4_000_000)
    assert [s.seq for s in changes] == [1, 2, 4, 3]
    assert [c[1][0] for c in ex.calls] == [1.0, 2.0, 4.0, 3.0]
    for (_, _, at), want in zip(ex.calls, (t0 + 1_000_000, t0 + 2_000_000, t0 + 2_000_001, t0 + 3_000_000)):
        assert want <= at < want + DT_US  # at the tag, at most one step late
    assert q.status(4).execute_at_us == t0 + 2_000_001 and q.pending == 0


def test_equal_times_execute_in_seq_order():
    q, ex = make()
    for seq in (9, 5, 7):
        q.receive(seq, SET_MODE, mode(seq % 6), 2_000_000, ABS, 0)
    assert [s.seq for s in run(q, 0, 3_000_000)] == [5, 7, 9]


def test_absolute_zero_and_relative_zero_mean_on_receipt():
    q, ex = make()
    q.receive(1, SET_MODE, mode(1), 0, ABS, 5_000_000)
    q.receive(2, SET_MODE, mode(2), 0, REL, 5_000_000)
    assert [s.seq for s in q.poll(5_000_000)] == [1, 2]


def test_expired_at_receipt_beyond_tolerance_executes_within_it():
    q, ex = make(CMDQ_LATE_S=2.0)
    now = 100_000_000
    late = q.receive(1, SET_MODE, mode(1), now - 2_500_000, ABS, now)[0]
    assert (late.state, late.reason, late.result) == (State.EXPIRED, Reason.LATE, d.MAV_RESULT_DENIED)
    ok = q.receive(2, SET_MODE, mode(2), now - 1_500_000, ABS, now)[0]
    assert ok.state == State.RECEIVED
    assert [s.seq for s in q.poll(now)] == [2]
    assert [c[1][0] for c in ex.calls] == [2.0] and q.stats.expired == 1


def test_a_poll_that_comes_too_late_expires_instead_of_executing():
    q, ex = make(CMDQ_LATE_S=1.0)
    q.receive(1, SET_MODE, mode(1), 1_000_000, ABS, 0)
    changes = q.poll(5_000_000)  # sim time jumped past the tag by more than the tolerance
    assert [(s.seq, s.state) for s in changes] == [(1, State.EXPIRED)] and ex.calls == []


def test_queue_full_is_refused_with_a_reason_and_immediate_commands_still_run():
    q, ex = make(CMDQ_SIZE=2)
    q.receive(1, SET_MODE, mode(1), 10_000_000, ABS, 0)
    q.receive(2, SET_MODE, mode(2), 10_000_000, ABS, 0)
    full = q.receive(3, SET_MODE, mode(3), 10_000_000, ABS, 0)[0]
    assert (full.state, full.reason, full.result) == (State.REFUSED, Reason.QUEUE_FULL,
                                                      d.MAV_RESULT_TEMPORARILY_REJECTED)
    now = q.receive(4, SET_MODE, mode(4), 0, REL, 0)[0]  # on receipt: needs no slot
    assert now.state == State.RECEIVED and [s.seq for s in q.poll(0)] == [4]
    assert q.stats.refused_by_reason == {"QUEUE_FULL": 1} and q.pending == 2
    # a refused seq stays refused: the station must use a new seq
    assert q.receive(3, SET_MODE, mode(3), 10_000_000, ABS, 0)[0].state == State.REFUSED
    run(q, 0, 10_004_000)
    assert [c[1][0] for c in ex.calls] == [4.0, 1.0, 2.0]


def test_too_far_ahead_and_bad_time_reference_are_refused():
    q, ex = make(CMDQ_HORIZON_S=100.0)
    far = q.receive(1, SET_MODE, mode(1), 101_000_000, REL, 0)[0]
    bad = q.receive(2, SET_MODE, mode(1), 0, 9, 0)[0]
    assert (far.state, far.reason) == (State.REFUSED, Reason.TOO_FAR_AHEAD)
    assert (bad.state, bad.reason) == (State.REFUSED, Reason.BAD_TIME_REFERENCE)
    assert run(q, 0, 1_000_000) == [] and ex.calls == []


def test_vehicle_results_unknown_command_in_progress_and_errors():
    q, ex = make()
    q.receive(1, 4242, P0, 0, ABS, 0)  # no such command: UNSUPPORTED via the vehicle
    q.receive(2, d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, (1.0,) + (0.0,) * 6, 0, ABS, 0)
    q.receive(3, d.MAV_CMD_NAV_RETURN_TO_LAUNCH, P0, 0, ABS, 0)  # executor raises
    unknown, soar, rtl = q.poll(0)
    assert (unknown.state, unknown.result, unknown.reason) == (State.REFUSED, d.MAV_RESULT_UNSUPPORTED,
                                                               Reason.VEHICLE)
    assert (soar.state, soar.result) == (State.EXECUTED, d.MAV_RESULT_IN_PROGRESS)
    assert (rtl.state, rtl.result, rtl.reason) == (State.REFUSED, d.MAV_RESULT_FAILED, Reason.INTERNAL_ERROR)
    done = q.finish(d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, d.MAV_RESULT_ACCEPTED, 8000)
    assert done is soar and (soar.state, soar.result, soar.changed_us) == (State.EXECUTED, d.MAV_RESULT_ACCEPTED, 8000)
    assert q.finish(d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING, d.MAV_RESULT_ACCEPTED, 9000) is None
    assert q.stats.results == {d.MAV_RESULT_UNSUPPORTED: 1, d.MAV_RESULT_IN_PROGRESS: 1, d.MAV_RESULT_ACCEPTED: 1}
    assert q.last_executed_seq == 2  # the raising one never counted as executed


def test_history_is_bounded_and_forgotten_seqs_are_never_executed_again():
    q, ex = make(CMDQ_HIST=8)
    for seq in range(20):
        q.receive(seq, SET_MODE, mode(1), 0, ABS, seq * DT_US)
        q.poll(seq * DT_US)
    assert len(ex.calls) == 20 and q.status(0) is None and q.status(19).state == State.EXECUTED
    assert q.stats.evicted == 12
    stale = q.receive(3, SET_MODE, mode(1), 0, ABS, 1_000_000)[0]
    assert (stale.state, stale.reason) == (State.REJECTED_STALE, Reason.STALE_SEQ)
    assert q.poll(1_000_000) == [] and len(ex.calls) == 20 and q.stats.stale == 1
    q.receive(20, SET_MODE, mode(1), 0, ABS, 1_000_000)  # the next new seq is fine
    assert [s.state for s in q.poll(1_000_000)] == [State.EXECUTED]


def test_waiting_commands_survive_history_eviction():
    q, ex = make(CMDQ_HIST=8)
    q.receive(0, SET_MODE, mode(5), 50_000_000, ABS, 0)  # waits long
    for seq in range(1, 30):
        q.receive(seq, SET_MODE, mode(1), 0, ABS, 0)
    q.poll(0)
    assert q.status(0).state == State.RECEIVED and q.pending == 1
    assert [s.seq for s in q.poll(50_000_000)] == [0]


def test_recent_lists_the_latest_changes_oldest_first():
    q, ex = make()
    q.receive(1, SET_MODE, mode(1), 1_000_000, ABS, 0)
    q.receive(2, SET_MODE, mode(1), 0, ABS, 0)
    q.poll(0)  # 2 executes
    assert [(s.seq, s.state) for s in q.recent(5)] == [(1, State.RECEIVED), (2, State.EXECUTED)]
    q.poll(1_000_000)  # 1 executes: now the latest
    assert [s.seq for s in q.recent(5)] == [2, 1] and [s.seq for s in q.recent(1)] == [1]
    assert q.recent(0) == []


def test_a_store_without_the_queue_params_uses_the_declared_defaults():
    q = CommandQueue({}, Executor())
    assert q.param("CMDQ_SIZE") == 32 and q.param("CMDQ_LATE_S") == pytest.approx(2.0)


def test_params_are_declared_with_units_and_in_all_params():
    from flight_sw.app import all_params

    names = [p.name for p in all_params()]
    for p in cq.PARAMS:
        assert p.name.startswith("CMDQ_") and p.name in names and p.description
    assert {p.name: p.unit for p in cq.PARAMS}["CMDQ_LATE_S"] == "s"
