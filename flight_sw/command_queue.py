"""Deep-space commanding, onboard side: sequence-numbered, time-tagged, executed at most once.

At Mars light time (minutes) nothing may wait for a reply. The station sends each command
as a ``SAILPLANE_COMMAND`` (dialect message 42501) carrying its own sequence number
``seq``, an optional time tag and a MAV_CMD with its seven COMMAND_LONG parameters; it
repeats the frame as often as it likes over the lossy link. The vehicle executes each seq
at most once, at the tagged simulation time, and tells the ground what happened only in
telemetry (``SAILPLANE_COMMAND_STATUS`` 42502, sent and repeated by
:class:`flight_sw.radio.RadioLink`).

This module is pure logic on simulation time (integer µs); it reads no clock and does no
I/O. :class:`flight_sw.radio.RadioLink` feeds it received commands and polls it each cycle.

Public surface
--------------
``PARAMS``
    ``CMDQ_SIZE`` (time-tagged commands waiting), ``CMDQ_LATE_S`` (lateness tolerance),
    ``CMDQ_HORIZON_S`` (furthest time tag), ``CMDQ_HIST`` (seqs remembered),
    ``CMDQ_SEQ_AHEAD`` (largest forward jump of a sender's seq),
    ``CMDQ_STAT_HZ`` / ``CMDQ_STAT_N`` (status repetition, used by the radio).
:class:`CommandQueue`
    ``receive(..., sender=)`` and ``poll(now_us)`` return the :class:`CommandStatus` changes
    to downlink; ``status(seq, sender=None)``, ``recent(n)``, ``pending``,
    ``last_executed_seq``, ``window(sender)``, ``finish(command, result, now_us)`` for a
    command that answered IN_PROGRESS, ``stats`` (:class:`QueueStats`).
:func:`sender_key`
    ``(sysid, compid)`` of the frame's MAVLink header -> the ``sender`` key.
:class:`State`, :class:`Reason`, :class:`TimeReference`
    Mirrors of the dialect enums ``SAILPLANE_COMMAND_STATE``, ``SAILPLANE_COMMAND_REASON``,
    ``SAILPLANE_TIME_REFERENCE``.

Semantics
---------
- Seqs are per sender: a command is identified by ``(sender, seq)``, where ``sender`` is the
  MAVLink source (system id, component id) of its frame. Each sender has its own sequence
  window; nothing one sender sends changes what another sender's seqs get, so a frame
  from anyone but the station — signed or not — cannot make the station's commands
  unacceptable. (Without a signing key the sender id can be forged; what a frame forging
  the station's own id can do is limited by ``CMDQ_SEQ_AHEAD``, below. With a key the radio
  drops every unsigned frame before it gets here.)
- A ``(sender, seq)`` seen before is never executed again; its current status is reported
  again (a repeated status is harmless, a repeated execution is not). A repeat whose
  content differs from the first is also counted in ``stats.seq_conflicts``.
- The window of a sender (:meth:`CommandQueue.window`): ``floor``, the highest of its seqs
  forgotten from the history, and ``top``, the highest of its seqs stored. A seq at or below
  the floor is REJECTED_STALE (reason STALE_SEQ): the vehicle cannot tell whether it ran
  (at-most-once wins). A seq more than ``CMDQ_SEQ_AHEAD`` above the top is REFUSED (reason
  SEQ_AHEAD) and leaves no trace: it is not stored, so it can neither execute later nor
  ever become a floor; the station sends the command again under a seq in the window.
  A sender's first seq opens its window wherever it is. Nothing else moves a window:
  seqs between floor and top are accepted in any order (a station's repeats and its
  commands may arrive out of order).
- History is bounded (``CMDQ_HIST`` records in all). When full, a finished record is
  forgotten from the sender holding the most records, its lowest seq first. So the floor
  of a sender only ever rises to one of its own seqs, through them in order, and stays
  below every seq of it still remembered: a station whose seqs increase never meets its
  floor, however much others send (a flood only forgets the flooder's own history).
- Execution time: ``time_reference`` ABSOLUTE_SIM_TIME: ``execute_at_usec`` is sim time;
  RELATIVE_TO_RECEIPT: receipt time + ``execute_at_usec``; 0 means on receipt either way.
- At receipt: a time more than ``CMDQ_LATE_S`` in the past → EXPIRED (reason LATE); more
  than ``CMDQ_HORIZON_S`` ahead → REFUSED (TOO_FAR_AHEAD); an unknown time reference →
  REFUSED (BAD_TIME_REFERENCE); a future command when ``CMDQ_SIZE`` are already waiting →
  REFUSED (QUEUE_FULL, result TEMPORARILY_REJECTED: the station may send it again later
  under a new seq). Otherwise RECEIVED. Every refusal is counted in
  ``stats.refused_by_reason`` by reason name (``stats.stale`` / ``stats.ahead`` as well).
- ``poll(now_us)`` executes every RECEIVED command whose time has come, in order of
  (execution time, seq, sender), through the executor given to the constructor — the
  radio passes the very path COMMAND_LONG uses, so a command behaves the same either way.
  One that came due more than ``CMDQ_LATE_S`` ago (the poll was late) is EXPIRED instead.
  The executor's MAV_RESULT decides: ACCEPTED / IN_PROGRESS → EXECUTED, anything else
  (e.g. UNSUPPORTED for an unknown command) → REFUSED with reason VEHICLE. An executor
  that raises → REFUSED, FAILED, INTERNAL_ERROR; nothing raises out of this module.
- Simulation time going backwards (a new run) is not special-cased: schedules stay as
  they are, i.e. ``RadioLink`` users start a new queue with a new run.
- Seqs are compared as plain integers (no wrap at 2**32): the station's time-based seq
  base is below 2**31, so wrapping is decades away.
- Restarts (:mod:`flight_sw.persist`): ``export_state()`` is everything that decides what
  a seq gets (every remembered record, waiting or finished, the change order, every
  sender's window, ``last_executed_seq``, the counters) as JSON-ready data;
  ``restore_state(data)`` rebuilds the queue from it in a new process, so a seq answered
  before the restart is answered from the history after it, a forgotten one is still
  stale, and a waiting command executes once, at its time. ``pause()`` /
  ``resume(now_us)``: while paused (a restarted vehicle whose estimator is not
  initialised yet) ``poll`` executes nothing; a command that came due meanwhile runs at the
  resume, its lateness counted from then. ``on_change(rec)``, when set, is called each time
  a stored record's state changed, before the caller sends its status (a SEQ_AHEAD refusal
  is not stored and not passed).

Memory: ``CMDQ_HIST`` records, plus a window (three integers) per sender that ever had a
record forgotten — at most 65,536 (8-bit system id x 8-bit component id).

Not done: ``CMDQ_SIZE`` is shared by all senders, so someone else's time-tagged commands can
keep the station's refused with QUEUE_FULL (TEMPORARILY_REJECTED) until theirs have run.
"""

