"""``sailplane bench lockstep``: plant + flight software in lockstep, as separate processes.

Starts ``python -m sitl run`` (HIL server on an ephemeral port, no Zenoh) and
``python -m flight_sw run`` against it, lets them run a fixed number of 250 Hz steps, and
reports the plant's real-time factor (sim seconds per wall second, measured by the plant
from its first to its last step). With ``--profile`` it repeats the run under cProfile and
summarises where each process spends its time.
"""

from __future__ import annotations

import argparse
import json
import pstats
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from gcs.up import exit_text

__all__ = ["lockstep_run", "main"]


def _start(args: list[str], profile: Path | None) -> subprocess.Popen:
    prefix = [sys.executable]
    if profile is not None:
        prefix += ["-m", "cProfile", "-o", str(profile)]
    return subprocess.Popen([*prefix, "-m", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stop_when_dead(watched: subprocess.Popen, other: subprocess.Popen) -> None:
    """Kill ``other`` if ``watched`` fails: in lockstep the plant would wait for it forever."""
    if watched.wait() != 0 and other.poll() is None:
        other.kill()


def lockstep_run(steps: int, scenario: str = "deploy", profile_dir: Path | None = None) -> dict:
    """One lockstep run; returns the plant's and the flight software's final reports.

    Profiled runs do not busy-poll, so that waiting for the other process shows up as
    time in ``epoll.poll`` instead of being spread over the polling loop.
    """
    spin = ["--spin-us", "0"] if profile_dir else []
    plant = _start(["sitl", "run", "--scenario", scenario, "--hil", "tcp:127.0.0.1:0", "--no-zenoh",
                    "--steps", str(steps), *spin], profile_dir / "sitl.prof" if profile_dir else None)
    fsw = None
    assert plant.stdout is not None  # PIPE
    try:
        listening = json.loads(plant.stdout.readline())
        fsw = _start(["flight_sw", "run", "--hil", listening["hil"], *spin],
                     profile_dir / "flight_sw.prof" if profile_dir else None)
        threading.Thread(target=_stop_when_dead, args=(fsw, plant), daemon=True).start()
        out, err = plant.communicate(timeout=1800)
        if fsw.poll() not in (None, 0) and plant.returncode != 0:
            raise RuntimeError(f"the flight software {exit_text(fsw.returncode)} during the run "
                               f"(the plant was stopped): {fsw.communicate()[1].strip()[-500:]}")
        if plant.returncode != 0:
            raise RuntimeError(f"the plant {exit_text(plant.returncode)}: {err.strip()[-500:]}")
        plant_report = json.loads(out.strip().splitlines()[-1])
        fsw_out, fsw_err = fsw.communicate(timeout=120)
        if fsw.returncode != 0:
            raise RuntimeError(f"flight software failed: {fsw_err}")
        fsw_report = json.loads(fsw_out.strip().splitlines()[-1])
    finally:
        for proc in (plant, fsw):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.communicate()
    return {"plant": plant_report, "flight_sw": fsw_report}


def _profile_summary(path: Path, top: int = 10) -> list[dict]:
    # Stats.stats {(file, line, function): (primitive calls, calls, self time, cumulative, callers)}
    # is what pstats itself reads; typeshed does not declare it
    raw = pstats.Stats(str(path)).stats  # type: ignore[attr-defined]
    total = sum(v[2] for v in raw.values()) or 1.0
    rows = sorted(raw.items(), key=lambda kv: kv[1][2], reverse=True)[:top]
    return [{"function": f"{Path(f).name}:{line}({name})", "self_fraction": round(v[2] / total, 3),
             "calls": v[1]} for (f, line, name), v in rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sailplane bench lockstep")
    parser.add_argument("--steps", type=int, default=15_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenario", default="deploy")
    parser.add_argument("--profile", action="store_true", help="add a cProfile summary of both processes")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.steps <= 0 or args.repeats <= 0:
        parser.error("--steps and --repeats must be > 0")
    runs = [lockstep_run(args.steps, args.scenario) for _ in range(args.repeats)]
    factors = [r["plant"]["real_time_factor"] for r in runs]
    report = {
        "benchmark": "lockstep",
        "command": f"sailplane bench lockstep --steps {args.steps} --repeats {args.repeats}",
        "scenario": args.scenario,
        "steps": args.steps,
        "rate_hz": 250.0,
        "real_time_factor_median": statistics.median(factors),
        "real_time_factors": factors,
        "steps_per_s_median": statistics.median(factors) * 250.0,
        "flight_sw_final": runs[-1]["flight_sw"],
    }
    if args.profile:
        with tempfile.TemporaryDirectory() as tmp:
            lockstep_run(min(args.steps, 5000), args.scenario, Path(tmp))
            report["profile"] = {"sitl": _profile_summary(Path(tmp) / "sitl.prof"),
                                 "flight_sw": _profile_summary(Path(tmp) / "flight_sw.prof")}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"lockstep plant + flight software: {report['real_time_factor_median']:.1f}x real time "
              f"(median of {args.repeats}, {args.steps} steps at 250 Hz)")
        for proc, rows in report.get("profile", {}).items():
            print(f"  {proc}:")
            for row in rows:
                print(f"    {row['self_fraction'] * 100:5.1f} %  {row['function']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
