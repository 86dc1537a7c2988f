"""Flight-software parameters: declared once, with default, unit, range and description.

Each component module declares its tunables in a module-level ``PARAMS`` tuple of
:class:`Param`; the table is assembled where the components are wired
(:func:`flight_sw.app.all_params`, in a fixed order) and that one table drives the MAVLink
parameter protocol, validation and the docs (``python -m flight_sw params``). This module
imports no component. ``EVENTS``: what the parameter protocol reports (block 0x06).
Names are MAVLink parameter ids: at most 16 characters, upper case, ``PREFIX_NAME``.
Values are SI units and radians unless the name ends in ``_DEG`` (never used internally).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from flight_sw.events import EventDef, Severity

__all__ = ["EVENTS", "PARAM_REVERTED", "PARAM_SET_REFUSED", "PARAM_UNKNOWN", "Param", "ParamError", "ParamStore"]

PARAM_SET_REFUSED = EventDef(0x0601, "PARAM_SET_REFUSED", Severity.WARNING, "param set refused: {text}",
                             "A PARAM_SET out of range, mistyped or unusable: name, text (why); the old value "
                             "is echoed.")
PARAM_UNKNOWN = EventDef(0x0602, "PARAM_UNKNOWN", Severity.WARNING, "{text}",
                         "A parameter read or set named an unknown id or index: text.")
PARAM_REVERTED = EventDef(0x0603, "PARAM_REVERTED", Severity.WARNING,
                          "params back to {values}: no control design for them ({why})",
                          "Parameters accepted by a PARAM_SET (or DO_SET_PARAMETER) were set back: the "
                          "controller redesign they asked for failed, and the gains flown are still those "
                          "of the old values: values (name=value, as restored), why. PARAM_VALUE announces "
                          "each restored value.")
EVENTS = (PARAM_SET_REFUSED, PARAM_UNKNOWN, PARAM_REVERTED)

_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


class ParamError(ValueError):
    """An unknown parameter or a value outside its declared range."""


@dataclass(frozen=True)
class Param:
    """One tunable. ``integer`` maps to MAV_PARAM_TYPE_INT32, otherwise REAL32."""

    name: str
    default: float
    unit: str
    min: float
    max: float
    description: str
    integer: bool = False

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name):
            raise ValueError(f"bad parameter name {self.name!r} (1-16 chars, A-Z 0-9 _)")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")

    def check(self, value: float) -> float:
        """The value as stored, or ParamError saying why it is refused."""
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise ParamError(f"{self.name}: value must be a finite number, got {value!r}")
        if self.integer:
            if value != int(value):
                raise ParamError(f"{self.name}: must be an integer, got {value!r}")
            value = int(value)
        if not (self.min <= value <= self.max):
            raise ParamError(f"{self.name}: {value:g} outside [{self.min:g}, {self.max:g}] {self.unit}")
        return float(value)


class ParamStore:
    """Current values of a parameter table, with change notification."""

    def __init__(self, declarations: Iterable[Param], overrides: dict[str, float] | None = None) -> None:
        self._decl = list(declarations)
        self._index: dict[str, int] = {}
        for i, p in enumerate(self._decl):
            if p.name in self._index:
                raise ValueError(f"parameter {p.name} declared twice")
            self._index[p.name] = i
        self._values = {p.name: float(p.default) for p in self._decl}
        self._listeners: list[Callable[[str, float], None]] = []
        self.version = 0
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self._decl)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def declaration(self, name: str) -> Param:
        try:
            return self._decl[self._index[name]]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def index(self, name: str) -> int:
        return self._index[name]

    def by_index(self, i: int) -> Param:
        return self._decl[i]

    def declarations(self) -> list[Param]:
        return list(self._decl)

    def set(self, name: str, value: float) -> float:
        """Validate and store; returns the stored value. Raises ParamError, value unchanged.

        A value inside its range that a component cannot use (a listener raises ValueError
        or ArithmeticError, e.g. no control design exists for the new airframe) is refused
        too: the old value is restored and the listeners are told so.
        """
        value = self.declaration(name).check(value)
        old = self._values[name]
        if old != value:
            self._values[name] = value
            self.version += 1
            try:
                for cb in self._listeners:
                    cb(name, value)
            except (ValueError, ArithmeticError) as exc:
                self._values[name] = old
                self.version += 1
                for cb in self._listeners:
                    cb(name, old)
                raise ParamError(f"{name}: {value:g} refused: {type(exc).__name__}: {exc}") from None
        return value

    def on_change(self, callback: Callable[[str, float], None]) -> None:
        self._listeners.append(callback)

    def snapshot(self) -> dict[str, float]:
        return dict(self._values)
