"""Generated scenario and airframe files: each loads, or is refused with a one-line error.

Hypothesis mutates the shipped scenarios and the shipped airframe (extreme floats, huge
integers, wrong types, missing and unknown fields and tables, junk bytes). A document
either loads or raises :class:`ConfigError` whose message is one line starting with the
file's name; no other exception. A document that loads is then flown: the plant is built
and stepped, every step's HIL_SENSOR/HIL_GPS and HIL_STATE_QUATERNION frames are encoded,
the link emulator (if the scenario has one) carries a frame, and the plant's ``finished``
summary is strict JSON. Examples: 4 x 100 (see ``_SETTINGS``).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import strict_json
from protocols.data import example_dir, example_names
from protocols.mavlink import new_mav
from sitl.config import ConfigError
from sitl.hil import encode_sensor_frame, encode_truth_frame
from sitl.link_emulator import LinkEmulator
from sitl.plant import Plant
from sitl.scenario import load_scenario

_SETTINGS = settings(max_examples=100, deadline=None, derandomize=True,
                     suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
_STEPS = 8  # a 250 Hz plant: 32 ms of flight, enough for a diverging airframe to diverge

SCENARIOS = {name: tomllib.loads((example_dir("scenarios") / f"{name}.toml").read_text())
             for name in example_names("scenarios")}
AIRFRAME = tomllib.loads((example_dir("airframes") / "mars_sailplane.toml").read_text())


# -- a TOML writer (the documents are generated as data) ------------------------------------
def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON's escapes are TOML's; a lone surrogate is a TOML error
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(doc: dict) -> str:
    """Scalars and arrays first, then one ``[table]`` per sub-table (inline below that)."""
    lines = [f"{json.dumps(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for key, table in doc.items():
        if isinstance(table, dict):
            lines.append(f"[{json.dumps(key)}]")
            lines += [f"{json.dumps(k)} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


# -- mutations -----------------------------------------------------------------------------
def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path in a nested document (tables and their fields)."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    return out


def _numeric_paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Key paths of the numbers (and lists of numbers) in a nested document."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            if isinstance(v, (int, float, list)) and not isinstance(v, bool):
                out.append(prefix + (k,))
            out += _numeric_paths(v, prefix + (k,))
    return out


#: magnitudes that sit on or beyond some encoder's or formula's edge: float32 (3.4e38),
#: int32 degE7 (214.7 deg) and mm (2147 km), int16 cm/s, 1/x, exp, round(inf)
EDGES = [0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e-9, 1e-3, -1.0, 90.0, 180.0, 215.0, 300.0, 360.0,
         1e4, 2.2e6, 4.3e9, 1e12, 3.5e38, 1e300, -1e300, 1.7976931348623157e308,
         math.inf, -math.inf, math.nan]
FACTORS = [-1.0, 0.0, 1e-12, 0.01, 0.5, 0.99, 1.01, 2.0, 10.0, 100.0, 1e6, 1e12, 1e300]
extreme_floats = st.one_of(st.sampled_from(EDGES), st.floats(allow_nan=True, allow_infinity=True))
odd_values = st.one_of(
    extreme_floats,
    st.integers(),
    st.sampled_from([2**31, 2**63, -(2**63) - 1, 10**400]),
    st.booleans(),
    st.text(max_size=8),
    st.lists(st.floats(allow_nan=True), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _number_like(draw, value: Any) -> Any:
    """A new value for a number (or a list of numbers): near it, at an edge, or beyond."""
    if isinstance(value, list):
        return [_number_like(draw, v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
                for v in value]
    how = draw(st.sampled_from(["factor", "factor", "edge", "edge", "any"]))
    if how == "factor":
        return value * draw(st.sampled_from(FACTORS))
    if how == "edge":
        return draw(st.sampled_from(EDGES)) * draw(st.sampled_from([1.0, -1.0]))
    return draw(extreme_floats)


@st.composite
def mutated(draw, base: dict) -> dict:
    """``base`` with one to four changes: mostly numbers moved towards or past an edge,
    sometimes a field replaced by any value, removed, or invented."""
    doc = json.loads(json.dumps(base))  # a deep copy (the documents are JSON-able)
    for _ in range(draw(st.integers(1, 4))):
        action = draw(st.sampled_from(["number"] * 6 + ["replace", "remove", "invent"]))
        paths = _numeric_paths(doc) if action == "number" else _paths(doc)
        if not paths:
            continue
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        key, value = path[-1], parent[path[-1]]
        if action == "number":
            parent[key] = _number_like(draw, value)
        elif action == "replace":
            parent[key] = draw(odd_values)
        elif action == "remove":
            del parent[key]
        else:
            target = parent[key] if isinstance(value, dict) else parent
            target[draw(st.sampled_from(["extra", "mass_kgg", "initial", "hil", "rate"]))] = draw(odd_values)
    return doc


def junk(text: str):
    """The text's bytes with bytes flipped, cut or inserted (not UTF-8, not TOML, or both)."""
    raw = text.encode()
    return st.tuples(st.integers(0, len(raw)), st.binary(min_size=1, max_size=6),
                     st.sampled_from(["insert", "overwrite", "cut"])).map(
        lambda t: raw[:t[0]] + t[1] + raw[t[0] + (len(t[1]) if t[2] == "overwrite" else 0):]
        if t[2] != "cut" else raw[:t[0]])


