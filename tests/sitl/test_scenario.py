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
    (BASE + "[hil]\nground_sync = 1\n", "hil.ground_sync", "must be true or false"),
    (BASE + "[hil]\nground_sync = true\nclock_rate_hz = 0.0\n", "hil.ground_sync", "needs sim/clock"),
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


def test_missing_scenario_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_scenario(tmp_path / "no_such_scenario.toml")


def test_an_unknown_scenario_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="no shipped scenario .*deploy, .*glide") as err:
        load_scenario("no_such_scenario")
    assert err.value.source == "no_such_scenario"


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


# Files that validated on main and then crashed the plant with a traceback. Each is now a
# one-line load error naming file and field, exit 2. The plant runs 3 real-time steps (no
# HIL client needed), which is where the old code died encoding HIL_GPS/HIL_SENSOR.
def _airframe_with(old: str, new: str) -> str:
    text = AIRFRAME.read_text()
    assert old in text
    return text.replace(old, new)


CRASHING_FILES = {
    # name: (scenario text, airframe text or None, file that is named, field, problem)
    "origin_lon_300": (BASE + "[planet]\norigin_lon_deg = 300\n", None, "s", "planet.origin_lon_deg",
                       "must be <= 180"),
    "latitude_beyond_int32": (BASE + "position_ne_m = [1e9, 0.0]\n", None, "s",
                              "initial.position_ne_m", "within"),
    "planet_radius_1e-300": (BASE + "[planet]\nradius_m = 1e-300\n", None, "s", "planet.radius_m",
                             "must be >= 100000"),
    "duration_1e308": (BASE.replace("duration_s = 10.0", "duration_s = 1e308"), None, "s", "duration_s",
                       "must be <= 1e+07"),
    "altitude_beyond_int32_mm": (BASE.replace("altitude_m = 1000.0", "altitude_m = 1e12"), None, "s",
                                 "initial.altitude_m", "must be <= 50000"),
    "rate_beyond_float32": (BASE + "rates_deg_s = [1e300, 0.0, 0.0]\n", None, "s", "initial.rates_deg_s",
                            "within"),
    "constant_density_1e-300": (BASE + '[atmosphere]\nmodel = "constant"\ndensity_kg_m3 = 1e-300\n', None,
                                "s", "atmosphere.density_kg_m3", "must be >= 0.001"),
    "inertia_1e-9": (BASE, _airframe_with("inertia_kg_m2 = [2.75, 1.35, 4.03]", "inertia_kg_m2 = [1e-9, 1e-9, 1e-9]"),
                     "airframe", "mass.inertia_kg_m2", "each moment must be within"),
    "cd_min_1e30": (BASE, _airframe_with("cd_min = 0.015", "cd_min = 1e30"), "airframe", "polar.cd_min",
                    "must be <= 2"),
    "mass_1e-30": (BASE, _airframe_with("mass_kg = 5.5", "mass_kg = 1e-30"), "airframe", "mass.mass_kg",
                   "must be >= 0.1"),
    "wing_area_1e-300": (BASE, _airframe_with("wing_area_m2 = 2.07", "wing_area_m2 = 1e-300"), "airframe",
                         "geometry.wing_area_m2", "must be >= 0.01"),
    "integer_of_5000_digits": ("seed = " + "9" * 5000 + "\n" + BASE, None, "s", "",
                               "not valid TOML"),
}


@pytest.fixture
def plant_main():
    """``python -m sitl``'s main, in this process (it installs a SIGTERM handler: restored)."""
    import signal

    from sitl.__main__ import main

    saved = signal.getsignal(signal.SIGTERM)
    yield main
    signal.signal(signal.SIGTERM, saved)


def _run_plant(main, capsys, scenario) -> tuple[int, list[str], list[str]]:
    rc = main(["run", "--scenario", str(scenario), "--no-zenoh", "--hil", "tcp:127.0.0.1:0",
               "--realtime", "--steps", "3"])
    out, err = capsys.readouterr()
    return rc, out.splitlines(), err.splitlines()


@pytest.mark.parametrize("case", sorted(CRASHING_FILES))
def test_a_file_that_crashed_the_plant_is_a_one_line_load_error(tmp_path, capsys, plant_main, case):
    scenario, airframe, named, field, problem = CRASHING_FILES[case]
    path = _write(tmp_path, scenario)
    if airframe is not None:
        (tmp_path / "airframe.toml").write_text(airframe)
    rc, out, err = _run_plant(plant_main, capsys, path)
    source = path if named == "s" else (tmp_path / "airframe.toml")
    prefix = f"sitl: error: {source}: " + (f"{field}: " if field else "")
    assert (rc, out, len(err)) == (2, [], 1), (rc, out, err)
    assert err[0].startswith(prefix) and problem in err[0], err


