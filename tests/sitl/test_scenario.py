"""Scenario and airframe files: the shipped ones load; bad ones name file, field and problem."""

import math
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.airframe import load_airframe
from sitl.config import ConfigError
from sitl.scenario import SCENARIO_DIR, load_scenario

AIRFRAME = SCENARIO_DIR.parent / "airframes" / "mars_sailplane.toml"


@pytest.mark.parametrize("path", sorted(SCENARIO_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_loads(path):
    sc = load_scenario(path)
    assert sc.duration_s > 0 and sc.hil.rate_hz > 0


def test_scenarios_are_selectable_by_name():
    assert load_scenario("deploy").source == str(SCENARIO_DIR / "deploy.toml")


def test_deploy_scenario_is_the_papers_release():
    sc = load_scenario("deploy")
    assert sc.initial.airspeed_m_s == 100.0 and sc.initial.altitude_m == 1800.0
    assert not sc.initial.deployed


def test_paper_constants_scenario_exists():
    sc = load_scenario("paper_shear")
    assert sc.atmosphere.model == "constant" and sc.atmosphere.density_kg_m3 == 0.0137
    assert sc.planet.g_m_s2 == 3.72
    assert sc.wind.profile == "linear" and sc.wind.gradient_per_s == 0.023


def test_airframe_carries_the_papers_numbers():
    af = load_airframe(AIRFRAME)
    assert (af.mass_kg, af.wing_area_m2, af.span_m, af.chord_m, af.aspect_ratio) == (5.5, 2.07, 5.7, 0.36, 16.0)
    assert (af.cl_max, af.cl_min, af.cd_min, af.load_limit) == (1.2, -1.2, 0.015, 2.0)
    assert af.k_induced == pytest.approx(1 / (math.pi * 16))


def _write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    (tmp_path / "airframe.toml").write_text(AIRFRAME.read_text())
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = """
name = "t"
duration_s = 10.0
airframe = "airframe.toml"
[initial]
altitude_m = 1000.0
airspeed_m_s = 50.0
"""


@pytest.mark.parametrize("edit, field, problem", [
    (BASE.replace("duration_s = 10.0", "duration_s = -1.0"), "duration_s", "must be > 0"),
    (BASE.replace('airframe = "airframe.toml"', 'airframe = "nope.toml"'), "airframe", "no such airframe"),
    (BASE + "[wind]\nprofile = \"hurricane\"\n", "wind.profile", "must be one of"),
    (BASE + "[atmosphere]\nmodel = \"constant\"\ndensity_kg_m3 = \"thin\"\n", "atmosphere.density_kg_m3", "must be a number"),
    (BASE.replace("airspeed_m_s = 50.0", "airspeed_ms = 50.0"), "initial.airspeed_m_s", "is required"),
    (BASE + "[initial.extra]\n", "initial.extra", "unknown field"),
    (BASE + "[hil]\nrate_hz = 300.0\n", "hil.rate_hz", "divide"),
    (BASE + "[sensors.imu]\ngrade = \"military\"\n", "sensors.imu.grade", "must be one of"),
    ("duration_s = [", "", "not valid TOML"),
])
def test_bad_scenario_names_file_field_and_problem(tmp_path, edit, field, problem):
    path = _write(tmp_path, edit)
    with pytest.raises(ConfigError, match=problem) as err:
        load_scenario(path)
    assert err.value.source == str(path)
    assert err.value.field == field


def test_bad_airframe_field_is_named(tmp_path):
    text = AIRFRAME.read_text().replace("cm_alpha_per_rad = -0.69", "cm_alpha_per_rad = 0.2")
    path = _write(tmp_path, BASE)
    (tmp_path / "airframe.toml").write_text(text)
    with pytest.raises(ConfigError, match="longitudinal.cm_alpha_per_rad") as err:
        load_scenario(path)
    assert err.value.source.endswith("airframe.toml")


def test_missing_scenario_file_is_a_clear_error():
    with pytest.raises(ConfigError, match="file not found"):
        load_scenario("no_such_scenario")


def test_plant_cli_reports_a_bad_scenario_and_exits_2(tmp_path):
    path = _write(tmp_path, BASE.replace("altitude_m = 1000.0", "altitude_m = -3.0"))
    run = subprocess.run([sys.executable, "-m", "sitl", "run", "--scenario", str(path), "--no-zenoh"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert f"{path}: initial.altitude_m: must be > 0" in run.stderr


def test_airframe_scale_perturbs_the_plant_airframe():
    nominal = load_scenario("deploy").airframe
    off = load_scenario("robust_off20").airframe
    assert off.mass_kg == pytest.approx(1.2 * nominal.mass_kg)
    assert off.cl_alpha_per_rad == pytest.approx(0.8 * nominal.cl_alpha_per_rad)
    assert off.inertia_kg_m2 == pytest.approx(tuple(1.2 * i for i in nominal.inertia_kg_m2))
    assert off.span_m == nominal.span_m


@pytest.mark.parametrize("text, problem", [
    ("[airframe_scale]\nspan = 1.1\n", "not a scalable airframe field"),
    ("[airframe_scale]\nmass_kg = 3.0\n", "must be <= 2"),
])
def test_bad_airframe_scale_is_refused(tmp_path, text, problem):
    path = _write(tmp_path, BASE + text)
    with pytest.raises(ConfigError, match=problem):
        load_scenario(path)
