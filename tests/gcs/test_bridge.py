"""The ground bridge (``python -m gcs.bridge``) between Zenoh radio keys and MAVLink UDP endpoints.

Each test plays the plant's side itself (a Zenoh peer listening on a free loopback port)
and the ground stations' (UDP links on ephemeral ports), and runs the bridge as a process.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from protocols.link import open_link
from protocols.mavlink import new_mav
from protocols.zenoh_net import Keys, encode_clock, free_tcp_endpoint, session_config

from gcs.bridge import GroundBridge, split_frames

VID = "t1"
KEYS = Keys(VID)


def _wait(pred, timeout=10.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


class Plant:
    """The plant's side of Zenoh: listens, publishes radio/down and sim/clock, records radio/up."""

    def __init__(self) -> None:
        self.endpoint = free_tcp_endpoint()
        self.session = zenoh.open(session_config(listen=[self.endpoint]))
        self.down = self.session.declare_publisher(KEYS.radio_down, congestion_control=zenoh.CongestionControl.BLOCK)
        self.clock = self.session.declare_publisher(KEYS.sim_clock, congestion_control=zenoh.CongestionControl.BLOCK)
        self.up: list[bytes] = []
        self._sub = self.session.declare_subscriber(KEYS.radio_up, lambda s: self.up.append(s.payload.to_bytes()))

    def wait_bridge(self) -> None:
        _wait(lambda: self.down.matching_status.matching and self.clock.matching_status.matching,
              what="the bridge's subscribers")

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def plant():
    p = Plant()
    yield p
    p.close()


@pytest.fixture
def stations():
    links = [open_link("udp:127.0.0.1:0", listen=True, source_system=255, source_component=190) for _ in range(2)]
    yield links
    for link in links:
        link.close()


