"""``sailplane bench realtime``: the flight software against the plant paced to the wall clock.

Runs ``sailplane run bench_realtime --realtime`` (examples/sequences/bench_realtime.yaml: the
soar_shear scenario through a mission upload, a controller redesign, soaring's first plan and
a re-plan) and reports, from the run's own records:

- the plant's deadline misses: steps integrated without the answer to the previous step's
  frame (the flight software's deadline is one HIL step, 4 ms at 250 Hz), all together and
  the longest run of them, in steps and in ms of sim time;
- the flight software's answer time per step (wall, sensor frame read to answer sent):
  count, mean, p50, p99, max;
- its work off the step path (soaring plans): requests, results taken, real-time misses;
- whether the sequence passed (a flight that did not get there measured less).

The figures are of one run on this machine: it takes the scenario's sim time in wall time
(about 6 minutes).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

__all__ = ["main", "measure"]

SEQUENCE = "bench_realtime"


def measure(workdir: Path) -> dict[str, Any]:
    runs, report_dir = workdir / "runs", workdir / "report"
    t0 = time.monotonic()
    # --allow-unsigned: the mission upload goes by MAVSDK, which cannot sign (an interactive link)
    proc = subprocess.run([sys.executable, "-m", "gcs.sequence", SEQUENCE, "--realtime", "--allow-unsigned",
                           "--runs-dir", str(runs), "--report", str(report_dir)], capture_output=True, text=True)
    wall_s = time.monotonic() - t0
    run_dirs = sorted(runs.iterdir()) if runs.exists() else []
    if not run_dirs:
        raise RuntimeError(f"sailplane run made no run folder (exit {proc.returncode}): {proc.stderr[-2000:]}")
    run_dir = run_dirs[-1]
    summary_file = run_dir / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    plant, fsw = summary.get("plant"), summary.get("fsw")  # the processes' finished records
    if plant is None or fsw is None:
        missing = [n for n, r in (("sitl", plant), ("flight_sw", fsw)) if r is None]
        raise RuntimeError(f"no finished record from {', '.join(missing)} in {run_dir} (sailplane run exit "
                           f"{proc.returncode}): {proc.stderr[-2000:]}")
    seq = json.loads((report_dir / "report.json").read_text()) if (report_dir / "report.json").exists() else {}
    stats = plant["stats"]
    step_ms = 4.0  # the HIL step at the scenario's 250 Hz
    return {
        "scenario": "soar_shear", "sequence": SEQUENCE, "sequence_passed": bool(seq.get("passed")),
        "steps_passed": [s.get("name") for s in seq.get("steps", []) if s.get("status") == "pass"],
        "sim_time_s": plant["sim_time_s"], "wall_time_s": round(wall_s, 1),
        "real_time_factor": plant["real_time_factor"],
        "plant": {"steps": stats["steps"], "answers_accepted": stats["controls_accepted"],
                  "missed_steps": stats["realtime_missed_steps"],
                  "longest_miss_steps": stats["realtime_longest_miss_steps"],
                  "longest_miss_ms": stats["realtime_longest_miss_steps"] * step_ms},
        "flight_sw": {"answer_wall_us": fsw.get("answer_wall_us"), "gc": fsw.get("gc"), "offload": fsw.get("offload"),
                      "mode": fsw.get("mode")},
        "run_dir": str(run_dir), "sailplane_run_exit": proc.returncode,
    }


def main(argv: list[str] | None = None) -> int:
    from protocols.prog import typed_prog

    prog = typed_prog() or "python -m gcs.bench_realtime"
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON report")
    p.add_argument("--keep", metavar="DIR", default=None, help="keep the run folder and report in DIR")
    args = p.parse_args(argv)
    started = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
        result = measure(Path(args.keep))
    else:
        with tempfile.TemporaryDirectory(prefix="bench-realtime-") as tmp:
            result = measure(Path(tmp))
            result["run_dir"] = None
    report = {"benchmark": "realtime", "command": " ".join(["sailplane bench realtime",
                                                             *(sys.argv[1:] if argv is None else argv)]),
              "date": started, **result}
    if args.json:
        print(json.dumps(report))
    else:
        for key, value in report.items():
            print(f"{key}: {json.dumps(value)}")
    return 0 if result["sequence_passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
