"""Work longer than a HIL step, off the step path: a worker process, results at a declared sim time.

A soaring plan takes 0.05-0.3 s of CPU warm and ~3 s cold, 12 to 750 HIL steps at 250 Hz.
Run inside the step, it held the lockstep for that long and, against a plant paced to the wall
clock, left the surfaces without a command for as long. Here such work is *requested* at a
sim time with a declared compute budget (a parameter of the component that asks) and its
result is *taken* at the request time plus the budget:

- **lockstep** (``SCH_LOCKSTEP`` 1, the plant waits for every answer): a result is never
  taken before its due time, even when it is ready, and at its due time the step waits for it
  if it is late. The run is the same, frame for frame, whatever the machine's speed, and the
  same as with the work done inline (tests/flight_sw/test_offload.py).
- **real time** (``SCH_LOCKSTEP`` 0, against real hardware or the plant's ``--realtime``): a
  result not ready at its due time is a deadline miss: counted, reported once (``SCH_LATE``),
  and the caller goes on without it (soaring flies the cycle it has once more); it is taken at
  the first poll after it is ready.

The worker is one child process (``multiprocessing``, spawned: nothing of the flight
software's state is shared), started at boot by the flight-software process (or on the first
request) and kept, so that what it caches
(the planner's compiled problems, its warm starts) stays warm. It is watched: a worker that
dies fails the requests it held with the reason (``SCH_WORKER_LOST``), and the next request
starts a new one. It dies with the flight software (its parent-death signal, and a closed
pipe ends it between jobs). Without a worker (``Offload(params, events, worker=None)``, as in
the in-process closed-loop tests) the work runs inline at the request, with the same
due-time semantics.

Public surface
--------------
``PARAMS``, ``EVENTS``
    ``SCH_LOCKSTEP``, the compute budgets ``SCH_PLAN_S``, ``SCH_REPLAN_S`` and ``SCH_DESIGN_S``;
    ``SCH_LATE``, ``SCH_WORKER_LOST``.
:class:`Offload`
    ``request(what, fn, args, now_us, budget_s) -> Deferred``, ``take(deferred, now_us)``,
    ``cancel(deferred)``, ``stats``, ``close()``. ``fn`` is a module-level function (it is
    sent to the worker by reference) and ``args`` are picklable.
:class:`Worker`
    The child process: ``start``, ``submit``, ``results(block=False)``, ``close``.
"""

from __future__ import annotations

import ctypes
import itertools
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flight_sw.events import EventDef, EventLog, Severity
from flight_sw.params import Param

__all__ = ["DONE", "EVENTS", "LATE", "PARAMS", "SCH_LATE", "SCH_WORKER_LOST", "WAITING", "Deferred", "Offload",
           "OffloadStats", "Taken", "Worker"]

PARAMS = (
    Param("SCH_LOCKSTEP", 1, "", 0, 1,
          "1: the plant waits for every answer (lockstep): a worker's result (a soaring plan) is taken at "
          "its due time and waited for if late, so runs are deterministic; 0: real time: a result late "
          "at its due time is a counted deadline miss (SCH_LATE) and the step goes on without it",
          integer=True),
    Param("SCH_PLAN_S", 5.0, "s", 0.0, 120.0,
          "compute budget of the first soaring plan (sim time; a cold solve is ~3 s of CPU): requested when "
          "the gradient qualifies, taken this much later; the vehicle keeps its mode meanwhile"),
    Param("SCH_REPLAN_S", 3.0, "s", 0.0, 60.0,
          "the next soaring cycle is planned from the estimate this long before the cycle's end and taken "
          "at the end (its compute budget; a warm solve is 0.05-0.3 s; real time: late, the cycle is flown again)"),
    Param("SCH_DESIGN_S", 2.0, "s", 0.0, 60.0,
          "compute budget of a controller redesign (sim time) after a PARAM_SET of an AF_* or design CTL_* "
          "parameter (27 LQR designs: ~0.5 s of CPU): the old gains fly until the new ones are taken"),
)

SCH_LATE = EventDef(0x0901, "SCH_LATE", Severity.WARNING,
                    "{what} late: not ready {late_ms:.0f} ms after its due time (miss {misses})",
                    "Real time (SCH_LOCKSTEP 0): work run off the step path was not done by its due time "
                    "(request time plus its compute budget); the flight software goes on without it: what, "
                    "late_ms (sim time past the due time when found late), misses (all so far).")
