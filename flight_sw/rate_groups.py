"""Rate groups: which parts of the flight software run how often, in simulation time.

The HIL step (the plant's rate, 250 Hz) drives everything, as a rate-group driver does
(F´'s ``RateGroupDriver``, PX4's work queues). The estimator's INS propagation and the
attitude controller run every step. A slower group runs on the first step whose sample time
reaches its next due time; due times lie on a grid of its interval from sim time 0, so a
group's schedule is the same in every run and after a restart.

Public surface
--------------
``PARAMS``
    ``SCH_RADIO_HZ``: the radio's services (telemetry streams, command statuses, event
    repetition, file delivery, link timers). Frames received are handled every step, and a
    step that received one, or has an event to tell, runs the services at once, so that an
    answer does not wait for the group. A telemetry stream asked for faster than this makes
    the group run at that stream's rate.
:class:`RateGroup`
    ``due(now_us)`` and ``ran(now_us, interval_us)``.
:class:`AnswerTimes`
    The wall time of each HIL step, from the sensor frame read to the answer sent: count,
    mean, p50, p99 and max in µs (the ``finished`` record's ``answer_wall_us``). In lockstep
    it is the flight software's share of the step; against real time, its deadline margin.
"""

from __future__ import annotations

import gc
import heapq
import math
import time
from collections.abc import Sequence
from typing import TypeVar

from flight_sw.params import Param

T = TypeVar("T")

__all__ = ["PARAMS", "AnswerTimes", "GcPauses", "RateGroup", "RoundRobin"]

PARAMS = (
    Param("SCH_RADIO_HZ", 50.0, "Hz", 1.0, 1000.0,
          "Rate of the radio's services in sim time (streams, statuses, file delivery); frames received "
          "are handled every step. At or above the HIL rate: every step."),
)


class RateGroup:
    """The due times of one group: multiples of its interval in sim time."""

    __slots__ = ("_next_us", "_last_us")

    def __init__(self) -> None:
        self._next_us: int | None = None  # None: run at the next call
        self._last_us = 0

    def due(self, now_us: int) -> bool:
        """True if the group should run at ``now_us`` (also when time went backwards: a new run)."""
        nxt = self._next_us
        return nxt is None or now_us >= nxt or now_us < self._last_us

    def ran(self, now_us: int, interval_us: int) -> None:
        """The group ran at ``now_us``; next due on the interval's grid (``interval_us`` <= 0: every call)."""
        self._last_us = now_us
        self._next_us = (now_us // interval_us + 1) * interval_us if interval_us > 0 else None


class RoundRobin:
    """One of a list of recent items every ``interval_us`` of sim time, in turn (the repeats of
    command statuses and of events). The first is due one interval after the first call; a
    shorter interval, or time gone back, starts the count again; a late call does not bunch
    the next ones."""

    __slots__ = ("_next_us", "_cursor")

    def __init__(self) -> None:
        self._next_us: int | None = None
        self._cursor = 0

    def stop(self) -> None:
        """No repeats for now (the next call to :meth:`take` starts a new interval)."""
        self._next_us = None

    def take(self, now_us: int, interval_us: int, items: Sequence[T]) -> T | None:
        """The item due at ``now_us``, or None (not due yet, or no items)."""
        due = self._next_us
        if due is None or due - now_us > interval_us:
            due = self._next_us = now_us + interval_us
        if now_us < due:
            return None
        due += interval_us
        self._next_us = due if due > now_us else now_us + interval_us
        if not items:
            return None
        self._cursor %= len(items)
        item = items[self._cursor]
        self._cursor += 1
        return item


class AnswerTimes:
    """Step wall times in a histogram of 40 bins a decade from 1 µs to 100 s (percentiles to ~6 %)."""

    BINS_PER_DECADE = 40
    DECADES = 8

    #: how many of the longest steps :meth:`summary` names, with their sim times
    LONGEST = 5

    def __init__(self) -> None:
        self._bins = [0] * (self.BINS_PER_DECADE * self.DECADES + 1)
        self.count = 0
        self.total_s = 0.0
        self.max_s = 0.0
        self._longest: list[tuple[float, int]] = []  # a min-heap of (wall_s, stamp_us)

    def add(self, wall_s: float, stamp_us: int | None = None) -> None:
        """One step's wall time; ``stamp_us``, its HIL stamp, names it among the longest."""
        self.count += 1
        self.total_s += wall_s
        if wall_s > self.max_s:
            self.max_s = wall_s
        longest = self._longest
        if stamp_us is not None and (len(longest) < self.LONGEST or wall_s > longest[0][0]):
            (heapq.heappush if len(longest) < self.LONGEST else heapq.heapreplace)(longest, (wall_s, stamp_us))
        k = int(self.BINS_PER_DECADE * math.log10(wall_s * 1e6)) if wall_s > 1e-6 else 0
        self._bins[min(k, len(self._bins) - 1)] += 1

    def percentile_us(self, q: float) -> float:
        """The ``q`` quantile (0..1) [µs]: the upper edge of its bin (0 with no sample)."""
        if not self.count:
            return 0.0
        rank, seen = q * self.count, 0
        for k, n in enumerate(self._bins):
            seen += n
            if seen >= rank:
                return min(10.0 ** ((k + 1) / self.BINS_PER_DECADE), self.max_s * 1e6)
        return self.max_s * 1e6

    def summary(self) -> dict:
        mean = self.total_s / self.count * 1e6 if self.count else 0.0
        return {"count": self.count, "mean": round(mean, 1), "p50": round(self.percentile_us(0.5), 1),
                "p99": round(self.percentile_us(0.99), 1), "max": round(self.max_s * 1e6, 1),
                # the longest steps, longest first: [sim time s, wall µs]
                "longest": [[round(t * 1e-6, 3), round(w * 1e6, 1)] for w, t in sorted(self._longest, reverse=True)]}


class GcPauses:
    """The collector's pauses while installed (``gc.callbacks``), by generation."""

    def __init__(self) -> None:
        self.count = [0, 0, 0]
        self.total_s = [0.0, 0.0, 0.0]
        self.max_s = [0.0, 0.0, 0.0]
        self._t0 = 0.0

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        g, dt = info["generation"], time.perf_counter() - self._t0
        self.count[g] += 1
        self.total_s[g] += dt
        if dt > self.max_s[g]:
            self.max_s[g] = dt

    def install(self) -> None:
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)

    def remove(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def summary(self) -> dict:
        return {"collections": list(self.count), "total_ms": [round(t * 1e3, 3) for t in self.total_s],
                "max_ms": [round(t * 1e3, 3) for t in self.max_s], "frozen": gc.get_freeze_count()}
