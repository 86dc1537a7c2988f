"""The downlink telemetry plan: periodic rates that fit the link they are sent on.

Public surface
--------------
``PARAMS``
    ``RAD_DL_BPS`` (the downlink budget in bit/s, 0 = unlimited), ``RAD_DL_MARGIN`` (the
    fraction of the budget the plan leaves free) and ``RAD_DL_OVH_B`` (bytes the link adds to
    every frame on the air: framing, sync, coding). The launcher derives the budget and the
    overhead from the scenario's ``[link]`` (``gcs.up.scenario_fsw_params``); the flight
    software only reads its parameters. ``RAD_DL_PAUSE`` (1 on ``dte`` and ``relay``): the
    periodic streams pause while the link is lost (:mod:`flight_sw.radio.streams`).
``EVENTS``
    ``TLM_PLAN`` (0x0110): the plan's rate, its limit and how many streams it cut or
    turned off; told at the first poll when a budget is set and on every change after.
``PRIORITY``
    The periodic messages in the order the plan serves them.
:func:`frame_bytes`
    Bytes one MAVLink 2 frame of a message occupies on the air.
:class:`Request`, :class:`Entry`, :class:`Plan`, :func:`make_plan`
    The pure planner: what each periodic message asks for in, what it gets out.

The plan
--------
Every periodic message is a :class:`Request`: its interval (the ``RAD_*_HZ`` default, or
the ground's SET_MESSAGE_INTERVAL), its frame size and whether the ground asked for it. The
usable rate is ``RAD_DL_BPS * (1 - RAD_DL_MARGIN)``; the margin is for what no schedule
foresees (replies, events and command statuses sent at once, mission transfers). The
requests are served in order: the repetition of command statuses and of events first (a
command's status is the one thing a deep-space ground must get), then the streams the
ground asked for by SET_MESSAGE_INTERVAL, then the defaults, each group in ``PRIORITY``
order (HIGH_LATENCY2, the deep-space summary, before HEARTBEAT, the high-rate streams
last). A request that fits gets its interval; the first one that does not gets the rest of
the budget (a longer interval, "cut"); once nothing is left the rest are off. The plan's
rate is therefore never above the usable rate. With ``RAD_DL_BPS`` = 0 every request gets
its interval.

Frame sizes are upper bounds: 10 header bytes + the full payload (MAVLink 2 trims trailing
zero bytes, so a frame is never longer) + 2 CRC bytes + 13 signature bytes when the link
signs + ``RAD_DL_OVH_B``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from flight_sw.events import EventDef, Severity
from flight_sw.params import Param
from protocols.mavlink import dialect

__all__ = ["EVENTS", "PARAMS", "PRIORITY", "TLM_PLAN", "Entry", "Plan", "Request", "frame_bytes", "make_plan"]

PARAMS = (
    Param("RAD_DL_BPS", 0.0, "bit/s", 0.0, 1e9,
          "Downlink budget of the periodic telemetry plan (0: unlimited, every stream at its rate). "
          "Derived from the scenario's link rate by the launcher."),
    Param("RAD_DL_MARGIN", 0.25, "", 0.0, 0.95,
          "Fraction of RAD_DL_BPS the plan leaves free for replies, events and command statuses sent at once."),
    Param("RAD_DL_OVH_B", 0, "B", 0, 1024,
          "Bytes the link adds to every frame on the air (framing, sync, coding), counted by the plan.",
          integer=True),
    Param("RAD_DL_PAUSE", 0, "", 0, 1,
          "1: the periodic streams pause while the link is lost (no ground HEARTBEAT within RAD_LOSS_S, after "
          "one arrived), so an outage does not fill the radio's queue with stale telemetry; events, command "
          "statuses and the on-board records still go. Set on dte and relay links by the launcher.",
          integer=True),
)

TLM_PLAN = EventDef(0x0110, "TLM_PLAN", Severity.INFO, "tlm plan {bps}/{max} bit/s: {cut} cut, {off} off",
                    "The periodic telemetry plan, at the first poll when a budget is set and on every change "
                    "after: bps (its rate), max (the usable rate, 0: no budget), cut (streams at a longer "
                    "interval than asked), off (streams asked for and not sent).")
EVENTS = (TLM_PLAN,)

_d = dialect()

#: The repetition of recent SAILPLANE_COMMAND_STATUS (CMDQ_STAT_HZ) and SAILPLANE_EVENT (RAD_EVT_HZ).
REPEAT_STATUS = "SAILPLANE_COMMAND_STATUS"
REPEAT_EVENT = "SAILPLANE_EVENT"
#: The order the plan serves periodic messages in (after the ground's requests, see the module doc).
PRIORITY = (REPEAT_STATUS, REPEAT_EVENT, "HIGH_LATENCY2", "HEARTBEAT", "CURRENT_MODE", "MISSION_CURRENT",
            "SOARING_STATUS", "SYS_STATUS", "GLOBAL_POSITION_INT", "VFR_HUD", "WIND_COV", "HOME_POSITION",
            "ATTITUDE")
#: Requests always served before the ground's (the deep-space lifelines).
_FIRST = frozenset({REPEAT_STATUS, REPEAT_EVENT})
#: Longest interval the plan gives (MESSAGE_INTERVAL's int32 µs); a slower stream is off.
MAX_INTERVAL_US = 2**31 - 1
_HEADER_CRC_BYTES = 12
_SIGNATURE_BYTES = 13


def frame_bytes(msg_id: int, *, signed: bool = False, overhead_bytes: int = 0) -> int:
    """Bytes one frame of ``msg_id`` occupies on the air at most (see the module docstring)."""
    payload = _d.mavlink_map[msg_id].unpacker.size
    return _HEADER_CRC_BYTES + payload + (_SIGNATURE_BYTES if signed else 0) + overhead_bytes


@dataclass(frozen=True)
class Request:
    """A periodic message as asked for: interval in µs (-1 or 0: not asked for)."""

    name: str
    interval_us: int
    frame_bytes: int
    ground: bool = False  # the ground set it by SET_MESSAGE_INTERVAL


@dataclass(frozen=True)
class Entry:
    """A periodic message in the plan: what was asked and what it gets (-1: off)."""

    name: str
    requested_us: int
    interval_us: int
    frame_bytes: int
    ground: bool = False

    @property
    def bps(self) -> float:
        return self.frame_bytes * 8e6 / self.interval_us if self.interval_us > 0 else 0.0

    @property
    def cut(self) -> bool:
        return self.requested_us > 0 and self.interval_us > self.requested_us

    @property
    def off(self) -> bool:
        return self.requested_us > 0 and self.interval_us <= 0


@dataclass(frozen=True)
class Plan:
    """Every periodic message with its interval, in the order served."""

    entries: tuple[Entry, ...]
    budget_bps: float  # RAD_DL_BPS (0: unlimited)
    usable_bps: float  # budget * (1 - margin); 0: unlimited

    @property
    def bps(self) -> float:
        """The plan's rate on the air, bit/s."""
        return sum(e.bps for e in self.entries)

    def interval_us(self, name: str) -> int:
        """The planned interval of ``name`` in µs (-1: off or not in the plan)."""
        for e in self.entries:
            if e.name == name:
                return e.interval_us
        return -1

    @property
    def cut(self) -> int:
        return sum(e.cut for e in self.entries)

    @property
    def off(self) -> int:
        return sum(e.off for e in self.entries)

    def summary(self) -> dict[str, int]:
        """The TLM_PLAN event's arguments."""
        return {"bps": int(math.ceil(self.bps)), "max": int(self.usable_bps), "cut": self.cut, "off": self.off}

    def table(self) -> str:
        """One line per message: name, asked and planned rate, frame bytes, bit/s."""
        lines = [f"{'message':<26}{'asked Hz':>10}{'plan Hz':>10}{'bytes':>7}{'bit/s':>9}"]
        for e in self.entries:
            asked = 1e6 / e.requested_us if e.requested_us > 0 else 0.0
            got = 1e6 / e.interval_us if e.interval_us > 0 else 0.0
            lines.append(f"{e.name + (' *' if e.ground else ''):<26}{asked:>10.4g}{got:>10.4g}{e.frame_bytes:>7}"
                         f"{e.bps:>9.0f}")
        limit = f"{self.usable_bps:.0f} usable of {self.budget_bps:.0f}" if self.budget_bps > 0 else "unlimited"
        lines.append(f"total {self.bps:.0f} bit/s ({limit}); * = set by the ground")
        return "\n".join(lines)


