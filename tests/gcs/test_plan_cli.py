"""``sailplane plan`` and ``sailplane bench plan`` run the onboard planner as a process."""

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

SAILPLANE = shutil.which("sailplane", path=str(Path(sys.executable).parent)) or "sailplane"
REQUIRED = ("gradient_per_s", "converged", "energy_gain_J", "period_s", "h_max_m", "va_min_m_s", "va_max_m_s",
            "load_factor_max", "solve_s")


def test_plan_json_reports_a_gaining_cycle_at_0023():
    run = subprocess.run([SAILPLANE, "plan", "--gradient", "0.023", "--nodes", "50", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert all(key in report for key in REQUIRED)
    assert report["gradient_per_s"] == 0.023 and report["converged"] is True and report["nodes"] == 50
    assert report["energy_gain_J"] > 0.0
    assert report["load_factor_max"] <= 2.0 + 1e-6 and report["phi_max_abs_deg"] <= 60.0 + 1e-4
    assert 0.0 < report["va_min_m_s"] < report["va_max_m_s"] and report["h_max_m"] > 1.0


def test_plan_writes_the_paper_figures_and_table(tmp_path):
    run = subprocess.run([SAILPLANE, "plan", "--gradient", "0.019", "--nodes", "40", "--plot", str(tmp_path)],
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    for name in ("fig9_trajectories.png", "fig10_energy.png", "fig11_angles.png", "table.md", "table.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(tmp_path / "table.csv")))
    assert [float(r["gradient_per_s"]) for r in rows] == [0.015, 0.019, 0.023]
    gains = [float(r["energy_gain_J"]) for r in rows]
    assert gains[0] < 0.0 < gains[2]


def test_plan_refuses_bad_arguments_with_a_clear_error():
    run = subprocess.run([SAILPLANE, "plan", "--gradient", "0.02", "--param", "PL_NODES=3"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "PL_NODES" in run.stderr and "outside" in run.stderr
    run = subprocess.run([SAILPLANE, "plan", "--gradient", "-1"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--gradient" in run.stderr


def test_bench_plan_reports_cold_warm_and_min_gradient():
    run = subprocess.run([sys.executable, "-m", "flight_sw", "bench-plan", "--node-counts", "20", "--repeats", "1",
                          "--json"], capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    r20 = report["nodes"]["20"]
    assert r20["cold"]["converged"] and r20["warm"]["converged"] and r20["warm"]["start"] == "guess"
    assert r20["warm"]["iterations"] < r20["cold"]["iterations"]
    assert 0.015 < report["min_gradient"]["cold"]["gradient_per_s"] < 0.019
    help_run = subprocess.run([SAILPLANE, "bench", "--help"], capture_output=True, text=True, timeout=60)
    assert "plan" in help_run.stdout