from __future__ import annotations

import heapq
import math
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

from flight_sw.params import Param
from protocols.mavlink import dialect

__all__ = ["PARAMS", "CommandQueue", "CommandStatus", "QueueStats", "Reason", "State", "TimeReference", "Window",
           "sender_key"]

PARAMS = (
    Param("CMDQ_SIZE", 32, "", 1, 1024,
          "Most time-tagged deep-space commands waiting onboard; more are REFUSED (QUEUE_FULL).", integer=True),
    Param("CMDQ_LATE_S", 2.0, "s", 0.0, 3600.0,
          "A deep-space command whose execution time is further in the past than this is EXPIRED; "
          "within it, it executes at once."),
    Param("CMDQ_HORIZON_S", 2.592e6, "s", 1.0, 3.0e7,
          "Furthest time tag accepted ahead of now (default 30 days); later ones are REFUSED."),
    Param("CMDQ_HIST", 256, "", 8, 4096,
          "Deep-space command records remembered, all senders together (dedupe and status history).",
          integer=True),
    # 2**26 s of the station's time-based seq base is ~2 years between station processes; the
    # value to stop is a wild seq such as 0xFFFFFFFE (2.6e9 above today's base).
    Param("CMDQ_SEQ_AHEAD", 67_108_864, "", 1, 2_147_483_647,
          "Largest jump of a sender's seq above the highest it has had stored; a seq further ahead is "
          "REFUSED (SEQ_AHEAD) without a trace.", integer=True),
    Param("CMDQ_STAT_HZ", 0.5, "Hz", 0.0, 50.0,
          "Rate at which recent SAILPLANE_COMMAND_STATUS are repeated, one per tick (0: only on change)."),
    Param("CMDQ_STAT_N", 8, "", 0, 64,
          "How many of the most recent command statuses are repeated in turn.", integer=True),
)