# -- the property --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("generated")


def _write(folder: Path, scenario: dict | bytes, airframe: dict | bytes = AIRFRAME) -> Path:
    for name, doc in (("s.toml", scenario), ("airframe.toml", airframe)):
        data = doc if isinstance(doc, bytes) else to_toml(doc).encode("utf-8", "surrogatepass")
        (folder / name).write_bytes(data)
    return folder / "s.toml"


def _with_local_airframe(doc: dict) -> dict:
    out = dict(doc)
    if "airframe" in out:
        out["airframe"] = "airframe.toml"
    return out


def loads_or_one_line_error(path: Path) -> str:
    """'loaded' after flying the plant a few steps, or 'refused' for a one-line ConfigError."""
    try:
        scenario = load_scenario(path)
    except ConfigError as exc:
        message = str(exc)
        assert "\n" not in message and message.startswith((str(path), str(path.parent / "airframe.toml"))), message
        assert exc.problem, message
        return "refused"
    plant = Plant(scenario)
    mav = new_mav(1, 51)
    for _ in range(_STEPS):
        frame = plant.sample_sensors()
        assert encode_sensor_frame(mav, plant, frame)
        assert encode_truth_frame(mav, plant, plant.truth())
        plant.step()
        if plant.ended:
            break
    if scenario.link is not None:
        link = LinkEmulator(scenario.link, scenario.seed)
        link.down.offer(b"\xfd" + bytes(20), 0)
        for t_us in (0, 10**6, 10**9):
            link.down.deliver(t_us)
            link.up.deliver(t_us)
        strict_json.dumps(link.snapshot(10**9))
    strict_json.dumps({"final_altitude_m": -plant.state[2], "ended": plant.ended,
                       "max_load_factor": plant.max_load_factor})
    return "loaded"


@_SETTINGS
@given(data=st.data())
def test_generated_scenarios_load_or_are_refused_in_one_line(folder, data):
    base = SCENARIOS[data.draw(st.sampled_from(sorted(SCENARIOS)))]
    doc = data.draw(mutated(_with_local_airframe(base)))
    loads_or_one_line_error(_write(folder, doc))


@_SETTINGS
@given(doc=mutated(AIRFRAME))
def test_generated_airframes_load_or_are_refused_in_one_line(folder, doc):
    scenario = _with_local_airframe(SCENARIOS["glide"])
    loads_or_one_line_error(_write(folder, scenario, doc))


@_SETTINGS
@given(data=st.data())
def test_junk_bytes_in_a_scenario_or_airframe_are_refused_in_one_line(folder, data):
    scenario_text = to_toml(_with_local_airframe(SCENARIOS["deploy"]))
    if data.draw(st.booleans()):
        path = _write(folder, data.draw(junk(scenario_text)))
    else:
        path = _write(folder, scenario_text.encode(), data.draw(junk(to_toml(AIRFRAME))))
    loads_or_one_line_error(path)


@_SETTINGS
@given(doc=st.recursive(
    st.dictionaries(st.text(max_size=6), odd_values, max_size=4),
    lambda children: st.dictionaries(st.text(max_size=6), children, max_size=4), max_leaves=12))
def test_arbitrary_documents_are_refused_in_one_line(folder, doc):
    loads_or_one_line_error(_write(folder, doc))


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_the_unmutated_documents_load_and_fly(folder, name):
    """The generators start from files that load, so a mutation is what gets a file refused."""
    assert loads_or_one_line_error(_write(folder, _with_local_airframe(SCENARIOS[name]))) == "loaded"


def test_a_document_the_generators_make_is_refused_in_one_line(folder):
    doc = _with_local_airframe(SCENARIOS["glide"])
    doc["initial"] = dict(doc["initial"], altitude_m=1e300)
    assert loads_or_one_line_error(_write(folder, doc)) == "refused"
