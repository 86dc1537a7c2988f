"""``sailplane bench fuzz``: fuzz datagrams through a real socket into a port's real receiver.

``python -m gcs.bench_fuzz --port hil|radio|bridge --frames N [--seed S] [--json]`` feeds
N datagrams from :class:`protocols.fuzz.FrameFuzzer` (valid frames, frames with NaN/inf
and out-of-range fields, random bytes, truncations, bit flips; one kind at a time, equal
weights) into a running process, and reports frames/s, the process's rejections by
cause, what is unaccounted for, and crashes (must be 0).

``hil``
    The plant (``python -m sitl run --hil udp:127.0.0.1:0 --no-zenoh --steps K``), with this
    process as its flight software: each step it receives the ``HIL_SENSOR``, sends a batch
    of fuzz datagrams (HIL_ACTUATOR_CONTROLS and HEARTBEAT frames and their mutations) to the
    HIL port, then the step's valid answer. The fuzz frames carry the awaited stamp, so the
    first well-formed answer of a batch is the step's answer (NaN/inf controls included) and
    the rest, the bench's own answer too, are stale. The plant's ``finished`` report gives the causes
    (``bad_frames``: datagrams the parser rejected, ``wrong_stamp``, ``other_messages``,
    ``controls_nonfinite``: answers whose controls were NaN/inf, applied as neutral).
``radio``
    The same plant with its radio socket (``--radio udp:127.0.0.1:0``); the fuzz goes to the
    radio socket (what the flight software's radio would send: telemetry frames), the valid
    answers to the HIL port. Causes: ``radio_rx_bad`` (the plant's radio parser), and the
    frames offered to the emulated downlink.
``bridge``
    The ground bridge (``python -m gcs.bridge``) connected to a Zenoh peer of this process;
    this process is the ground tool at the bridge's UDP endpoint and sends the fuzz as its
    uplink (COMMAND_LONG, PARAM_SET, MISSION_ITEM_INT, HEARTBEAT and mutations). After each
    batch a marker frame (SYSTEM_TIME, not in the fuzz) is sent and waited for on ``radio/up``,
    so the socket never overflows. Causes: ``up_bad`` (datagrams with rejected bytes) against
    ``up_frames`` forwarded. Then the downlink: N fuzz samples published on ``radio/down``
    (as the radio emulator would), a marker after each batch waited for at the ground tool's
    socket; causes ``down_corrupted`` and ``down_malformed``, and what reached the ground tool
    parsed again there (``received_bad`` must be 0: nothing corrupted forwarded as good).

Accounting: every datagram sent is either decoded (one frame, of which the receiver may
reject the fields: counted by cause) or rejected by the parser (one ``bad`` count per
datagram). ``unaccounted`` = sent - decoded - rejected should be 0 (a random datagram that
happens to hold a valid frame and bad bytes counts both ways: it can go negative by a few).
A bit-flipped frame can still pass its CRC-16 (about 1 in 10^5 datagrams here, as on a real
link): such a frame is decoded, so "decoded" may exceed the valid kinds sent by that much.
A crash is the process exiting otherwise than at the end of its run, or its report missing.
Wall-clock timeouts here bound the bench's own I/O waits; they model nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from typing import Any

from protocols.fuzz import ACCEPTED_KINDS, KINDS, FrameFuzzer
from protocols.mavlink import FrameParser, dialect, new_mav

__all__ = ["PORTS", "main", "run_bridge", "run_plant"]

PORTS = ("hil", "radio", "bridge")
#: fuzz datagrams per lockstep step (hil, radio) or per marker (bridge)
BATCH = 50
_IO_TIMEOUT_S = 30.0  # bench I/O wait bound (wall clock): a process that stopped answering

_HIL_MESSAGES = ("HIL_ACTUATOR_CONTROLS", "HEARTBEAT")
_RADIO_MESSAGES = ("HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS", "COMMAND_ACK", "STATUSTEXT")
#: the bridge bench's markers come from their own system id (the fuzz is from 255/190)
_MARKER_SOURCE = (254, 191)
_BRIDGE_MESSAGES = ("COMMAND_LONG", "PARAM_SET", "MISSION_ITEM_INT", "HEARTBEAT")


def _machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} CPUs visible, Python {platform.python_version()}"


def _recv_sensor(sock: socket.socket, parser: FrameParser, sensor_id: int) -> int:
    """Block until a HIL_SENSOR arrives; its stamp."""
    deadline = time.monotonic() + _IO_TIMEOUT_S
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("the plant sent no HIL_SENSOR for 30 s")
        sock.settimeout(left)
        data = sock.recv(65536)
        for msg in parser.feed_datagram(data):
            if msg.get_msgId() == sensor_id:
                return int(msg.time_usec)


def _killed(proc: subprocess.Popen, exc: Exception) -> tuple[str, str]:
    """Kill ``proc`` after ``exc`` on our side; its stdout, and its stderr led by the error."""
    proc.kill()
    out, err = proc.communicate()
    return out, f"{type(exc).__name__}: {exc}\n{err}"


def _exit_summary(proc: subprocess.Popen, out: str, crashed: bool) -> tuple[dict, bool]:
    """The process's last stdout line as JSON (its ``finished`` record, or {}) and whether the
    run crashed: an error on our side, a non-zero exit, or no ``finished`` record."""
    lines = out.strip().splitlines()
    summary = json.loads(lines[-1]) if lines and lines[-1].startswith("{") else {}
    return summary, crashed or proc.returncode != 0 or summary.get("event") != "finished"


def _rate(frames: int, wall_s: float) -> float | None:
    """Frames per wall second, or None when the run did not finish (NaN) or took no time."""
    return round(frames / wall_s, 1) if wall_s == wall_s and wall_s > 0 else None


def run_plant(port: str, frames: int, seed: int = 0, batch: int = BATCH) -> dict:
    """Fuzz the plant's HIL (``port="hil"``) or radio (``"radio"``) socket; the report."""
    d = dialect()
    steps = -(-frames // batch) + 2  # the last two steps carry no fuzz: everything sent is read
    cmd = [sys.executable, "-m", "sitl", "run", "--scenario", "deploy", "--hil", "udp:127.0.0.1:0",
           "--no-zenoh", "--steps", str(steps), "--spin-us", "0"]
    if port == "radio":
        cmd += ["--radio", "udp:127.0.0.1:0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    fuzz = FrameFuzzer(_HIL_MESSAGES if port == "hil" else _RADIO_MESSAGES, seed=seed)
    sent: Counter[str] = Counter()
    answers = 0
    crashed = False
    try:
        listening = json.loads(proc.stdout.readline() or "{}")
        hil = listening["hil"].rsplit(":", 1)
        hil_addr = (hil[0].split(":", 1)[1], int(hil[1]))
        target = hil_addr
        if port == "radio":
            r = listening["radio"].rsplit(":", 1)
            target = (r[0].split(":", 1)[1], int(r[1]))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        fuzz_sock = sock
        if port == "radio":
            fuzz_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            fuzz_sock.bind(("127.0.0.1", 0))
        mav = new_mav(1, 1)
        parser = FrameParser(new_mav(0, 0))
        sock.sendto(bytes(mav.heartbeat_encode(1, 0, 0, 0, 0).pack(mav)), hil_addr)  # the plant learns its peer
        answers += 1
        sensor_id = d.MAVLINK_MSG_ID_HIL_SENSOR
        t0 = time.perf_counter()
        n = 0
        for step in range(steps):
            stamp = _recv_sensor(sock, parser, sensor_id)
            if port == "hil":
                fuzz.fields = {"time_usec": stamp}  # fuzz answers carry the awaited stamp: the plant judges them
            for _ in range(min(batch, frames - n) if step < steps - 2 else 0):
                kind, data = fuzz.next()
                fuzz_sock.sendto(data, target)
                sent[kind] += 1
                n += 1
            sock.sendto(bytes(mav.hil_actuator_controls_encode(stamp, [0.0] * 16, 0, 1).pack(mav)), hil_addr)
            answers += 1
        wall_s = time.perf_counter() - t0
        out, err = proc.communicate(timeout=_IO_TIMEOUT_S)
    except (TimeoutError, OSError, KeyError, ValueError, subprocess.TimeoutExpired) as exc:
        crashed = True
        out, err = _killed(proc, exc)
        wall_s = float("nan")
    summary, crashed = _exit_summary(proc, out, crashed)
    st = summary.get("stats", {})
    total = sum(sent.values())
    report: dict[str, Any] = {
        "benchmark": "fuzz", "port": port, "seed": seed, "frames": total,
        "sent_by_kind": {k: sent[k] for k in KINDS},
        "frames_per_s": _rate(total, wall_s),
        "crashes": int(crashed), "process_exit": proc.returncode,
        "answered_after_fuzz": (not crashed) and st.get("steps") == steps,
    }
    if port == "hil":
        decoded = st.get("controls_accepted", 0) + st.get("wrong_stamp", 0) + st.get("other_messages", 0)
        report["rejections"] = {"parser_bad": st.get("bad_frames", 0), "wrong_stamp": st.get("wrong_stamp", 0),
                                "other_messages": st.get("other_messages", 0),
                                "controls_nonfinite": st.get("controls_nonfinite", 0)}
        report["unaccounted"] = total + answers - decoded - st.get("bad_frames", 0)
    else:
        io = summary.get("radio", {}).get("io", {})
        offered = summary.get("radio", {}).get("down", {}).get("offered_frames")
        report["rejections"] = {"parser_bad": io.get("radio_rx_bad", 0)}
        report["downlink_offered"] = offered
        if isinstance(offered, int):
            report["unaccounted"] = total - offered - io.get("radio_rx_bad", 0)
    if crashed:
        report["stderr_tail"] = err.strip()[-800:]
    return report


def run_bridge(frames: int, seed: int = 0, batch: int = 4 * BATCH) -> dict:
    """Fuzz the ground bridge's uplink (a ground tool's UDP datagrams); the report."""
    import zenoh

    from protocols.zenoh_net import Keys, free_tcp_endpoint, session_config

    vid = "fuzz"
    endpoint = free_tcp_endpoint()
    session = zenoh.open(session_config(listen=[endpoint]))
    got = threading.Condition()
    up: Counter[str] = Counter()
    marker_id = dialect().MAVLINK_MSG_ID_SYSTEM_TIME
    seen = {"marker": 0}

    up_parser = FrameParser(new_mav(0, 0))

    def on_up(sample: Any) -> None:
        msgs = up_parser.feed_datagram(bytes(sample.payload.to_bytes()))
        with got:
            for msg in msgs:
                if msg.get_msgId() == marker_id and msg.get_srcSystem() == _MARKER_SOURCE[0]:
                    seen["marker"] = int(msg.time_unix_usec)
                else:
                    up["frames"] += 1
            got.notify_all()

    sub = session.declare_subscriber(Keys(vid).radio_up, on_up)
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    proc = subprocess.Popen([sys.executable, "-m", "gcs.bridge", "--zenoh-connect", endpoint, "--vehicle-id", vid,
                             "--endpoint", f"udp:127.0.0.1:{ground.getsockname()[1]}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    fuzz = FrameFuzzer(_BRIDGE_MESSAGES, seed=seed, source=(255, 190))
    mav = new_mav(*_MARKER_SOURCE)
    sent: Counter[str] = Counter()
    crashed = False
    marker_sends = 0
    markers = 1  # the marker sent next (SYSTEM_TIME.time_unix_usec); 0 is never sent
    err = ""
    try:
        ready = json.loads(proc.stdout.readline() or "{}")
        bridge_addr = ("127.0.0.1", int(ready["endpoints"][0]["local_port"]))
        t0 = time.perf_counter()
        n = 0
        while True:
            # marker first: the bridge's subscriber match may take a moment; wait for it
            ground.sendto(bytes(mav.system_time_encode(markers, 0).pack(mav)), bridge_addr)
            marker_sends += 1
            deadline = time.monotonic() + _IO_TIMEOUT_S
            with got:
                while seen["marker"] != markers:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise TimeoutError(f"marker {markers} not forwarded within 30 s")
                    if not got.wait(min(left, 0.2)) and markers == 1:
                        ground.sendto(bytes(mav.system_time_encode(markers, 0).pack(mav)), bridge_addr)
                        marker_sends += 1  # until the bridge's publisher has matched this subscriber
            markers += 1
            if n >= frames:
                break
            if markers == 2:
                t0 = time.perf_counter()
            for _ in range(min(batch, frames - n)):
                kind, data = fuzz.next()
                ground.sendto(data, bridge_addr)
                sent[kind] += 1
                n += 1
        wall_s = time.perf_counter() - t0
        down = _fuzz_downlink(session.declare_publisher(Keys(vid).radio_down), ground, frames, seed + 1, batch)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=_IO_TIMEOUT_S)
    except (TimeoutError, OSError, KeyError, ValueError, subprocess.TimeoutExpired) as exc:
        crashed = True
        out, err = _killed(proc, exc)
        wall_s = float("nan")
    finally:
        sub.undeclare()
        session.close()
        ground.close()
    summary, crashed = _exit_summary(proc, out, crashed)
    st = summary.get("stats", {})
    total = sum(sent.values())
    forwarded = st.get("up_frames", 0) - marker_sends
    report: dict[str, Any] = {
        "benchmark": "fuzz", "port": "bridge", "seed": seed, "frames": total,
        "sent_by_kind": {k: sent[k] for k in KINDS},
        "frames_per_s": _rate(total, wall_s),
        "crashes": int(crashed), "process_exit": proc.returncode,
        "answered_after_fuzz": (not crashed) and seen["marker"] == markers - 1,
        "rejections": {"parser_bad": st.get("up_bad", 0), "publish_errors": st.get("up_publish_errors", 0)},
        "forwarded": forwarded, "forwarded_seen_on_zenoh": up["frames"],
        "accepted_kinds_sent": sum(sent[k] for k in ACCEPTED_KINDS),
        "unaccounted": total - forwarded - st.get("up_bad", 0),
    }
    if down:
        # the samples the bridge saw, less the markers; each good frame forwarded, each other
        # dropped and counted (corrupted: a frame failing its check; malformed: a sample that
        # does not split into frames); what reached the ground tool must all be good frames
        seen_samples = st.get("down_samples", 0) - down["marker_sends"]
        report["downlink"] = {
            "frames": down["sent"], "sent_by_kind": down["sent_by_kind"], "frames_per_s": down["frames_per_s"],
            "samples_seen": seen_samples, "forwarded": st.get("down_frames", 0) - st.get("down_corrupted", 0) - down["marker_sends"],
            "rejections": {"corrupted": st.get("down_corrupted", 0), "malformed": st.get("down_malformed", 0)},
            "received_good": down["received_good"], "received_bad": down["received_bad"],
            "lost": down["sent"] - seen_samples,
        }
        report["answered_after_fuzz"] = report["answered_after_fuzz"] and down["answered"]
    if crashed:
        report["stderr_tail"] = err.strip()[-800:]
    return report


def _fuzz_downlink(pub: Any, ground: socket.socket, frames: int, seed: int, batch: int) -> dict:
    """The bridge's downlink: fuzz samples on ``radio/down`` (as the radio emulator would put
    them), a marker after each batch waited for at the ground tool's socket."""
    fuzz = FrameFuzzer(_RADIO_MESSAGES, seed=seed)
    mav = new_mav(*_MARKER_SOURCE)
    parser = FrameParser(new_mav(0, 0))
    marker_id = dialect().MAVLINK_MSG_ID_SYSTEM_TIME
    sent: Counter[str] = Counter()
    good = marker_sends = 0
    marker, n, t0 = 1, 0, time.perf_counter()

    def wait_marker(k: int) -> None:
        nonlocal good, marker_sends
        deadline = time.monotonic() + _IO_TIMEOUT_S
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"downlink marker {k} not forwarded within 30 s")
            ground.settimeout(min(left, 0.2))
            try:
                data = ground.recv(65536)
            except TimeoutError:
                if k == 1:  # the bridge's subscriber may not have matched this publisher yet
                    pub.put(bytes(mav.system_time_encode(k, 0).pack(mav)))
                    marker_sends += 1
                continue
            for msg in parser.feed_datagram(data):
                if msg.get_msgId() == marker_id and msg.get_srcSystem() == _MARKER_SOURCE[0]:
                    if int(msg.time_unix_usec) == k:
                        return
                else:
                    good += 1

    while True:
        pub.put(bytes(mav.system_time_encode(marker, 0).pack(mav)))
        marker_sends += 1
        wait_marker(marker)
        marker += 1
        if n >= frames:
            break
        if marker == 2:
            t0 = time.perf_counter()
        for _ in range(min(batch, frames - n)):
            kind, data = fuzz.next()
            pub.put(data)
            sent[kind] += 1
            n += 1
    wall_s = time.perf_counter() - t0
    return {"sent": n, "sent_by_kind": {k: sent[k] for k in KINDS}, "marker_sends": marker_sends,
            "frames_per_s": round(n / wall_s, 1) if wall_s > 0 else None, "received_good": good,
            "received_bad": parser.bad, "answered": True}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sailplane bench fuzz", description=__doc__.split("\n\n")[0])
    p.add_argument("--port", choices=PORTS, action="append", help="port to fuzz (repeatable; default all)")
    p.add_argument("--frames", type=int, default=100_000, help="fuzz datagrams per port (default 100000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON report")
    args = p.parse_args(argv)
    if args.frames <= 0:
        p.error(f"--frames must be > 0, got {args.frames}")
    results = []
    for port in args.port or PORTS:
        results.append(run_bridge(args.frames, args.seed) if port == "bridge" else run_plant(port, args.frames, args.seed))
    report = {"benchmark": "fuzz", "command": "sailplane bench fuzz " + " ".join(argv if argv is not None else sys.argv[1:]),
              "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "machine": _machine(),
              "ports": results, "crashes": sum(r["crashes"] for r in results)}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for r in results:
            print(f"{r['port']}: {r['frames']} frames, {r['frames_per_s']} frames/s, rejections {r['rejections']}, "
                  f"unaccounted {r.get('unaccounted')}, crashes {r['crashes']}")
    return 1 if report["crashes"] else 0


if __name__ == "__main__":
    sys.exit(main())