_d = dialect()
NO_SEQ = 0xFFFFFFFF  # last_executed_seq before anything executed (the XML's invalid value)


def sender_key(system_id: int, component_id: int) -> int:
    """The ``sender`` of a frame from MAVLink ``(system_id, component_id)``."""
    return ((int(system_id) & 0xFF) << 8) | (int(component_id) & 0xFF)


class TimeReference(IntEnum):
    ABSOLUTE_SIM_TIME = _d.SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME
    RELATIVE_TO_RECEIPT = _d.SAILPLANE_TIME_REFERENCE_RELATIVE_TO_RECEIPT


class State(IntEnum):
    UNKNOWN = _d.SAILPLANE_COMMAND_STATE_UNKNOWN
    RECEIVED = _d.SAILPLANE_COMMAND_STATE_RECEIVED
    EXECUTED = _d.SAILPLANE_COMMAND_STATE_EXECUTED
    REFUSED = _d.SAILPLANE_COMMAND_STATE_REFUSED
    EXPIRED = _d.SAILPLANE_COMMAND_STATE_EXPIRED
    REJECTED_STALE = _d.SAILPLANE_COMMAND_STATE_REJECTED_STALE


class Reason(IntEnum):
    NONE = _d.SAILPLANE_COMMAND_REASON_NONE
    VEHICLE = _d.SAILPLANE_COMMAND_REASON_VEHICLE
    QUEUE_FULL = _d.SAILPLANE_COMMAND_REASON_QUEUE_FULL
    LATE = _d.SAILPLANE_COMMAND_REASON_LATE
    TOO_FAR_AHEAD = _d.SAILPLANE_COMMAND_REASON_TOO_FAR_AHEAD
    BAD_TIME_REFERENCE = _d.SAILPLANE_COMMAND_REASON_BAD_TIME_REFERENCE
    STALE_SEQ = _d.SAILPLANE_COMMAND_REASON_STALE_SEQ
    INTERNAL_ERROR = _d.SAILPLANE_COMMAND_REASON_INTERNAL_ERROR
    SEQ_AHEAD = _d.SAILPLANE_COMMAND_REASON_SEQ_AHEAD


_ACCEPTED = _d.MAV_RESULT_ACCEPTED
_IN_PROGRESS = _d.MAV_RESULT_IN_PROGRESS
_DENIED = _d.MAV_RESULT_DENIED
_TEMP_REJECTED = _d.MAV_RESULT_TEMPORARILY_REJECTED
_FAILED = _d.MAV_RESULT_FAILED

#: (command, params7, now_us) -> (MAV_RESULT, text); the COMMAND_LONG execution path.
Executor = Callable[[int, tuple[float, ...], int], tuple[int, str]]


@dataclass(slots=True)
class CommandStatus:
    """What the vehicle knows about one seq (mutable: the record is updated in place)."""

    seq: int
    command: int
    params: tuple[float, ...]
    received_us: int
    execute_at_us: int
    state: State = State.RECEIVED
    result: int = _ACCEPTED
    reason: Reason = Reason.NONE
    text: str = ""
    changed_us: int = 0  # sim time the current state was entered
    sender: int = 0  # sender_key(sysid, compid) of the frame that brought it

    @property
    def finished(self) -> bool:
        return self.state != State.RECEIVED and self.result != _IN_PROGRESS

    @property
    def key(self) -> tuple[int, int]:
        return self.sender, self.seq


@dataclass(slots=True)
class Window:
    """One sender's sequence window (see the module docstring)."""

    floor: int | None = None  # highest of its seqs forgotten from the history: at or below is stale
    top: int | None = None  # highest of its seqs stored
    held: int = 0  # its records in the history


@dataclass(slots=True)
class QueueStats:
    """Counters since start."""

    received: int = 0  # SAILPLANE_COMMAND frames handed in, repeats included
    accepted: int = 0  # new seqs that became RECEIVED
    duplicates: int = 0  # repeats of a known seq (not executed again)
    seq_conflicts: int = 0  # repeats with other content than the first
    stale: int = 0  # seq at or below its sender's floor: REJECTED_STALE
    executed: int = 0  # EXECUTED (ACCEPTED or IN_PROGRESS)
    expired: int = 0
    refused_by_reason: dict[str, int] = field(default_factory=dict)
    results: dict[int, int] = field(default_factory=dict)  # MAV_RESULT of executions
    evicted: int = 0  # finished records dropped from the bounded history
    ahead: int = 0  # seq more than CMDQ_SEQ_AHEAD above its sender's top: REFUSED, not stored


