"""``sailplane demo``: the plant and the flight software flying the paper's deployment.

Starts the plant (``python -m sitl run``) and the flight software (``python -m flight_sw
run``) as two processes in lockstep, listens to the flight software's radio on a loopback
UDP port (HEARTBEAT modes, STATUSTEXT events) and to the plant's ground truth on Zenoh, and
prints a flight table and a summary. ``--open-loop`` runs the plant's own scripted
open-loop demo instead (``python -m sitl demo``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading

__all__ = ["main"]

_MG = 9.80665e-3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sailplane demo", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="deploy")
    parser.add_argument("--duration", type=float, default=240.0, help="sim seconds")
    parser.add_argument("--open-loop", action="store_true", help="the plant alone with a scripted input")
    args = parser.parse_args(argv)
    if args.open_loop:
        os.execv(sys.executable, [sys.executable, "-m", "sitl", "demo", "--scenario", args.scenario,
                                  "--duration", str(args.duration)])
    if not args.duration > 0:
        parser.error("--duration must be > 0")

    import zenoh

    from protocols.attitude import euler_from_quat
    from gcs.up import exit_text
    from protocols.link import open_link
    from protocols.mavlink import dialect
    from protocols.zenoh_net import Keys, decode_truth, free_tcp_endpoint, session_config

    mod = dialect()
    endpoint = free_tcp_endpoint()
    ground = open_link("udp:127.0.0.1:0", listen=True, source_system=255, source_component=190)
    procs: list[subprocess.Popen] = []
    truth: list = []
    lock = threading.Lock()
    g = 3.72
    try:
        plant = subprocess.Popen(
            [sys.executable, "-m", "sitl", "run", "--scenario", args.scenario, "--hil", "tcp:127.0.0.1:0",
             "--zenoh-listen", endpoint, "--duration", str(args.duration), "--vehicle-id", "demo"],
            stdout=subprocess.PIPE, text=True)
        procs.append(plant)
        assert plant.stdout is not None  # PIPE
        listening = json.loads(plant.stdout.readline())
        session = zenoh.open(session_config(connect=[endpoint]))

        def on_truth(sample) -> None:
            with lock:
                truth.append(decode_truth(sample.payload.to_bytes()))

        session.declare_subscriber(Keys("demo").sim_truth, on_truth)
        print(f"plant: {listening['scenario']} scenario, lockstep HIL on {listening['hil']}, Zenoh {endpoint}")
        fsw = subprocess.Popen([sys.executable, "-m", "flight_sw", "run", "--hil", listening["hil"],
                                "--radio", f"udp:127.0.0.1:{ground.local_port}"], stdout=subprocess.PIPE, text=True)
        procs.append(fsw)
        assert fsw.stdout is not None  # PIPE
        fsw.stdout.readline()
        print(f"flight software: radio telemetry to udp:127.0.0.1:{ground.local_port}\n")
        print(f"{'t_s':>6} {'mode':8} {'alt_m':>7} {'Va_m_s':>7} {'n':>5} {'roll_deg':>8} {'pitch_deg':>9}")
        mode = "DEPLOY"
        glide_at = None
        next_row = 0.0
        while True:
            msgs = ground.recv(0.2)
            for m in msgs:
                mid = m.get_msgId()
                if mid == mod.MAVLINK_MSG_ID_HEARTBEAT and m.get_srcComponent() == 1:
                    try:
                        mode = mod.enums["SAILPLANE_MODE"][m.custom_mode].name.removeprefix("SAILPLANE_MODE_")
                    except KeyError:
                        mode = str(m.custom_mode)
                elif mid == mod.MAVLINK_MSG_ID_STATUSTEXT:
                    with lock:
                        t_now = truth[-1].time_usec * 1e-6 if truth else 0.0
                    print(f"{t_now:6.1f} event: {m.text}")
            with lock:
                latest = truth[-1] if truth else None
            if latest is not None and latest.time_usec * 1e-6 >= next_row:
                roll, pitch, _ = euler_from_quat(*latest.attitude_quaternion)
                n = -latest.zacc * _MG / g
                print(f"{latest.time_usec * 1e-6:6.0f} {mode:8} {latest.alt * 1e-3:7.0f} "
                      f"{latest.true_airspeed * 0.01:7.1f} {n:5.2f} {math.degrees(roll):8.1f} {math.degrees(pitch):9.1f}")
                next_row += 20.0
            if glide_at is None and mode == "GLIDE" and latest is not None:
                glide_at = latest.time_usec * 1e-6
            if not msgs and plant.poll() is not None:
                break
            if fsw.poll() is not None and plant.poll() is None:  # the plant would wait for it forever
                print(f"sailplane demo: error: the flight software {exit_text(fsw.returncode)} while the plant "
                      "was running", file=sys.stderr)
                return 1
        if plant.returncode != 0:
            print(f"sailplane demo: error: the plant {exit_text(plant.returncode)}", file=sys.stderr)
            return 1
        finished = json.loads(plant.stdout.read().strip().splitlines()[-1])
        fsw.wait(timeout=30)
        session.close()
        with lock:
            n_max = max((-t.zacc * _MG / g for t in truth), default=float("nan"))
        print()
        rtf, alt = finished["real_time_factor"], finished["final_altitude_m"]  # null: undefined
        print(f"flight: {finished['sim_time_s']:.0f} s simulated in {finished['wall_time_s']:.1f} s "
              f"({'-' if rtf is None else f'{rtf:.1f}'}x real time), "
              + (finished["ended"] or "still flying")
              + f", final altitude {'-' if alt is None else f'{alt:.0f}'} m")
        print(f"pull-out: GLIDE at {glide_at:.0f} s" if glide_at is not None else "pull-out: GLIDE not reached")
        print(f"max load factor {n_max:.2f} (limit 2); final mode {mode}")
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        ground.close()


if __name__ == "__main__":
    sys.exit(main())