def start_bridge(plant: Plant, stations, tlog: Path | None = None) -> tuple[subprocess.Popen, dict]:
    cmd = [sys.executable, "-m", "gcs.bridge", "--zenoh-connect", plant.endpoint, "--vehicle-id", VID]
    for st in stations:
        cmd += ["--endpoint", f"udp:127.0.0.1:{st.local_port}"]
    if tlog is not None:
        cmd += ["--tlog", str(tlog)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line, proc.stderr.read()
    ready = json.loads(line)
    assert ready["event"] == "ready"
    plant.wait_bridge()
    return proc, ready


def stop_bridge(proc: subprocess.Popen) -> dict:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    finished = json.loads(out.strip().splitlines()[-1])
    assert finished["event"] == "finished"
    return finished["stats"]


def frames(n: int, start: int = 0) -> list[bytes]:
    mav = new_mav(1, 1)
    out = []
    for i in range(start, start + n):
        if i % 3 == 0:
            msg = mav.heartbeat_encode(1, 3, 0, i, 4)  # MAV_TYPE_FIXED_WING, PX4 autopilot, custom_mode = i
        else:
            msg = mav.attitude_encode(i, 0.1 * i, -0.2, 0.3, 0.01, 0.02, 0.03)
        out.append(bytes(msg.pack(mav)))
    return out


def recv_n(link, n: int, timeout: float = 10.0) -> list:
    got: list = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got += link.recv(timeout_s=0.1)
    return got


def test_downlink_reaches_two_endpoints_in_order_byte_identical(plant, stations):
    proc, ready = start_bridge(plant, stations)
    try:
        assert [e["address"] for e in ready["endpoints"]] == [f"udp:127.0.0.1:{s.local_port}" for s in stations]
        sent = frames(200)
        for f in sent:
            plant.down.put(f)
        for st in stations:
            got = recv_n(st, len(sent))
            assert [bytes(m.get_msgbuf()) for m in got] == sent
            assert st.stats.rx_bad == 0
    finally:
        stats = stop_bridge(proc)
    assert stats["down_samples"] == stats["down_frames"] == 200
    assert stats["down_bytes"] == sum(map(len, sent))
    for ep in stats["endpoints"]:
        assert ep["tx_frames"] == 200 and ep["tx_errors"] == 0


def test_downlink_frames_failing_their_crc_are_dropped_counted_and_kept_out_of_the_tlog(plant, stations, tmp_path):
    """The radio emulator's bit errors (a high rate: about half the frames) reach the bridge;
    the stations get exactly the frames that came through intact, the tlog holds only those,
    and every corrupted one is counted. Before the CRC check the bridge forwarded and logged
    the corrupted frames whose lengths still split (most of them) as good."""
    from sitl.link_emulator import LinkEmulator, LinkParams, with_direction

    sent = frames(300)
    emu = LinkEmulator(with_direction(LinkParams.defaults("interactive"), bit_error_rate=2e-3), seed=1)
    for f in sent:
        emu.down.offer(f, 0)
    delivered = emu.down.deliver(0)
    assert len(delivered) == len(sent)
    corrupted = [d for d, f in zip(delivered, sent) if d != f]
    good = [d for d, f in zip(delivered, sent) if d == f]
    assert len(corrupted) == emu.down.stats.corrupted_frames and 100 < len(corrupted) < 200
    # and one sample of two frames, the second corrupted in its payload: the first goes on
    pair_bad = bytearray(sent[1])
    pair_bad[12] ^= 0x10
    pair = sent[0] + bytes(pair_bad)
    tlog = tmp_path / "down.tlog"
    proc, _ = start_bridge(plant, stations, tlog)
    try:
        plant.clock.put(encode_clock(1_000_000))
        for d in delivered:
            plant.down.put(d)
        plant.down.put(pair)
        for st in stations:  # what crossed the wire: the intact frames, in order, nothing else
            got: list[bytes] = []
            deadline = time.monotonic() + 10
            while len(got) < len(good) + 1 and time.monotonic() < deadline:
                got += st.recv_frames(timeout_s=0.1)
            assert got == good + [sent[0]]
            assert st.stats.rx_bad == 0 and st.stats.rx_bytes == sum(map(len, good)) + len(sent[0])
    finally:
        stats = stop_bridge(proc)
    assert stats["down_samples"] == len(delivered) + 1
    assert stats["down_corrupted"] + stats["down_malformed"] == len(corrupted) + 1
    assert stats["down_corrupted"] > 0 and stats["down_malformed"] > 0  # both kinds occur at this rate
    assert stats["down_corrupted_bytes"] + stats["down_malformed_bytes"] == sum(map(len, corrupted)) + len(pair_bad)
    for ep in stats["endpoints"]:
        assert ep["tx_frames"] == len(good) + 1
    assert [bytes(m.get_msgbuf()) for m in _read_tlog(tlog)] == good + [sent[0]]
    assert stats["tlog_frames"] == len(good) + 1


def test_uplink_frames_go_up_one_per_sample_and_garbage_is_counted(plant, stations):
    proc, ready = start_bridge(plant, stations)
    try:
        plant.down.put(frames(1)[0])  # the stations learn the bridge's reply ports
        for st in stations:
            assert recv_n(st, 1)
        gs = stations[0]
        cmd = gs.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        ping = gs.mav.ping_encode(123, 7, 0, 0)
        f1, f2 = bytes(cmd.pack(gs.mav)), bytes(ping.pack(gs.mav))
        gs.send_bytes(f1 + f2)  # two frames in one datagram: two samples
        _wait(lambda: len(plant.up) >= 2, what="two uplink frames")
        assert plant.up == [f1, f2]
        gs.send_bytes(b"\x00garbage, not MAVLink\xfd\x01")
        stations[1].send_bytes(b"junk" + f1[:-3])  # a truncated frame: bad too
        time.sleep(0.3)
        assert plant.up == [f1, f2]
        gs.send_bytes(b"zz" + f2)  # garbage before a good frame: the frame still goes up
        _wait(lambda: len(plant.up) >= 3, what="the frame after garbage")
        assert plant.up[2] == f2
    finally:
        stats = stop_bridge(proc)
    ep0, ep1 = stats["endpoints"]
    assert ep0["rx_frames"] == 3 and ep0["rx_bad"] == 2 and ep0["rx_bad_bytes"] > 0
    assert ep1["rx_frames"] == 0 and ep1["rx_bad"] == 1
    assert stats["up_frames"] == 3 and stats["up_bad"] == 3
    assert stats["up_bytes"] == len(f1) + 2 * len(f2)


def _read_tlog(path: Path) -> list:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    read = []
    while (m := log.recv_msg()) is not None:
        read.append(m)
    log.close()
    return read


def test_tlog_is_readable_by_pymavlink_with_sim_clock_stamps(plant, stations, tmp_path):
    """Each frame is stamped with the latest clock; the test waits for the bridge to have it."""
    tlog = tmp_path / "bridge.tlog"
    t1, t2 = 1_000_000, 7_504_000  # sim µs (lockstep steps are multiples of 4 µs)
    first, second = frames(5), frames(4, start=5)
    gs = stations[1]
    up = bytes(gs.mav.ping_encode(5, 0, 0, 0).pack(gs.mav))
    with GroundBridge(zenoh_connect=[plant.endpoint], vehicle_id=VID, tlog=tlog,
                      endpoints=[f"udp:127.0.0.1:{s.local_port}" for s in stations]) as bridge:
        plant.wait_bridge()
        plant.clock.put(encode_clock(t1))
        _wait(lambda: bridge.stats.sim_time_usec == t1, what="the first clock sample")
        for f in first:
            plant.down.put(f)
        for st in stations:
            assert len(recv_n(st, 5)) == 5
        plant.clock.put(encode_clock(t2))
        _wait(lambda: bridge.stats.sim_time_usec == t2, what="the second clock sample")
        for f in second:
            plant.down.put(f)
        for st in stations:
            assert len(recv_n(st, 4)) == 4
        gs.send_bytes(up)
        _wait(lambda: plant.up == [up], what="the uplink frame")
        _wait(lambda: bridge.stats.tlog_frames == 10, what="the uplink frame in the tlog")
    stats = bridge.stats
    assert stats.tlog_frames == 10
    assert stats.sim_time_usec == t2 and stats.clock_samples == 2

    read = _read_tlog(tlog)
    assert [bytes(m.get_msgbuf()) for m in read] == first + second + [up]
    assert [m.get_type() for m in read[:3]] == ["HEARTBEAT", "ATTITUDE", "ATTITUDE"]
    stamps = [m._timestamp for m in read]
    # The two low bits of a tlog stamp are pymavlink's link number: 0 downlink, 1 uplink.
    assert stamps == [t1 * 1e-6] * 5 + [t2 * 1e-6] * 4 + [(t2 | 1) * 1e-6]


def test_frames_before_the_first_clock_are_stamped_with_the_first_sim_time(plant, stations, tmp_path):
    """Never wall time, never backwards (the first frames of every tlog were wall-stamped)."""
    tlog = tmp_path / "early.tlog"
    t1 = 2_000_000
    early, late = frames(3), frames(2, start=3)
    proc, _ = start_bridge(plant, stations, tlog)
    try:
        for f in early:  # no clock yet: forwarded at once, held for the log
            plant.down.put(f)
        assert len(recv_n(stations[0], 3)) == 3
        plant.clock.put(encode_clock(t1))
        for f in late:  # before or after the bridge sees the clock: stamped t1 either way
            plant.down.put(f)
        assert len(recv_n(stations[0], 2)) == 2
    finally:
        stats = stop_bridge(proc)
    read = _read_tlog(tlog)
    assert [bytes(m.get_msgbuf()) for m in read] == early + late
    assert [m._timestamp for m in read] == [t1 * 1e-6] * 5
    # Zenoh does not order samples across keys: the late frames may reach the bridge before the clock
    assert 3 <= stats["tlog_held"] <= 5 and stats["tlog_frames"] == 5 and stats["tlog_hold_dropped"] == 0


def test_tlog_stamps_never_go_back_and_an_unclocked_log_starts_at_zero(plant, stations, tmp_path):
    tlog = tmp_path / "back.tlog"
    with GroundBridge(zenoh_connect=[plant.endpoint], vehicle_id=VID, tlog=tlog,
                      endpoints=[f"udp:127.0.0.1:{stations[0].local_port}"]) as bridge:
        plant.wait_bridge()
        plant.clock.put(encode_clock(8_000_000))
        _wait(lambda: bridge.stats.sim_time_usec == 8_000_000, what="the clock")
        plant.down.put(frames(1)[0])
        _wait(lambda: bridge.stats.tlog_frames == 1, what="the first frame in the tlog")
        plant.clock.put(encode_clock(4_000_000))  # a restarted plant
        _wait(lambda: bridge.stats.sim_time_usec == 4_000_000, what="the clock going back")
        plant.down.put(frames(1, start=1)[0])
        assert len(recv_n(stations[0], 2)) == 2
        _wait(lambda: bridge.stats.tlog_frames == 2, what="two frames in the tlog")
    assert [m._timestamp for m in _read_tlog(tlog)] == [8.0, 8.0]
    assert bridge.stats.clock_backwards == 1

    _wait(lambda: not plant.down.matching_status.matching, what="the first bridge to leave")
    unclocked = tmp_path / "unclocked.tlog"
    with GroundBridge(zenoh_connect=[plant.endpoint], vehicle_id=VID, tlog=unclocked,
                      endpoints=[f"udp:127.0.0.1:{stations[1].local_port}"]) as bridge:
        _wait(lambda: plant.down.matching_status.matching, what="the bridge's downlink subscriber")
        plant.down.put(frames(1)[0])
        assert len(recv_n(stations[1], 1)) == 1
    assert [m._timestamp for m in _read_tlog(unclocked)] == [0.0]
    assert bridge.stats.tlog_held == 1


def test_sigterm_leaves_no_process_and_frees_the_ports(plant, stations):
    proc, ready = start_bridge(plant, stations)
    ports = [e["local_port"] for e in ready["endpoints"]]
    stop_bridge(proc)
    assert proc.poll() is not None
    for port in ports:  # the bridge's reply ports can be bound again
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port))
    # the plant's side sees the bridge's subscriber go away
    _wait(lambda: not plant.down.matching_status.matching, what="the bridge to leave Zenoh")


