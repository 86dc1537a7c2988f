"""The sequence file format: one pydantic model per step kind (unknown fields refused), loading
with one-line errors, and the JSON Schema (``sailplane run --schema``). See :mod:`gcs.sequence`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
import math
from typing import Annotated, Any, Literal, Union

from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, ValidationInfo,
                      WithJsonSchema, model_validator)

from gcs.ground import PREDICATE_KEYS
from protocols.data import UnreadableFile, read_text
from protocols.faults import FAULT_TYPES, FAULT_UNITS, fault_type, fault_unit
from gcs.sequence.predicates import _IDENT_RE, _NUMBER_OPS, Predicate, _is_number, _Problem, _r

__all__ = ["STEP_MODELS", "RestartStep", "SensorFault", "SensorFaultStep", "Sequence", "SequenceError", "SequenceFile", "Step",
           "json_schema", "load_wpl"]

DEFAULT_COMMAND_TIMEOUT_S = 120.0
DEFAULT_PARAM_TIMEOUT_S = 30.0
DEFAULT_MISSION_TIMEOUT_S = 60.0
DEFAULT_LINK_TIMEOUT_S = 10.0  # sim seconds for the plant's link/ack (it answers within one step)
DEFAULT_FAULT_TIMEOUT_S = 10.0  # sim seconds for the plant's fault/ack, from the fault's time
RESTART_PROCESSES = ("flight_sw",)  # what a restart step can restart
RESTART_SIGNALS = ("KILL", "TERM")

STEP_KINDS = ("command", "wait", "wait_until", "check", "check_always", "check_never",
              "set_param", "upload_mission", "link", "sensor_fault", "restart")
#: step kinds that have a ``wait`` field of their own (wait for the outcome): not a wait step
_WAIT_FIELD_KINDS = ("command", "sensor_fault")
COMMAND_STATES = ("queued", "radiated", "received", "executed", "refused", "expired")
FINAL_STATES = ("executed", "refused", "expired", "rejected_stale")


def load_yaml_file(path: Path, error: Callable[[str], Exception]) -> Any:
    """The YAML document of a file; ``error(message)`` raised with a one-line message naming the
    file (and line and column) when it cannot be read or is not YAML."""
    import yaml

    where = path.name or str(path)
    try:
        text = read_text(path)
    except UnreadableFile as exc:
        raise error(f"{where}: {exc.problem}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f"line {mark.line + 1} column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).strip().splitlines()[0]
        raise error(f"{where}: not valid YAML: {at}{problem}") from None
    except (RecursionError, ValueError, OverflowError) as exc:  # deep nesting; a YAML int too big for a date
        raise error(f"{where}: not valid YAML: {type(exc).__name__}: {exc}") from None


class SequenceError(ValueError):
    """A sequence file or step that does not validate; the one-line message names file, step and field."""

    def __init__(self, message: str) -> None:
        super().__init__(message.replace("\r", " ").replace("\n", " "))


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


def _fault_name(convert: Callable[[Any], str]) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        try:
            return convert(v)
        except ValueError as exc:
            raise _Problem(str(exc)) from None
    return check


def _fault_params(v: Any) -> Any:
    if v is None:
        return v
    if not isinstance(v, Mapping) or not all(isinstance(k, str) for k in v):
        raise _Problem(f"must be a mapping of failure parameters (name: number or list of numbers), got {_r(v)}")
    for key, value in v.items():
        values = value if isinstance(value, list) else [value]
        if not values or not all(_is_number(x) for x in values):
            raise _Problem(f"must be a finite number or a list of them, got {_r(value)}", key)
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
    "description": "key: condition; keys are GroundState fields, link.<field>, truth.<field>, event.<NAME>, command.<id>",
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


SimTime = Annotated[Union[Annotated[float, Field(ge=0)], None], BeforeValidator(_sim_time)]


class LinkStep(_Step):
    """``[link]`` field changes on ``link/set``, now or at sim time ``at``; passes when the plant
    acknowledges them applied (``timeout_s`` of sim time from ``at`` or now)."""

    link: Annotated[dict[str, Any], Field(min_length=1), BeforeValidator(_link_changes)]
    at: SimTime = None
    timeout_s: PositiveS = DEFAULT_LINK_TIMEOUT_S


_FAULT_UNIT_SCHEMA = {"enum": [*FAULT_UNITS, *FAULT_UNITS.values()],
                      "description": "failing device (MAVLink FAILURE_UNIT; nav = FAILURE_UNIT_SENSOR_GPS)"}
_FAULT_TYPE_SCHEMA = {"enum": [*FAULT_TYPES, *FAULT_TYPES.values()],
                      "description": "failure type (MAVLink FAILURE_TYPE; ok clears)"}
_FAULT_PARAMS_SCHEMA = {"type": "object", "description": "overrides of the failure type's defaults (docs/faults.md)",
                        "additionalProperties": {"anyOf": [{"type": "number"},
                                                           {"type": "array", "items": {"type": "number"},
                                                            "minItems": 1}]}}


class SensorFault(_Model):
    unit: Annotated[str, BeforeValidator(_fault_name(fault_unit)), WithJsonSchema(_FAULT_UNIT_SCHEMA)]
    type: Annotated[str, BeforeValidator(_fault_name(fault_type)), WithJsonSchema(_FAULT_TYPE_SCHEMA)]
    at: SimTime = None
    params: Annotated[Union[dict[str, Any], None], BeforeValidator(_fault_params),
                      WithJsonSchema(_FAULT_PARAMS_SCHEMA)] = None


class SensorFaultStep(_Step):
    """A device failure on ``fault/set``, now or at sim time ``at``; passes when the plant
    acknowledges it applied (``wait: false``: as soon as it is scheduled or applied), within
    ``timeout_s`` of sim time from ``at`` or now."""

    sensor_fault: Annotated[SensorFault, BeforeValidator(
        lambda v: v if isinstance(v, (Mapping, SensorFault)) else _raise(
            _Problem(f"must be {{unit: UNIT, type: TYPE, at: SIM_S, params: {{...}}}}, got {_r(v)}")))]
    wait: Annotated[Union[bool, None], BeforeValidator(_boolean)] = None
    timeout_s: PositiveS = DEFAULT_FAULT_TIMEOUT_S

    @property
    def waits(self) -> bool:
        """Wait until applied (``wait``; default: yes)."""
        return True if self.wait is None else self.wait


class RestartStep(_Step):
    """``restart: flight_sw``: the plant holds its lockstep at sim time ``at`` (default: now), the
    flight-software process is killed with ``signal`` (KILL, default, or TERM) and started again
    with the same arguments; once it is ready the plant resumes. Needs a launched stack
    (``sailplane run`` without ``--connect``)."""

    restart: Annotated[Literal["flight_sw"], BeforeValidator(_one_of(*RESTART_PROCESSES))]
    at: SimTime = None
    signal: Annotated[Literal["KILL", "TERM"], BeforeValidator(_one_of(*RESTART_SIGNALS))] = "KILL"
    timeout_s: PositiveS = DEFAULT_LINK_TIMEOUT_S


STEP_MODELS: dict[str, type[_Step]] = {
    "command": CommandStep, "wait": WaitStep, "wait_until": WaitUntilStep, "check": CheckStep,
    "check_always": CheckAlwaysStep, "check_never": CheckNeverStep, "set_param": SetParamStep,
    "upload_mission": UploadMissionStep, "link": LinkStep, "sensor_fault": SensorFaultStep,
    "restart": RestartStep,
}
AnyStep = Union[CommandStep, WaitStep, WaitUntilStep, CheckStep, CheckAlwaysStep, CheckNeverStep, SetParamStep,
                UploadMissionStep, LinkStep, SensorFaultStep, RestartStep]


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

    steps: Annotated[list[AnyStep], Field(min_length=1)]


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
        if kind and len(e["loc"]) == 2:  # a field of a step's sub-mapping (sensor_fault, set_param)
            sub = STEP_MODELS[kind].model_fields.get(str(e["loc"][0]))
            inner = getattr(sub, "annotation", None)
            if isinstance(inner, type) and issubclass(inner, _Model):
                what, allowed = f"'{e['loc'][0]}'", sorted(inner.model_fields)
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
    # on a command or sensor_fault step, ``wait`` is its field (wait for the outcome), not a step kind
    kinds = [k for k in raw if k in STEP_KINDS and not (k == "wait" and any(w in raw for w in _WAIT_FIELD_KINDS))]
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
        path = Path(path)
        where = path.name or str(path)
        doc = load_yaml_file(path, SequenceError)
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
