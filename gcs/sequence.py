"""Scripted command sequences: load, validate and run them against a ground station, in sim time.

A sequence reads like a flight (the ArduPilot/PX4 test-harness style): wait for a mode,
wait for an altitude band, hold a check over a window, send a time-tagged command and
wait for its outcome. Every wait and window is in **simulation time** (the plant's
``sim/clock`` as the :class:`gcs.station.Station` sees it), so a sequence over a 12.5 min
light time finishes in minutes of wall time. ``sailplane run SEQUENCE.yaml`` is
``python -m gcs.sequence SEQUENCE.yaml``; ``sailplane run --check SEQUENCE.yaml`` only
validates it (exit 0 valid, 2 invalid), ``sailplane run --schema`` prints the JSON Schema
of the file format (for editors: e.g. a ``# yaml-language-server: $schema=...`` line).

Sequence file (YAML)
--------------------
The format is declared once, as pydantic models (one per step kind, unknown fields
refused): :class:`SequenceFile` and the ``*Step`` classes. ::

    name: glide_checkout            # optional, default: the file's stem
    description: ...                # optional, free text
    scenario: interactive           # optional: the scenario `sailplane run` launches by default
    duration_s: 900                 # optional: sim seconds the launched plant may run
    on_fail: stop                   # optional: stop (default; later steps "skipped") or continue
    wall_guard_s: 600               # optional: wall-clock guard per wait (an I/O guard, not a model timer)
    steps:
      - wait_until: {mode: GLIDE}
        timeout_s: 200              # sim seconds (required)
      - check_always: {airspeed_m_s: {between: [38, 50]}, truth.roll_deg: {abs_le: 5}}
        window_s: 30                # sim seconds (required)
      - set_param: {name: GD_LOIT_RAD, value: 1200}
        timeout_s: 30               # optional (30): sim seconds to wait for the echo
      - command: MAV_CMD_SAILPLANE_SET_MODE
        params: [LOITER]            # up to 7: numbers, .nan, or enum names (LOITER, any dialect entry)
        at: 1100                    # absolute sim time (s), or after: 30 (s after receipt onboard)
        id: loiter                  # optional: command.loiter in later predicates
        expect: executed            # received | radiated | executed | refused | expired
        timeout_s: 60               # optional (120): sim seconds to wait for that state
        wait: true                  # optional (true with expect): false sends and moves on
      - wait: 10                    # sim seconds
      - check: {mode: LOITER}
      - check_never: {in_contact: false}
        window_s: 60
      - link: {down: {bit_error_rate: 1.0e-5}}   # [link] field changes, applied at the plant's sim time
        timeout_s: 10               # optional (10): sim seconds to wait for the plant's acknowledgement
      - upload_mission: [{lat: -5.4, lon: 137.8, alt: 1500}, ...]   # or a QGC WPL file path
        timeout_s: 60

Every step may have ``name`` (default: its kind) and ``on_fail``. Errors are one line and
name the file, the step (1-based index and name) and the field, e.g.
``sequence.yaml: step 3 (wait_until): field 'timeout_s': must be > 0, got 0``; an
unreadable, non-UTF-8 or non-YAML file is a one-line error too. A ``link`` step passes
only when the plant acknowledges the change on ``link/ack``; a rejection fails the step
with the plant's reason.

Predicates
----------
A predicate is a mapping ``{key: condition, ...}``; all entries must hold. The keys are
declared by :class:`gcs.ground.GroundState` (the station's typed state), checked when the
file is loaded (a misspelt key is a load error naming file, step and field):

- the vehicle's telemetry as the ground received it: ``mode``, ``altitude_m``,
  ``airspeed_m_s``, ``total_energy_j``, ``bank_rad``, ``bank_deg``, ``commands_pending``,
  ``last_executed_seq``, ``mission_seq`` (current mission item), ``mission_total``, and
  from SOARING_STATUS ``wind_gradient_per_s``, ``planned_gain_j``, ``measured_gain_j``,
  ``cycle_index``, ``cycle_phase``; the link as the ground sees it: ``in_contact``,
  ``one_way_latency_s``, ``interactive``, ``down_queue_frames``, ``up_queue_frames``;
  ``sim_time_s``;
- ``link.<field>``: the latest ``link/stats`` (:class:`gcs.ground.LinkState`: ``profile``,
  ``in_contact``, ``light_time_s``, ``down_dropped_frames``, ``changes_rejected``, ...);
- ``truth.<field>``: ground truth from the plant's ``HIL_STATE_QUATERNION`` (oracles only,
  never what the vehicle sees; :class:`gcs.ground.TruthState`): ``altitude_m``,
  ``airspeed_m_s``, ``load_factor`` (lift over Mars weight), ``roll_deg``, ``pitch_deg``,
  ``heading_deg``, ``climb_m_s``;
- ``command.<id>``: the state (``queued``, ``radiated``, ``received``, ``executed``,
  ``refused``, ``expired``, ``rejected_stale``) of this run's command step with that
  ``id``, which must be an earlier step of the sequence (so that several time-tagged
  commands can be sent with ``wait: false`` and awaited together).

A condition is a plain value (equality; strings case-insensitive, so ``mode: glide``
works) or a mapping of operators, all of which must hold: ``eq``, ``ne``, ``lt``, ``le``,
``gt``, ``ge``, ``between: [lo, hi]`` (inclusive), ``outside: [lo, hi]``, ``abs_lt``,
``abs_le``, ``abs_gt``, ``abs_ge``, ``in: [values]``. The combinators ``any: [predicate,
...]``, ``all: [...]`` and ``not: predicate`` nest.

**A value that has not arrived is unknown, never false.** A predicate is true, false or
unknown (three-valued logic: ``not`` of unknown is unknown; ``any`` is true if one branch
is true, else unknown if one is unknown; ``all`` and a mapping's entries are false if one
is false, else unknown if one is unknown). ``check`` fails on unknown, naming the keys
without a value; ``wait_until`` waits through unknown and, at its timeout, says which
values never arrived; ``check_always`` and ``check_never`` fail at the first unknown
sample. ``check_always`` holds its predicate over ``window_s`` of sim time, evaluated on
every station update; ``check_never`` is the same with the predicate negated; the first
violation ends the step as failed with the time and the values. A sample counts when at
least one value it read arrived within the window (command states are always current); a
window without a single sample (e.g. telemetry frozen by a blackout) fails: nothing was
checked.

Python API (pytest)
-------------------
``Sequence.from_yaml(path)``, ``Sequence(steps=[{...}, ...])`` (the same step mappings,
validated), ``run_sequence(seq, station) -> Report`` (``report.passed``,
``report.steps``, ``report.write(dir)``: ``report.json`` and PNG plots), and step helpers
that return a :class:`StepResult`: :func:`wait_until`, :func:`check`,
:func:`check_always`, :func:`check_never`, :func:`command`. ``station`` is anything
implementing :class:`gcs.ground.GroundStation`. Command ids belong to one run: pass the
same ``commands`` dict to :func:`command` and to the checks that read ``command.<id>``.

Attaching to a running stack (``--connect``)
--------------------------------------------
The station reads telemetry from a ground bridge over MAVLink UDP, so some bridge must send
to the station's (ephemeral) port. A running ``sailplane up`` bridge has fixed endpoints,
so ``sailplane run SEQ.yaml --connect tcp/127.0.0.1:PORT`` (the plant's Zenoh endpoint,
printed by ``sailplane up`` as ``zenoh ...``) starts a bridge of its own on that Zenoh
endpoint with the station's port (and a MAVSDK port for ``upload_mission``) as endpoints:
Zenoh delivers ``radio/down`` to both bridges, and both publish to ``radio/up``. That
bridge writes its own tlog into the run folder and is stopped at the end; the stack keeps
running.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import re
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, ValidationInfo,
                      WithJsonSchema, model_validator)

from gcs.ground import PREDICATE_KEYS, GroundState, GroundStation, Reading, TruthState

__all__ = [
    "Env",
    "Report",
    "Sequence",
    "SequenceError",
    "SequenceFile",
    "StepResult",
    "Predicate",
    "check",
    "check_always",
    "check_never",
    "command",
    "environment",
    "json_schema",
    "main",
    "run_sequence",
    "wait_until",
]

DEFAULT_COMMAND_TIMEOUT_S = 120.0
DEFAULT_PARAM_TIMEOUT_S = 30.0
DEFAULT_MISSION_TIMEOUT_S = 60.0
DEFAULT_LINK_TIMEOUT_S = 10.0  # sim seconds for the plant's link/ack (it answers within one step)

STEP_KINDS = ("command", "wait", "wait_until", "check", "check_always", "check_never",
              "set_param", "upload_mission", "link")
COMMAND_STATES = ("queued", "radiated", "received", "executed", "refused", "expired")
FINAL_STATES = ("executed", "refused", "expired", "rejected_stale")
_OPS = ("eq", "ne", "lt", "le", "gt", "ge", "between", "outside", "abs_lt", "abs_le", "abs_gt", "abs_ge", "in")
_NUMBER_OPS = ("lt", "le", "gt", "ge", "abs_lt", "abs_le", "abs_gt", "abs_ge")
_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_COMBINATORS = ("any", "all", "not")


class SequenceError(ValueError):
    """A sequence file or step that does not validate; the one-line message names file, step and field."""

    def __init__(self, message: str) -> None:
        super().__init__(message.replace("\r", " ").replace("\n", " "))


def _r(value: Any, limit: int = 60) -> str:
    """A short repr for error messages."""
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 (a value whose repr fails is still an error to report)
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[:limit - 3] + "..."


# ---------------------------------------------------------------------------------------------
# predicates
# ---------------------------------------------------------------------------------------------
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
    if head in ("truth", "link") and dot:
        known = [k.partition(".")[2] for k in PREDICATE_KEYS if k.startswith(head + ".")]
        raise _Problem(f"unknown {head} key (use one of {', '.join(head + '.' + k for k in known)})", path)
    plain = [k for k in PREDICATE_KEYS if "." not in k]
    raise _Problem(f"unknown key (ground state fields: {', '.join(plain)}; or link.<field>, truth.<field>, "
                   f"command.<id>)", path)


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


# ---------------------------------------------------------------------------------------------
# the file format: one pydantic model per step kind, unknown fields refused
# ---------------------------------------------------------------------------------------------
def _positive(v: Any) -> Any:
    if v is None:
        return v
    if not _is_number(v) or not v > 0:
        raise _Problem(f"must be > 0, got {_r(v)}")
    return float(v)


def _sim_time(v: Any) -> Any:
    if v is None:
        return v
    if not (_is_number(v) and v >= 0):
        raise _Problem(f"must be a sim time >= 0 s, got {_r(v)}")
    return float(v)


def _finite(v: Any) -> Any:
    if not _is_number(v):
        raise _Problem(f"must be a finite number, got {_r(v)}")
    return float(v)


def _non_empty_str(v: Any) -> Any:
    if v is None:
        return v
    if not (isinstance(v, str) and v.strip()):
        raise _Problem(f"must be a non-empty string, got {_r(v)}")
    return v


def _one_of(*choices: str) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if v is not None and v not in choices:
            raise _Problem(f"must be one of {', '.join(choices)}, got {_r(v)}")
        return v
    return check


def _boolean(v: Any) -> Any:
    if v is not None and not isinstance(v, bool):
        raise _Problem(f"must be true or false, got {_r(v)}")
    return v


def _identifier(v: Any) -> Any:
    if v is not None and not (isinstance(v, str) and _IDENT_RE.match(v)):
        raise _Problem(f"must be an identifier (letters, digits, _), got {_r(v)}")
    return v


def _command_name(v: Any) -> Any:
    if isinstance(v, bool) or not (isinstance(v, str) and v.strip() or isinstance(v, int) and 0 <= v <= 0xFFFF):
        raise _Problem(f"must be a MAV_CMD name or number (0..65535), got {_r(v)}")
    return v


def _command_params(v: Any) -> Any:
    if not isinstance(v, list) or len(v) > 7:
        raise _Problem(f"must be a list of at most 7 values, got {_r(v)}")
    for i, p in enumerate(v):
        # NaN is a value (MAVLink: "no value / use the default"), infinities are not
        nan = isinstance(p, float) and math.isnan(p)
        if isinstance(p, bool) or not (_is_number(p) or nan or (isinstance(p, str) and p.strip())):
            raise _Problem(f"must be a number (or .nan) or an enum name, got {_r(p)}", f"[{i}]")
    return v


def _predicate(v: Any) -> Predicate:
    if isinstance(v, Predicate):
        return v
    return Predicate(v)


def _link_changes(v: Any) -> Any:
    if not isinstance(v, Mapping) or not v or not all(isinstance(k, str) for k in v):
        raise _Problem(f"must be a non-empty mapping of [link] fields, got {_r(v)}")
    return dict(v)


def _mission(v: Any, info: ValidationInfo) -> Any:
    if isinstance(v, str):
        path = Path(v)
        base_dir = (info.context or {}).get("base_dir")
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        try:
            return load_wpl(path)
        except (OSError, ValueError) as exc:
            raise _Problem(str(exc) if isinstance(exc, ValueError) else f"cannot read {path}: {exc.strerror or exc}")
    if not isinstance(v, list) or not v:
        raise _Problem("must be a non-empty list of {lat, lon, alt} or a QGC WPL file path")
    return v


def _latitude(v: Any) -> Any:
    if not (_is_number(v) and -90 <= v <= 90):
        raise _Problem(f"must be within [-90, 90] deg, got {_r(v)}")
    return float(v)


def _longitude(v: Any) -> Any:
    if not (_is_number(v) and -180 <= v <= 180):
        raise _Problem(f"must be within [-180, 180] deg, got {_r(v)}")
    return float(v)


_OPS_SCHEMA = {
    **{op: {"type": "number"} for op in _NUMBER_OPS},
    "eq": {"type": ["string", "number", "boolean"]}, "ne": {"type": ["string", "number", "boolean"]},
    "between": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
    "outside": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
    "in": {"type": "array", "items": {"type": ["string", "number", "boolean"]}, "minItems": 1},
}
_CONDITION_SCHEMA = {"anyOf": [{"type": ["string", "number", "boolean"]},
                               {"type": "object", "properties": _OPS_SCHEMA, "additionalProperties": False,
                                "minProperties": 1}]}
_CONDITION_REF = {"$ref": "#/$defs/Condition"}
_PREDICATE_REF = {"$ref": "#/$defs/Predicate"}
PREDICATE_SCHEMA: dict = {
    "type": "object", "minProperties": 1, "additionalProperties": False,
    "description": "key: condition; keys are GroundState fields, link.<field>, truth.<field>, command.<id>",
    "properties": {**{k: _CONDITION_REF for k in PREDICATE_KEYS},
                   "any": {"type": "array", "items": _PREDICATE_REF, "minItems": 1},
                   "all": {"type": "array", "items": _PREDICATE_REF, "minItems": 1},
                   "not": _PREDICATE_REF},
    "patternProperties": {r"^command\.[A-Za-z_][A-Za-z0-9_]*$": _CONDITION_REF},
}

PositiveS = Annotated[float, Field(gt=0), BeforeValidator(_positive)]
OptPositiveS = Annotated[Union[Annotated[float, Field(gt=0)], None], BeforeValidator(_positive)]
OnFail = Annotated[Union[Literal["stop", "continue"], None], BeforeValidator(_one_of("stop", "continue"))]
Name = Annotated[Union[Annotated[str, Field(min_length=1)], None], BeforeValidator(_non_empty_str)]
_PREDICATE_MARK = {"x-sailplane": "predicate"}  # replaced by _PREDICATE_REF (pydantic resolves no foreign $ref)
PredicateField = Annotated[Predicate, BeforeValidator(_predicate), WithJsonSchema(_PREDICATE_MARK)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)


class _Step(_Model):
    name: Name = None
    on_fail: OnFail = None


class WaitStep(_Step):
    """Let ``wait`` seconds of sim time pass."""

    wait: PositiveS


class WaitUntilStep(_Step):
    """Wait (sim time) until the predicate holds; fail after ``timeout_s``."""

    wait_until: PredicateField
    timeout_s: PositiveS


class CheckStep(_Step):
    """The predicate, now."""

    check: PredicateField


class CheckAlwaysStep(_Step):
    """The predicate at every station update over ``window_s`` of sim time."""

    check_always: PredicateField
    window_s: PositiveS


class CheckNeverStep(_Step):
    """The predicate at no station update over ``window_s`` of sim time."""

    check_never: PredicateField
    window_s: PositiveS


class CommandStep(_Step):
    """A deep-space command (SAILPLANE_COMMAND), optionally time-tagged, and its outcome."""

    command: Annotated[Union[str, int], BeforeValidator(_command_name)]
    params: Annotated[list[Union[float, str]], Field(max_length=7), BeforeValidator(_command_params)] = []
    at: Annotated[Union[Annotated[float, Field(ge=0)], None], BeforeValidator(_sim_time)] = None
    after: OptPositiveS = None
    expect: Annotated[Union[Literal["radiated", "received", "executed", "refused", "expired"], None],
                      BeforeValidator(_one_of(*COMMAND_STATES[1:]))] = None
    wait: Annotated[Union[bool, None], BeforeValidator(_boolean)] = None
    timeout_s: PositiveS = DEFAULT_COMMAND_TIMEOUT_S
    id: Annotated[Union[Annotated[str, Field(pattern=_IDENT_RE.pattern)], None], BeforeValidator(_identifier)] = None

    @model_validator(mode="after")
    def _at_or_after(self) -> CommandStep:
        if self.at is not None and self.after is not None:
            raise _Problem("give either 'at' (absolute sim s) or 'after' (s after receipt), not both", "after")
        return self

    @property
    def waits(self) -> bool:
        """Wait for the outcome (``wait``; default: yes)."""
        return True if self.wait is None else self.wait

    @property
    def expected(self) -> str | None:
        return (self.expect or "executed") if self.waits else None


class ParamSet(_Model):
    name: Annotated[str, Field(min_length=1, max_length=16), BeforeValidator(lambda v: v if isinstance(v, str) and 0 < len(v) <= 16 else _raise(
        _Problem(f"must be a parameter name of 1-16 characters, got {_r(v)}")))]
    value: Annotated[float, BeforeValidator(_finite)]


class SetParamStep(_Step):
    """PARAM_SET and its echo (interactive link)."""

    set_param: Annotated[ParamSet, BeforeValidator(
        lambda v: v if isinstance(v, (Mapping, ParamSet)) else _raise(
            _Problem(f"must be {{name: PARAM, value: number}}, got {_r(v)}")))]
    timeout_s: PositiveS = DEFAULT_PARAM_TIMEOUT_S


class Waypoint(_Model):
    lat: Annotated[float, Field(ge=-90, le=90), BeforeValidator(_latitude)]
    lon: Annotated[float, Field(ge=-180, le=180), BeforeValidator(_longitude)]
    alt: Annotated[float, BeforeValidator(_finite)]
    acceptance_m: Annotated[Union[float, None], BeforeValidator(lambda v: v if v is None else _finite(v))] = None

    def as_dict(self) -> dict:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class UploadMissionStep(_Step):
    """A mission upload with MAVSDK (interactive link): waypoints or a QGC WPL file."""

    upload_mission: Annotated[list[Waypoint], BeforeValidator(_mission), WithJsonSchema({"anyOf": [
        {"type": "string", "description": "a QGC WPL 110 file, relative to the sequence file"},
        {"type": "array", "minItems": 1, "items": {
            "type": "object", "additionalProperties": False, "required": ["lat", "lon", "alt"],
            "properties": {"lat": {"type": "number", "minimum": -90, "maximum": 90},
                           "lon": {"type": "number", "minimum": -180, "maximum": 180},
                           "alt": {"type": "number"}, "acceptance_m": {"type": "number"}}}}]})]
    timeout_s: PositiveS = DEFAULT_MISSION_TIMEOUT_S


class LinkStep(_Step):
    """``[link]`` field changes on ``link/set``; passes when the plant acknowledges them applied."""

    link: Annotated[dict[str, Any], Field(min_length=1), BeforeValidator(_link_changes)]
    timeout_s: PositiveS = DEFAULT_LINK_TIMEOUT_S


STEP_MODELS: dict[str, type[_Step]] = {
    "command": CommandStep, "wait": WaitStep, "wait_until": WaitUntilStep, "check": CheckStep,
    "check_always": CheckAlwaysStep, "check_never": CheckNeverStep, "set_param": SetParamStep,
    "upload_mission": UploadMissionStep, "link": LinkStep,
}
AnyStep = Union[CommandStep, WaitStep, WaitUntilStep, CheckStep, CheckAlwaysStep, CheckNeverStep, SetParamStep,
                UploadMissionStep, LinkStep]


class SequenceFile(_Model):
    """A sequence file (the steps are validated one by one, each by its kind's model)."""

    name: Name = None
    description: Annotated[Union[str, None], BeforeValidator(
        lambda v: v if v is None or isinstance(v, str) else _raise(_Problem(f"must be text, got {_r(v)}")))] = None
    scenario: Name = None
    duration_s: OptPositiveS = None
    on_fail: OnFail = "stop"
    wall_guard_s: OptPositiveS = None
    steps: Annotated[list[Any], Field(min_length=1), BeforeValidator(
        lambda v: v if isinstance(v, list) and v else _raise(_Problem("must be a non-empty list")))]


class _SequenceSchema(SequenceFile):
    """The same, with the steps' models, for the JSON Schema only."""

    steps: Annotated[list[AnyStep], Field(min_length=1)]  # type: ignore[assignment]


def json_schema() -> dict:
    """JSON Schema (draft 2020-12) of a sequence file."""
    def fix(node: Any) -> Any:
        if isinstance(node, dict) and node.get("x-sailplane") == "predicate":
            return dict(_PREDICATE_REF)
        if isinstance(node, dict):
            return {k: fix(v) for k, v in node.items()}
        return [fix(v) for v in node] if isinstance(node, list) else node

    schema = fix(_SequenceSchema.model_json_schema())
    schema.setdefault("$defs", {}).update({"Predicate": PREDICATE_SCHEMA, "Condition": _CONDITION_SCHEMA})
    schema["title"] = "sailplane sequence"
    schema["description"] = "A command sequence for `sailplane run` (gcs.sequence)."
    return schema


def _raise(exc: Exception) -> Any:
    raise exc


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _first_problem(exc: ValidationError, kind: str | None, allowed: list[str]) -> tuple[str, str]:
    """(field path, problem) of the most useful error: an unknown field first."""
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    e = errors[0]
    path = _loc(tuple(e["loc"]))
    err = (e.get("ctx") or {}).get("error")
    if isinstance(err, _Problem):
        if err.sub and path:
            path = path + err.sub if err.sub.startswith("[") else f"{path}.{err.sub}"
        return path or err.sub, err.problem
    if e["type"] == "missing":
        return path, "is required"
    if e["type"] == "extra_forbidden":
        what = f"a {kind} step" if kind else "a sequence file"
        return path, f"unknown field for {what} (allowed: {', '.join(allowed)})"
    msg = e["msg"].removeprefix("Value error, ")
    return path, f"{msg[:1].lower()}{msg[1:]}, got {_r(e.get('input'))}"


# ---------------------------------------------------------------------------------------------
# steps and validation
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Step:
    """One validated step: ``kind``, ``name``, 1-based ``index`` and its model (``spec``)."""

    index: int
    kind: str
    name: str
    spec: Any  # the kind's model: WaitStep, CommandStep, ...
    on_fail: str | None = None


def _validate_step(raw: Any, index: int, where: str, base_dir: Path | None = None) -> Step:
    def err(field_name: str | None, problem: str, name: str) -> SequenceError:
        fld = f" field '{field_name}':" if field_name else ""
        return SequenceError(f"{where}: step {index} ({name}):{fld} {problem}")

    if not isinstance(raw, Mapping):
        raise err(None, f"must be a mapping with one of {', '.join(STEP_KINDS)}, got {_r(raw)}", "?")
    # on a command step, ``wait`` is the command's field (wait for the outcome), not a step kind
    kinds = [k for k in raw if k in STEP_KINDS and not (k == "wait" and "command" in raw)]
    raw_name = raw.get("name")
    name = raw_name if isinstance(raw_name, str) and raw_name.strip() else (kinds[0] if len(kinds) == 1 else "?")
    if len(kinds) != 1:
        what = "no step kind" if not kinds else f"several step kinds {kinds}"
        raise err(None, f"{what}: give exactly one of {', '.join(STEP_KINDS)}", name)
    kind = kinds[0]
    model = STEP_MODELS[kind]
    odd = [k for k in raw if not isinstance(k, str)]
    if odd:
        raise err(str(odd[0]), f"unknown field for a {kind} step (fields are names: "
                               f"{', '.join(sorted(model.model_fields))})", name)
    try:
        spec = model.model_validate(dict(raw), context={"base_dir": base_dir})
    except ValidationError as exc:
        path, problem = _first_problem(exc, kind, sorted(model.model_fields))
        raise err(path or None, problem, name) from None
    return Step(index=index, kind=kind, name=spec.name or kind, spec=spec, on_fail=spec.on_fail)


def load_wpl(path: Path) -> list[dict]:
    """Waypoints of a QGC WPL 110 file (NAV_WAYPOINT rows; the home row 0 is skipped)."""
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not UTF-8 text") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or not lines[0].startswith("QGC WPL"):
        raise ValueError(f"{path}: not a QGC WPL file (first line must be 'QGC WPL 110')")
    items = []
    for n, line in enumerate(lines[1:], start=2):
        cols = line.split("\t") if "\t" in line else line.split()
        if len(cols) < 12:
            raise ValueError(f"{path}: line {n}: expected 12 columns, got {len(cols)}")
        try:
            seq, current, frame, cmd = (int(c) for c in cols[:4])
            p = [float(c) for c in cols[4:11]]
        except ValueError:
            raise ValueError(f"{path}: line {n}: not numbers") from None
        if seq == 0 and current == 1:
            continue  # home
        if cmd != 16:  # MAV_CMD_NAV_WAYPOINT
            raise ValueError(f"{path}: line {n}: only NAV_WAYPOINT (16) items are supported, got {cmd}")
        item = {"lat": p[4], "lon": p[5], "alt": p[6]}
        if p[1] > 0:
            item["acceptance_m"] = p[1]
        items.append(item)
    if not items:
        raise ValueError(f"{path}: no waypoints")
    return items


def _check_command_ids(steps: list[Step], where: str) -> None:
    """``command.<id>`` keys name an earlier command step's id; ids are unique."""
    ids: dict[str, int] = {}
    for st in steps:
        pred = getattr(st.spec, st.kind, None)
        if isinstance(pred, Predicate):
            for key in pred.keys():
                if key.startswith("command."):
                    cid = key[8:]
                    if cid not in ids:
                        known = ", ".join(ids) or "none"
                        raise SequenceError(f"{where}: step {st.index} ({st.name}): field '{st.kind}.{key}': "
                                            f"no earlier command step has id '{cid}' (ids so far: {known})")
        if isinstance(st.spec, CommandStep) and st.spec.id is not None:
            if st.spec.id in ids:
                raise SequenceError(f"{where}: step {st.index} ({st.name}): field 'id': '{st.spec.id}' is already "
                                    f"the id of step {ids[st.spec.id]}")
            ids[st.spec.id] = st.index


@dataclass
class Sequence:
    """A validated list of steps. ``Sequence(steps=[{"wait": 5}, ...])`` or ``from_yaml``."""

    steps: list
    name: str = "sequence"
    scenario: str | None = None
    duration_s: float | None = None
    on_fail: str = "stop"
    wall_guard_s: float | None = None
    source: str = "<steps>"
    description: str | None = None

    def __post_init__(self) -> None:
        where = self.source if self.source == "<steps>" else Path(self.source).name
        base_dir = None if self.source == "<steps>" else Path(self.source).parent
        doc = {"name": self.name, "scenario": self.scenario, "duration_s": self.duration_s,
               "on_fail": self.on_fail, "wall_guard_s": self.wall_guard_s, "steps": self.steps,
               "description": self.description}
        try:
            head = SequenceFile.model_validate(doc)
        except ValidationError as exc:
            path, problem = _first_problem(exc, None, sorted(SequenceFile.model_fields))
            raise SequenceError(f"{where}: field '{path}': {problem}") from None
        self.duration_s, self.wall_guard_s = head.duration_s, head.wall_guard_s
        self.name, self.on_fail = head.name or "sequence", head.on_fail or "stop"
        self.steps = [s if isinstance(s, Step) else _validate_step(s, i, where, base_dir)
                      for i, s in enumerate(head.steps, start=1)]
        _check_command_ids(self.steps, where)

    @classmethod
    def from_yaml(cls, path: str | Path) -> Sequence:
        """Load and validate a sequence file; every problem is a one-line :class:`SequenceError`."""
        import yaml

        path = Path(path)
        where = path.name or str(path)
        try:
            data = path.read_bytes()
        except IsADirectoryError:
            raise SequenceError(f"{where}: is a directory, not a sequence file") from None
        except OSError as exc:
            raise SequenceError(f"{where}: cannot read: {exc.strerror or exc}") from None
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SequenceError(f"{where}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            at = f"line {mark.line + 1} column {mark.column + 1}: " if mark is not None else ""
            problem = getattr(exc, "problem", None) or str(exc).strip().splitlines()[0]
            raise SequenceError(f"{where}: not valid YAML: {at}{problem}") from None
        except (RecursionError, ValueError, OverflowError) as exc:  # deep nesting; a YAML int too big for a date
            raise SequenceError(f"{where}: not valid YAML: {type(exc).__name__}: {exc}") from None
        if isinstance(doc, list):
            doc = {"steps": doc}
        if not isinstance(doc, dict):
            raise SequenceError(f"{where}: must be a mapping with 'steps' (or a list of steps), got {_r(doc)}")
        known = sorted(SequenceFile.model_fields)
        extra = [k for k in doc if k not in known]
        if extra:
            raise SequenceError(f"{where}: field '{extra[0]}': unknown (allowed: {', '.join(known)})")
        if "steps" not in doc:
            raise SequenceError(f"{where}: field 'steps': is required")
        try:
            return cls(steps=doc["steps"], name=doc.get("name", path.stem), scenario=doc.get("scenario"),
                       duration_s=doc.get("duration_s"), on_fail=doc.get("on_fail", "stop"),
                       wall_guard_s=doc.get("wall_guard_s"), source=str(path), description=doc.get("description"))
        except RecursionError:
            raise SequenceError(f"{where}: nested too deeply") from None


# ---------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------
@dataclass
class StepResult:
    """One row of the report's step table (sim times in seconds)."""

    step: int
    name: str
    kind: str
    started_s: float | None
    ended_s: float | None
    status: str  # pass | fail | skipped
    detail: str = ""

    @property
    def passed(self) -> bool:
        return self.status == "pass"


def _now_s(station: Any) -> float:
    return station.sim_time_us * 1e-6


def _pred_callable(fn: Callable[[], bool]) -> Callable[..., bool]:
    """Stations may call a predicate with or without an argument."""
    return lambda *_a, **_k: fn()


def _result(station, step_no, name, kind, t0, ok, detail) -> StepResult:
    return StepResult(step_no, name, kind, t0, _now_s(station), "pass" if ok else "fail", detail)


def _fmt(values: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in values.items())


def _as_predicate(predicate: Predicate | Mapping[str, Any]) -> Predicate:
    return predicate if isinstance(predicate, Predicate) else Predicate(predicate)


def _no_value(pred: Predicate, env: Env) -> str:
    return f"no value for {', '.join(pred.missing(env))}"


def wait_until(station: GroundStation, predicate, timeout_s: float, *, wall_guard_s: float | None = None,
               commands: Mapping[str, Any] | None = None, step: int = 0, name: str = "wait_until") -> StepResult:
    """Wait (sim time) until ``predicate`` holds; fail after ``timeout_s`` sim seconds, saying
    which values never arrived if it was still unknown."""
    pred = _as_predicate(predicate)
    t0 = _now_s(station)
    last: dict = {}

    def test() -> bool:
        env = environment(station, commands)
        last["env"] = env
        return pred.evaluate(env) is True

    ok = test() or bool(station.wait_until(_pred_callable(test), timeout_s, wall_guard_s=wall_guard_s))
    env = last.get("env") or environment(station, commands)
    vals = _fmt(pred.values(env))
    t1 = _now_s(station)
    if ok:
        detail = f"held at t={t1:.1f} s ({vals})"
    elif pred.evaluate(env) is None:
        detail = f"not within {timeout_s:g} s sim: {_no_value(pred, env)} (never arrived; last: {vals})"
    else:
        detail = f"not within {timeout_s:g} s sim (last: {vals})"
    return _result(station, step, name, "wait_until", t0, ok, detail)


def check(station: GroundStation, predicate, *, commands: Mapping[str, Any] | None = None, step: int = 0,
          name: str = "check") -> StepResult:
    """The predicate, now; a value it reads that has not arrived fails it."""
    pred = _as_predicate(predicate)
    t0 = _now_s(station)
    env = environment(station, commands)
    verdict = pred.evaluate(env)
    if verdict is None:
        return _result(station, step, name, "check", t0, False,
                       f"unknown: {_no_value(pred, env)} (never arrived; {_fmt(pred.values(env))})")
    return _result(station, step, name, "check", t0, verdict,
                   ("holds: " if verdict else "false: ") + _fmt(pred.values(env)))


def _window(station: GroundStation, predicate, window_s: float, *, never: bool, wall_guard_s, commands,
            step, name) -> StepResult:
    pred = _as_predicate(predicate)
    kind = "check_never" if never else "check_always"
    t0 = _now_s(station)
    end_us = station.sim_time_us + round(window_s * 1e6)
    seen: dict[str, Any] = {"n": 0, "bad": None}

    def violated() -> bool:
        if station.sim_time_us > end_us:
            return False
        env = environment(station, commands)
        verdict = pred.evaluate(env)
        if verdict is None:
            seen["bad"] = (_now_s(station), f"unknown: {_no_value(pred, env)}", pred.values(env))
            return True
        newest = pred.newest_s(env)
        if newest is not None and newest >= t0:  # a value that arrived within the window
            seen["n"] += 1
        if verdict == never:
            seen["bad"] = (_now_s(station), "became true" if never else "violated", pred.values(env))
            return True
        return False

    if not violated():
        station.wait_until(_pred_callable(violated), window_s, wall_guard_s=wall_guard_s)
    if seen["bad"] is not None:
        t_bad, what, vals = seen["bad"]
        return _result(station, step, name, kind, t0, False,
                       f"{what} at t={t_bad:.1f} s after {t_bad - t0:.1f} s of {window_s:g} s ({_fmt(vals)})")
    span = _now_s(station) - t0
    if span < window_s * 0.999:
        return _result(station, step, name, kind, t0, False,
                       f"window cut short: {span:.1f} of {window_s:g} s sim (wall guard or end of run)")
    if seen["n"] == 0:
        env = environment(station, commands)
        newest = pred.newest_s(env)
        return _result(station, step, name, kind, t0, False,
                       f"no sample in {window_s:g} s sim: none of {', '.join(pred.keys())} arrived in the window "
                       f"(newest from t={newest:.1f} s): nothing was checked")
    return _result(station, step, name, kind, t0, True, f"held over {window_s:g} s sim, {seen['n']} samples")


def check_always(station: GroundStation, predicate, window_s: float, *, wall_guard_s: float | None = None,
                 commands: Mapping[str, Any] | None = None, step: int = 0, name: str = "check_always") -> StepResult:
    """The predicate holds at every station update during ``window_s`` sim seconds."""
    return _window(station, predicate, window_s, never=False, wall_guard_s=wall_guard_s, commands=commands,
                   step=step, name=name)


def check_never(station: GroundStation, predicate, window_s: float, *, wall_guard_s: float | None = None,
                commands: Mapping[str, Any] | None = None, step: int = 0, name: str = "check_never") -> StepResult:
    """The predicate is false (known false) at every station update during ``window_s`` sim seconds."""
    return _window(station, predicate, window_s, never=True, wall_guard_s=wall_guard_s, commands=commands,
                   step=step, name=name)


def _state_name(s: Any) -> str:
    if isinstance(s, str):
        return s.lower()
    return str(getattr(s, "name", s)).lower()


def resolve_param(p: Any) -> float:
    """A command parameter: numbers as they are; names from the dialect's enums
    (``LOITER`` → SAILPLANE_MODE_LOITER, or a full entry name such as ``MAV_MODE_FLAG_...``)."""
    if not isinstance(p, str):
        return float(p)
    from protocols.mavlink import dialect

    d = dialect()
    for candidate in (p, f"SAILPLANE_MODE_{p.upper()}", p.upper()):
        for enum in d.enums.values():
            for value, entry in enum.items():
                if entry.name == candidate:
                    return float(value)
    raise ValueError(f"unknown enum name {p!r} (a SAILPLANE_MODE such as LOITER, or a dialect enum entry)")


def command(station: GroundStation, cmd, params=(), *, at_s=None, after_s=None, expect: str | None = None,
            timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S, wall_guard_s: float | None = None,
            command_id: str | None = None, commands: dict[str, Any] | None = None, step: int = 0,
            name: str = "command") -> StepResult:
    """Send a deep-space command; with ``expect``, wait (sim time) for that state. With
    ``command_id``, its record is stored in ``commands`` (the run's records by id)."""
    t0 = _now_s(station)
    try:
        values = [resolve_param(p) for p in params]
    except ValueError as exc:
        return _result(station, step, name, "command", t0, False, str(exc))
    kw = {}
    if at_s is not None:
        kw["at_s"] = at_s
    if after_s is not None:
        kw["after_s"] = after_s
    rec = station.send_command(cmd, tuple(values), **kw)
    if command_id is not None:
        if commands is None:
            raise ValueError("command_id needs the run's commands dict to store the record in")
        commands[command_id] = rec
    seq = getattr(rec, "seq", "?")
    tag = f" at {at_s:g} s" if at_s is not None else f" {after_s:g} s after receipt" if after_s is not None else ""
    if expect is None:
        return _result(station, step, name, "command", t0, True, f"seq {seq} sent{tag} ({_state_name(rec.state)})")
    order = list(COMMAND_STATES)

    def reached() -> bool:
        s = _state_name(rec.state)
        if s in FINAL_STATES:
            return True
        return expect not in FINAL_STATES and s in order and order.index(s) >= order.index(expect)

    done = reached() or bool(station.wait_until(_pred_callable(reached), timeout_s, wall_guard_s=wall_guard_s))
    s = _state_name(rec.state)
    ok = s == expect or (expect not in FINAL_STATES and done and s in order
                         and order.index(s) >= order.index(expect) and s not in ("refused", "expired"))
    bits = [f"seq {seq}{tag}: {s}"]
    for attr in ("result", "reason"):
        v = getattr(rec, attr, None)
        if v not in (None, "", 0) or (attr == "result" and v is not None and s != "executed"):
            bits.append(f"{attr} {getattr(v, 'name', v)}")
    if not done:
        bits.append(f"no '{expect}' within {timeout_s:g} s sim")
    elif not ok:
        bits.append(f"expected {expect}")
    return _result(station, step, name, "command", t0, ok, ", ".join(bits))


def set_link(station: GroundStation, changes: Mapping[str, Any], timeout_s: float = DEFAULT_LINK_TIMEOUT_S, *,
             wall_guard_s: float | None = None, step: int = 0, name: str = "link") -> StepResult:
    """Request ``[link]`` changes of the plant; pass when it acknowledges them applied (sim time)."""
    t0 = _now_s(station)
    rec = station.set_link(**changes)
    if not rec.done:
        station.wait_until(_pred_callable(lambda: rec.done), timeout_s, wall_guard_s=wall_guard_s)
    what = _fmt(dict(changes))
    if rec.state == "applied":
        return _result(station, step, name, "link", t0, True, f"{what}: applied by the plant")
    if rec.state == "rejected":
        return _result(station, step, name, "link", t0, False, f"{what}: rejected by the plant: {rec.reason}")
    return _result(station, step, name, "link", t0, False,
                   f"{what}: no acknowledgement from the plant within {timeout_s:g} s sim")


def mission_items(items: list[dict]) -> list:
    """MAVSDK ``mission_raw`` items (NAV_WAYPOINT, global frame) from ``{lat, lon, alt[, acceptance_m]}``."""
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    from protocols.mavlink import dialect

    d = dialect()
    return [RawItem(i, d.MAV_FRAME_GLOBAL_INT, d.MAV_CMD_NAV_WAYPOINT, int(i == 0), 1,
                    0.0, float(wp.get("acceptance_m", 0.0)), 0.0, float("nan"),
                    round(wp["lat"] * 1e7), round(wp["lon"] * 1e7), float(wp["alt"]), d.MAV_MISSION_TYPE_MISSION)
            for i, wp in enumerate(items)]


def _upload_mission(station, items: list[dict], timeout_s: float, step: int, name: str,
                    mission_port: int | None) -> StepResult:
    """Interactive path only (MAVSDK on its own bridge endpoint ``mission_port``)."""
    t0 = _now_s(station)
    station.require_interactive("mission upload")  # StationError on a deep-space profile
    if mission_port is None:
        return _result(station, step, name, "upload_mission", t0, False,
                       "no MAVSDK bridge endpoint: run_sequence(..., mission_port=PORT) with PORT one of "
                       "the bridge's endpoints (sailplane run adds one)")
    import asyncio

    from gcs import interactive

    down = asyncio.run(interactive.upload_mission(station, mission_port, mission_items(items)))
    ok = len(down) == len(items)
    return _result(station, step, name, "upload_mission", t0, ok,
                   f"{len(items)} items uploaded, {len(down)} read back")


def _run_step(st: Step, station: GroundStation, guard: float | None, commands: dict[str, Any],
              mission_port: int | None = None) -> StepResult:
    a, n, i = st.spec, st.name, st.index
    if isinstance(a, WaitStep):
        t0 = _now_s(station)
        station.wait_sim(a.wait, wall_guard_s=guard)
        span = _now_s(station) - t0
        ok = span >= a.wait * 0.999
        return _result(station, i, n, "wait", t0, ok, f"{span:.1f} s sim" + ("" if ok else f" of {a.wait:g}"))
    if isinstance(a, WaitUntilStep):
        return wait_until(station, a.wait_until, a.timeout_s, wall_guard_s=guard, commands=commands, step=i, name=n)
    if isinstance(a, CheckStep):
        return check(station, a.check, commands=commands, step=i, name=n)
    if isinstance(a, CheckAlwaysStep):
        return check_always(station, a.check_always, a.window_s, wall_guard_s=guard, commands=commands,
                            step=i, name=n)
    if isinstance(a, CheckNeverStep):
        return check_never(station, a.check_never, a.window_s, wall_guard_s=guard, commands=commands,
                           step=i, name=n)
    if isinstance(a, CommandStep):
        return command(station, a.command, a.params, at_s=a.at, after_s=a.after, expect=a.expected,
                       timeout_s=a.timeout_s, wall_guard_s=guard, command_id=a.id, commands=commands, step=i, name=n)
    if isinstance(a, SetParamStep):
        t0 = _now_s(station)
        p = a.set_param
        rec = station.set_param(p.name, p.value)
        if hasattr(rec, "done") and not rec.done:
            station.wait_until(_pred_callable(lambda: rec.done), a.timeout_s, wall_guard_s=guard)
        state = getattr(rec, "state", "accepted")
        ok = state == "accepted"
        echo = getattr(rec, "echoed", None)
        detail = f"{p.name} = {p.value:g}: {state}" + ("" if echo is None else f" (vehicle echoes {echo:g})")
        if state == "sent":
            detail += f", no echo within {a.timeout_s:g} s sim"
        return _result(station, i, n, "set_param", t0, ok, detail)
    if isinstance(a, UploadMissionStep):
        return _upload_mission(station, [wp.as_dict() for wp in a.upload_mission], a.timeout_s, i, n, mission_port)
    if isinstance(a, LinkStep):
        return set_link(station, a.link, a.timeout_s, wall_guard_s=guard, step=i, name=n)
    raise AssertionError(st.kind)  # pragma: no cover


@dataclass
class Report:
    """Outcome of one sequence run: the step table, command records, timings."""

    sequence: str
    steps: list[StepResult] = field(default_factory=list)
    commands: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    sim_start_s: float | None = None
    sim_end_s: float | None = None
    plots: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)
    history: Any = None

    @property
    def passed(self) -> bool:
        return bool(self.steps) and all(s.passed for s in self.steps)

    def table(self) -> str:
        head = f"{'step':>4}  {'name':<24} {'kind':<14} {'start s':>9} {'end s':>9}  {'status':<7} detail"
        rows = [head, "-" * len(head)]
        for s in self.steps:
            t0 = "" if s.started_s is None else f"{s.started_s:9.1f}"
            t1 = "" if s.ended_s is None else f"{s.ended_s:9.1f}"
            rows.append(f"{s.step:>4}  {s.name[:24]:<24} {s.kind:<14} {t0:>9} {t1:>9}  {s.status:<7} {s.detail}")
        sim = ""
        if self.sim_start_s is not None and self.sim_end_s is not None:
            sim = f", {self.sim_end_s - self.sim_start_s:.0f} s sim"
        rows.append(f"{self.sequence}: {'PASS' if self.passed else 'FAIL'} "
                    f"({sum(s.passed for s in self.steps)}/{len(self.steps)} steps{sim}, {self.wall_s:.1f} s wall)")
        return "\n".join(rows)

    def to_dict(self) -> dict:
        return {"sequence": self.sequence, "passed": self.passed, "wall_s": self.wall_s,
                "sim_start_s": self.sim_start_s, "sim_end_s": self.sim_end_s,
                "steps": [asdict(s) for s in self.steps], "commands": self.commands,
                "plots": self.plots, **self.info}

    def write(self, directory: str | Path, history: Any = None) -> Path:
        """``report.json`` and the PNG plots into ``directory``; returns the JSON path."""
        from gcs.report import write_plots

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        hist = history if history is not None else self.history
        try:
            self.plots = [p.name for p in write_plots(hist, directory, self)] if hist is not None else []
        except Exception as exc:  # plots are a by-product: never lose the table for them
            self.info["plot_error"] = f"{type(exc).__name__}: {exc}"
        path = directory / "report.json"
        path.write_text(json.dumps(self.to_dict(), indent=2, default=str))
        return path


def command_record_dict(rec: Any) -> dict:
    if callable(getattr(rec, "as_dict", None)):
        out = rec.as_dict()
        if hasattr(rec, "executed_times"):
            out["executions"] = len(rec.executed_times)
        return json.loads(json.dumps(out, default=str))
    out = {}
    for k in ("seq", "command", "params", "state", "result", "reason", "at_s", "after_s", "times", "transitions"):
        if hasattr(rec, k):
            v = getattr(rec, k)
            if k == "state":
                v = _state_name(v)
            elif hasattr(v, "name") and not isinstance(v, (str, int, float)):
                v = v.name
            out[k] = v
    if not out:
        try:
            out = asdict(rec)
        except TypeError:
            out = {"repr": repr(rec)}
    return json.loads(json.dumps(out, default=lambda o: getattr(o, "name", str(o))))


def run_sequence(seq: Sequence, station: GroundStation, *, wall_guard_s: float | None = None,
                 mission_port: int | None = None, log: Callable[[str], None] | None = None) -> Report:
    """Run every step against ``station`` (started, telemetry flowing); never raises for a
    failing step: the report says what failed and why. Command ids (``command.<id>``) are
    this run's: a new run starts with none."""
    guard = wall_guard_s if wall_guard_s is not None else seq.wall_guard_s
    commands: dict[str, Any] = {}  # command step id -> its record, for this run only
    report = Report(sequence=seq.name)
    wall0 = time.monotonic()
    report.sim_start_s = _now_s(station)
    stop = False
    for st in seq.steps:
        if stop:
            report.steps.append(StepResult(st.index, st.name, st.kind, None, None, "skipped",
                                           "after an earlier failure (on_fail: stop)"))
            continue
        t0 = _now_s(station)
        try:
            res = _run_step(st, station, guard, commands, mission_port)
        except Exception as exc:  # a step's error is that step's failure, not the runner's
            res = StepResult(st.index, st.name, st.kind, t0, _now_s(station), "fail",
                             f"{type(exc).__name__}: {exc}")
        report.steps.append(res)
        if log is not None:
            log(f"[t={res.ended_s or 0:8.1f} s] step {res.step} ({res.name}): {res.status} {res.detail}")
        if not res.passed and (st.on_fail or seq.on_fail) == "stop":
            stop = True
    report.sim_end_s = _now_s(station)
    report.wall_s = time.monotonic() - wall0
    report.commands = [command_record_dict(r) for r in list(getattr(station, "commands", []) or [])]
    report.history = getattr(station, "history", None)
    return report


# ---------------------------------------------------------------------------------------------
# sailplane run
# ---------------------------------------------------------------------------------------------
def _needs_mavsdk(seq: Sequence) -> bool:
    return any(isinstance(st.spec, UploadMissionStep) for st in seq.steps)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sailplane run",
                                     description="run a command sequence against the stack; exit 0 only if every step passed")
    parser.add_argument("sequence", nargs="?", help="sequence YAML file")
    parser.add_argument("--check", action="store_true",
                        help="validate the sequence file and exit (0 valid, 2 invalid with the error)")
    parser.add_argument("--schema", action="store_true", help="print the JSON Schema of sequence files and exit")
    parser.add_argument("--scenario", default=None, help="scenario name or path (default: the file's, else interactive)")
    parser.add_argument("--report", default=None, metavar="DIR", help="report folder (default: the run folder)")
    parser.add_argument("--connect", default=None, metavar="ZENOH_ENDPOINT",
                        help="attach to a running stack's Zenoh endpoint (e.g. tcp/127.0.0.1:7447) with a "
                             "bridge of our own serving the station")
    parser.add_argument("--vehicle-id", default="sp1")
    parser.add_argument("--duration", type=float, default=None, help="sim seconds for the launched plant")
    parser.add_argument("--realtime", action="store_true", help="pace the launched plant to the wall clock")
    parser.add_argument("--endpoint", action="append", default=[], metavar="udp:HOST:PORT",
                        help="extra bridge endpoints (QGroundControl, MAVProxy)")
    parser.add_argument("--runs-dir", default="runs", help="parent folder of the run folders")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="sign the station's commands (and make a launched vehicle require it)")
    parser.add_argument("--wall-guard", type=float, default=None, metavar="S",
                        help="wall-clock guard per wait (default: the sequence's)")
    args = parser.parse_args(argv)
    if args.schema:
        print(json.dumps(json_schema(), indent=2))
        return 0
    if args.sequence is None:
        parser.error("the sequence file is required (or --schema)")
    try:
        seq = Sequence.from_yaml(args.sequence)
    except SequenceError as exc:
        print(f"sailplane run: {exc}", file=sys.stderr)
        return 2
    if args.check:
        print(f"{args.sequence}: valid ({len(seq.steps)} steps)")
        return 0
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    from gcs.station import Station, StationError
    from gcs.up import Child, ProcessError, Stack
    from protocols.signing import SigningError, load_key

    try:
        key = load_key(args.signing_key) if args.signing_key else None
    except SigningError as exc:
        print(f"sailplane run: {exc}", file=sys.stderr)
        return 2

    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    run_dir = Path(args.runs_dir) / stamp
    run_dir.mkdir(parents=True, exist_ok=False)
    report_dir = Path(args.report) if args.report else run_dir
    scenario = None if args.connect else (args.scenario or seq.scenario or "interactive")
    stack = station = own_bridge = None
    report: Report | None = None
    code = 1
    mission_port = None
    try:
        endpoints = list(args.endpoint)
        if _needs_mavsdk(seq):
            from gcs.interactive import free_udp_port

            mission_port = free_udp_port()
            endpoints.append(f"udp:127.0.0.1:{mission_port}")
        if args.connect:
            # Our own bridge on the running stack's Zenoh: it subscribes to the same radio/down
            # and publishes to the same radio/up, and sends to the station's port.
            station = Station(args.connect, vehicle_id=args.vehicle_id, signing_key=key)
            own_bridge = Child("bridge", [sys.executable, "-m", "gcs.bridge", "--zenoh-connect", args.connect,
                                          "--vehicle-id", args.vehicle_id, "--tlog", str(run_dir / "flight.tlog"),
                                          "--endpoint", f"udp:127.0.0.1:{station.port}",
                                          *sum((["--endpoint", e] for e in endpoints), [])],
                               run_dir / "bridge.log")
            own_bridge.wait_event("ready")
            station.start()
            station.use_bridge(type("_Attached", (), {"bridge": own_bridge})())
            print(f"attached to {args.connect}: run {run_dir}, station udp:127.0.0.1:{station.port}", flush=True)
        else:
            stack = Stack(run_dir, scenario or "interactive", args.duration or seq.duration_s, args.realtime, endpoints,
                          vehicle_id=args.vehicle_id, signing_key_file=args.signing_key)
            station = Station(stack.zenoh, vehicle_id=args.vehicle_id, signing_key=key)
            endpoints.insert(0, f"udp:127.0.0.1:{station.port}")  # the Stack reads this very list at start
            stack.start()
            station.start()
            station.use_bridge(stack)  # commands can go up before the first downlink arrives
            print(f"run {run_dir}: scenario {scenario}, zenoh {stack.zenoh}, station udp:127.0.0.1:{station.port}",
                  flush=True)
        # the steps' sim times count from the station's first sim/clock sample (StationError if none comes)
        station.wait_until(lambda s: s.sim_time_us > 0, None, wall_guard_s=args.wall_guard or seq.wall_guard_s)
        report = run_sequence(seq, station, wall_guard_s=args.wall_guard, mission_port=mission_port,
                              log=lambda s: print(s, flush=True))
        report.info.update({"scenario": scenario, "connect": args.connect, "run_dir": str(run_dir),
                            "source": str(args.sequence)})
        code = 0 if report.passed else 1
    except (ProcessError, StationError) as exc:
        print(f"sailplane run: error: {exc}", file=sys.stderr)
    except KeyboardInterrupt:
        print("sailplane run: interrupted", file=sys.stderr)
        code = 130
    finally:
        if station is not None:
            try:
                station.close()
            except Exception as exc:  # pragma: no cover
                print(f"sailplane run: station close: {exc}", file=sys.stderr)
        if own_bridge is not None:
            own_bridge.stop()
        if stack is not None:
            stack.stop()
    if report is not None:
        path = report.write(report_dir)
        print(report.table(), flush=True)
        print(f"report: {path}" + (f" (+ {len(report.plots)} plots)" if report.plots else ""), flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
