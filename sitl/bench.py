"""``python -m sitl bench``: plant speed alone and in lockstep, as real-time factors.

* alone: ``Plant.step`` plus one sensor sample and HIL_SENSOR encoding per step, in
  process, no sockets;
* lockstep: the plant as its own process (``python -m sitl run``) on loopback TCP against
  :mod:`sitl.minimal_client` in this process, which answers every HIL_SENSOR;
* transport: the HIL link alone (two :func:`protocols.link.open_link` ends on loopback TCP
  in this process), one HIL_SENSOR down and one HIL_ACTUATOR_CONTROLS back per step: the
  ceiling the transport puts on lockstep;
* link emulator: the cost per step of an idle radio bridge's poll (what ``--radio`` adds
  to every step when nothing is in flight) and of evaluating a relay contact schedule
  at every second of a sol;
* device failures: the cost of one sensor sample (``Plant.sample_sensors``) with no
  failure, with a failure of each type on the gyro, and of an idle harness poll.

Real-time factor = simulated seconds per wall second at the scenario's HIL rate.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time

from sitl.plant import Plant
from sitl.scenario import load_scenario

__all__ = ["bench_alone", "bench_faults", "bench_link_emulator", "bench_lockstep", "bench_transport", "main"]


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
    assert proc.stdout is not None  # PIPE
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


def bench_transport(steps: int) -> dict:
    from protocols.link import open_link
    from protocols.mavlink import dialect
    from sitl.hil import HIL_COMPONENT_ID, HIL_SYSTEM_ID

    d = dialect()
    server = open_link("tcp:127.0.0.1:0", listen=True, source_system=HIL_SYSTEM_ID,
                       source_component=HIL_COMPONENT_ID)
    client = open_link(f"tcp:127.0.0.1:{server.local_port}", listen=False, source_system=1, source_component=1)
    try:
        controls = [0.0] * 16
        t0 = time.perf_counter()
        for k in range(steps):
            server.send(d.MAVLink_hil_sensor_message(k, 0, 0, -3.7, 0, 0, 0, 0, 0, 0, 6.1, 0, 0, 210.0, 0x1FFF))
            (sensor,) = client.recv(1.0)
            client.send(d.MAVLink_hil_actuator_controls_message(sensor.time_usec, controls, 128, 1))
            (act,) = server.recv(1.0)
            if act.time_usec != k:
                raise RuntimeError(f"step {k}: answer for {act.time_usec}")
        wall = time.perf_counter() - t0
    finally:
        client.close()
        server.close()
    return {"steps": steps, "round_trips_per_s": steps / wall}


def bench_link_emulator(polls: int = 50_000, repeats: int = 3) -> dict:
    from protocols.link import open_link
    from sitl.link_emulator import SOL_S, LinkEmulator, LinkParams
    from sitl.radio import RadioBridge

    step_us = 4000
    link = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
    bridge = RadioBridge(LinkParams.defaults("interactive"), link, seed=0)
    try:
        per_poll = []
        for r in range(repeats):
            t0 = time.perf_counter()
            for k in range(r * polls, (r + 1) * polls):
                bridge.poll(k * step_us)
            per_poll.append((time.perf_counter() - t0) / polls)
    finally:
        bridge.close()
        link.close()
    emu = LinkEmulator(LinkParams.defaults("relay"), seed=0)
    sol_us = round(SOL_S * 1e6)
    t0 = time.perf_counter()
    in_contact = sum(emu.in_contact(t) for t in range(0, sol_us, 1_000_000))
    passes = emu.schedule.passes(0, sol_us)
    sol_wall = time.perf_counter() - t0
    return {"idle_poll_us": statistics.median(per_poll) * 1e6, "polls": polls, "repeats": repeats,
            "relay_sol_schedule_s": sol_wall, "relay_passes": len(passes), "relay_contact_s": in_contact}


def bench_faults(scenario_name: str, samples: int = 5000, repeats: int = 3) -> dict:
    """Microseconds per ``Plant.sample_sensors`` (sim time advancing, the state frozen): no
    failure, then one failure of each type on the gyro; and per idle harness poll."""
    from sitl.faults import TYPES, make_fault
    from sitl.harness import Harness

    scenario = load_scenario(scenario_name)
    dt_us = scenario.hil.dt_us

    def per_sample(fault_type: str | None) -> float:
        best = math.inf
        for _ in range(repeats):
            plant = Plant(scenario)
            if fault_type is not None:
                plant.faults.schedule(make_fault("gyro", fault_type), 0)
            out = plant.current_outputs()
            t0 = time.perf_counter()
            for k in range(samples):
                plant.time_us = k * dt_us
                plant.sample_sensors(out)
            best = min(best, (time.perf_counter() - t0) / samples)
        return best * 1e6

    harness = Harness(Plant(scenario).faults)
    t0 = time.perf_counter()
    for k in range(samples):
        harness.poll(k * dt_us)
    poll_us = (time.perf_counter() - t0) / samples * 1e6
    return {"sample_us": {"none": per_sample(None), **{f"gyro_{t}": per_sample(t) for t in TYPES if t != "ok"}},
            "idle_harness_poll_us": poll_us, "samples": samples, "repeats": repeats}


def main(args: argparse.Namespace) -> int:
    report = {
        "benchmark": "plant",
        "scenario": args.scenario,
        "command": f"sailplane bench plant --steps {args.steps}",
        "alone": bench_alone(args.scenario, args.steps),
        "lockstep": bench_lockstep(args.scenario, args.steps),
        "transport": bench_transport(args.steps),
        "link_emulator": bench_link_emulator(),
        "faults": bench_faults(args.scenario, samples=min(5000, args.steps)),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        a, l = report["alone"], report["lockstep"]
        print(f"plant alone:    {a['steps_per_s']:8.0f} steps/s  = {a['real_time_factor']:5.1f}x real time at {a['rate_hz']:g} Hz")
        print(f"plant lockstep: {l['steps_per_s']:8.0f} steps/s  = {l['real_time_factor']:5.1f}x real time at {l['rate_hz']:g} Hz")
        t, e = report["transport"], report["link_emulator"]
        print(f"HIL transport:  {t['round_trips_per_s']:8.0f} round trips/s (TCP loopback, no plant)")
        print(f"radio idle poll: {e['idle_poll_us']:7.2f} us per step; relay schedule over a sol "
              f"(every second): {e['relay_sol_schedule_s']:.3f} s")
        f = report["faults"]
        worst = max((v, k) for k, v in f["sample_us"].items() if k != "none")
        print(f"sensor sample:  {f['sample_us']['none']:7.2f} us with no failure, {worst[0]:.2f} us with "
              f"{worst[1]}; idle harness poll {f['idle_harness_poll_us']:.2f} us")
    return 0