@pytest.mark.parametrize("case", ["not_utf8_scenario", "not_utf8_airframe", "directory", "missing"])
def test_an_unreadable_file_is_a_one_line_load_error(tmp_path, capsys, plant_main, case):
    path = _write(tmp_path, BASE)
    if case == "not_utf8_scenario":
        path.write_bytes(b'name = "\xff\xfe caf\xe9"\n' + BASE.encode())
        expected = f"{path}: not UTF-8 text: byte 0xff at offset 8"
    elif case == "not_utf8_airframe":
        (tmp_path / "airframe.toml").write_bytes(b"# caf\xe9\n" + AIRFRAME.read_bytes())
        expected = f"{tmp_path / 'airframe.toml'}: not UTF-8 text: byte 0xe9 at offset 5"
    elif case == "directory":
        path = tmp_path
        expected = f"{tmp_path}: is a directory, not a file"
    else:
        path = tmp_path / "gone.toml"
        expected = f"{path}: file not found"
    rc, out, err = _run_plant(plant_main, capsys, path)
    assert (rc, out, err) == (2, [], [f"sitl: error: {expected}"])


def test_scaling_an_airframe_out_of_its_bounds_is_refused(tmp_path):
    light = _airframe_with("mass_kg = 5.5", "mass_kg = 0.15")
    path = _write(tmp_path, BASE + "[airframe_scale]\nmass_kg = 0.5\n")
    (tmp_path / "airframe.toml").write_text(light)
    with pytest.raises(ConfigError, match="scaled airframe: mass_kg = 0.075 outside") as err:
        load_scenario(path)
    assert err.value.field == "airframe_scale.mass_kg"


def test_the_finished_event_is_strict_json_when_no_step_ran(capsys, plant_main):
    import json

    def refuse(constant):
        raise AssertionError(f"not JSON: {constant}")

    rc = plant_main(["run", "--scenario", "glide", "--no-zenoh", "--hil", "tcp:127.0.0.1:0",
                     "--realtime", "--steps", "0"])
    out = capsys.readouterr().out.splitlines()
    events = [json.loads(line, parse_constant=refuse) for line in out]
    assert rc == 0 and [e["event"] for e in events] == ["listening", "finished"]
    assert events[1]["real_time_factor"] is None and events[1]["stats"]["steps"] == 0


@pytest.mark.parametrize("change, ended", [
    ({"inertia_kg_m2": (1e-9, 1e-9, 1e-9)}, "left the model envelope"),
    ({"inertia_kg_m2": (1e-4, 1e-4, 1e-4)}, "left the model envelope"),
    ({"cd_min": 1e30}, "numerical failure"),
])
def test_a_diverging_plant_ends_its_flight_before_a_frame_overflows(change, ended):
    """An airframe built in code (no file bounds) that diverges ends the flight, named; every
    frame up to then encodes."""
    import dataclasses

    from protocols.mavlink import new_mav
    from sitl.hil import encode_sensor_frame, encode_truth_frame
    from sitl.plant import Plant

    sc = load_scenario("glide")
    plant = Plant(sc.with_airframe(dataclasses.replace(sc.airframe, **change)))
    mav = new_mav(1, 51)
    for _ in range(100):
        encode_sensor_frame(mav, plant, plant.sample_sensors())
        encode_truth_frame(mav, plant, plant.truth())
        plant.step()
        if plant.ended:
            break
    assert plant.ended and plant.ended.startswith(ended), plant.ended


def test_latitude_and_longitude_stay_in_their_ranges_far_from_the_origin():
    import dataclasses

    from sitl.plant import Plant

    sc = load_scenario("glide")
    plant = Plant(dataclasses.replace(sc, planet=dataclasses.replace(
        sc.planet, origin_lat_rad=math.radians(89.0), origin_lon_rad=math.radians(179.0))))
    lat, lon = plant.lat_lon_rad(2.0e5, 5.0e4)  # 200 km north, 50 km east: past the pole, 48 deg east
    assert lat == pytest.approx(math.pi / 2)
    assert -math.pi <= lon < math.pi and math.degrees(lon) == pytest.approx(179.0 + 48.4 - 360.0, abs=0.1)
