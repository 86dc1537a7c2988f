"""Scripted command sequences: load, validate and run them against a ground station, in sim time.

A sequence reads like a flight (the ArduPilot/PX4 test-harness style): wait for a mode,
wait for an altitude band, hold a check over a window, send a time-tagged command and
wait for its outcome. Every wait and window is in **simulation time** (the plant's
``sim/clock`` as the :class:`gcs.station.Station` sees it), so a sequence over a 12.5 min
light time finishes in minutes of wall time. ``sailplane run SEQUENCE.yaml`` is
``python -m gcs.sequence SEQUENCE.yaml``.

Sequence file (YAML)
--------------------
::

    name: glide_checkout            # optional, default: the file's stem
    scenario: interactive           # optional: the scenario `sailplane run` launches by default
    duration_s: 900                 # optional: sim seconds the launched plant may run
    on_fail: stop                   # optional: stop (default; later steps "skipped") or continue
    wall_guard_s: 600               # optional: wall-clock guard per wait (an I/O guard, not a model timer)
    steps:
      - wait_until: {mode: GLIDE}
        timeout_s: 200              # sim seconds
      - check_always: {airspeed_m_s: {between: [38, 50]}, truth.roll_deg: {abs_le: 5}}
        window_s: 30
      - set_param: {name: GD_LOIT_RAD, value: 1200}
      - command: MAV_CMD_SAILPLANE_SET_MODE
        params: [LOITER]            # strings: SAILPLANE_MODE names (LOITER) or any dialect enum entry
        at: 1100                    # absolute sim time (s), or after: 30 (s after receipt onboard)
        id: loiter                  # optional: command.loiter in later predicates
        expect: executed            # executed | refused | received | radiated | expired
        timeout_s: 60               # sim seconds to wait for that state (wait: false sends and moves on)
      - wait: 10                    # sim seconds
      - check: {mode: LOITER}
      - check_never: {in_contact: false}
        window_s: 60
      - link: {bit_error_rate: 1.0e-5}     # [link] field changes, applied at the plant's sim time
      - upload_mission: [{lat: -5.4, lon: 137.8, alt: 1500}, ...]   # or a QGC WPL file path
        timeout_s: 60

Every step may have ``name`` (default: its kind) and ``on_fail``. Errors name the file,
the step (1-based index and name) and the field, e.g.
``sequence.yaml: step 3 (wait_until): field 'timeout_s': must be > 0``.

Predicates
----------
A predicate is a mapping ``{key: condition, ...}``; all entries must hold. Keys are
:meth:`Station.state` keys (``mode``, ``altitude_m``, ``airspeed_m_s``, ``total_energy_j``,
``bank_rad``, ``in_contact``, ``one_way_latency_s``, ``queue_frames``, ``mission_seq`` (the
vehicle's current mission item, from MISSION_CURRENT), ``mission_total``, from SOARING_STATUS
``wind_gradient_per_s``, ``planned_gain_j``, ``measured_gain_j``, ``cycle_index``,
``cycle_phase``, ...), plus the
derived ``bank_deg``, ``link.<field>`` (the latest ``link/stats``) and ground truth from
the latest ``HIL_STATE_QUATERNION`` (for oracles; never what the vehicle sees):
``truth.altitude_m``, ``truth.airspeed_m_s``, ``truth.load_factor`` (lift over Mars weight,
from the body z specific force), ``truth.roll_deg``, ``truth.pitch_deg``,
``truth.heading_deg``, ``truth.climb_m_s``; and ``command.<id>``: the state (``queued``,
``radiated``, ``received``, ``executed``, ``refused``, ``expired``) of the command step
with that ``id`` (so that several time-tagged commands can be sent with ``wait: false``
and awaited together). A condition is a plain value (equality;
strings case-insensitive, so ``mode: glide`` works) or a mapping of operators, all of
which must hold: ``eq``, ``ne``, ``lt``, ``le``, ``gt``, ``ge``, ``between: [lo, hi]``
(inclusive), ``outside: [lo, hi]``, ``abs_lt``, ``abs_le``, ``abs_gt``, ``abs_ge``,
``in: [values]``. The
combinators ``any: [predicate, ...]``, ``all: [...]`` and ``not: predicate`` nest. A key
without a value yet (no telemetry, no truth) makes the predicate false.

``check_always`` holds its predicate over ``window_s`` of sim time, sampled on every
station update; the first violation ends the step as failed with the time and value.
``check_never`` is the same with the predicate negated.

Python API (pytest)
-------------------
``Sequence.from_yaml(path)``, ``Sequence(steps=[{...}, ...])`` (the same step mappings,
validated), ``run_sequence(seq, station) -> Report`` (``report.passed``,
``report.steps``, ``report.write(dir)``: ``report.json`` and PNG plots), and step helpers
that return a :class:`StepResult`: :func:`wait_until`, :func:`check`,
:func:`check_always`, :func:`check_never`, :func:`command`.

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
from typing import Any

__all__ = [
    "Report",
    "Sequence",
    "SequenceError",
    "StepResult",
    "Predicate",
    "check",
    "check_always",
    "check_never",
    "command",
    "main",
    "run_sequence",
    "wait_until",
]

G_MARS_M_S2 = 3.72        # Mars surface gravity, for the truth load factor
MILLI_G_M_S2 = 9.80665e-3  # HIL_STATE_QUATERNION acceleration unit (Earth milli-g)
DEFAULT_COMMAND_TIMEOUT_S = 120.0

STEP_KINDS = ("command", "wait", "wait_until", "check", "check_always", "check_never",
              "set_param", "upload_mission", "link")
COMMAND_STATES = ("queued", "radiated", "received", "executed", "refused", "expired")
FINAL_STATES = ("executed", "refused", "expired", "rejected_stale")
TRUTH_KEYS = ("altitude_m", "airspeed_m_s", "load_factor", "roll_deg", "pitch_deg", "heading_deg",
              "climb_m_s")
_OPS = ("eq", "ne", "lt", "le", "gt", "ge", "between", "outside", "abs_lt", "abs_le", "abs_gt", "abs_ge", "in")
_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)?$")
_COMMON = ("name", "on_fail")


#: id(station) -> {command step id: CommandRecord}, for ``command.<id>`` predicates
_COMMAND_IDS: dict[int, dict] = {}


class SequenceError(ValueError):
    """A sequence file or step that does not validate; the message names step and field."""


# ---------------------------------------------------------------------------------------------
# predicates
# ---------------------------------------------------------------------------------------------
class _PredicateError(ValueError):
    def __init__(self, path: str, problem: str) -> None:
        super().__init__(problem)
        self.path, self.problem = path, problem


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _validate_condition(cond: Any, path: str) -> None:
    if isinstance(cond, Mapping):
        if not cond:
            raise _PredicateError(path, "empty condition")
        for op, arg in cond.items():
            if op not in _OPS:
                raise _PredicateError(path, f"unknown operator {op!r} (use one of {', '.join(_OPS)})")
            if op in ("lt", "le", "gt", "ge", "abs_lt", "abs_le", "abs_gt", "abs_ge") and not _is_number(arg):
                raise _PredicateError(f"{path}.{op}", f"must be a number, got {arg!r}")
            if op in ("between", "outside"):
                if not (isinstance(arg, list) and len(arg) == 2 and all(map(_is_number, arg))):
                    raise _PredicateError(f"{path}.{op}", f"must be [low, high] numbers, got {arg!r}")
                if arg[0] > arg[1]:
                    raise _PredicateError(f"{path}.{op}", f"low {arg[0]} > high {arg[1]}")
            if op == "in" and not isinstance(arg, list):
                raise _PredicateError(f"{path}.{op}", f"must be a list, got {arg!r}")
    elif isinstance(cond, list):
        raise _PredicateError(path, "a list is not a condition (use between: [lo, hi] or in: [...])")


def _validate_predicate(pred: Any, path: str = "") -> None:
    if not isinstance(pred, Mapping) or not pred:
        raise _PredicateError(path or "predicate", f"must be a non-empty mapping of key: condition, got {pred!r}")
    for key, cond in pred.items():
        sub = f"{path}.{key}" if path else str(key)
        if key in ("any", "all"):
            if not isinstance(cond, list) or not cond:
                raise _PredicateError(sub, "must be a non-empty list of predicates")
            for i, p in enumerate(cond):
                _validate_predicate(p, f"{sub}[{i}]")
            continue
        if key == "not":
            _validate_predicate(cond, sub)
            continue
        if not isinstance(key, str) or not _KEY_RE.match(key):
            raise _PredicateError(sub, f"bad key {key!r}")
        if key.startswith("truth.") and key[6:] not in TRUTH_KEYS:
            raise _PredicateError(sub, f"unknown truth key (use one of {', '.join('truth.' + k for k in TRUTH_KEYS)})")
        if "." in key and key.split(".", 1)[0] not in ("truth", "link", "command"):
            raise _PredicateError(sub, "dotted keys are truth.<key>, link.<field> or command.<id>")
        _validate_condition(cond, sub)


def truth_values(msg: Any) -> dict:
    """Predicate values from a ``HIL_STATE_QUATERNION`` (ground truth); {} without one."""
    if msg is None:
        return {}
    from protocols.attitude import euler_from_quat

    roll, pitch, yaw = euler_from_quat(*msg.attitude_quaternion)
    return {
        "altitude_m": msg.alt * 1e-3,
        "airspeed_m_s": msg.true_airspeed * 1e-2,
        "load_factor": -msg.zacc * MILLI_G_M_S2 / G_MARS_M_S2,
        "roll_deg": math.degrees(roll),
        "pitch_deg": math.degrees(pitch),
        "heading_deg": math.degrees(yaw) % 360.0,
        "climb_m_s": -msg.vz * 1e-2,
    }


def _lookup(key: str, env: Mapping[str, Any]) -> Any:
    if key.startswith("truth."):
        return env["truth"].get(key[6:])
    if key.startswith("link."):
        return (env["link"] or {}).get(key[5:])
    if key.startswith("command."):
        rec = (env.get("commands") or {}).get(key[8:])
        return None if rec is None else _state_name(rec.state)
    return env["state"].get(key)


def _norm(v: Any) -> Any:
    return v.lower() if isinstance(v, str) else v


def _cond_holds(value: Any, cond: Any) -> bool:
    if value is None:
        return False
    if not isinstance(cond, Mapping):
        return _norm(value) == _norm(cond)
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
        if not ok or (isinstance(value, float) and math.isnan(value)):
            return False
    return True


class Predicate:
    """A validated telemetry predicate; ``evaluate(env) -> (holds, values)``."""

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

    def holds(self, env: Mapping[str, Any]) -> bool:
        return self._eval(self.spec, env)

    def _eval(self, spec: Mapping, env: Mapping[str, Any]) -> bool:
        for key, cond in spec.items():
            if key == "any":
                ok = any(self._eval(p, env) for p in cond)
            elif key == "all":
                ok = all(self._eval(p, env) for p in cond)
            elif key == "not":
                ok = not self._eval(cond, env)
            else:
                ok = _cond_holds(_lookup(key, env), cond)
            if not ok:
                return False
        return True

    def values(self, env: Mapping[str, Any]) -> dict:
        """The current values of the keys this predicate reads (for details)."""
        out = {}
        for k in self.keys():
            v = _lookup(k, env)
            out[k] = round(v, 3) if isinstance(v, float) else v
        return out


def environment(station: Any, commands: Mapping[str, Any] | None = None) -> dict:
    """What predicates read: station state (+ bank_deg), latest link stats, truth."""
    try:
        state = dict(station.state() or {})
    except Exception:  # a station without telemetry yet
        state = {}
    bank = state.get("bank_rad")
    if isinstance(bank, (int, float)) and "bank_deg" not in state:
        state["bank_deg"] = math.degrees(bank)
    try:
        truth = truth_values(getattr(station, "truth", None))
    except Exception:
        truth = {}
    return {"state": state, "link": getattr(station, "link_stats", None) or {}, "truth": truth,
            "commands": _COMMAND_IDS.get(id(station), {}) if commands is None else commands}


# ---------------------------------------------------------------------------------------------
# steps and validation
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Step:
    """One validated step: ``kind``, ``name``, 1-based ``index`` and its fields."""

    index: int
    kind: str
    name: str
    args: dict
    on_fail: str | None = None


def _positive(v: Any) -> bool:
    return _is_number(v) and v > 0


def _validate_step(raw: Any, index: int, where: str, base_dir: Path | None = None) -> Step:
    def err(field_name: str | None, problem: str, name: str) -> SequenceError:
        fld = f" field '{field_name}':" if field_name else ""
        return SequenceError(f"{where}: step {index} ({name}):{fld} {problem}")

    if not isinstance(raw, Mapping):
        return _raise(err(None, f"must be a mapping with one of {', '.join(STEP_KINDS)}", "?"))
    # on a command step, ``wait`` is the command's field (wait for the outcome), not a step kind
    kinds = [k for k in raw if k in STEP_KINDS and not (k == "wait" and "command" in raw)]
    name = raw.get("name") if isinstance(raw.get("name"), str) else (kinds[0] if len(kinds) == 1 else "?")
    if len(kinds) != 1:
        what = "no step kind" if not kinds else f"several step kinds {kinds}"
        raise err(None, f"{what}: give exactly one of {', '.join(STEP_KINDS)}", name)
    kind = kinds[0]
    if "name" in raw and not (isinstance(raw["name"], str) and raw["name"]):
        raise err("name", "must be a non-empty string", kind)
    on_fail = raw.get("on_fail")
    if on_fail is not None and on_fail not in ("stop", "continue"):
        raise err("on_fail", f"must be 'stop' or 'continue', got {on_fail!r}", name)
    allowed = {
        "command": {"params", "at", "after", "expect", "wait", "timeout_s", "id"},
        "wait": set(),
        "wait_until": {"timeout_s"},
        "check": set(),
        "check_always": {"window_s"},
        "check_never": {"window_s"},
        "set_param": {"timeout_s"},
        "upload_mission": {"timeout_s"},
        "link": set(),
    }[kind]
    extra = sorted(set(raw) - allowed - {kind, *_COMMON})
    if extra:
        raise err(extra[0], f"unknown field for a {kind} step (allowed: {', '.join(sorted(allowed | {kind, *_COMMON}))})", name)
    value = raw[kind]
    args: dict = {}

    def pred(field_name: str, spec: Any) -> Predicate:
        try:
            return Predicate(spec)
        except _PredicateError as exc:
            sub = field_name if not exc.path or exc.path == "predicate" else f"{field_name}.{exc.path}"
            raise err(sub, exc.problem, name) from None

    def need_positive(field_name: str, default: float | None = None) -> float | None:
        if field_name not in raw:
            if default is None:
                raise err(field_name, "is required (sim seconds)", name)
            return default
        v = raw[field_name]
        if not _positive(v):
            raise err(field_name, f"must be > 0, got {v!r}", name)
        return float(v)

    if kind == "command":
        if isinstance(value, bool) or not isinstance(value, (str, int)) or value == "":
            raise err("command", f"must be a MAV_CMD name or number, got {value!r}", name)
        params = raw.get("params", [])
        if not isinstance(params, list) or len(params) > 7:
            raise err("params", f"must be a list of at most 7 values, got {params!r}", name)
        for i, p in enumerate(params):
            # NaN is a value (MAVLink: "no value / use the default"), infinities are not
            nan = isinstance(p, float) and math.isnan(p)
            if isinstance(p, bool) or not (_is_number(p) or nan or (isinstance(p, str) and p)):
                raise err(f"params[{i}]", f"must be a number (or .nan) or an enum name, got {p!r}", name)
        if "at" in raw and "after" in raw:
            raise err("after", "give either 'at' (absolute sim s) or 'after' (s after receipt), not both", name)
        if "at" in raw and not (_is_number(raw["at"]) and raw["at"] >= 0):
            raise err("at", f"must be a sim time >= 0 s, got {raw['at']!r}", name)
        if "after" in raw and not _positive(raw["after"]):
            raise err("after", f"must be > 0, got {raw['after']!r}", name)
        expect = raw.get("expect")
        if expect is not None and expect not in COMMAND_STATES[1:]:
            raise err("expect", f"must be one of {', '.join(COMMAND_STATES[1:])}, got {expect!r}", name)
        wait = raw.get("wait", expect is not None)
        if not isinstance(wait, bool):
            raise err("wait", f"must be true or false, got {wait!r}", name)
        cid = raw.get("id")
        if cid is not None and not (isinstance(cid, str) and re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", cid)):
            raise err("id", f"must be an identifier (letters, digits, _), got {cid!r}", name)
        args = {"command": value, "params": list(params), "at_s": raw.get("at"), "after_s": raw.get("after"), "id": cid,
                "expect": expect if expect is not None else ("executed" if wait else None), "wait": wait,
                "timeout_s": need_positive("timeout_s", DEFAULT_COMMAND_TIMEOUT_S)}
    elif kind == "wait":
        if not _positive(value):
            raise err("wait", f"must be > 0 sim seconds, got {value!r}", name)
        args = {"seconds": float(value)}
    elif kind == "wait_until":
        args = {"predicate": pred("wait_until", value), "timeout_s": need_positive("timeout_s")}
    elif kind == "check":
        args = {"predicate": pred("check", value)}
    elif kind in ("check_always", "check_never"):
        args = {"predicate": pred(kind, value), "window_s": need_positive("window_s")}
    elif kind == "set_param":
        if not isinstance(value, Mapping) or set(value) != {"name", "value"}:
            raise err("set_param", f"must be {{name: PARAM, value: number}}, got {value!r}", name)
        if not (isinstance(value["name"], str) and 0 < len(value["name"]) <= 16):
            raise err("set_param.name", f"must be a parameter name of 1-16 characters, got {value['name']!r}", name)
        if isinstance(value["value"], bool) or not _is_number(value["value"]):
            raise err("set_param.value", f"must be a finite number, got {value['value']!r}", name)
        args = {"name": value["name"], "value": value["value"], "timeout_s": need_positive("timeout_s", 30.0)}
    elif kind == "upload_mission":
        if isinstance(value, str):
            path = Path(value)
            if not path.is_absolute() and base_dir is not None:
                path = base_dir / path
            try:
                items = load_wpl(path)
            except (OSError, ValueError) as exc:
                raise err("upload_mission", str(exc), name) from None
        elif isinstance(value, list) and 1 <= len(value):
            items = []
            for i, wp in enumerate(value):
                if not isinstance(wp, Mapping) or set(wp) - {"lat", "lon", "alt", "acceptance_m"} \
                        or not {"lat", "lon", "alt"} <= set(wp):
                    raise err(f"upload_mission[{i}]", f"must be {{lat, lon, alt[, acceptance_m]}}, got {wp!r}", name)
                for k in wp:
                    if not _is_number(wp[k]):
                        raise err(f"upload_mission[{i}].{k}", f"must be a number, got {wp[k]!r}", name)
                if not -90 <= wp["lat"] <= 90:
                    raise err(f"upload_mission[{i}].lat", f"must be within [-90, 90] deg, got {wp['lat']}", name)
                if not -180 <= wp["lon"] <= 180:
                    raise err(f"upload_mission[{i}].lon", f"must be within [-180, 180] deg, got {wp['lon']}", name)
                items.append(dict(wp))
        else:
            raise err("upload_mission", "must be a non-empty list of {lat, lon, alt} or a QGC WPL file path", name)
        args = {"items": items, "timeout_s": need_positive("timeout_s", 60.0)}
    elif kind == "link":
        if not isinstance(value, Mapping) or not value:
            raise err("link", f"must be a non-empty mapping of [link] fields, got {value!r}", name)
        args = {"changes": dict(value)}
    return Step(index=index, kind=kind, name=name, args=args, on_fail=on_fail)


def _raise(exc: Exception):
    raise exc


def load_wpl(path: Path) -> list[dict]:
    """Waypoints of a QGC WPL 110 file (NAV_WAYPOINT rows; the home row 0 is skipped)."""
    lines = [ln for ln in Path(path).read_text().splitlines() if ln.strip()]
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

    def __post_init__(self) -> None:
        where = self.source if self.source == "<steps>" else Path(self.source).name
        base_dir = None if self.source == "<steps>" else Path(self.source).parent
        if not isinstance(self.steps, list) or not self.steps:
            raise SequenceError(f"{where}: field 'steps': must be a non-empty list")
        if self.on_fail not in ("stop", "continue"):
            raise SequenceError(f"{where}: field 'on_fail': must be 'stop' or 'continue', got {self.on_fail!r}")
        if self.duration_s is not None and not _positive(self.duration_s):
            raise SequenceError(f"{where}: field 'duration_s': must be > 0, got {self.duration_s!r}")
        if self.wall_guard_s is not None and not _positive(self.wall_guard_s):
            raise SequenceError(f"{where}: field 'wall_guard_s': must be > 0, got {self.wall_guard_s!r}")
        self.steps = [s if isinstance(s, Step) else _validate_step(s, i, where, base_dir)
                      for i, s in enumerate(self.steps, start=1)]

    @classmethod
    def from_yaml(cls, path: str | Path) -> Sequence:
        import yaml

        path = Path(path)
        where = path.name
        try:
            doc = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise SequenceError(f"{where}: cannot read: {exc.strerror or exc}") from None
        except yaml.YAMLError as exc:
            raise SequenceError(f"{where}: not valid YAML: {exc}") from None
        if isinstance(doc, list):
            doc = {"steps": doc}
        if not isinstance(doc, dict):
            raise SequenceError(f"{where}: must be a mapping with 'steps' (or a list of steps)")
        known = {"name", "scenario", "duration_s", "on_fail", "wall_guard_s", "steps", "description"}
        extra = sorted(set(doc) - known)
        if extra:
            raise SequenceError(f"{where}: field '{extra[0]}': unknown (allowed: {', '.join(sorted(known))})")
        if "steps" not in doc:
            raise SequenceError(f"{where}: field 'steps': is required")
        for f in ("name", "scenario"):
            if f in doc and not (isinstance(doc[f], str) and doc[f]):
                raise SequenceError(f"{where}: field '{f}': must be a non-empty string")
        seq = cls(steps=doc["steps"], name=doc.get("name", path.stem), scenario=doc.get("scenario"),
                  duration_s=doc.get("duration_s"), on_fail=doc.get("on_fail", "stop"),
                  wall_guard_s=doc.get("wall_guard_s"), source=str(path))
        return seq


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


def wait_until(station, predicate, timeout_s: float, *, wall_guard_s: float | None = None,
               step: int = 0, name: str = "wait_until") -> StepResult:
    """Wait (sim time) until ``predicate`` holds; fail after ``timeout_s`` sim seconds."""
    pred = predicate if isinstance(predicate, Predicate) else Predicate(predicate)
    t0 = _now_s(station)
    last: dict = {}

    def test() -> bool:
        env = environment(station)
        last["env"] = env
        return pred.holds(env)

    ok = test() or bool(station.wait_until(_pred_callable(test), timeout_s, wall_guard_s=wall_guard_s))
    vals = _fmt(pred.values(last.get("env") or environment(station)))
    t1 = _now_s(station)
    detail = f"held at t={t1:.1f} s ({vals})" if ok else f"not within {timeout_s:g} s sim (last: {vals})"
    return _result(station, step, name, "wait_until", t0, ok, detail)


def check(station, predicate, *, step: int = 0, name: str = "check") -> StepResult:
    """The predicate, now."""
    pred = predicate if isinstance(predicate, Predicate) else Predicate(predicate)
    t0 = _now_s(station)
    env = environment(station)
    ok = pred.holds(env)
    return _result(station, step, name, "check", t0, ok, ("holds: " if ok else "false: ") + _fmt(pred.values(env)))


def _window(station, predicate, window_s: float, *, never: bool, wall_guard_s, step, name) -> StepResult:
    pred = predicate if isinstance(predicate, Predicate) else Predicate(predicate)
    kind = "check_never" if never else "check_always"
    t0 = _now_s(station)
    end_us = station.sim_time_us + round(window_s * 1e6)
    seen = {"n": 0, "bad": None}

    def violated() -> bool:
        if station.sim_time_us > end_us:
            return False
        env = environment(station)
        seen["n"] += 1
        if pred.holds(env) == never:
            seen["bad"] = (_now_s(station), pred.values(env))
            return True
        return False

    if not violated():
        station.wait_until(_pred_callable(violated), window_s, wall_guard_s=wall_guard_s)
    if seen["bad"] is not None:
        t_bad, vals = seen["bad"]
        what = "became true" if never else "violated"
        return _result(station, step, name, kind, t0, False,
                       f"{what} at t={t_bad:.1f} s after {t_bad - t0:.1f} s of {window_s:g} s ({_fmt(vals)})")
    span = _now_s(station) - t0
    if span < window_s * 0.999:
        return _result(station, step, name, kind, t0, False,
                       f"window cut short: {span:.1f} of {window_s:g} s sim (wall guard or end of run)")
    return _result(station, step, name, kind, t0, True, f"held over {window_s:g} s sim, {seen['n']} samples")


def check_always(station, predicate, window_s: float, *, wall_guard_s: float | None = None,
                 step: int = 0, name: str = "check_always") -> StepResult:
    """The predicate holds at every station update during ``window_s`` sim seconds."""
    return _window(station, predicate, window_s, never=False, wall_guard_s=wall_guard_s, step=step, name=name)


def check_never(station, predicate, window_s: float, *, wall_guard_s: float | None = None,
                step: int = 0, name: str = "check_never") -> StepResult:
    """The predicate holds at no station update during ``window_s`` sim seconds."""
    return _window(station, predicate, window_s, never=True, wall_guard_s=wall_guard_s, step=step, name=name)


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


def command(station, cmd, params=(), *, at_s=None, after_s=None, expect: str | None = None,
            timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S, wall_guard_s: float | None = None,
            command_id: str | None = None, step: int = 0, name: str = "command") -> StepResult:
    """Send a deep-space command; with ``expect``, wait (sim time) for that state."""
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
        _COMMAND_IDS.setdefault(id(station), {})[command_id] = rec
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


def _run_step(st: Step, station, guard, mission_port: int | None = None) -> StepResult:
    a, n, i = st.args, st.name, st.index
    if st.kind == "wait":
        t0 = _now_s(station)
        station.wait_sim(a["seconds"], wall_guard_s=guard)
        span = _now_s(station) - t0
        ok = span >= a["seconds"] * 0.999
        return _result(station, i, n, "wait", t0, ok, f"{span:.1f} s sim" + ("" if ok else f" of {a['seconds']:g}"))
    if st.kind == "wait_until":
        return wait_until(station, a["predicate"], a["timeout_s"], wall_guard_s=guard, step=i, name=n)
    if st.kind == "check":
        return check(station, a["predicate"], step=i, name=n)
    if st.kind == "check_always":
        return check_always(station, a["predicate"], a["window_s"], wall_guard_s=guard, step=i, name=n)
    if st.kind == "check_never":
        return check_never(station, a["predicate"], a["window_s"], wall_guard_s=guard, step=i, name=n)
    if st.kind == "command":
        return command(station, a["command"], a["params"], at_s=a["at_s"], after_s=a["after_s"],
                       expect=a["expect"] if a["wait"] else None, timeout_s=a["timeout_s"],
                       wall_guard_s=guard, command_id=a["id"], step=i, name=n)
    if st.kind == "set_param":
        t0 = _now_s(station)
        rec = station.set_param(a["name"], a["value"])
        if hasattr(rec, "done") and not rec.done:
            station.wait_until(_pred_callable(lambda: rec.done), a["timeout_s"], wall_guard_s=guard)
        state = getattr(rec, "state", "accepted")
        ok = state == "accepted"
        echo = getattr(rec, "echoed", None)
        detail = f"{a['name']} = {a['value']:g}: {state}" + ("" if echo is None else f" (vehicle echoes {echo:g})")
        if state == "sent":
            detail += f", no echo within {a['timeout_s']:g} s sim"
        return _result(station, i, n, "set_param", t0, ok, detail)
    if st.kind == "upload_mission":
        return _upload_mission(station, a["items"], a["timeout_s"], i, n, mission_port)
    if st.kind == "link":
        t0 = _now_s(station)
        station.set_link(**a["changes"])
        return _result(station, i, n, "link", t0, True, _fmt(a["changes"]))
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


def run_sequence(seq: Sequence, station, *, wall_guard_s: float | None = None,
                 mission_port: int | None = None, log: Callable[[str], None] | None = None) -> Report:
    """Run every step against ``station`` (started, telemetry flowing); never raises for a
    failing step: the report says what failed and why."""
    guard = wall_guard_s if wall_guard_s is not None else seq.wall_guard_s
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
            res = _run_step(st, station, guard, mission_port)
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
    return any(st.kind == "upload_mission" for st in seq.steps)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sailplane run",
                                     description="run a command sequence against the stack; exit 0 only if every step passed")
    parser.add_argument("sequence", help="sequence YAML file")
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
    try:
        seq = Sequence.from_yaml(args.sequence)
    except SequenceError as exc:
        print(f"sailplane run: {exc}", file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    from gcs.station import Station, StationError
    from gcs.up import OPERATOR_STOP, Child, ProcessError, Stack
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
            stack = Stack(run_dir, scenario, args.duration or seq.duration_s, args.realtime, endpoints,
                          vehicle_id=args.vehicle_id, signing_key_file=args.signing_key)
            station = Station(stack.zenoh, vehicle_id=args.vehicle_id, signing_key=key)
            endpoints.insert(0, f"udp:127.0.0.1:{station.port}")  # the Stack reads this very list at start
            # supervised: a child's failure closes the station, so every wait ends at once
            stack.start(sim_time_s=lambda: station.sim_time_s,
                        on_end=lambda failure: station.close() if failure else None)
            station.start()
            station.use_bridge(stack)  # commands can go up before the first downlink arrives
            print(f"run {run_dir}: scenario {scenario}, zenoh {stack.zenoh}, station udp:127.0.0.1:{station.port}",
                  flush=True)
        report = run_sequence(seq, station, wall_guard_s=args.wall_guard, mission_port=mission_port,
                              log=lambda s: print(s, flush=True))
        report.info.update({"scenario": scenario, "connect": args.connect, "run_dir": str(run_dir),
                            "source": str(args.sequence)})
        code = 0 if report.passed else 1
        if stack is not None and stack.failure is not None:
            report.info["failure"] = stack.failure
            print(f"sailplane run: error: {stack.failure['reason']} (log: {stack.failure['log']})", file=sys.stderr)
            code = 1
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
            stack.stop(OPERATOR_STOP if code == 130 else "end of sequence")
    if report is not None:
        path = report.write(report_dir)
        print(report.table(), flush=True)
        print(f"report: {path}" + (f" (+ {len(report.plots)} plots)" if report.plots else ""), flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
