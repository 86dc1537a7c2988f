"""The fault matrix format: pydantic models (unknown fields refused), generators, expansion.

A matrix file (YAML) is a list of cases and of generators that make cases; :func:`load_matrix`
validates it and :meth:`Matrix.expand` turns it into the flat, named, ordered case list
(:class:`CaseSpec`, plain data: what one run needs). Errors are one line and name the file,
the case (or generator) and the field, as the sequence loader does::

    ci.yaml: case 2 (lossy): field 'faults[0].at': must be a sim time >= 0 s, got -1

See :mod:`gcs.faults` for the format.
"""

from __future__ import annotations

import copy
import itertools
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from gcs.sequence.predicates import _Problem, _is_number, _r
from gcs.sequence.schema import (Sequence, SequenceError, _first_problem, _non_empty_str, _positive,
                                 load_yaml_file)
from protocols.faults import FAULT_TYPES, FAULT_UNITS, fault_type, fault_unit

__all__ = ["CaseSpec", "FAULT_KINDS", "Matrix", "MatrixError", "SENSOR_TYPES", "SENSOR_UNITS", "json_schema",
           "load_matrix"]

#: device names and failure kinds (MAVLink FAILURE_UNIT_SENSOR_*, FAILURE_TYPE_*: protocols.faults)
SENSOR_UNITS = tuple(FAULT_UNITS)
SENSOR_TYPES = tuple(FAULT_TYPES)
FAULT_KINDS = ("link", "sensor_fault", "restart")
#: C3: the event that reports a device's failure (its recovery: the name with _OK)
DETECTION_EVENT = {"gyro": "EST_GYRO_FAULT", "accel": "EST_ACCEL_FAULT", "baro": "EST_BARO_FAULT",
                   "airspeed": "EST_AIRSPEED_FAULT", "nav": "EST_NAV_LOST"}
#: scenario tables a case may override (deep-merged into the scenario's own)
SCENARIO_TABLES = ("link", "airframe_scale", "wind", "sensors", "initial")
#: fields an axis or a Monte Carlo draw may set: these, or a dotted path into one of SCENARIO_TABLES
_SETTABLE_TOP = ("seed", "duration_s", "scenario", "expect")
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.=+-]*$")

# survival limits (truth): defaults of a case's ``limits``
DEFAULT_MIN_ALTITUDE_M = 50.0   # m above the datum: below it the vehicle is taken as lost
DEFAULT_MAX_LOAD_FACTOR = 4.0   # the airframe's structural limit is above the cycle's ~3 g
DEFAULT_MAX_BANK_DEG = 75.0     # the flight software's bank limit plus a margin for overshoot
#: s of sim time: the ground's turnaround under ground sync (> the plant's sim/clock period, 20 ms)
DEFAULT_GROUND_SYNC_S = 0.1


class MatrixError(ValueError):
    """A matrix file that does not validate; the one-line message names file, case and field."""

    def __init__(self, message: str) -> None:
        super().__init__(message.replace("\r", " ").replace("\n", " "))


def _sim_time(v: Any) -> Any:
    if not (_is_number(v) and v >= 0):
        raise _Problem(f"must be a sim time >= 0 s, got {_r(v)}")
    return float(v)


def _seed(v: Any) -> Any:
    if v is None:
        return v
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**63:
        raise _Problem(f"must be an integer in [0, 2**63), got {_r(v)}")
    return v


def _case_name(v: Any) -> Any:
    if v is None:
        return v
    if not (isinstance(v, str) and _NAME_RE.match(v) and len(v) <= 80):
        raise _Problem(f"must be a name of letters, digits and _.=+- (at most 80), got {_r(v)}")
    return v


def _text(v: Any) -> Any:
    if v is not None and not isinstance(v, str):
        raise _Problem(f"must be text, got {_r(v)}")
    return v


def _table(v: Any) -> Any:
    if v is None:
        return v
    if not isinstance(v, Mapping) or not all(isinstance(k, str) for k in v):
        raise _Problem(f"must be a mapping of scenario fields, got {_r(v)}")
    return dict(v)


