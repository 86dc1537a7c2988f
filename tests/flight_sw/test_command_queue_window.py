"""flight_sw.command_queue: the sequence window cannot be jammed (issue 11), pure logic.

The station's seqs increase from a time-based base (gcs.station); whatever else arrives —
the issue's frame with seq 0xFFFFFFFE followed by a few hundred others, or arbitrary seqs
from anyone — its next command must still execute, and no (sender, seq) twice, across
restarts (export_state / restore_state) too.
"""

from __future__ import annotations

import json

from hypothesis import given, settings
from hypothesis import strategies as hs

from flight_sw import command_queue as cq
from flight_sw.command_queue import CommandQueue, Reason, State, TimeReference, sender_key
from flight_sw.params import ParamStore
from protocols.mavlink import dialect

d = dialect()
ABS = TimeReference.ABSOLUTE_SIM_TIME
SET_MODE = d.MAV_CMD_SAILPLANE_SET_MODE
STATION = sender_key(255, 190)
BASE = 1_766_620_000  # a time-based base as gcs.station picks it (unix seconds, Dec 2025)


class Log:
    """Executor that records (sender, seq) carried in param1/param2 of each execution."""

    def __init__(self) -> None:
        self.runs: list[tuple[int, int]] = []

    def __call__(self, command, params, now_us):
        self.runs.append((int(params[0]), int(params[1])))
        return d.MAV_RESULT_ACCEPTED, ""


def make(**overrides):
    log = Log()
    return CommandQueue(ParamStore(cq.PARAMS, overrides), log), log


def tag(sender: int, seq: int) -> tuple[float, ...]:
    return (float(sender), float(seq), 0.0, 0.0, 0.0, 0.0, 0.0)


def restarted(q: CommandQueue, log: Log, **overrides) -> CommandQueue:
    """A new queue from q's state through JSON, as flight_sw.persist does across a restart."""
    q2 = CommandQueue(ParamStore(cq.PARAMS, overrides), log)
    q2.restore_state(json.loads(json.dumps(q.export_state())))
    return q2


def test_the_jamming_frame_under_the_stations_own_id_leaves_its_next_command_executable():
    # The issue: seq 0xFFFFFFFE, then a few hundred others, all as the station itself
    # (sender defaults to one id for everyone, as on a link without signing).
    q, log = make()
    t = 0
    for seq in range(BASE, BASE + 3):  # the station has commanded before
        q.receive(seq, SET_MODE, tag(0, seq), 0, ABS, t)
        q.poll(t)
        t += 4000
    jam = q.receive(0xFFFFFFFE, SET_MODE, tag(0, 0xFFFFFFFE), 0, ABS, t)[0]
    assert (jam.state, jam.reason) == (State.REFUSED, Reason.SEQ_AHEAD)  # not stored: no trace
    for seq in range(400):
        q.receive(seq, SET_MODE, tag(0, seq), 0, ABS, t)
        q.poll(t)
        t += 4000
    ok = q.receive(BASE + 3, SET_MODE, tag(0, BASE + 3), 0, ABS, t)[0]
    assert ok.state == State.RECEIVED
    assert [s.state for s in q.poll(t)] == [State.EXECUTED] and log.runs[-1] == (0, BASE + 3)
    assert q.stats.ahead == 1 and q.stats.refused_by_reason["SEQ_AHEAD"] == 1
    assert (0, 0xFFFFFFFE) not in log.runs


def test_the_jamming_frame_from_another_sender_leaves_the_stations_window_alone():
    q, log = make()
    other = sender_key(66, 1)
    q.receive(0xFFFFFFFE, SET_MODE, tag(other, 0xFFFFFFFE), 0, ABS, 0, sender=other)  # opens *its* window
    for seq in range(BASE, BASE + 400):  # the very seqs the station is about to use
        q.receive(seq, SET_MODE, tag(other, seq), 0, ABS, 0, sender=other)
        q.poll(0)
    assert q.window(other).floor is not None and q.window(STATION).floor is None
    for seq in (BASE, BASE + 1):  # the station's first commands ever
        assert q.receive(seq, SET_MODE, tag(STATION, seq), 0, ABS, 0, sender=STATION)[0].state == State.RECEIVED
    q.poll(0)
    assert log.runs[-2:] == [(STATION, BASE), (STATION, BASE + 1)]


def test_a_flood_forgets_the_flooders_history_not_the_stations():
    q, log = make(CMDQ_HIST=16)
    for seq in range(BASE, BASE + 4):
        q.receive(seq, SET_MODE, tag(STATION, seq), 0, ABS, 0, sender=STATION)
    q.poll(0)
    flooder = sender_key(7, 7)
    for seq in range(1000):
        q.receive(seq, SET_MODE, tag(flooder, seq), 0, ABS, 0, sender=flooder)
        q.poll(0)
    assert q.window(STATION).floor is None and q.window(STATION).held == 4
    again = q.receive(BASE + 1, SET_MODE, tag(STATION, BASE + 1), 0, ABS, 0, sender=STATION)[0]
    assert again.state == State.EXECUTED and log.runs.count((STATION, BASE + 1)) == 1  # answered, not rerun


