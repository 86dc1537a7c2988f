"""``python -m sitl bench``: plant speed alone and in lockstep, as real-time factors.

* alone: ``Plant.step`` plus one sensor sample and HIL_SENSOR encoding per step, in
  process, no sockets;
* lockstep: the plant as its own process (``python -m sitl run``) on loopback TCP against
  :mod:`sitl.minimal_client` in this process, which answers every HIL_SENSOR.

Real-time factor = simulated seconds per wall second at the scenario's HIL rate.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

from sitl.plant import Plant
from sitl.scenario import load_scenario

__all__ = ["bench_alone", "bench_lockstep", "main"]


def bench_alone(scenario_name: str, steps: int, repeats: int = 3) -> dict:
    from protocols.mavlink import new_mav
    from sitl.hil import HIL_COMPONENT_ID, HIL_SYSTEM_ID, encode_sensor_frame

    scenario = load_scenario(scenario_name)
    rates = []
    for _ in range(repeats):
        plant = Plant(scenario)
        mav = new_mav(HIL_SYSTEM_ID, HIL_COMPONENT_ID)
        t0 = time.perf_counter()
        for _ in range(steps):
            encode_sensor_frame(mav, plant, plant.sample_sensors())
            plant.step()
        rates.append(steps / (time.perf_counter() - t0))
    rate = statistics.median(rates)
    return {"steps": steps, "repeats": repeats, "steps_per_s": rate,
            "real_time_factor": rate / scenario.hil.rate_hz, "rate_hz": scenario.hil.rate_hz,
            "ended": plant.ended}


def bench_lockstep(scenario_name: str, steps: int) -> dict:
    from sitl.minimal_client import run_minimal_client

    scenario = load_scenario(scenario_name)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "run", "--scenario", scenario_name, "--hil", "tcp:127.0.0.1:0",
         "--no-zenoh", "--steps", str(steps)],
        stdout=subprocess.PIPE, text=True)
    try:
        listening = json.loads(proc.stdout.readline())
        t0 = time.perf_counter()
        result = run_minimal_client(listening["hil"], steps)
        wall = time.perf_counter() - t0
        finished = json.loads(proc.stdout.readline())
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    rate = result.steps / wall
    return {"steps": result.steps, "steps_per_s": rate,
            "real_time_factor": rate / scenario.hil.rate_hz, "rate_hz": scenario.hil.rate_hz,
            "plant_stats": finished.get("stats")}


def main(args: argparse.Namespace) -> int:
    report = {
        "benchmark": "plant",
        "scenario": args.scenario,
        "command": f"sailplane bench plant --steps {args.steps}",
        "alone": bench_alone(args.scenario, args.steps),
        "lockstep": bench_lockstep(args.scenario, args.steps),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        a, l = report["alone"], report["lockstep"]
        print(f"plant alone:    {a['steps_per_s']:8.0f} steps/s  = {a['real_time_factor']:5.1f}x real time at {a['rate_hz']:g} Hz")
        print(f"plant lockstep: {l['steps_per_s']:8.0f} steps/s  = {l['real_time_factor']:5.1f}x real time at {l['rate_hz']:g} Hz")
    return 0
