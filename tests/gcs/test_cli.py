"""The ``sailplane`` command runs the other packages as processes."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.minimal_client import run_minimal_client

SAILPLANE = shutil.which("sailplane", path=str(Path(sys.executable).parent)) or "sailplane"


def test_help_lists_the_subcommands():
    run = subprocess.run([SAILPLANE, "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0
    for word in ("sitl", "bench", "demo"):
        assert word in run.stdout


def test_sailplane_sitl_serves_a_lockstep_client():
    proc = subprocess.Popen([SAILPLANE, "sitl", "--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--steps", "500"],
                            stdout=subprocess.PIPE, text=True)
    try:
        listening = json.loads(proc.stdout.readline())
        assert listening["event"] == "listening" and listening["scenario"] == "deploy"
        result = run_minimal_client(listening["hil"], 500)
        finished = json.loads(proc.stdout.readline())
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert result.steps == 500
    assert finished["stats"]["steps"] == 500


def test_sitl_default_address_is_the_px4_port():
    run = subprocess.run([SAILPLANE, "sitl", "--help"], capture_output=True, text=True, timeout=60)
    assert "tcp:127.0.0.1:4560" in run.stdout


def test_bench_plant_json_report_has_both_real_time_factors():
    run = subprocess.run([SAILPLANE, "bench", "plant", "--json", "--steps", "300"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    for mode in ("alone", "lockstep"):
        assert report[mode]["steps"] == 300
        assert report[mode]["real_time_factor"] > 0
        assert report[mode]["rate_hz"] == 250.0
    assert report["lockstep"]["plant_stats"]["controls_accepted"] == 300
    assert report["transport"]["steps"] == 300 and report["transport"]["round_trips_per_s"] > 0
    assert report["link_emulator"]["idle_poll_us"] > 0 and report["link_emulator"]["relay_passes"] == 2


def test_bench_rejects_a_bad_argument():
    run = subprocess.run([SAILPLANE, "bench", "plant", "--steps", "0"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--steps must be > 0" in run.stderr


def test_demo_flies_the_deployment_closed_loop_and_prints_a_summary():
    run = subprocess.run([SAILPLANE, "demo", "--duration", "30"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "event: released: DEPLOY" in run.stdout
    assert "still flying" in run.stdout and "max load factor" in run.stdout
    n_max = float(run.stdout.split("max load factor ")[1].split()[0])
    assert 1.0 < n_max <= 2.0


def test_open_loop_demo_flies_the_plant_alone():
    run = subprocess.run([SAILPLANE, "demo", "--open-loop", "--duration", "60"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert "max load factor" in run.stdout and "still flying" in run.stdout


def test_version_comes_from_the_package_metadata():
    from importlib.metadata import version

    run = subprocess.run([SAILPLANE, "--version"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == f"sailplane {version('sailplane')}"


def test_fsw_help_lists_plan_and_bench_plan_and_both_run():
    run = subprocess.run([SAILPLANE, "fsw", "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert "plan" in run.stdout and "bench-plan" in run.stdout
    for cmd in ("plan", "bench-plan"):  # the planner's own parser answers (was: run's 'unrecognized arguments')
        run = subprocess.run([SAILPLANE, "fsw", cmd, "--help"], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        assert run.stdout.startswith(f"usage: sailplane fsw {cmd} "), run.stdout
    run = subprocess.run([SAILPLANE, "fsw", "plan", "--gradient", "0.023", "--nodes", "40", "--json"],
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["converged"] is True


def test_the_cli_knows_every_flight_software_command():
    from flight_sw.__main__ import COMMANDS
    from gcs.cli import FSW_COMMANDS

    assert FSW_COMMANDS == COMMANDS


@pytest.mark.parametrize("command", ["sitl", "fsw", "fsw run", "fsw design", "fsw params", "fsw plan",
                                     "fsw bench-plan", "plan", "up", "run", "demo", "bridge", "bench realtime",
                                     "bench stack"])
def test_a_usage_line_names_the_command_the_user_typed(command):
    run = subprocess.run([SAILPLANE, *command.split(), "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith(f"usage: sailplane {command} "), run.stdout[:200]


@pytest.mark.parametrize("command", ["sitl", "fsw", "fsw run"])
def test_an_argument_error_names_the_command_the_user_typed(command):
    run = subprocess.run([SAILPLANE, *command.split(), "--bogus"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert run.stderr.splitlines()[-1] == f"sailplane {command}: error: unrecognized arguments: --bogus", run.stderr
    assert "python -m" not in run.stderr


def test_the_programs_keep_their_own_name_when_run_directly():
    run = subprocess.run([sys.executable, "-m", "sitl", "run", "--help"], capture_output=True, text=True,
                         timeout=60, env={k: v for k, v in os.environ.items() if k != "SAILPLANE_PROG"})
    assert run.stdout.startswith("usage: python -m sitl run "), run.stdout[:200]


SCENARIOS = sorted(p.stem for p in (Path(__file__).resolve().parents[2] / "examples" / "scenarios").glob("*.toml"))


def test_up_help_lists_the_shipped_scenarios():
    run = subprocess.run([SAILPLANE, "up", "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    help_text = " ".join(run.stdout.split())  # argparse wraps lines
    assert len(SCENARIOS) >= 5 and all(name in help_text for name in SCENARIOS), help_text


def test_up_rejects_an_unknown_scenario_with_the_list(tmp_path):
    run = subprocess.run([SAILPLANE, "up", "--scenario", "interactiv", "--runs-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert "unknown scenario 'interactiv'" in run.stderr and ", ".join(SCENARIOS) in run.stderr, run.stderr
    assert not any(tmp_path.iterdir()), "rejected before any run folder or process"