_STAT_FIELDS = ("received", "accepted", "duplicates", "seq_conflicts", "stale", "executed", "expired", "evicted",
                "ahead")


class CommandQueue:
    """Deep-space command scheduler; see the module docstring for the rules.

    Parameters
    ----------
    params : Mapping[str, float]
        Holds ``CMDQ_*`` (a :class:`flight_sw.params.ParamStore`); a missing one takes its
        declared default, so a store without this module's ``PARAMS`` still works.
    execute : Executor
        Runs a command the way COMMAND_LONG does; returns ``(MAV_RESULT, text)``.
    """

    def __init__(self, params: Mapping[str, float] | Any, execute: Executor) -> None:
        self.params = params
        self.execute = execute
        self.stats = QueueStats()
        self.last_executed_seq = NO_SEQ
        self._records: OrderedDict[tuple[int, int], CommandStatus] = OrderedDict()  # (sender, seq), insertion order
        self._heap: list[tuple[int, int, int]] = []  # (execute_at_us, seq, sender) of RECEIVED commands
        self._changes: OrderedDict[tuple[int, int], None] = OrderedDict()  # keys by last state change, oldest first
        self._windows: dict[int, Window] = {}  # sender -> window; only senders with records or a floor
        #: called with each record whose state changed, once stored, before its status goes out
        self.on_change: Callable[[CommandStatus], None] | None = None
        self.paused = False
        self._resumed_us: int | None = None  # lateness of what came due while paused counts from here

    # -- queries --------------------------------------------------------------------

    def param(self, name: str) -> float:
        if name in self.params:
            return self.params[name]
        return _DEFAULTS[name]

    @property
    def pending(self) -> int:
        """Commands RECEIVED and not yet executed."""
        return len(self._heap)

    def status(self, seq: int, sender: int | None = None) -> CommandStatus | None:
        """The record of ``seq`` from ``sender``; ``None``: from any sender (the latest stored)."""
        if sender is not None:
            return self._records.get((sender, seq))
        for rec in reversed(self._records.values()):
            if rec.seq == seq:
                return rec
        return None

    def window(self, sender: int) -> Window:
        """A copy of ``sender``'s window (an empty one for a sender never heard from)."""
        w = self._windows.get(sender)
        return Window() if w is None else Window(w.floor, w.top, w.held)

    def recent(self, n: int) -> list[CommandStatus]:
        """The ``n`` statuses that changed most recently, oldest first."""
        if n <= 0:
            return []
        keys = list(self._changes)[-n:]
        return [self._records[k] for k in keys if k in self._records]

    # -- input ------------------------------------------------------------------------

    def receive(self, seq: int, command: int, params: tuple[float, ...], execute_at_usec: int,
                time_reference: int, now_us: int, sender: int = 0) -> list[CommandStatus]:
        """A SAILPLANE_COMMAND from ``sender`` arrived at ``now_us``; returns the statuses to send now."""
        self.stats.received += 1
        params = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        seq, sender = int(seq), int(sender)
        known = self._records.get((sender, seq))
        if known is not None:
            self.stats.duplicates += 1
            if known.command != command or not _same(known.params, params):
                self.stats.seq_conflicts += 1
            return [known]  # report again, never execute again
        rec = CommandStatus(seq, command, params, now_us, now_us, sender=sender)
        w = self._windows.get(sender)
        if w is not None and w.floor is not None and seq <= w.floor:
            self.stats.stale += 1
            self._set(rec, State.REJECTED_STALE, _DENIED, Reason.STALE_SEQ, now_us,
                      f"seq {seq} older than the history window (<= {w.floor})")
            return self._store(rec)
        ahead = int(self.param("CMDQ_SEQ_AHEAD"))
        if w is not None and w.top is not None and seq - w.top > ahead:
            # Not stored: a wild seq must neither run later nor become this sender's floor.
            self.stats.ahead += 1
            self._set(rec, State.REFUSED, _DENIED, Reason.SEQ_AHEAD, now_us,
                      f"seq {seq} more than {ahead} above this sender's {w.top}", track=False)
            return [rec]
        if time_reference == TimeReference.ABSOLUTE_SIM_TIME:
            at = int(execute_at_usec) if execute_at_usec else now_us
        elif time_reference == TimeReference.RELATIVE_TO_RECEIPT:
            at = now_us + int(execute_at_usec)
        else:
            self._set(rec, State.REFUSED, _DENIED, Reason.BAD_TIME_REFERENCE, now_us,
                      f"time_reference {time_reference} unknown")
            return self._store(rec)
        rec.execute_at_us = at
        if now_us - at > self.param("CMDQ_LATE_S") * 1e6:
            self._set(rec, State.EXPIRED, _DENIED, Reason.LATE, now_us,
                      f"execution time {(now_us - at) / 1e6:.3f} s in the past")
            return self._store(rec)
        if at - now_us > self.param("CMDQ_HORIZON_S") * 1e6:
            self._set(rec, State.REFUSED, _DENIED, Reason.TOO_FAR_AHEAD, now_us,
                      f"execution time {(at - now_us) / 1e6:.0f} s ahead")
            return self._store(rec)
        if at > now_us and self._future_count(now_us) >= int(self.param("CMDQ_SIZE")):
            self._set(rec, State.REFUSED, _TEMP_REJECTED, Reason.QUEUE_FULL, now_us,
                      f"{int(self.param('CMDQ_SIZE'))} time-tagged commands already waiting")
            return self._store(rec)
        self.stats.accepted += 1
        self._set(rec, State.RECEIVED, _ACCEPTED, Reason.NONE, now_us, "")
        heapq.heappush(self._heap, (at, seq, sender))
        return self._store(rec)

    def poll(self, now_us: int) -> list[CommandStatus]:
        """Execute every command due at ``now_us``, in time order; returns the status changes."""
        out: list[CommandStatus] = []
        if self.paused:
            return out
        late_us = self.param("CMDQ_LATE_S") * 1e6
        resumed = self._resumed_us
        while self._heap and self._heap[0][0] <= now_us:
            at, seq, sender = heapq.heappop(self._heap)
            rec = self._records.get((sender, seq))
            if rec is None or rec.state != State.RECEIVED:
                continue
            if now_us - (at if resumed is None else max(at, resumed)) > late_us:
                self._set(rec, State.EXPIRED, _DENIED, Reason.LATE, now_us,
                          f"came due {(now_us - at) / 1e6:.3f} s ago")
                self._changed(rec)
                out.append(rec)
                continue
            try:
                result, text = self.execute(rec.command, rec.params, now_us)
                result = int(result)
            except Exception as exc:  # never let a command stop the queue
                self._set(rec, State.REFUSED, _FAILED, Reason.INTERNAL_ERROR, now_us,
                          f"command {rec.command} failed: {type(exc).__name__}: {exc}")
                self._changed(rec)
                out.append(rec)
                continue
            self.stats.results[result] = self.stats.results.get(result, 0) + 1
            self.last_executed_seq = seq
            if result in (_ACCEPTED, _IN_PROGRESS):
                self.stats.executed += 1
                self._set(rec, State.EXECUTED, result, Reason.NONE, now_us, text)
            else:
                self._set(rec, State.REFUSED, result, Reason.VEHICLE, now_us, text)
            self._changed(rec)
            out.append(rec)
        self._evict()
        return out

    def pause(self) -> None:
        """Execute nothing until :meth:`resume` (receipts are still answered)."""
        self.paused = True

    def resume(self, now_us: int) -> None:
        self.paused = False
        self._resumed_us = now_us

    def finish(self, command: int, result: int, now_us: int, text: str = "") -> CommandStatus | None:
        """Final result of the oldest executed command ``command`` still IN_PROGRESS, if any."""
        for rec in self._records.values():
            if rec.command == command and rec.state == State.EXECUTED and rec.result == _IN_PROGRESS:
                self.stats.results[int(result)] = self.stats.results.get(int(result), 0) + 1
                if int(result) == _ACCEPTED:
                    self._set(rec, State.EXECUTED, _ACCEPTED, Reason.NONE, now_us, text)
                else:
                    self._set(rec, State.REFUSED, int(result), Reason.VEHICLE, now_us, text)
                self._changed(rec)
                return rec
        return None

    # -- internals ------------------------------------------------------------------

    def _future_count(self, now_us: int) -> int:
        return sum(1 for at, _, _ in self._heap if at > now_us)

    def _set(self, rec: CommandStatus, state: State, result: int, reason: Reason, now_us: int, text: str,
             *, track: bool = True) -> None:
        rec.state, rec.result, rec.reason, rec.text, rec.changed_us = state, result, reason, text, now_us
        if state == State.EXPIRED:
            self.stats.expired += 1
        elif state in (State.REFUSED, State.REJECTED_STALE):
            key = reason.name
            self.stats.refused_by_reason[key] = self.stats.refused_by_reason.get(key, 0) + 1
        if track:
            self._changes.pop(rec.key, None)
            self._changes[rec.key] = None

    def _store(self, rec: CommandStatus) -> list[CommandStatus]:
        self._records[rec.key] = rec
        w = self._windows.get(rec.sender)
        if w is None:
            w = self._windows[rec.sender] = Window()
        w.held += 1
        if w.top is None or rec.seq > w.top:
            w.top = rec.seq
        self._evict()
        self._changed(rec)
        return [rec]

    def _changed(self, rec: CommandStatus) -> None:
        if self.on_change is not None:
            self.on_change(rec)

    def _evict(self) -> None:
        limit = int(self.param("CMDQ_HIST"))
        while len(self._records) > limit:
            # The lowest finished seq of each sender; RECEIVED / IN_PROGRESS records stay.
            lowest: dict[int, int] = {}
            for (sender, seq), rec in self._records.items():
                if rec.finished and (sender not in lowest or seq < lowest[sender]):
                    lowest[sender] = seq
            if not lowest:
                return
            # From the sender holding the most: a flood forgets the flooder's own history.
            victim = max(lowest, key=lambda s: self._windows[s].held)
            seq = lowest[victim]
            del self._records[(victim, seq)]
            self._changes.pop((victim, seq), None)
            self.stats.evicted += 1
            w = self._windows[victim]
            w.held -= 1
            if w.floor is None or seq > w.floor:
                w.floor = seq

    # -- restarts -------------------------------------------------------------------

    def export_state(self) -> dict[str, Any]:
        """The queue as JSON-ready data (see the module docstring, Restarts)."""
        return {
            "records": [[r.seq, r.command, list(r.params), r.received_us, r.execute_at_us, int(r.state),
                         r.result, int(r.reason), r.text, r.changed_us, r.sender] for r in self._records.values()],
            "changes": [list(k) for k in self._changes],
            "windows": [[s, w.floor, w.top] for s, w in self._windows.items()],
            "last_executed_seq": self.last_executed_seq,
            "stats": {**{name: getattr(self.stats, name) for name in _STAT_FIELDS},
                      "refused_by_reason": dict(self.stats.refused_by_reason),
                      "results": {str(k): v for k, v in self.stats.results.items()}},
        }

    def restore_state(self, data: Mapping[str, Any]) -> None:
        """Replace this queue's contents by ``export_state()`` data; ValueError (queue
        unchanged) if the data is not such a state."""
        try:
            records: OrderedDict[tuple[int, int], CommandStatus] = OrderedDict()
            for seq, command, params, received, at, state, result, reason, text, changed, sender in data["records"]:
                rec = CommandStatus(int(seq), int(command), tuple(float(p) for p in params), int(received), int(at),
                                    State(int(state)), int(result), Reason(int(reason)), str(text), int(changed),
                                    int(sender))
                records[rec.key] = rec
            changes: OrderedDict[tuple[int, int], None] = OrderedDict()
            for sender, seq in data["changes"]:
                if (int(sender), int(seq)) in records:
                    changes[(int(sender), int(seq))] = None
            windows: dict[int, Window] = {}
            for sender, floor, top in data["windows"]:
                windows[int(sender)] = Window(None if floor is None else int(floor), None if top is None else int(top))
            for rec in records.values():
                w = windows.setdefault(rec.sender, Window())
                w.held += 1
                if w.top is None or rec.seq > w.top:
                    w.top = rec.seq
            last = int(data["last_executed_seq"])
            st = data["stats"]
            stats = QueueStats(**{name: int(st[name]) for name in _STAT_FIELDS},
                               refused_by_reason={str(k): int(v) for k, v in st["refused_by_reason"].items()},
                               results={int(k): int(v) for k, v in st["results"].items()})
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not a command-queue state: {type(exc).__name__}: {exc}") from None
        self._records, self._changes, self._windows = records, changes, windows
        self.last_executed_seq, self.stats = last, stats
        self._heap = [(r.execute_at_us, r.seq, r.sender) for r in records.values() if r.state == State.RECEIVED]
        heapq.heapify(self._heap)


_DEFAULTS = {p.name: p.default for p in PARAMS}


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))