SCH_WORKER_LOST = EventDef(0x0902, "SCH_WORKER_LOST", Severity.ERROR,
                           "worker process lost ({why}); {what} failed, the next request starts a new one",
                           "The worker process running work off the step path exited: why (its exit code or "
                           "signal), what (the request that failed with it).")
EVENTS = (SCH_LATE, SCH_WORKER_LOST)

WAITING = "waiting"  # take(): before the due time (or, in real time, not ready yet after a miss)
LATE = "late"  # take(): real time, due and not ready: a deadline miss (counted once per request)
DONE = "done"  # take(): the result (ok) or why there is none (not ok: the work raised, its worker died)


@dataclass(frozen=True)
class Taken:
    """What :meth:`Offload.take` found: ``state`` WAITING, LATE or DONE; when DONE, ``ok`` and
    ``value`` (the result, or the reason as text)."""

    state: str
    ok: bool = False
    value: Any = None


_WAITING, _LATE = Taken(WAITING), Taken(LATE)

# -- the child process --------------------------------------------------------------------------

def _die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent dies (prctl PR_SET_PDEATHSIG)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the closed pipe ends it between jobs
        pass


def _serve(conn, parent_pid: int) -> None:
    """The worker's loop: (job, fn, args) in, (job, ok, value or reason) out, until the pipe closes."""
    _die_with_parent()
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's ^C is the flight software's to handle
    while True:
        try:
            job, fn, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            reply = (job, True, fn(*args))
        except Exception as exc:  # the work's failure is its result, told to the requester
            reply = (job, False, f"{type(exc).__name__}: {exc}")
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            return


class Worker:
    """One spawned child process running jobs in the order submitted."""

    def __init__(self, name: str = "fsw-worker") -> None:
        self.name = name
        self._ctx = multiprocessing.get_context("spawn")
        self._proc: Any = None
        self._conn: Any = None
        self.starts = 0

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def start(self) -> None:
        """Start the process now (at boot: the first request then does not wait for a spawn)."""
        if self._proc is None:
            self._start()

    def _start(self) -> None:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_serve, args=(child, os.getpid()), name=self.name, daemon=True)
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        self.starts += 1

    def submit(self, job: int, fn: Callable[..., Any], args: tuple) -> None:
        if self._proc is None:
            self._start()
        try:
            self._conn.send((job, fn, args))
        except (BrokenPipeError, OSError):
            pass  # it died: results() says so

    def results(self, block: bool = False) -> list[tuple[int, bool, Any]]:
        """Replies received: ``(job, True, value)`` or ``(job, False, reason)``; with ``block``,
        waits for at least one. ``WorkerLost`` when the process is gone (the caller fails the
        jobs it held)."""
        out: list[tuple[int, bool, Any]] = []
        if self._conn is None:
            if block:  # waited on with no process to answer: as if it had died
                raise WorkerLost("no worker process", out)
            return out
        try:
            while (block and not out) or self._conn.poll():
                out.append(self._conn.recv())
        except (EOFError, OSError):
            raise WorkerLost(self._reap(), out) from None
        return out

    def _reap(self) -> str:
        proc, self._proc = self._proc, None
        self._conn.close()
        self._conn = None
        proc.join()  # the pipe closed: it has exited or is exiting
        code = proc.exitcode
        return (f"killed by {signal.Signals(-code).name}" if code is not None and code < 0
                else f"exit code {code}")

    def close(self) -> None:
        if self._proc is None:
            return
        self._conn.close()
        self._proc.join(timeout=2.0)  # wall time at shutdown only: it may be mid-solve
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._proc = self._conn = None


class WorkerLost(Exception):
    def __init__(self, why: str, received: list) -> None:
        super().__init__(why)
        self.why = why
        self.received = received


# -- requests at sim times ------------------------------------------------------------------

@dataclass(eq=False)
class Deferred:
    """One request: its result is taken from ``due_us`` on."""

    what: str
    request_us: int
    due_us: int
    job: int
    done: bool = False
    ok: bool = False
    value: Any = None
    missed: bool = False
    cancelled: bool = False


