"""Flight-software events, declared like parameters (F´ style): an id, a name, a severity, a format.

Each component module declares what it can report in a module-level ``EVENTS`` tuple of
:class:`EventDef`; the table is assembled where the components are wired. A component
reports an occurrence with :meth:`EventLog.emit` (sim time from the HIL stamp, named
arguments for the format); the radio drains the log, sends each occurrence to the ground
and renders its STATUSTEXT from the format. Tests and campaigns assert on names and ids,
never on the rendered text.

Ids are 16-bit: the high byte names the module's block, the low byte the event in it.
"""

from __future__ import annotations

import re
from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

__all__ = ["Event", "EventDef", "EventLog", "Severity", "catalogue_entries", "check_catalogue"]

_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]{2,39}$")


class Severity(IntEnum):
    """MAVLink MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True, slots=True)
class EventDef:
    """One kind of event. ``format`` is a :meth:`str.format` template over named arguments."""

    id: int
    name: str
    severity: Severity
    format: str
    description: str = ""

    def __post_init__(self) -> None:
        if not (isinstance(self.id, int) and 0 < self.id <= 0xFFFF):
            raise ValueError(f"event {self.name!r}: id must be in 1..65535, got {self.id!r}")
        if not _NAME_RE.match(self.name):
            raise ValueError(f"bad event name {self.name!r} (3-40 chars, A-Z 0-9 _)")

    def render(self, args: dict[str, Any]) -> str:
        try:
            return self.format.format(**args)
        except (KeyError, IndexError, ValueError) as exc:  # a declaration and its call disagree
            return f"{self.name} (format error: {exc!r}; args {args})"


@dataclass(frozen=True, slots=True)
class Event:
    """One occurrence: which event, when (sim µs), its arguments and its sequence number."""

    definition: EventDef
    time_us: int
    seq: int
    args: dict[str, Any] = field(default_factory=dict)

    @property
    def text(self) -> str:
        return self.definition.render(self.args)


def check_catalogue(defs: Iterable[EventDef]) -> tuple[EventDef, ...]:
    """The declarations as one table; ValueError on a repeated id or name."""
    table = tuple(defs)
    ids: dict[int, str] = {}
    names: set[str] = set()
    for d in table:
        if d.id in ids:
            raise ValueError(f"event id 0x{d.id:04x} declared twice: {ids[d.id]} and {d.name}")
        if d.name in names:
            raise ValueError(f"event name {d.name} declared twice")
        ids[d.id] = d.name
        names.add(d.name)
    return table


def catalogue_entries(defs: Iterable[EventDef]) -> list[dict[str, Any]]:
    """The table as the ground's catalogue (``protocols/dialect/events.json``) lists it, by id."""
    return [{"id": d.id, "id_hex": f"0x{d.id:04x}", "name": d.name, "severity": d.severity.name,
             "format": d.format, "description": d.description}
            for d in sorted(check_catalogue(defs), key=lambda d: d.id)]


class EventLog:
    """Where components report; the radio drains :attr:`pending`. Counts every occurrence.

    ``capacity`` bounds the undrained backlog (the oldest go first, counted in ``overflowed``);
    ``recent`` keeps the last ``keep`` occurrences, drained or not (for logs and tests).
    """

    def __init__(self, capacity: int = 256, keep: int = 64) -> None:
        self.pending: deque[Event] = deque()
        self.recent: deque[Event] = deque(maxlen=keep)
        self.capacity = capacity
        self.counts: Counter[str] = Counter()
        self.first_us: dict[str, int] = {}
        self.overflowed = 0
        self._seq = 0

    def emit(self, definition: EventDef, time_us: int, **args: Any) -> Event:
        self._seq += 1
        event = Event(definition, int(time_us), self._seq, args)
        self.counts[definition.name] += 1
        self.first_us.setdefault(definition.name, int(time_us))
        if len(self.pending) >= self.capacity:
            self.pending.popleft()
            self.overflowed += 1
        self.pending.append(event)
        self.recent.append(event)
        return event

    def drain(self) -> list[Event]:
        out = list(self.pending)
        self.pending.clear()
        return out
