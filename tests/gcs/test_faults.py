"""Fault matrices: validation (one-line errors naming file, case and field), expansion of
products and Monte Carlo draws (reproducible from the campaign seed), the derived scenario,
the verdict, the table and the command's exit status (with a fake case runner: no stacks)."""

from __future__ import annotations

import json
import textwrap
import tomllib
from pathlib import Path

import pytest

from gcs.faults import cli as faults_cli
from gcs.faults import executor
from gcs.faults.case import scenario_toml, sequence_steps, verdict
from gcs.faults.report import table_rows
from gcs.faults.schema import Matrix, MatrixError, json_schema, load_matrix
from protocols.data import example_names, resolve_example

STEPS = "steps: [{wait: 5}]"


def write(tmp_path: Path, text: str, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def expand(tmp_path: Path, text: str, seed: int | None = None) -> list:
    return load_matrix(write(tmp_path, text)).expand(seed)


@pytest.mark.parametrize("text, message", [
    ("cases: [{name: a, scenario: interactive, steps: [{wait: 5}], speed: 3}]",
     r"^m.yaml: case 1 \(a\): field 'speed': unknown field \(allowed: .*airframe_scale.*\)$"),
    ("cases: [{name: a, scenario: interactive, steps: [{wait: 5}], faults: [{at: -1, link: {loss_bad: 1}}]}]",
     r"^m.yaml: case 1 \(a\): field 'faults\[0\].at': must be a sim time >= 0 s, got -1$"),
    ("cases: [{name: a, scenario: interactive, steps: [{wait: 5}], faults: [{at: 3, sensor_fault: {unit: lidar, "
     "type: off}}]}]",
     r"^m.yaml: case 1 \(a\): field 'faults\[0\].sensor_fault.unit': must be one of gyro, accel, baro, airspeed, nav"),
    ("cases: [{name: a, scenario: interactive, steps: [{wait: 5}], faults: [{at: 3, sensor_fault: {unit: gyro, "
     "type: off, colour: red}}]}]",
     r"^m.yaml: case 1 \(a\): field 'faults\[0\].sensor_fault.colour': unknown field \(allowed: params, type, "
     r"unit\)$"),
    ("cases: [{name: a, scenario: interactive, steps: [{wait: 5}], faults: [{at: 3}]}]",
     r"^m.yaml: case 1 \(a\): .*field 'faults\[0\]': no fault kind: give exactly one of link, sensor_fault, restart$"),
    ("cases: [{name: a, scenario: interactive, steps: [{wait_until: {mode: GLIDE}, timeout_s: 0}]}]",
     r"^m.yaml: case 1 \(a\): step 1 \(wait_until\): field 'timeout_s': must be > 0, got 0$"),
    ("cases: [{name: a, scenario: interactive, steps: [{wait: 5}], expect: maybe}]",
     r"^m.yaml: case 1 \(a\): field 'expect': must be one of pass, fail, got 'maybe'$"),
    ("cases: [{name: a, scenario: interactive, steps: [{wait: 5}]}, {name: a, scenario: interactive, "
     "steps: [{wait: 5}]}]",
     r"^m.yaml: case 2 \(a\): field 'name': 'a' is already the name of case 1 \(a\)$"),
    ("cases: [{name: a, steps: [{wait: 5}]}]", r"^m.yaml: case 1 \(a\): field 'scenario': is required"),
    ("cases: [{product: {axes: {lt: {field: link.light_time_s, values: [0]}}, case: {scenario: x, steps: "
     "[{wait: 5}]}}, seed: 3}]",
     r"^m.yaml: case 1 \(product\): field 'seed': unknown beside product \(put it in product.case\)$"),
    ("cases: [{product: {axes: {lt: {field: colour, values: [0]}}, case: {scenario: x, steps: [{wait: 5}]}}}]",
     r"^m.yaml: case 1 \(product\): field 'axes.lt.field': must be one of seed, duration_s"),
    ("cases: [{monte_carlo: {draws: 2, vary: {seed: {uniform: [1, 0]}}, case: {scenario: x, steps: [{wait: 5}]}}}]",
     r"^m.yaml: case 1 \(monte_carlo\): field 'vary.seed.uniform': must be \[low, high\] with low <= high"),
    ("cases: [{monte_carlo: {draws: 0, vary: {seed: {integers: [0, 9]}}}}]",
     r"^m.yaml: case 1 \(monte_carlo\): field 'draws': "),
    ("cases: []", r"^m.yaml: field 'cases': must be a non-empty list$"),
    ("cases: [{name: a}]\nrepeat: 2", r"^m.yaml: field 'repeat': unknown \(allowed: cases, defaults, "),
    ("cases: [{name: a, scenario: interactive, steps: [{wait: 5}], duration_s: 10, faults: [{at: 20, restart: "
     "flight_sw}]}]",
     r"^m.yaml: case 1 \(a\): field 'faults\[0\].at': 20 s is not before the end of the case \(10 s\)$"),
])
def test_a_bad_matrix_is_one_line_naming_file_case_and_field(tmp_path, text, message):
    with pytest.raises(MatrixError, match=message) as err:
        expand(tmp_path, text)
    assert "\n" not in str(err.value)


def test_unreadable_and_non_yaml_files_are_one_line_errors(tmp_path):
    with pytest.raises(MatrixError, match=r"^nope.yaml: file not found$"):
        load_matrix(tmp_path / "nope.yaml")
    with pytest.raises(MatrixError, match=r"^m.yaml: not valid YAML: line 1"):
        load_matrix(write(tmp_path, "cases: [{name: a"))


def test_a_product_is_every_combination_in_order_with_names_from_the_axes(tmp_path):
    cases = expand(tmp_path, f"""
        defaults: {{scenario: interactive, duration_s: 100}}
        cases:
          - {{name: first, {STEPS}}}
          - product:
              name: "lt{{lt}}-s{{seed}}"
              axes:
                lt: {{field: link.light_time_s, values: [0, 180]}}
                seed: {{field: seed, values: [1, 2, 3]}}
              case: {{link: {{profile: interactive}}, {STEPS}}}
    """)
    assert [c.name for c in cases] == ["first", "lt0-s1", "lt0-s2", "lt0-s3", "lt180-s1", "lt180-s2", "lt180-s3"]
    assert [c.index for c in cases] == list(range(1, 8))
    c = cases[4]
    assert c.overrides == {"link": {"profile": "interactive", "light_time_s": 180}} and c.seed == 1
    assert c.duration_s == 100 and c.drawn == {"link.light_time_s": 180, "seed": 1}


def test_monte_carlo_draws_are_reproducible_from_the_campaign_seed(tmp_path):
    text = f"""
        seed: 11
        cases:
          - monte_carlo:
              draws: 5
              vary:
                airframe_scale.mass_kg: {{uniform: [0.9, 1.1]}}
                wind.friction_velocity_m_s: {{normal: [0.3, 0.05], clip: [0.25, 0.35]}}
                sensors.baro.noise_pa: {{choice: [0.5, 1.0]}}
              case: {{name: mc, scenario: interactive, {STEPS}}}
    """
    a, b = expand(tmp_path, text), expand(tmp_path, text)
    assert [c.as_dict() for c in a] == [c.as_dict() for c in b]
    assert [c.name for c in a] == ["mc-0", "mc-1", "mc-2", "mc-3", "mc-4"]
    masses = [c.overrides["airframe_scale"]["mass_kg"] for c in a]
    assert all(0.9 <= m <= 1.1 for m in masses) and len(set(masses)) == 5
    assert all(0.25 <= c.overrides["wind"]["friction_velocity_m_s"] <= 0.35 for c in a)
    assert len({c.seed for c in a}) == 5  # each draw its own plant seed
    other = expand(tmp_path, text, seed=12)  # --seed
    assert [c.overrides for c in other] != [c.overrides for c in a]
    assert [c.as_dict() for c in expand(tmp_path, text, seed=11)] == [c.as_dict() for c in a]


def test_the_derived_scenario_lays_the_case_over_its_scenario(tmp_path):
    (case,) = Matrix({"cases": [{"name": "x", "scenario": "relay", "seed": 9, "duration_s": 77, "steps": [{"wait": 1}],
                                 "link": {"light_time_s": 180, "up": {"loss_good": 0.5}},
                                 "airframe_scale": {"mass_kg": 1.2}, "fsw_params": {"GD_LOIT_RAD": 900}}]}).expand()
    doc = tomllib.loads(scenario_toml(case.as_dict()))
    base = tomllib.loads(resolve_example("scenarios", "relay").read_text())
    assert doc["seed"] == 9 and doc["duration_s"] == 77.0
    assert doc["link"]["light_time_s"] == 180 and doc["link"]["up"] == {"store_forward_s": 0.0, "loss_good": 0.5}
    assert doc["link"]["pass_centers_h"] == base["link"]["pass_centers_h"]
    assert doc["airframe_scale"] == {"mass_kg": 1.2}
    assert doc["flight_software"]["params"] == {**base["flight_software"]["params"], "GD_LOIT_RAD": 900.0}
    assert Path(doc["airframe"]).is_absolute() and Path(doc["airframe"]).is_file()


def test_faults_become_steps_scheduled_ahead_and_restarts_in_order():
    case = {"steps": [{"wait": 5}], "faults": [
        {"at": 30.0, "restart": "flight_sw", "signal": "KILL"},
        {"at": 20.0, "sensor_fault": {"unit": "baro", "type": "stuck"}},
        {"at": 10.0, "link": {"loss_bad": 1.0}}]}
    steps, links, missing = sequence_steps(case)
    assert missing == []
    assert steps == [{"sensor_fault": {"unit": "baro", "type": "stuck", "at": 20.0}, "wait": False},
                     {"restart": "flight_sw", "at": 30.0, "signal": "KILL"}, {"wait": 5}]
    assert links == [{"at": 10.0, "link": {"loss_bad": 1.0}}]  # sent with set_link(at_s=) before the steps


def _result(name: str, index: int, expect: str = "pass", **fig) -> dict:
    figures = {"survived": {"survived": True, "min_altitude_m": 1700.0, "max_load_factor": 1.4, "max_bank_deg": 20.0,
                            "problems": []},
               "commands": {"sent": 1, "executed": 1, "executed_twice": 0, "refused": 0, "refused_reasons": []},
               "process": {"failed": False}, **fig}
    r = {"case": name, "index": index, "expect": expect, "error": None, "figures": figures,
         "sequence": {"passed": True, "steps": []}}
    r["verdict"], r["reasons"] = verdict(r)
    r["matches"] = r["verdict"] == expect
    return r


def test_the_verdict_needs_the_sequence_survival_no_double_execution_and_no_process_failure():
    assert _result("a", 1)["verdict"] == "pass"
    twice = _result("a", 1, commands={"sent": 1, "executed": 1, "executed_twice": 1, "refused": 0})
    assert twice["verdict"] == "fail" and twice["reasons"] == ["1 command(s) executed twice"]
    crashed = _result("a", 1, survived={"survived": False, "problems": ["ground contact at t=3.000 s"]})
    assert crashed["reasons"] == ["not survived: ground contact at t=3.000 s"]
    died = _result("a", 1, process={"failed": True, "reason": "flight_sw was killed by SIGSEGV"})
    assert died["reasons"] == ["process failure: flight_sw was killed by SIGSEGV"]
    r = {"case": "a", "index": 1, "expect": "pass", "error": "unavailable: this stack has no restart steps (C4)",
         "figures": {}}
    assert verdict(r) == ("fail", ["unavailable: this stack has no restart steps (C4)"])


def fake_case(case: dict, run_dir: str) -> dict:
    """A case 'run': it passes unless its name says otherwise (no stack)."""
    r = _result(case["name"], case["index"], case["expect"])
    if "crash" in case["name"]:
        r = _result(case["name"], case["index"], case["expect"],
                    survived={"survived": False, "problems": ["ground contact at t=1.000 s"]})
    return {**r, "sim_s": 10.0, "wall_s": 0.1, "run_dir": run_dir, "series": {}}


MATRIX = """
    cases:
      - {name: ok, scenario: interactive, steps: [{wait: 5}]}
      - {name: crash, scenario: interactive, steps: [{wait: 5}], expect: fail}
      - {name: ok2, scenario: interactive, steps: [{wait: 5}]}
"""


def run_cli(monkeypatch, tmp_path, text: str, *extra: str) -> tuple[int, dict]:
    monkeypatch.setattr(executor, "run_case_process", fake_case)
    path = write(tmp_path, text)
    code = faults_cli.main([str(path), "--jobs", "3", "--runs-dir", str(tmp_path / "runs"),
                            "--report", str(tmp_path / "report"), *extra])
    return code, json.loads((tmp_path / "report" / "faults.json").read_text())


def test_the_command_exits_0_when_every_verdict_is_expected_and_orders_results_by_case(monkeypatch, tmp_path, capsys):
    code, doc = run_cli(monkeypatch, tmp_path, MATRIX)
    assert code == 0 and doc["passed"] is True
    assert [c["case"] for c in doc["cases"]] == ["ok", "crash", "ok2"]
    assert [row[3] for row in doc["table"]] == ["pass", "fail", "pass"]
    assert (tmp_path / "report" / "index.html").is_file()
    assert "3 cases, 3 as expected, 0 not" in capsys.readouterr().out
    # the same table in Markdown for the docs, with the command and date that made it
    md = (tmp_path / "report" / "faults.md").read_text().splitlines()
    assert md[0].startswith(f"`{doc['command']}`, {doc['date']}: 3 cases, 3 as expected")
    assert md[2].startswith("| case | expect | verdict |") and md[2].endswith("| sim | wall |")
    assert [line.split(" | ")[2] for line in md[4:]] == ["pass", "fail", "pass"] and len(md) == 7


def test_a_case_whose_expectation_is_wrong_makes_the_command_exit_1(monkeypatch, tmp_path, capsys):
    code, doc = run_cli(monkeypatch, tmp_path, MATRIX.replace("expect: fail", "expect: pass"))
    assert code == 1 and doc["passed"] is False
    assert doc["table"][1][3] == "fail (UNEXPECTED)"
    out = capsys.readouterr().out
    assert "crash: fail (expected pass): not survived: ground contact at t=1.000 s" in out


def test_an_invalid_matrix_exits_2_with_the_one_line_error(tmp_path, capsys):
    path = write(tmp_path, "cases: [{name: a, scenario: interactive, steps: [{wait: 5}], speed: 1}]")
    assert faults_cli.main([str(path), "--check"]) == 2
    assert capsys.readouterr().err.startswith("sailplane faults: m.yaml: case 1 (a): field 'speed': unknown field")


@pytest.mark.parametrize("name", ["ci", "default"])
def test_the_shipped_matrices_validate(name, capsys):
    assert name in example_names("faults")
    assert faults_cli.main([name, "--check"]) == 0
    assert "valid (" in capsys.readouterr().out


def test_the_table_is_a_function_of_the_results():
    rows = table_rows([_result("a", 1), _result("b", 2, expect="fail")])
    assert rows[0][:4] == ["1", "a", "pass", "pass"] and rows[1][3] == "pass (UNEXPECTED)"
    assert rows[0][4] == "yes 1700 m, n 1.40, 20°"


def test_the_schema_describes_cases_generators_and_steps():
    schema = json_schema()
    assert schema["title"] == "sailplane fault matrix"
    case = schema["$defs"]["Case"]
    assert {"faults", "steps", "link", "airframe_scale", "expect"} <= set(case["properties"])
    assert case["additionalProperties"] is False
    assert {"Product", "MonteCarlo"} <= set(schema["$defs"])


def test_detection_is_the_first_matching_event_after_the_failure_took_effect():
    from gcs.faults.case import _detections

    case = {"faults": [{"at": 20.0, "sensor_fault": {"unit": "baro", "type": "stuck"}},
                       {"at": 30.0, "sensor_fault": {"unit": "nav", "type": "off"}},
                       {"at": 40.0, "sensor_fault": {"unit": "baro", "type": "ok"}}]}  # a recovery: not scored
    records = [{"unit": "baro", "type": "stuck", "state": "applied", "ack_time_us": 20_004_000},
               {"unit": "nav", "type": "off", "state": "applied", "ack_time_us": 30_000_000}]
    events = [{"name": "EST_BARO_FAULT", "time_us": 12_000_000, "args": {"kind": "range"}},  # before: not it
              {"name": "EST_BARO_FAULT", "time_us": 21_504_000, "args": {"kind": "stuck"}},
              {"name": "EST_GYRO_FAULT", "time_us": 31_000_000, "args": {}}]
    rows = _detections(case, {"events": events, "faults": records}, {"events": {"EST_BARO_FAULT": 2}})
    assert [(r["unit"], r["detected"], r["delay_s"]) for r in rows] == [("baro", True, 1.5), ("nav", False, None)]
    assert rows[0]["kind"] == "stuck" and rows[0]["applied_s"] == 20.004 and rows[0]["onboard_count"] == 2
    assert rows[1]["event"] == "EST_NAV_LOST" and rows[1]["onboard_count"] == 0
    # without the ground's event decoding the figure is unavailable, and the case cannot pass on it
    (row,) = _detections({"faults": case["faults"][:1]}, {"events": None, "faults": records}, {})
    assert row["detected"] == "unavailable" and row["onboard_count"] == "unavailable"
    r = {"error": None, "sequence": {"passed": True, "steps": []}, "require_detection": True,
         "figures": {"survived": {"survived": True}, "sensor_faults": [row]}}
    assert verdict(r) == ("fail", ["baro stuck at 20 s: EST_BARO_FAULT unavailable (no events on the ground)"])
    r["figures"]["sensor_faults"] = rows[1:]
    assert verdict(r)[1] == ["nav off at 30 s: EST_NAV_LOST missed"]


def test_a_case_whose_runner_raises_fails_that_case_only(tmp_path):
    def flaky(case: dict, run_dir: str) -> dict:
        if case["name"] == "b":
            raise OSError("worker lost")
        return fake_case(case, run_dir)

    cases = [c.as_dict() for c in Matrix({"cases": [
        {"name": n, "scenario": "interactive", "steps": [{"wait": 1}]} for n in ("a", "b", "c")]}).expand()]
    out = executor.run_local(cases, tmp_path, 2, case_fn=flaky)
    assert [(r["case"], r["verdict"]) for r in out] == [("a", "pass"), ("b", "fail"), ("c", "pass")]
    assert out[1]["reasons"] == ["the executor lost the case: OSError: worker lost"] and not out[1]["matches"]


def test_local_jobs_start_the_longest_cases_first_and_report_in_case_order(tmp_path):
    started = []

    def record(case: dict, run_dir: str) -> dict:
        started.append(case["name"])
        return fake_case(case, run_dir)

    cases = [c.as_dict() for c in Matrix({"cases": [
        {"name": n, "scenario": "interactive", "duration_s": d, "steps": [{"wait": 1}]}
        for n, d in (("short", 10), ("long", 500), ("mid", 50), ("mid2", 50))]}).expand()]
    out = executor.run_local(cases, tmp_path, 1, case_fn=record)
    assert started == ["long", "mid", "mid2", "short"]
    assert [r["case"] for r in out] == ["short", "long", "mid", "mid2"]