@dataclass
class OffloadStats:
    requested: int = 0
    taken: int = 0
    failed: int = 0
    late: int = 0  # real time: deadline misses
    waits: int = 0  # lockstep: results taken after the step waited for them
    wait_wall_s: float = 0.0  # ... and the wall time waited, all together
    max_wait_wall_s: float = 0.0
    worker_lost: int = 0
    by_what: dict = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return {"requested": self.requested, "taken": self.taken, "failed": self.failed, "late": self.late,
                "waits": self.waits, "wait_wall_s": round(self.wait_wall_s, 3),
                "max_wait_wall_s": round(self.max_wait_wall_s, 3), "worker_lost": self.worker_lost}


class Offload:
    """Requests of work at sim times, their results at the due times (see the module docstring)."""

    def __init__(self, params, events: EventLog | None = None, worker: Worker | None = None) -> None:
        self.params = params
        self.events = events if events is not None else EventLog()
        self.worker = worker
        self.stats = OffloadStats()
        self._jobs = itertools.count(1)
        self._pending: dict[int, Deferred] = {}  # submitted to the worker, no reply yet

    @property
    def lockstep(self) -> bool:
        return self.params["SCH_LOCKSTEP"] >= 0.5

    def request(self, what: str, fn: Callable[..., Any], args: tuple, now_us: int, budget_s: float) -> Deferred:
        d = Deferred(what, now_us, now_us + max(0, int(round(budget_s * 1e6))), next(self._jobs))
        self.stats.requested += 1
        self.stats.by_what[what] = self.stats.by_what.get(what, 0) + 1
        if self.worker is None:
            try:
                d.value, d.ok = fn(*args), True
            except Exception as exc:  # as the worker would report it
                d.value, d.ok = f"{type(exc).__name__}: {exc}", False
            d.done = True
            return d
        try:
            self.worker.submit(d.job, fn, args)
        except OSError as exc:  # the worker could not be started: the request fails, the flight goes on
            d.done, d.ok, d.value = True, False, f"worker process not started: {exc}"
            return d
        self._pending[d.job] = d
        return d

    def cancel(self, d: Deferred | None) -> None:
        """The result is not wanted any more (its reply, when it comes, is dropped)."""
        if d is not None:
            d.cancelled = True

    def take(self, d: Deferred, now_us: int, at_due: bool = False) -> Taken:
        """The result from the due time on (state DONE), WAITING before it, LATE in real time
        when it is not ready at it. ``at_due``: the caller's deadline is now (e.g. a cycle's end,
        computed in its own arithmetic): taken as at the due time."""
        if now_us < d.due_us and not at_due:
            if not d.done:
                self._collect(False, now_us)
            return _WAITING
        if not d.done:
            if self.lockstep:
                t0 = time.perf_counter()
                while not d.done:
                    self._collect(True, now_us)
                waited = time.perf_counter() - t0
                st = self.stats
                st.waits += 1
                st.wait_wall_s += waited
                st.max_wait_wall_s = max(st.max_wait_wall_s, waited)
            else:
                self._collect(False, now_us)
                if not d.done:
                    if not d.missed:
                        d.missed = True
                        self.stats.late += 1
                        late_ms = max(0, now_us - d.due_us) * 1e-3
                        self.events.emit(SCH_LATE, now_us, what=d.what, late_ms=late_ms, misses=self.stats.late)
                    return _LATE
        self.stats.taken += 1
        if not d.ok:
            self.stats.failed += 1
        return Taken(DONE, d.ok, d.value)

    def _collect(self, block: bool, now_us: int) -> None:
        if self.worker is None:
            return
        try:
            replies = self.worker.results(block=block)
        except WorkerLost as lost:
            self._deliver(lost.received)
            self.stats.worker_lost += 1
            failed = [d for d in self._pending.values()]
            self._pending.clear()
            for d in failed:
                d.done, d.ok, d.value = True, False, f"worker process lost: {lost.why}"
            what = ", ".join(d.what for d in failed if not d.cancelled) or "nothing"
            self.events.emit(SCH_WORKER_LOST, now_us, why=lost.why, what=what)
            return
        self._deliver(replies)

    def _deliver(self, replies: list) -> None:
        for job, ok, value in replies:
            d = self._pending.pop(job, None)
            if d is not None:
                d.done, d.ok, d.value = True, ok, value

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()