def _order(request: Request) -> tuple[int, int]:
    group = 0 if request.name in _FIRST else 1 if request.ground else 2
    rank = PRIORITY.index(request.name) if request.name in PRIORITY else len(PRIORITY)
    return group, rank


def make_plan(requests: Iterable[Request], budget_bps: float, margin: float) -> Plan:
    """The plan for ``requests`` within ``budget_bps * (1 - margin)`` (``budget_bps`` 0: unlimited)."""
    ordered = sorted(requests, key=_order)
    usable = budget_bps * (1.0 - margin) if budget_bps > 0 else 0.0
    left_bps = usable if budget_bps > 0 else math.inf
    entries = []
    for r in ordered:
        interval = r.interval_us if r.interval_us > 0 else -1
        if interval > 0 and budget_bps > 0:
            bits = r.frame_bytes * 8
            if bits * 1e6 / interval > left_bps:  # does not fit: the rest of the budget, or off
                interval = math.ceil(bits * 1e6 / left_bps) if left_bps > 0 else -1
                if interval > MAX_INTERVAL_US:
                    interval = -1
            if interval > 0:
                left_bps = max(0.0, left_bps - bits * 1e6 / interval)
        entries.append(Entry(r.name, r.interval_us if r.interval_us > 0 else -1, interval, r.frame_bytes, r.ground))
    return Plan(tuple(entries), budget_bps, usable)
