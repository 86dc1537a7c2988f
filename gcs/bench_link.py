"""Throughput, losses and added latency of the link: plant radio port → emulator → Zenoh → bridge → UDP.

:func:`measure` plays the plant (a Zenoh peer listening on a free loopback port, publishing
prebuilt ``ATTITUDE`` frames on ``sailplane/<id>/radio/down``) and a ground station (a UDP
socket on an ephemeral port), with the bridge in between, either as its own process
(``python -m gcs.bridge``, as deployed; the default) or in this process
(:class:`gcs.bridge.GroundBridge`). Each frame carries its index in ``time_boot_ms``;
the latency of a frame is from just before ``put`` to its arrival at the UDP socket, on
``time.perf_counter_ns`` of this process. ``mode="direct"`` measures the same path
without the bridge (a Zenoh subscriber in a second session of this process), the
baseline from which the bridge's added latency follows. ``mode="emulator"`` puts the real
plant in front (``sitl run --scenario interactive --radio``, stepped by
``sitl.minimal_client``): frames enter at its radio port as the flight software's would.

``rate_hz=None`` publishes as fast as possible (throughput); a rate paces the publisher
(latency at that load). Every run reports what crossed the wire: frames received
byte-identical at the station, ``frames_lost``, ``complete``, the station socket's kernel
drops, the bridge's counters and, in emulator mode, the plant's (frames read at its radio
port, the kernel's drops there, its receive buffer, the emulator's downlink counts).
Nothing here asserts timings.

``python -m gcs.bench_link [--json] [--steps N] [--rate HZ] [--only RUN]...`` (``sailplane
bench link``) prints the emulator runs unpaced and paced, the bridge runs unpaced and paced
at ``--rate`` (20,000 frames/s), and the direct baseline. Every path is lossless (the
``interactive`` profile, Zenoh with congestion control ``BLOCK``): the report's
``lossless`` is false, ``frames_lost`` names the runs, and the exit status is 1 when any
frame was lost.
"""

from __future__ import annotations

import argparse
import json
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from protocols.mavlink import new_mav
from protocols.zenoh_net import Keys, free_tcp_endpoint, session_config

__all__ = ["measure", "main"]

_VID = "bench"
_TAG = slice(10, 14)  # ATTITUDE.time_boot_ms in a MAVLink 2 frame


def _frames(n: int) -> list[bytes]:
    mav = new_mav(1, 1)
    return [bytes(mav.attitude_encode(i, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03).pack(mav)) for i in range(n)]


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    v = sorted(values)

    def q(p: float) -> float:
        return round(v[min(len(v) - 1, int(p * len(v)))], 1)

    return {"p50": q(0.50), "p90": q(0.90), "p99": q(0.99), "max": round(v[-1], 1)}


def _receiver(mode: str, port_or_endpoint: str, total: int, timeout_s: float) -> None:
    """Child process: receive ``total`` tagged frames (UDP or Zenoh), print arrival times.

    Runs in its own process so that its GIL never competes with the publisher's pacing
    loop (a Python thread waiting for the GIL would add up to the 5 ms switch interval).
    Prints ``ready`` (with the UDP port), ``warm`` at the first frame (the path is up),
    then one JSON object: ``recv_t``, the arrival times (ns, 0 = lost), and, on UDP, its
    socket's receive buffer and kernel drop count (a loss here is the bench's, not the link's).
    Only a frame that is exactly the bench's frame for its tag counts (what crossed the wire); a
    datagram holding several frames (as the bridge sends a batch) is split at frame boundaries.
    """
    from protocols.framing import split_frames
    from protocols.link import UDP_RCVBUF_BYTES, size_rcvbuf, socket_drops

    frames = _frames(total)
    recv_t = [0] * total
    count = [0]
    now = time.perf_counter_ns  # CLOCK_MONOTONIC: comparable across processes
    done = threading.Event()
    out: dict[str, Any] = {}

    def warm() -> None:
        print(json.dumps({"warm": True}), flush=True)

    def got(d: bytes) -> None:
        i = int.from_bytes(d[_TAG], "little")
        if i < total and d == frames[i] and not recv_t[i]:
            recv_t[i] = now()
            count[0] += 1
            if count[0] == 1:
                warm()
        else:
            out["foreign"] = out.get("foreign", 0) + 1

    if mode == "udp":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        out["rx_buffer_bytes"] = size_rcvbuf(sock, UDP_RCVBUF_BYTES)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(timeout_s)
        print(json.dumps({"ready": True, "port": sock.getsockname()[1]}), flush=True)
        flen = len(frames[0])
        try:
            while count[0] < total:
                d = sock.recv(65535)
                if len(d) == flen:
                    got(d)
                else:  # the bridge packs the frames of one radio/down sample into few datagrams
                    for f in split_frames(d) or [d]:
                        got(f)
        except socket.timeout:
            pass
        out["socket_drops"] = socket_drops(sock)
        sock.close()
    else:
        session = zenoh.open(session_config(connect=[port_or_endpoint]))

        def on_sample(sample: Any) -> None:
            got(sample.payload.to_bytes())
            if count[0] >= total:
                done.set()

        session.declare_subscriber(Keys(_VID).radio_down, on_sample)
        print(json.dumps({"ready": True}), flush=True)
        done.wait(timeout_s * 4)
        session.close()
    out["recv_t"] = recv_t
    print(json.dumps(out), flush=True)