def _numbers(v: Any) -> Any:
    if v is None:
        return v
    if not isinstance(v, Mapping):
        raise _Problem(f"must be a mapping of NAME: number, got {_r(v)}")
    for k, x in v.items():
        if not isinstance(k, str) or not _is_number(x):
            raise _Problem(f"must be a number, got {_r(x)}", str(k))
    return {k: float(x) for k, x in v.items()}


def _one_of(*choices: str) -> Any:
    def check(v: Any) -> Any:
        if v is not None and v not in choices:
            raise _Problem(f"must be one of {', '.join(choices)}, got {_r(v)}")
        return v
    return check


def _unit(v: Any) -> Any:
    try:
        return fault_unit(v)
    except ValueError as exc:
        raise _Problem(f"{exc}".replace(repr(v), _r(v))) from None


def _type(v: Any) -> Any:
    if v is False:  # YAML 1.1 reads a bare ``off`` as false
        return "off"
    try:
        return fault_type(v)
    except ValueError as exc:
        raise _Problem(f"{exc}".replace(repr(v), _r(v))) from None


def _raise(exc: Exception) -> Any:
    raise exc


SimTime = Annotated[float, Field(ge=0), BeforeValidator(_sim_time)]
OptPositive = Annotated[Union[Annotated[float, Field(gt=0)], None], BeforeValidator(_positive)]
CaseName = Annotated[Union[str, None], BeforeValidator(_case_name)]
Table = Annotated[Union[dict[str, Any], None], BeforeValidator(_table)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SensorFault(_Model):
    """A device failure (C1): ``unit`` and ``type`` as MAVLink's FAILURE_UNIT/FAILURE_TYPE."""

    unit: Annotated[Literal["gyro", "accel", "baro", "airspeed", "nav"], BeforeValidator(_unit)]
    type: Annotated[Literal["ok", "off", "stuck", "garbage", "wrong", "slow", "delayed", "intermittent"],
                    BeforeValidator(_type)]
    params: Annotated[Union[dict[str, float], None], BeforeValidator(_numbers)] = None


class Fault(_Model):
    """One timed fault: exactly one of ``link`` ([link] field changes), ``sensor_fault`` or
    ``restart: flight_sw``, taking effect at ``at`` (plant sim seconds)."""

    name: Annotated[Union[str, None], BeforeValidator(_non_empty_str)] = None
    at: SimTime
    link: Annotated[Union[dict[str, Any], None], BeforeValidator(
        lambda v: v if v is None or (isinstance(v, Mapping) and v) else _raise(
            _Problem(f"must be a non-empty mapping of [link] fields, got {_r(v)}")))] = None
    sensor_fault: Union[SensorFault, None] = None
    restart: Annotated[Union[Literal["flight_sw"], None], BeforeValidator(_one_of("flight_sw"))] = None
    signal: Annotated[Union[Literal["KILL", "TERM"], None], BeforeValidator(_one_of("KILL", "TERM"))] = None

    @property
    def kind(self) -> str:
        return next(k for k in FAULT_KINDS if getattr(self, k) is not None)


class Limits(_Model):
    """Survival limits, judged on the plant's truth."""

    min_altitude_m: Annotated[float, BeforeValidator(lambda v: v if _is_number(v) else _raise(
        _Problem(f"must be a finite number, got {_r(v)}")))] = DEFAULT_MIN_ALTITUDE_M
    max_load_factor: Annotated[float, Field(gt=0), BeforeValidator(_positive)] = DEFAULT_MAX_LOAD_FACTOR
    max_bank_deg: Annotated[float, Field(gt=0, le=180), BeforeValidator(
        lambda v: v if _is_number(v) and 0 < v <= 180 else _raise(
            _Problem(f"must be within (0, 180] deg, got {_r(v)}")))] = DEFAULT_MAX_BANK_DEG


class CaseFields(_Model):
    """What a case (or a generator's template, or ``defaults``) may say."""

    name: CaseName = None
    description: Annotated[Union[str, None], BeforeValidator(_text)] = None
    scenario: Annotated[Union[str, None], BeforeValidator(_non_empty_str)] = None
    seed: Annotated[Union[int, None], BeforeValidator(_seed)] = None
    duration_s: OptPositive = None
    link: Table = None
    airframe_scale: Annotated[Union[dict[str, float], None], BeforeValidator(_numbers)] = None
    wind: Table = None
    sensors: Table = None
    initial: Table = None
    fsw_params: Annotated[Union[dict[str, float], None], BeforeValidator(_numbers)] = None
    faults: Annotated[Union[list[Fault], None], BeforeValidator(
        lambda v: v if v is None or isinstance(v, list) else _raise(_Problem(f"must be a list, got {_r(v)}")))] = None
    steps: Annotated[Union[list[Any], None], BeforeValidator(
        lambda v: v if v is None or isinstance(v, list) else _raise(_Problem(f"must be a list, got {_r(v)}")))] = None
    expect: Annotated[Union[Literal["pass", "fail"], None], BeforeValidator(_one_of("pass", "fail"))] = None
    limits: Union[Limits, None] = None
    #: every injected device failure (other than ``ok``) must be reported by its EST_* event
    require_detection: Annotated[Union[bool, None], BeforeValidator(
        lambda v: v if v is None or isinstance(v, bool) else _raise(_Problem(f"must be true or false, got {_r(v)}")))] \
        = None
    wall_guard_s: OptPositive = None
    #: the station's turnaround under ground sync (protocols.ground_sync), sim seconds; false: off
    ground_sync_s: Annotated[Union[Annotated[float, Field(gt=0)], Literal[False], None], BeforeValidator(
        lambda v: v if v is None or v is False else _positive(v))] = None


class Distribution(_Model):
    """One Monte Carlo distribution: exactly one of the four."""

    uniform: Union[tuple[float, float], None] = None
    normal: Union[tuple[float, float], None] = None  # mean, standard deviation
    integers: Union[tuple[int, int], None] = None    # inclusive bounds
    choice: Union[list[Any], None] = Field(default=None, min_length=1)
    clip: Union[tuple[float, float], None] = None     # for normal: bounds the draw

    def draw(self, rng: Any) -> Any:
        if self.uniform is not None:
            return float(rng.uniform(*self.uniform))
        if self.normal is not None:
            x = float(rng.normal(*self.normal))
            return min(max(x, self.clip[0]), self.clip[1]) if self.clip is not None else x
        if self.integers is not None:
            return int(rng.integers(self.integers[0], self.integers[1] + 1))
        assert self.choice is not None
        return copy.deepcopy(self.choice[int(rng.integers(0, len(self.choice)))])


class Axis(_Model):
    """One axis: the case field it sets, its values, and optional labels for the case names."""

    field: Annotated[str, BeforeValidator(_non_empty_str)]
    values: Annotated[list[Any], Field(min_length=1)]
    labels: Union[list[Union[str, int, float]], None] = None


class Product(_Model):
    """Cases from the cartesian product of axes (the first axis varies slowest)."""

    name: Annotated[Union[str, None], BeforeValidator(_non_empty_str)] = None  # a str.format template
    axes: Annotated[dict[str, Axis], Field(min_length=1)]
    case: Union[dict[str, Any], None] = None


class MonteCarlo(_Model):
    """``draws`` cases, each field of ``vary`` drawn from its distribution (campaign seed)."""

    name: Annotated[Union[str, None], BeforeValidator(_non_empty_str)] = None  # template with {i}
    draws: Annotated[int, Field(ge=1, le=100_000)]
    vary: Annotated[dict[str, Distribution], Field(min_length=1)]
    case: Union[dict[str, Any], None] = None


class MatrixFile(_Model):
    name: CaseName = None
    description: Annotated[Union[str, None], BeforeValidator(_text)] = None
    seed: Annotated[Union[int, None], BeforeValidator(_seed)] = 0
    defaults: Union[dict[str, Any], None] = None
    cases: Annotated[list[Any], Field(min_length=1), BeforeValidator(
        lambda v: v if isinstance(v, list) and v else _raise(_Problem("must be a non-empty list")))]


@dataclass(frozen=True)
class CaseSpec:
    """One expanded case: everything a run needs, as plain data (picklable, JSON-able)."""

    index: int                     # 1-based position in the expanded list
    name: str
    scenario: str                  # name or absolute path
    steps: list                    # raw sequence steps (validated)
    faults: list                   # Fault.model_dump() dicts, ordered by ``at``
    expect: str = "pass"
    seed: int | None = None
    duration_s: float | None = None
    overrides: dict = field(default_factory=dict)   # table -> mapping, deep-merged into the scenario
    fsw_params: dict = field(default_factory=dict)
    limits: dict = field(default_factory=dict)
    #: wall seconds per wait, or None: then only the station's stalled-clock guard (a dead stack) applies
    wall_guard_s: float | None = None
    #: ground sync's turnaround (s), or None: off (the ground on the wall timing of its threads)
    ground_sync_s: float | None = DEFAULT_GROUND_SYNC_S
    require_detection: bool = True
    description: str | None = None
    drawn: dict = field(default_factory=dict)       # generator values: axis or Monte Carlo field -> value

    def as_dict(self) -> dict:
        return {k: copy.deepcopy(getattr(self, k)) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CaseSpec:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


def _merge(base: Any, top: Any) -> Any:
    """``top`` over ``base``; mappings merge key by key, anything else replaces."""
    if isinstance(base, Mapping) and isinstance(top, Mapping):
        out = dict(base)
        for k, v in top.items():
            out[k] = _merge(base.get(k), v) if k in base else copy.deepcopy(v)
        return out
    return copy.deepcopy(top)


def _set_path(doc: dict, path: str, value: Any) -> None:
    parts = path.split(".")
    if parts[0] in _SETTABLE_TOP and len(parts) == 1:
        doc[parts[0]] = value
        return
    if parts[0] not in (*SCENARIO_TABLES, "fsw_params") or len(parts) < 2 or not all(parts):
        raise _Problem(f"must be one of {', '.join(_SETTABLE_TOP)} or a dotted field of "
                       f"{', '.join((*SCENARIO_TABLES, 'fsw_params'))} (e.g. link.light_time_s), got {_r(path)}")
    node = doc
    for p in parts[:-1]:
        nxt = node.get(p)
        if not isinstance(nxt, dict):
            nxt = {} if nxt is None else _raise(_Problem(f"{p} is not a table", path))
            node[p] = nxt
        node = nxt
    node[parts[-1]] = value


def _label(value: Any) -> str:
    if isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, (int, str, bool)):
        text = str(value)
    else:
        text = re.sub(r"[^A-Za-z0-9_.=+-]", "", repr(value))
    return re.sub(r"[^A-Za-z0-9_.=+-]", "_", text)


class Matrix:
    """A validated matrix file; :meth:`expand` gives the cases."""

    def __init__(self, doc: Any, source: str = "<matrix>") -> None:
        self.source = source
        self.where = Path(source).name if source != "<matrix>" else source
        self.base_dir = Path(source).resolve().parent if source != "<matrix>" else Path.cwd()
        if isinstance(doc, list):
            doc = {"cases": doc}
        if not isinstance(doc, Mapping):
            raise MatrixError(f"{self.where}: must be a mapping with 'cases' (or a list of cases), got {_r(doc)}")
        # top-level ``x-...`` keys hold YAML anchors for the cases to refer to (``<<: *steps``)
        doc = {k: v for k, v in doc.items() if not (isinstance(k, str) and k.startswith("x-"))}
        try:
            head = MatrixFile.model_validate(dict(doc))
        except ValidationError as exc:
            path, problem = _first_problem(exc, None, sorted(MatrixFile.model_fields))
            if problem.startswith("unknown field for a sequence file"):
                problem = f"unknown (allowed: {', '.join(sorted(MatrixFile.model_fields))})"
            raise MatrixError(f"{self.where}: field '{path}': {problem}") from None
        self.name = head.name or (Path(source).stem if source != "<matrix>" else "matrix")
        self.description = head.description
        self.seed = head.seed or 0
        self.defaults = self._fields(head.defaults or {}, "defaults")
        self.entries = head.cases

    # -- validation helpers ----------------------------------------------------------------

    def _fields(self, raw: Any, what: str) -> dict:
        """``raw`` validated as case fields; returns the raw mapping (for merging)."""
        if not isinstance(raw, Mapping):
            raise MatrixError(f"{self.where}: {what}: must be a mapping of case fields, got {_r(raw)}")
        try:
            CaseFields.model_validate(dict(raw))
        except ValidationError as exc:
            raise self._error(exc, what) from None
        return dict(raw)

    def _error(self, exc: ValidationError, what: str) -> MatrixError:
        path, problem = _first_problem(exc, None, [])
        if problem.startswith("unknown field"):
            model = _model_at(exc)
            problem = f"unknown field (allowed: {', '.join(sorted(model.model_fields))})"
        return MatrixError(f"{self.where}: {what}: field '{path}': {problem}")

    # -- expansion ---------------------------------------------------------------------------

    def expand(self, seed: int | None = None) -> list[CaseSpec]:
        """The flat, ordered case list; Monte Carlo draws come from ``seed`` (default: the file's)."""
        import numpy as np

        campaign_seed = self.seed if seed is None else seed
        raw_cases: list[tuple[str, dict, dict]] = []  # (where, case mapping, drawn values)
        for n, entry in enumerate(self.entries, start=1):
            if not isinstance(entry, Mapping):
                raise MatrixError(f"{self.where}: case {n}: must be a mapping (a case, product: or monte_carlo:), "
                                  f"got {_r(entry)}")
            if "product" in entry or "monte_carlo" in entry:
                kind = "product" if "product" in entry else "monte_carlo"
                extra = [k for k in entry if k != kind]
                if extra:
                    raise MatrixError(f"{self.where}: case {n} ({kind}): field '{extra[0]}': unknown beside "
                                      f"{kind} (put it in {kind}.case)")
                model = Product if kind == "product" else MonteCarlo
                try:
                    gen: Any = model.model_validate(entry[kind])
                except ValidationError as exc:
                    raise self._error(exc, f"case {n} ({kind})") from None
                base = self._fields(gen.case or {}, f"case {n} ({kind}): field 'case'")
                where = f"case {n} ({kind})"
                if kind == "product":
                    raw_cases += self._product(gen, base, where)
                else:
                    rng = np.random.default_rng([campaign_seed, n])
                    raw_cases += self._monte_carlo(gen, base, where, rng)
            else:
                name = entry.get("name") if isinstance(entry.get("name"), str) else "?"
                raw_cases.append((f"case {n} ({name})", self._fields(entry, f"case {n} ({name})"), {}))
        specs: list[CaseSpec] = []
        seen: dict[str, str] = {}
        for where, raw, drawn in raw_cases:
            spec = self._spec(len(specs) + 1, where, _merge(self.defaults, raw), drawn)
            if spec.name in seen:
                raise MatrixError(f"{self.where}: {where}: field 'name': '{spec.name}' is already the name of "
                                  f"{seen[spec.name]}")
            seen[spec.name] = where
            specs.append(spec)
        return specs

    def _product(self, gen: Product, base: dict, where: str) -> list[tuple[str, dict, dict]]:
        labels = list(gen.axes)
        for label, axis in gen.axes.items():
            if axis.labels is not None and len(axis.labels) != len(axis.values):
                raise MatrixError(f"{self.where}: {where}: field 'axes.{label}.labels': must have one label per "
                                  f"value ({len(axis.values)}), got {len(axis.labels)}")
        out = []
        prefix = base.get("name") or "case"
        named = [list(zip(gen.axes[k].values, gen.axes[k].labels or gen.axes[k].values)) for k in labels]
        for combo in itertools.product(*named):
            values = [v for v, _ in combo]
            doc = copy.deepcopy(base)
            drawn = {}
            for label, value in zip(labels, values):
                try:
                    _set_path(doc, gen.axes[label].field, copy.deepcopy(value))
                except _Problem as p:
                    raise MatrixError(f"{self.where}: {where}: field 'axes.{label}.field': {p.problem}") from None
                drawn[gen.axes[label].field] = value
            fmt = {label: _label(shown) for label, (_, shown) in zip(labels, combo)}
            if gen.name:
                try:
                    doc["name"] = gen.name.format(**fmt)
                except (KeyError, IndexError, ValueError) as exc:
                    raise MatrixError(f"{self.where}: {where}: field 'name': template {gen.name!r} names "
                                      f"{exc} (axes: {', '.join(labels)})") from None
            else:
                doc["name"] = prefix + "-" + "-".join(f"{k}{fmt[k]}" for k in labels)
            out.append((f"{where} {doc['name']}", self._fields(doc, f"{where} {doc['name']}"), drawn))
        return out

    def _monte_carlo(self, gen: MonteCarlo, base: dict, where: str, rng: Any) -> list[tuple[str, dict, dict]]:
        for path, dist in gen.vary.items():
            given = [k for k in ("uniform", "normal", "integers", "choice") if getattr(dist, k) is not None]
            if len(given) != 1:
                raise MatrixError(f"{self.where}: {where}: field 'vary.{path}': give exactly one of uniform, "
                                  f"normal, integers, choice (got {', '.join(given) or 'none'})")
            for k in ("uniform", "integers"):
                b = getattr(dist, k)
                if b is not None and not b[0] <= b[1]:
                    raise MatrixError(f"{self.where}: {where}: field 'vary.{path}.{k}': must be [low, high] "
                                      f"with low <= high, got {list(b)}")
            if dist.normal is not None and not dist.normal[1] >= 0:
                raise MatrixError(f"{self.where}: {where}: field 'vary.{path}.normal': the standard deviation "
                                  f"must be >= 0, got {dist.normal[1]}")
        prefix = base.get("name") or "mc"
        out = []
        width = len(str(gen.draws - 1))
        for i in range(gen.draws):
            doc = copy.deepcopy(base)
            drawn: dict[str, Any] = {}
            for path, dist in gen.vary.items():  # declared order: the draws are reproducible
                value = dist.draw(rng)
                try:
                    _set_path(doc, path, value)
                except _Problem as p:
                    raise MatrixError(f"{self.where}: {where}: field 'vary.{path}': {p.problem}") from None
                drawn[path] = value
            if "seed" not in gen.vary:  # each draw its own plant seed (noise, gusts), from the same stream
                doc["seed"] = drawn["seed"] = int(rng.integers(0, 2**31))
            doc["name"] = gen.name.format(i=i) if gen.name else f"{prefix}-{i:0{width}d}"
            out.append((f"{where} {doc['name']}", self._fields(doc, f"{where} {doc['name']}"), drawn))
        return out

    def _spec(self, index: int, where: str, raw: dict, drawn: dict) -> CaseSpec:
        try:
            c = CaseFields.model_validate(raw)
        except ValidationError as exc:
            raise self._error(exc, where) from None
        if c.name is None:
            raise MatrixError(f"{self.where}: {where}: field 'name': is required")
        if c.scenario is None:
            raise MatrixError(f"{self.where}: {where}: field 'scenario': is required (here or in defaults)")
        if not c.steps:
            raise MatrixError(f"{self.where}: {where}: field 'steps': is required: a non-empty list of "
                              "sequence steps (the checks that decide the case)")
        try:
            Sequence(steps=list(c.steps), name=c.name, source=str(self.base_dir / self.where))
        except SequenceError as exc:
            text = str(exc)
            head = f"{self.where}: "
            raise MatrixError(f"{self.where}: {where}: {text[len(head):] if text.startswith(head) else text}") \
                from None
        scenario = c.scenario
        if "/" in scenario or scenario.endswith(".toml"):
            p = Path(scenario)
            scenario = str(p if p.is_absolute() else (self.base_dir / p).resolve())
        faults = sorted((f.model_dump(exclude_none=True) for f in (c.faults or [])), key=lambda f: f["at"])
        for i, f in enumerate(c.faults or []):
            kinds = [k for k in FAULT_KINDS if getattr(f, k) is not None]
            if len(kinds) != 1:
                what = "no fault kind" if not kinds else f"several fault kinds {kinds}"
                raise MatrixError(f"{self.where}: {where}: field 'faults[{i}]': {what}: give exactly one of "
                                  f"{', '.join(FAULT_KINDS)}")
            if f.signal is not None and f.restart is None:
                raise MatrixError(f"{self.where}: {where}: field 'faults[{i}].signal': only for restart")
            if c.duration_s is not None and f.at >= c.duration_s:
                raise MatrixError(f"{self.where}: {where}: field 'faults[{i}].at': {f.at:g} s is not before "
                                  f"the end of the case ({c.duration_s:g} s)")
        overrides = {t: getattr(c, t) for t in SCENARIO_TABLES if getattr(c, t)}
        return CaseSpec(index=index, name=c.name, scenario=scenario, steps=list(c.steps), faults=faults,
                        expect=c.expect or "pass", seed=c.seed, duration_s=c.duration_s, overrides=overrides,
                        fsw_params=dict(c.fsw_params or {}), limits=(c.limits or Limits()).model_dump(),
                        wall_guard_s=c.wall_guard_s, description=c.description,
                        ground_sync_s=(DEFAULT_GROUND_SYNC_S if c.ground_sync_s is None
                                       else None if c.ground_sync_s is False else c.ground_sync_s),
                        require_detection=True if c.require_detection is None else c.require_detection,
                        drawn=drawn)


def _model_at(exc: ValidationError) -> type[BaseModel]:
    """The model whose unknown field the first extra_forbidden error names."""
    e = next((e for e in exc.errors() if e["type"] == "extra_forbidden"), exc.errors()[0])
    loc = [p for p in e["loc"][:-1] if not isinstance(p, int)]
    models: dict[str, type[BaseModel]] = {"faults": Fault, "sensor_fault": SensorFault, "limits": Limits,
                                          "axes": Axis, "vary": Distribution}
    tops: dict[str, type[BaseModel]] = {"Product": Product, "MonteCarlo": MonteCarlo, "MatrixFile": MatrixFile}
    model = tops.get(exc.title, CaseFields)
    for part in loc:
        if part in models:
            model = models[part]
    return model


def load_matrix(path: str | Path) -> Matrix:
    """Load and validate a matrix file (cases are checked as they are expanded)."""
    path = Path(path)
    return Matrix(load_yaml_file(path, MatrixError), str(path))


def json_schema() -> dict:
    """JSON Schema (draft 2020-12) of a matrix file; ``steps`` are sequence steps (``sailplane run --schema``)."""
    from gcs.sequence.schema import json_schema as sequence_schema

    seq = sequence_schema()
    case = CaseFields.model_json_schema()
    defs = {**seq.pop("$defs", {}), **case.pop("$defs", {})}
    step_items = seq["properties"]["steps"]["items"]
    case["properties"]["steps"] = {"anyOf": [{"type": "array", "items": step_items, "minItems": 1},
                                             {"type": "null"}]}
    defs["Case"] = case
    for m in (Product, MonteCarlo):
        s = m.model_json_schema()
        defs.update(s.pop("$defs", {}))
        s["properties"]["case"] = {"$ref": "#/$defs/Case"}
        defs[m.__name__] = s
    entry = {"anyOf": [{"$ref": "#/$defs/Case"},
                       {"type": "object", "additionalProperties": False, "required": ["product"],
                        "properties": {"product": {"$ref": "#/$defs/Product"}}},
                       {"type": "object", "additionalProperties": False, "required": ["monte_carlo"],
                        "properties": {"monte_carlo": {"$ref": "#/$defs/MonteCarlo"}}}]}
    top = MatrixFile.model_json_schema()
    top["properties"]["cases"] = {"type": "array", "minItems": 1, "items": entry}
    top["properties"]["defaults"] = {"$ref": "#/$defs/Case"}
    top["$defs"] = defs
    top["title"] = "sailplane fault matrix"
    top["description"] = "A fault campaign for `sailplane faults` (gcs.faults)."
    return top