def test_a_senders_floor_rises_through_its_own_seqs_lowest_first():
    q, log = make(CMDQ_HIST=8)
    seqs = [50, 10, 40, 20, 30, 60, 70, 80, 90, 100]  # arrival order is not seq order
    for seq in seqs:
        q.receive(seq, SET_MODE, tag(0, seq), 0, ABS, 0)
        q.poll(0)
    assert q.window(0).floor == 20 and q.status(10) is None and q.status(30) is not None
    assert q.receive(20, SET_MODE, tag(0, 20), 0, ABS, 0)[0].state == State.REJECTED_STALE
    assert q.receive(25, SET_MODE, tag(0, 25), 0, ABS, 0)[0].state == State.RECEIVED  # above the floor, new
    q.poll(0)
    assert sorted(log.runs) == sorted({(0, s) for s in seqs} | {(0, 25)})


def test_a_restart_keeps_windows_history_and_at_most_once():
    q, log = make(CMDQ_HIST=8, CMDQ_SEQ_AHEAD=1000)
    other = sender_key(3, 4)
    for i in range(12):
        q.receive(BASE + i, SET_MODE, tag(0, BASE + i), 0, ABS, i)
        q.receive(i, SET_MODE, tag(other, i), 0, ABS, i, sender=other)
        q.poll(i)
    q.receive(BASE + 20, SET_MODE, tag(0, BASE + 20), 50_000, ABS, 20)  # waiting across the restart
    before = q.export_state()
    q2 = restarted(q, log, CMDQ_HIST=8, CMDQ_SEQ_AHEAD=1000)
    assert q2.export_state() == json.loads(json.dumps(before))
    assert q2.window(0) == q.window(0) and q2.window(other) == q.window(other)
    runs = len(log.runs)
    for i in range(12):  # every earlier seq again, from both senders: nothing runs twice
        q2.receive(BASE + i, SET_MODE, tag(0, BASE + i), 0, ABS, 100)
        q2.receive(i, SET_MODE, tag(other, i), 0, ABS, 100, sender=other)
    assert q2.receive(BASE + 5000, SET_MODE, tag(0, 0), 0, ABS, 100)[0].reason == Reason.SEQ_AHEAD
    q2.poll(50_000)
    assert log.runs[runs:] == [(0, BASE + 20)] and len(set(log.runs)) == len(log.runs)


# -- the property ------------------------------------------------------------------------------------

AHEAD = 1000


_OTHER = hs.tuples(hs.just("other"), hs.integers(0, 0xFFFF).map(lambda k: k if k != STATION else k ^ 1),
                   hs.integers(0, 2**32 - 1), hs.integers(0, 2), hs.integers(0, 10**8))
_OWN = hs.tuples(hs.sampled_from(["own_old", "own_wild"]), hs.integers(1, 2**31))
_ADVERSARY = hs.one_of(_OTHER, _OTHER, _OWN, hs.tuples(hs.just("repeat"), hs.integers(0, 10**6)),
                       hs.tuples(hs.just("copy"), hs.integers(0, 10**6), hs.integers(0, 0xFFFF)),
                       hs.just(("restart",)))
_TRAFFIC = hs.tuples(hs.integers(0, 2**31), hs.lists(hs.tuples(hs.integers(1, 50), hs.lists(_ADVERSARY, max_size=6)),
                                                     min_size=1, max_size=15))


def expand(base: int, steps: list) -> tuple[list[int], list[tuple]]:
    """A legitimate station's increasing seqs (with repeats) interleaved with an adversary's frames."""
    legit, seq = [], base
    for gap, _ in steps:
        legit.append(seq)
        seq += gap
    events: list[tuple] = []
    for i, (_, adversary) in enumerate(steps):
        events.append(("legit", legit[i]))
        for ev in adversary:
            if ev[0] == "other":  # anyone else: any id, any seq, any time tag
                events.append(("adv", *ev[1:]))
            elif ev[0] == "copy":  # anyone else, using one of the station's seqs (past or future)
                events.append(("adv", ev[2] if ev[2] != STATION else 0, legit[ev[1] % len(legit)], 0, 0))
            elif ev[0] == "own_old":  # the station's own id, a seq from before its base (a replay)
                events.append(("adv", STATION, max(0, base - ev[1]), 0, 0))
            elif ev[0] == "own_wild":  # the station's own id, far above anything it will send
                events.append(("adv", STATION, min(2**32 - 1, legit[-1] + AHEAD + ev[1]), 0, 0))
            elif ev[0] == "repeat":  # the uplink repeats one of the station's commands
                events.append(("legit", legit[ev[1] % (i + 1)]))
            else:
                events.append(("restart",))
    return legit, events


@settings(max_examples=100, deadline=None, database=None)
@given(_TRAFFIC, hs.integers(8, 24))
def test_an_adversary_never_keeps_a_legitimate_seq_from_executing_and_nothing_runs_twice(tr, hist):
    legit, events = expand(*tr)
    overrides = {"CMDQ_HIST": hist, "CMDQ_SEQ_AHEAD": AHEAD, "CMDQ_SIZE": 4}
    q, log = make(**overrides)
    t = 0
    for ev in events:
        t += 4000
        if ev[0] == "legit":
            q.receive(ev[1], SET_MODE, tag(STATION, ev[1]), 0, ABS, t, sender=STATION)
        elif ev[0] == "adv":
            _, sender, seq, ref, at = ev
            q.receive(seq, SET_MODE, tag(sender, seq), at, ref, t, sender=sender)
        else:
            q = restarted(q, log, **overrides)
        q.poll(t)
    assert len(set(log.runs)) == len(log.runs)  # no (sender, seq) executed twice
    ran = {s for sender, s in log.runs if sender == STATION}
    assert set(legit) <= ran, f"legitimate seqs not executed: {sorted(set(legit) - ran)}"