def test_bad_endpoint_is_a_clear_error():
    run = subprocess.run([sys.executable, "-m", "gcs.bridge", "--endpoint", "tcp:127.0.0.1:5760"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "udp:HOST:PORT" in run.stderr
    run = subprocess.run([sys.executable, "-m", "gcs.bridge", "--zenoh-connect", "tcp/10.1.2.3:7447"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "non-loopback" in run.stderr


def test_sailplane_bridge_subcommand_runs_the_bridge():
    from shutil import which

    sailplane = which("sailplane", path=str(Path(sys.executable).parent)) or "sailplane"
    run = subprocess.run([sailplane, "--help"], capture_output=True, text=True, timeout=60)
    assert "bridge" in run.stdout
    run = subprocess.run([sailplane, "bridge", "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and "--zenoh-connect" in run.stdout and "--tlog" in run.stdout


def test_split_frames():
    a, b = frames(2)
    assert split_frames(a) == [a]
    assert split_frames(a + b) == [a, b]
    assert split_frames(a[:-1]) is None
    assert split_frames(b"") is None
    assert split_frames(b"garbage") is None


def test_in_process_bridge_stats_object(plant, stations):
    with GroundBridge(zenoh_connect=[plant.endpoint], vehicle_id=VID,
                      endpoints=[f"udp:127.0.0.1:{s.local_port}" for s in stations]) as bridge:
        plant.wait_bridge()
        plant.down.put(b"\x01\x02 not a frame")
        for f in frames(3):
            plant.down.put(f)
        assert len(recv_n(stations[0], 3)) == 3
        _wait(lambda: bridge.stats.down_samples == 4, what="four samples")
        # a sample is counted before it is sent to each endpoint in turn: wait for the last one
        _wait(lambda: bridge.stats.endpoints[1].tx_datagrams == 3, what="three datagrams to the second endpoint")
        st = bridge.stats
        assert st.down_frames == 3 and st.down_malformed == 1  # the malformed sample is not forwarded
        assert st.endpoints[1].tx_datagrams == 3
        assert json.loads(json.dumps(st.as_dict()))["down_frames"] == 3


def test_bench_helper_reports_rate_and_latency():
    from gcs.bench_link import measure

    report = measure(frames=2000, rate_hz=5000)
    assert report["frames_received"] == report["frames_sent"] == 2000
    assert report["frames_per_s"] > 0
    assert report["latency_us"]["p50"] <= report["latency_us"]["p99"]


def _pymavlink_overlay(root: Path) -> Path:
    """A private view of the installed pymavlink under ``root`` (symlinks, its dialect folders
    real), so that installing a dialect into it leaves the environment's copy untouched. It is
    pymavlink as shipped: our own dialect, which ``make venv`` installs, is left out."""
    import pymavlink

    real = Path(pymavlink.__file__).resolve().parent
    pkg = root / "pymavlink"
    pkg.mkdir(parents=True)
    for entry in real.iterdir():
        if entry.name != "dialects":
            (pkg / entry.name).symlink_to(entry)
    (pkg / "dialects").mkdir()
    for entry in (real / "dialects").iterdir():
        if entry.name in ("v10", "v20"):
            (pkg / "dialects" / entry.name).mkdir()
            for f in entry.iterdir():
                if f.name != "__pycache__" and not f.name.startswith("sailplane."):
                    (pkg / "dialects" / entry.name / f.name).symlink_to(f)
        else:
            (pkg / "dialects" / entry.name).symlink_to(entry)
    return pkg


def test_mavlogdump_decodes_our_messages_after_install_dialect(plant, stations, tmp_path):
    """``python -m protocols --install-dialect``, then pymavlink's own ``mavlogdump.py
    --dialect sailplane`` names SOARING_STATUS in a tlog the bridge wrote."""
    import os

    d = new_mav(1, 1)
    status = bytes(d.soaring_status_encode(4_000_000, 3, 1.5e6, -2.0, 0.04, 0.01, 7, 0.25, 900.0, 850.0).pack(d))
    tlog = tmp_path / "flight.tlog"
    with GroundBridge(zenoh_connect=[plant.endpoint], vehicle_id=VID, tlog=tlog,
                      endpoints=[f"udp:127.0.0.1:{stations[0].local_port}"]) as bridge:
        plant.wait_bridge()
        plant.clock.put(encode_clock(4_000_000))
        for f in frames(1) + [status]:
            plant.down.put(f)
        assert len(recv_n(stations[0], 2)) == 2
        _wait(lambda: bridge.stats.tlog_frames == 2, what="two frames in the tlog")

    site = tmp_path / "site"
    pkg = _pymavlink_overlay(site)
    env = {**os.environ, "PYTHONPATH": str(site)}
    env.pop("MAVLINK20", None)  # as a user's shell has it: mavutil starts with the v1.0 dialect
    mavlogdump = [sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"), "--dialect", "sailplane",
                  str(tlog)]
    before = subprocess.run(mavlogdump, capture_output=True, text=True, timeout=120, env=env)
    assert "SOARING_STATUS" not in before.stdout

    install = subprocess.run([sys.executable, "-m", "protocols", "--install-dialect", "--pymavlink-dir", str(pkg)],
                             capture_output=True, text=True, timeout=120)
    assert install.returncode == 0, install.stderr
    assert (pkg / "dialects" / "v20" / "sailplane.py").is_file()
    after = subprocess.run(mavlogdump, capture_output=True, text=True, timeout=120, env=env)
    assert after.returncode == 0, after.stderr
    lines = after.stdout.splitlines()
    assert len(lines) == 2 and "HEARTBEAT" in lines[0], after.stdout
    assert "SOARING_STATUS" in lines[1] and "cycle_index : 7" in lines[1], after.stdout
    status_check = subprocess.run([sys.executable, "-c", "from protocols.mavlink import installed_dialect_status; "
                                   f"print(installed_dialect_status({str(pkg)!r}))"],
                                  capture_output=True, text=True, timeout=60)
    assert status_check.stdout.strip() == "installed"


def test_frame_batches_are_forwarded_and_a_broken_batch_is_counted_with_its_whole_frames_kept(plant, stations):
    from protocols.zenoh_net import encode_frame_batch

    with GroundBridge(zenoh_connect=[plant.endpoint], vehicle_id=VID,
                      endpoints=[f"udp:127.0.0.1:{s.local_port}" for s in stations]) as bridge:
        plant.wait_bridge()
        fs = frames(6)
        (good,) = encode_frame_batch(fs[:3])
        (cut,) = encode_frame_batch(fs[3:])
        bad = bytearray(fs[0])
        bad[-1] ^= 0xFF  # a bit error: the CRC fails
        (with_bad,) = encode_frame_batch([bytes(bad), fs[1]])
        plant.down.put(good)
        plant.down.put(cut[:-5])  # the last frame truncated: frames 3 and 4 go on
        plant.down.put(with_bad)
        got = recv_n(stations[0], 6)
        assert [m.get_msgbuf() for m in got] == fs[:5] + [fs[1]]
        _wait(lambda: bridge.stats.endpoints[1].tx_frames == 6, what="six frames to the second endpoint")
        st = bridge.stats
        assert st.down_samples == 3 and st.down_batches == 3
        assert st.down_malformed == 1 and st.down_malformed_bytes == len(fs[5]) + 2 - 5
        assert st.down_corrupted == 1 and st.down_corrupted_bytes == len(bad)
        assert st.down_frames == 7  # 3 + 2 whole frames of the cut batch + 2
