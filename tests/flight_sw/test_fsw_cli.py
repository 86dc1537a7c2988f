"""``sailplane fsw ...``: design report, parameter table, boot-time parameter validation."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

from flight_sw.app import all_params

SAILPLANE = shutil.which("sailplane", path=str(Path(sys.executable).parent)) or "sailplane"


def test_design_json_reports_margins_per_flight_condition():
    run = subprocess.run([SAILPLANE, "fsw", "design", "--json"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert len(report) >= 6
    speeds = {round(r["airspeed_m_s"]) for r in report}
    assert min(speeds) < 42 and max(speeds) == 100  # from near stall to 100 m/s
    assert {r["altitude_m"] for r in report} >= {0.0, 2000.0}
    for point in report:
        for name, loop in point["loops"].items():
            assert loop["gm_db"] is None or loop["gm_db"] >= 6.0, (point["airspeed_m_s"], name)
            assert loop["pm_deg"] >= 45.0, (point["airspeed_m_s"], name)
            assert loop["wc_rad_s"] > 0


def test_params_table_lists_every_parameter_once():
    run = subprocess.run([SAILPLANE, "fsw", "params", "--json"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    table = json.loads(run.stdout)
    names = [p["name"] for p in table]
    assert names == [p.name for p in all_params()]
    assert len(set(names)) == len(names)
    assert all(p["min"] <= p["default"] <= p["max"] and p["unit"] is not None and p["description"] for p in table)


def test_out_of_range_boot_parameter_is_refused_with_a_clear_error():
    run = subprocess.run([SAILPLANE, "fsw", "--param", "AF_MASS=-3"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert "AF_MASS" in run.stderr and "outside" in run.stderr


def test_boot_parameters_in_range_without_a_control_design_are_refused_in_one_line():
    # each value is inside its declared range; together they leave the LQR no finite solution
    params = ["AF_ACT_TAU=1.0", "AF_AR=2.0", "AF_CMDE=0.0", "AF_CMQ=0.0"]
    argv = [SAILPLANE, "fsw", *[a for p in params for a in ("--param", p)], "--hil", "tcp:127.0.0.1:9"]
    run = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flight_sw: error: boot parameters: "), run.stderr
    assert "Traceback" not in run.stderr
