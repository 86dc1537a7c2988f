"""Predicates over the ground state: validation against the declared keys, three-valued evaluation.

The grammar is described in :mod:`gcs.sequence`; the keys are declared by :class:`gcs.ground.GroundState`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from gcs.ground import PREDICATE_KEYS, GroundState, GroundStation, Reading

__all__ = ["Env", "Predicate", "environment"]

_OPS = ("eq", "ne", "lt", "le", "gt", "ge", "between", "outside", "abs_lt", "abs_le", "abs_gt", "abs_ge", "in")
_NUMBER_OPS = ("lt", "le", "gt", "ge", "abs_lt", "abs_le", "abs_gt", "abs_ge")
_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _r(value: Any, limit: int = 60) -> str:
    """A short repr for error messages."""
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 (a value whose repr fails is still an error to report)
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[:limit - 3] + "..."


class _Problem(ValueError):
    """A validation problem at ``sub`` (a dotted path below the field being validated)."""

    def __init__(self, problem: str, sub: str = "") -> None:
        super().__init__(problem)
        self.problem, self.sub = problem, sub


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _is_scalar(x: Any) -> bool:
    return x is None or isinstance(x, (str, bool)) or _is_number(x)


def _validate_condition(cond: Any, path: str) -> None:
    if isinstance(cond, Mapping):
        if not cond:
            raise _Problem("empty condition", path)
        for op, arg in cond.items():
            if op not in _OPS:
                raise _Problem(f"unknown operator {_r(op)} (use one of {', '.join(_OPS)})", path)
            if op in _NUMBER_OPS and not _is_number(arg):
                raise _Problem(f"must be a number, got {_r(arg)}", f"{path}.{op}")
            if op in ("between", "outside"):
                if not (isinstance(arg, list) and len(arg) == 2 and all(map(_is_number, arg))):
                    raise _Problem(f"must be [low, high] numbers, got {_r(arg)}", f"{path}.{op}")
                if arg[0] > arg[1]:
                    raise _Problem(f"low {arg[0]} > high {arg[1]}", f"{path}.{op}")
            if op == "in" and not (isinstance(arg, list) and arg and all(map(_is_scalar, arg))):
                raise _Problem(f"must be a non-empty list of values, got {_r(arg)}", f"{path}.{op}")
            if op in ("eq", "ne") and not _is_scalar(arg):
                raise _Problem(f"must be a value (string, number, true/false), got {_r(arg)}", f"{path}.{op}")
    elif isinstance(cond, list):
        raise _Problem("a list is not a condition (use between: [lo, hi] or in: [...])", path)
    elif not _is_scalar(cond):
        raise _Problem(f"must be a value or a mapping of operators, got {_r(cond)}", path)


def _validate_key(key: Any, path: str) -> None:
    if not isinstance(key, str):
        raise _Problem(f"bad key {_r(key)}: keys are names such as altitude_m", path)
    if key in PREDICATE_KEYS:
        return
    head, dot, rest = key.partition(".")
    if head == "command" and dot:
        if not _IDENT_RE.match(rest):
            raise _Problem(f"command.<id> needs an id (letters, digits, _), got {_r(rest)}", path)
        return
    if head == "event" and dot:
        known = [k.partition(".")[2] for k in PREDICATE_KEYS if k.startswith("event.")]
        raise _Problem(f"unknown event {_r(rest)} (the flight software's events: {', '.join(known)}; "
                       f"python -m flight_sw events)", path)
    if head in ("truth", "link") and dot:
        known = [k.partition(".")[2] for k in PREDICATE_KEYS if k.startswith(head + ".")]
        raise _Problem(f"unknown {head} key (use one of {', '.join(head + '.' + k for k in known)})", path)
    plain = [k for k in PREDICATE_KEYS if "." not in k]
    raise _Problem(f"unknown key (ground state fields: {', '.join(plain)}; or link.<field>, truth.<field>, "
                   f"event.<NAME>, command.<id>)", path)


def _validate_predicate(pred: Any, path: str = "") -> None:
    if not isinstance(pred, Mapping) or not pred:
        raise _Problem(f"must be a non-empty mapping of key: condition, got {_r(pred)}", path)
    for key, cond in pred.items():
        sub = f"{path}.{key}" if path else str(key)
        if key in ("any", "all"):
            if not isinstance(cond, list) or not cond:
                raise _Problem("must be a non-empty list of predicates", sub)
            for i, p in enumerate(cond):
                _validate_predicate(p, f"{sub}[{i}]")
            continue
        if key == "not":
            _validate_predicate(cond, sub)
            continue
        _validate_key(key, sub)
        _validate_condition(cond, sub)


def _norm(v: Any) -> Any:
    return v.lower() if isinstance(v, str) else v


def _cond_holds(value: Any, cond: Any) -> bool:
    if isinstance(value, float) and math.isnan(value):
        return False
    if not isinstance(cond, Mapping):
        return bool(_norm(value) == _norm(cond))
    for op, arg in cond.items():
        try:
            if op == "eq":
                ok = _norm(value) == _norm(arg)
            elif op == "ne":
                ok = _norm(value) != _norm(arg)
            elif op == "in":
                ok = _norm(value) in [_norm(a) for a in arg]
            elif op == "lt":
                ok = value < arg
            elif op == "le":
                ok = value <= arg
            elif op == "gt":
                ok = value > arg
            elif op == "ge":
                ok = value >= arg
            elif op == "between":
                ok = arg[0] <= value <= arg[1]
            elif op == "outside":
                ok = not arg[0] <= value <= arg[1]
            elif op == "abs_lt":
                ok = abs(value) < arg
            elif op == "abs_le":
                ok = abs(value) <= arg
            elif op == "abs_gt":
                ok = abs(value) > arg
            elif op == "abs_ge":
                ok = abs(value) >= arg
            else:  # pragma: no cover (validated)
                ok = False
        except TypeError:  # e.g. a string compared with a number
            ok = False
        if not ok:
            return False
    return True


@dataclass(frozen=True)
class Env:
    """What a predicate reads: the station's typed state and this run's command records by id."""

    state: GroundState
    commands: Mapping[str, Any] = field(default_factory=dict)

    def reading(self, key: str) -> Reading[Any] | None:
        if key.startswith("command."):
            rec = self.commands.get(key[8:])
            return None if rec is None else Reading(_state_name(rec.state), self.state.sim_time_s, "command record")
        return self.state.reading(key)


def _kleene_all(values: list[bool | None]) -> bool | None:
    return False if any(v is False for v in values) else None if any(v is None for v in values) else True


class Predicate:
    """A validated predicate; ``evaluate(env)`` is True, False or None (a value it reads is unknown)."""

    def __init__(self, spec: Mapping[str, Any]) -> None:
        _validate_predicate(spec)
        self.spec = dict(spec)

    def __repr__(self) -> str:
        return f"Predicate({self.spec!r})"

    def keys(self) -> list[str]:
        out: list[str] = []

        def walk(p: Mapping) -> None:
            for k, v in p.items():
                if k in ("any", "all"):
                    for q in v:
                        walk(q)
                elif k == "not":
                    walk(v)
                elif k not in out:
                    out.append(k)
        walk(self.spec)
        return out

    def evaluate(self, env: Env) -> bool | None:
        return self._eval(self.spec, env)

    def holds(self, env: Env) -> bool:
        """True only if the predicate is known to hold."""
        return self.evaluate(env) is True

    def _eval(self, spec: Mapping, env: Env) -> bool | None:
        results: list[bool | None] = []
        for key, cond in spec.items():
            if key == "any":
                vals = [self._eval(p, env) for p in cond]
                results.append(True if any(v is True for v in vals) else None if any(v is None for v in vals)
                               else False)
            elif key == "all":
                results.append(_kleene_all([self._eval(p, env) for p in cond]))
            elif key == "not":
                v = self._eval(cond, env)
                results.append(None if v is None else not v)
            else:
                r = env.reading(key)
                results.append(None if r is None else _cond_holds(r.value, cond))
        return _kleene_all(results)

    def missing(self, env: Env) -> list[str]:
        """The keys this predicate reads that have no value."""
        return [k for k in self.keys() if env.reading(k) is None]

    def values(self, env: Env) -> dict:
        """The current values of the keys this predicate reads (for details)."""
        out = {}
        for k in self.keys():
            r = env.reading(k)
            v = None if r is None else r.value
            out[k] = round(v, 3) if isinstance(v, float) else v
        return out

    def newest_s(self, env: Env) -> float | None:
        """Station sim time at which the newest value this predicate reads arrived."""
        times = [r.received_s for r in (env.reading(k) for k in self.keys()) if r is not None]
        return max(times) if times else None


def environment(station: GroundStation, commands: Mapping[str, Any] | None = None) -> Env:
    """What predicates read now: the station's state and the run's command records (``commands``)."""
    return Env(station.state(), {} if commands is None else commands)


def _state_name(s: Any) -> str:
    if isinstance(s, str):
        return s.lower()
    return str(getattr(s, "name", s)).lower()
