"""``sailplane bench stack``: the whole ``sailplane up`` stack's speed, with its floor.

Runs ``sailplane up --scenario interactive --headless --duration D`` (plant with radio
emulator and Zenoh, flight software, bridge; lockstep) ``--repeats`` times, one after the
other, and takes each run's speed from the plant's own ``finished`` record (sim time over the
wall time from the first answer: start-up is not simulation speed). In the same invocation
it measures the floor: the plant and a minimal client in lockstep (``sailplane bench plant``'s
``lockstep`` figure), so that the ratio of the two says what the flight software and the
ground side cost, on this machine, now.

The report: each run's real-time factor and wall time, their median, the floor's, and the
stack's median as a fraction of the floor. A run that does not complete (a process that died,
a flight that ended early) fails the benchmark: it is named with its summary's verdict.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

__all__ = ["main", "measure_stack"]

SCENARIO = "interactive"


def measure_stack(runs_dir: Path, duration_s: float) -> dict[str, Any]:
    """One ``sailplane up`` run: the plant's speed, the wall time, the flight software's answer times."""
    before = set(runs_dir.iterdir()) if runs_dir.exists() else set()
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "gcs.up", "--scenario", SCENARIO, "--headless", "--duration",
                           str(duration_s), "--runs-dir", str(runs_dir)], capture_output=True, text=True)
    wall = time.monotonic() - t0
    new = sorted(set(runs_dir.iterdir()) - before) if runs_dir.exists() else []
    if proc.returncode != 0 or len(new) != 1:
        raise RuntimeError(f"sailplane up exited {proc.returncode}: {proc.stderr[-2000:] or proc.stdout[-2000:]}")
    run_dir = new[0]
    summary = json.loads((run_dir / "summary.json").read_text())
    plant, fsw = summary.get("plant"), summary.get("fsw")  # the processes' finished records
    if summary.get("verdict") != "completed" or plant is None or plant.get("ended") is not None:
        raise RuntimeError(f"the run did not complete: {summary.get('verdict')}: {summary.get('reason')}")
    return {"real_time_factor": plant["real_time_factor"], "sim_time_s": plant["sim_time_s"],
            "wall_time_s": round(wall, 1),
            "fsw_answer_wall_us": fsw.get("answer_wall_us") if fsw else None}


def measure_floor(steps: int) -> float:
    """The plant and a minimal client in lockstep: ``sailplane bench plant``'s lockstep figure
    (run as its own process: the ground side does not import the plant)."""
    proc = subprocess.run([sys.executable, "-m", "sitl", "bench", "--json", "--scenario", SCENARIO,
                           "--steps", str(steps)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"sailplane bench plant exited {proc.returncode}: {proc.stderr[-2000:]}")
    return float(json.loads(proc.stdout)["lockstep"]["real_time_factor"])


def main(argv: list[str] | None = None) -> int:
    from protocols.prog import typed_prog

    prog = typed_prog() or "python -m gcs.bench_stack"
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON report")
    p.add_argument("--repeats", type=int, default=3, help="stack runs to take the median of (default 3)")
    p.add_argument("--duration", type=float, default=600.0, help="sim seconds per stack run (default 600)")
    p.add_argument("--floor-steps", type=int, default=20000,
                   help="steps of the plant-and-minimal-client floor (default 20000)")
    args = p.parse_args(argv)
    for name, value in (("--repeats", args.repeats), ("--duration", args.duration),
                        ("--floor-steps", args.floor_steps)):
        if not value > 0:
            p.error(f"{name} must be > 0, got {value:g}")
    started = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    with tempfile.TemporaryDirectory(prefix="bench-stack-") as tmp:
        runs = []
        try:
            for _ in range(args.repeats):
                runs.append(measure_stack(Path(tmp), args.duration))
            floor = measure_floor(args.floor_steps)
        except RuntimeError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 1
    median = statistics.median(r["real_time_factor"] for r in runs)
    report = {"benchmark": "stack", "command": " ".join(["sailplane bench stack",
                                                          *(sys.argv[1:] if argv is None else argv)]),
              "date": started, "scenario": SCENARIO, "duration_s": args.duration, "runs": runs,
              "real_time_factor_median": round(median, 2),
              "floor_real_time_factor": round(floor, 2), "stack_over_floor": round(median / floor, 3)}
    if args.json:
        print(json.dumps(report))
    else:
        for r in runs:
            print(f"stack run: {r['real_time_factor']:5.1f}x real time ({r['sim_time_s']:.0f} s of sim in "
                  f"{r['wall_time_s']:.0f} s)")
        print(f"stack median: {median:5.1f}x; floor (plant + minimal client): {floor:5.1f}x; "
              f"ratio {report['stack_over_floor']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