def measure(frames: int = 20000, rate_hz: float | None = None, mode: str = "process",
            warmup: int = 500, timeout_s: float = 10.0) -> dict[str, Any]:
    """One run: ``frames`` frames through the bridge; returns rate, losses and latency percentiles.

    Parameters
    ----------
    frames : int
        Frames measured (after ``warmup`` unmeasured ones).
    rate_hz : float or None
        Publishing rate; None: as fast as possible. Pacing sleeps ~20 µs between
        checks and sends every frame that is due, each stamped just before its ``put``.
    mode : {"process", "inprocess", "direct", "emulator"}
        Bridge as a process, in this process, no bridge (Zenoh subscriber baseline), or the
        plant's link emulator (``interactive``) and the bridge as a process.
        The receiving ground station always runs in its own process.
    warmup : int
        Unmeasured frames sent first, one every 20 ms until the receiver has one (the whole
        path is up: subscriptions matched), then the rest at once.
    timeout_s : float
        The receiver stops after this long without a frame.

    Returns
    -------
    dict
        ``frames_sent``, ``frames_received`` (measured frames that reached the receiver
        byte-identical), ``frames_lost``, ``complete`` (none lost), ``frames_per_s`` (received
        frames over the time from the first put to the last arrival), ``latency_us`` (p50,
        p90, p99, max), ``receiver`` (its socket's buffer and kernel drops),
        ``warmup_until_path_up`` (warm-up frames put until one arrived), the bridge's final
        stats (not in direct mode) and, in emulator mode, ``plant`` (the plant's radio
        counters from its final summary: frames read, the radio socket's kernel drops and
        buffer, and the emulator's downlink counts).
    """
    if mode not in ("process", "inprocess", "direct", "emulator"):
        raise ValueError(f"mode must be process, inprocess, direct or emulator, got {mode!r}")
    keys = Keys(_VID)
    total = warmup + frames
    data = _frames(total)
    endpoint = free_tcp_endpoint()
    now = time.perf_counter_ns
    proc = bridge = None
    bridge_stats = None
    plant_summary: dict[str, Any] | None = None
    stderr_tails: dict[str, str] = {}  # what the plant and the bridge said (kept when frames are lost)
    sim = stepper = None
    if mode == "emulator":
        # the real plant with its link emulator on the interactive profile, kept stepping
        # by a minimal lockstep client; frames enter at its radio port as the flight
        # software's would, and leave on radio/down through the emulator
        sim = subprocess.Popen([sys.executable, "-m", "sitl", "run", "--scenario", "interactive",
                                "--hil", "tcp:127.0.0.1:0", "--radio", "udp:127.0.0.1:0",
                                "--zenoh-listen", endpoint, "--vehicle-id", _VID, "--duration", "86400"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert sim.stdout is not None  # stdout=PIPE
        listening = json.loads(sim.stdout.readline())
        stepper = subprocess.Popen([sys.executable, "-m", "sitl.minimal_client", listening["hil"]],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        radio_host, radio_port = listening["radio"].rsplit(":", 2)[-2:]
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.connect((radio_host, int(radio_port)))
        plant = None
        put: Callable[[bytes], object] = tx.send
    else:
        plant = zenoh.open(session_config(listen=[endpoint]))
        pub = plant.declare_publisher(keys.radio_down, congestion_control=zenoh.CongestionControl.BLOCK)
        put = pub.put
    rx = subprocess.Popen([sys.executable, "-c", "import sys; from gcs.bench_link import _receiver; "
                           "_receiver(sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))",
                           "zenoh" if mode == "direct" else "udp", endpoint, str(total), str(timeout_s)],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert rx.stdout is not None and rx.stderr is not None  # PIPE
    lines: queue.Queue[str] = queue.Queue()
    try:
        line = rx.stdout.readline()
        if not line:
            raise RuntimeError(f"receiver failed: {rx.stderr.read()}")
        ready = json.loads(line)
        stdout = rx.stdout

        def read_lines() -> None:
            for x in stdout:
                lines.put(x)

        threading.Thread(target=read_lines, daemon=True).start()
        if mode != "direct":
            target = f"udp:127.0.0.1:{ready['port']}"
            if mode in ("process", "emulator"):
                proc = subprocess.Popen([sys.executable, "-m", "gcs.bridge", "--zenoh-connect", endpoint,
                                         "--vehicle-id", _VID, "--endpoint", target],
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                assert proc.stdout is not None and proc.stderr is not None  # PIPE
                if not proc.stdout.readline():
                    raise RuntimeError(f"bridge failed: {proc.stderr.read()}")
            else:
                from gcs.bridge import GroundBridge

                bridge = GroundBridge(zenoh_connect=[endpoint], vehicle_id=_VID, endpoints=[target]).start()
        # warm-up: one frame every 20 ms until the receiver has one (every subscription on the
        # path is matched), then the rest of the warm-up at once
        i = 0
        while True:
            if i >= warmup:
                raise RuntimeError(f"no warm-up frame reached the receiver in {warmup} tries")
            put(data[i])
            i += 1
            try:
                if "warm" in json.loads(lines.get(timeout=0.02)):
                    break
            except queue.Empty:
                pass
        path_up_after = i  # frames put until one reached the receiver: the earlier ones may have
        # gone before a subscription on the path matched (a start-up race, not a loss of the link)
        while i < warmup:
            put(data[i])
            i += 1
        time.sleep(0.2)
        send_t = [0] * total
        t_start = now()
        if rate_hz:
            period = 1e9 / rate_hz
            i = warmup
            sleep = time.sleep
            while i < total:
                due = warmup + int((now() - t_start) / period) + 1
                if due > total:
                    due = total
                while i < due:
                    send_t[i] = now()
                    put(data[i])
                    i += 1
                sleep(20e-6)
        else:
            for i in range(warmup, total):
                send_t[i] = now()
                put(data[i])
        rx.wait(timeout=timeout_s * 5 + 30)
        try:
            result = json.loads(lines.get(timeout=10.0))
        except queue.Empty:
            raise RuntimeError(f"receiver gave no result: {rx.stderr.read()}") from None
        recv_t = result["recv_t"]
        got = [i for i in range(warmup, total) if recv_t[i]]
        lat = [(recv_t[i] - send_t[i]) / 1000.0 for i in got]
        t_end = max((recv_t[i] for i in got), default=t_start)
        report: dict[str, Any] = {
            "mode": mode,
            "rate_hz": rate_hz,
            "frames_sent": frames,
            "frames_received": len(got),
            "frames_lost": frames - len(got),
            "complete": len(got) == frames,
            "frames_per_s": round(len(got) / max(1e-9, (t_end - t_start) / 1e9), 1),
            "latency_us": _percentiles(lat),
            "receiver": {k: result.get(k) for k in ("rx_buffer_bytes", "socket_drops", "foreign") if k in result},
            "warmup_until_path_up": path_up_after,
        }
    finally:
        if rx.poll() is None:
            rx.kill()
            rx.communicate()
        if bridge is not None:
            bridge_stats = bridge.stats.as_dict()
            bridge.close()
        if proc is not None:
            proc.terminate()
            bridge_out, bridge_err = proc.communicate(timeout=20)
            stderr_tails["bridge"] = bridge_err[-2000:]
            out_lines = bridge_out.strip().splitlines()
            if out_lines:
                bridge_stats = json.loads(out_lines[-1]).get("stats")
        if plant is not None:
            plant.close()
        for p in (stepper, sim):
            if p is not None:
                if p.poll() is None:
                    p.terminate()
                sim_out, sim_err = p.communicate(timeout=20)  # an exited plant's report too
                if p is sim and isinstance(sim_err, str):
                    stderr_tails["plant"] = sim_err[-2000:]
                if p is sim and sim_out and sim_out.strip():
                    plant_summary = json.loads(sim_out.strip().splitlines()[-1])
    if bridge_stats is not None:
        report["bridge_stats"] = {k: v for k, v in bridge_stats.items() if k != "endpoints"}
    if not report["complete"]:
        report["stderr_tails"] = {k: v for k, v in stderr_tails.items() if v.strip()}
    if plant_summary is not None and "radio" in plant_summary:
        radio = plant_summary["radio"]
        down = radio.get("down", {})
        report["plant"] = {**radio.get("io", {}),
                           "emulator_down": {k: down.get(k) for k in ("offered_frames", "delivered_frames",
                                                                       "dropped_frames", "dropped")}}
    return report


#: The runs of ``sailplane bench link``: name -> (paced, mode; "bridge" is the --in-process choice).
RUNS = {
    "emulator_and_bridge_throughput": (False, "emulator"),
    "emulator_and_bridge_paced": (True, "emulator"),
    "bridge_throughput": (False, "bridge"),
    "bridge_paced": (True, "bridge"),
    "direct_zenoh_paced": (True, "direct"),
}


def main(argv: list[str] | None = None) -> int:
    from protocols.prog import typed_prog

    prog = typed_prog() or "python -m gcs.bench_link"
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON report")
    p.add_argument("--steps", type=int, default=50000, help="frames per measurement (default 50000)")
    p.add_argument("--rate", type=float, default=20000.0, help="paced run rate, frames/s (default 20000)")
    p.add_argument("--in-process", action="store_true", help="run the bridge in this process")
    p.add_argument("--only", action="append", choices=list(RUNS), metavar="RUN",
                   help=f"run only this one (repeatable; default all: {', '.join(RUNS)})")
    args = p.parse_args(argv)
    if args.steps <= 0:
        p.error(f"--steps must be > 0, got {args.steps}")
    bridge_mode = "inprocess" if args.in_process else "process"
    report: dict[str, Any] = {"command": " ".join(["sailplane bench link", *(sys.argv[1:] if argv is None else argv)])}
    for name, (paced, mode) in RUNS.items():
        if args.only and name not in args.only:
            continue
        report[name] = measure(args.steps, args.rate if paced else None, bridge_mode if mode == "bridge" else mode)
    b, d = report.get("bridge_paced", {}).get("latency_us"), report.get("direct_zenoh_paced", {}).get("latency_us")
    if b and d:
        report["bridge_added_latency_us"] = {k: round(b[k] - d[k], 1) for k in ("p50", "p99")}
    e = report.get("emulator_and_bridge_paced", {}).get("latency_us")
    if e:
        # the configured interactive latency is 0: everything measured is added
        report["emulator_and_bridge_added_latency_us"] = {k: e[k] for k in ("p50", "p99")}
    # every path here is lossless (the interactive profile, Zenoh with congestion control
    # BLOCK): a lost frame is a defect, and the bench fails
    lost = {name: r["frames_lost"] for name, r in report.items() if isinstance(r, dict) and r.get("frames_lost")}
    report["lossless"] = not lost
    report["frames_lost"] = lost
    if args.json:
        print(json.dumps(report))
    else:
        for name, r in report.items():
            print(f"{name}: {json.dumps(r)}")
    if lost:
        print(f"{prog}: frames lost on a lossless path: {lost}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
