"""The plant as a real process: lockstep over TCP and a pty serial pair, bad input, Zenoh."""

import hashlib
import json
import os
import struct
import subprocess
import sys

import pytest
import zenoh

from protocols.link import open_link
from protocols.mavlink import dialect
from protocols.zenoh_net import Keys, decode_clock, decode_truth, free_tcp_endpoint, session_config
from sitl.minimal_client import run_minimal_client
from support.null_modem import NullModem

STEPS = 10_000


class PlantProcess:
    """``python -m sitl run`` as a child process; reads its JSON events from stdout."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl", "run", *args], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"plant did not start: {self.proc.stderr.read()}")
        self.listening = json.loads(line)

    def finished(self, timeout_s: float = 120.0) -> dict:
        out, err = self.proc.communicate(timeout=timeout_s)
        assert self.proc.returncode == 0, err
        return json.loads(out.strip().splitlines()[-1])

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


@pytest.fixture
def plant_factory():
    started = []

    def start(*args: str) -> PlantProcess:
        p = PlantProcess(*args)
        started.append(p)
        return p

    yield start
    for p in started:
        p.kill()


def test_lockstep_over_tcp_completes_ten_thousand_steps(plant_factory):
    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--steps", str(STEPS))
    result = run_minimal_client(plant.listening["hil"], STEPS)
    summary = plant.finished()
    assert result.steps == STEPS
    assert (result.first_stamp_us, result.last_stamp_us) == (0, (STEPS - 1) * 4000)
    assert result.duplicates == 0 and result.out_of_order == 0
    assert summary["stats"]["steps"] == STEPS
    assert summary["stats"]["controls_accepted"] == STEPS
    assert summary["stats"]["wrong_stamp"] == 0
    assert summary["sim_time_s"] == pytest.approx(STEPS * 0.004)
    # 5 Hz navigation fixes on the sim-time grid: one per 50 steps
    assert result.gps_frames == STEPS // 50


def test_lockstep_over_a_pty_serial_pair_completes_ten_thousand_steps(plant_factory):
    cable = NullModem()
    try:
        plant = plant_factory("--hil", f"serial:{cable.a}:921600", "--no-zenoh", "--steps", str(STEPS))
        client = open_link(f"serial:{cable.b}:921600", listen=False, source_system=1, source_component=1)
        # no busy-polling: the cable pump shares this process (and its GIL)
        result = run_minimal_client("", STEPS, link=client, spin_s=0.0)
        summary = plant.finished()
        client.close()
    finally:
        cable.close()
    assert result.steps == STEPS
    assert result.duplicates == 0
    assert summary["stats"]["controls_accepted"] == STEPS
    assert summary["stats"]["bad_frames"] == 0


def test_lockstep_over_udp(plant_factory):
    plant = plant_factory("--hil", "udp:127.0.0.1:0", "--no-zenoh", "--steps", "2000")
    result = run_minimal_client(plant.listening["hil"], 2000)
    summary = plant.finished()
    assert result.steps == 2000 and result.first_stamp_us == 0
    assert summary["stats"]["controls_accepted"] == 2000


def _answer_all(client, mod, until_stamp_us: int, skip_first: bool = False) -> list[int]:
    """Answer every HIL_SENSOR up to ``until_stamp_us``; the stamps seen, in order. ``skip_first``:
    leave the first frame unanswered (the client was not ready for it)."""
    seen: list[int] = []
    while not seen or seen[-1] < until_stamp_us:
        msgs = client.recv(10.0)
        assert msgs, "plant stalled"
        for msg in msgs:
            if msg.get_msgId() != mod.MAVLINK_MSG_ID_HIL_SENSOR:
                continue
            seen.append(msg.time_usec)
            if not (skip_first and len(seen) == 1):
                client.send(client.mav.hil_actuator_controls_encode(msg.time_usec, [0.0] * 16, 128, 1))
    return seen


def test_realtime_mode_paces_to_the_wall_clock(plant_factory):
    """0.5 s of sim time may not finish in less than 0.5 s of wall time (lockstep would)."""
    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--realtime", "--duration", "0.5")
    client = open_link(plant.listening["hil"], listen=False, source_system=1, source_component=1)
    _answer_all(client, dialect(), 496_000)
    summary = plant.finished()
    client.close()
    assert summary["sim_time_s"] == pytest.approx(0.5)
    assert summary["wall_time_s"] >= 0.5 - 0.004


def test_realtime_starts_with_the_clients_first_answer(plant_factory):
    """The plant does not fly the vehicle before the flight software is there: the first frame
    is sent again (not the next step's) until it is answered, and the pacing starts from then."""
    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--realtime", "--duration", "0.2")
    client = open_link(plant.listening["hil"], listen=False, source_system=1, source_component=1)
    seen = _answer_all(client, dialect(), 196_000, skip_first=True)
    summary = plant.finished()
    client.close()
    assert seen[:2] == [0, 0]  # the first frame, unanswered, then its resend: time stood still
    assert summary["stats"]["first_controls_step"] == 0 and summary["stats"]["resends"] >= 1
    assert summary["sim_time_s"] == pytest.approx(0.2)


def test_realtime_counts_the_steps_flown_without_the_previous_frames_answer(plant_factory):
    """Real time does not wait: a client that stops answering leaves every later step without
    the answer to the frame before it, each counted, as one run of misses."""
    mod = dialect()
    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--realtime", "--duration", "0.4")
    client = open_link(plant.listening["hil"], listen=False, source_system=1, source_component=1)
    answered = 0
    while answered < 10:  # the first ten frames, at once; then silence
        for msg in client.recv(10.0):
            if msg.get_msgId() == mod.MAVLINK_MSG_ID_HIL_SENSOR and answered < 10:
                client.send(client.mav.hil_actuator_controls_encode(msg.time_usec, [0.0] * 16, 128, 1))
                answered += 1
    summary = plant.finished()
    client.close()
    stats = summary["stats"]
    assert stats["controls_accepted"] == 10
    # 100 steps: frames 10..99 unanswered, so at least the steps after frame 10 are misses in a row
    assert stats["realtime_longest_miss_steps"] >= 100 - 12
    assert stats["realtime_missed_steps"] >= stats["realtime_longest_miss_steps"]


def test_wrong_stamps_and_garbage_are_counted_and_do_not_stall_the_plant(plant_factory):
    mod = dialect()
    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--steps", "300")
    link = open_link(plant.listening["hil"], listen=False, source_system=1, source_component=1)
    mav = link.mav
    answered, wrong, garbage = 0, 0, 0
    while answered < 300:
        msgs = link.recv(10.0)
        assert msgs, "plant stalled"
        for msg in msgs:
            if msg.get_msgId() != mod.MAVLINK_MSG_ID_HIL_SENSOR:
                continue
            stamp = msg.time_usec
            if answered % 10 == 0:
                # a stale stamp, a future stamp, then raw garbage and a frame with a bad CRC
                link.send(mav.hil_actuator_controls_encode(stamp + 4000, [0.0] * 16, 128, 1))
                link.send(mav.hil_actuator_controls_encode(max(stamp - 4000, 1), [0.0] * 16, 128, 1))
                wrong += 2
                bad = bytearray(mav.hil_actuator_controls_encode(stamp, [0.5] * 16, 128, 1).pack(mav))
                bad[-1] ^= 0xFF
                link.send_bytes(b"\x00\xfd\x13garbage\xff" + bytes(bad))
                garbage += 1
            link.send(mav.hil_actuator_controls_encode(stamp, [0.0] * 16, 128, 1))
            answered += 1
    summary = plant.finished()
    link.close()
    stats = summary["stats"]
    assert stats["steps"] == 300
    assert stats["controls_accepted"] == 300
    assert stats["wrong_stamp"] == wrong
    assert stats["bad_frames"] >= garbage


def test_plant_keeps_running_when_the_client_reconnects(plant_factory):
    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--steps", "400")
    first = run_minimal_client(plant.listening["hil"], 150)
    second = run_minimal_client(plant.listening["hil"], 250)
    summary = plant.finished()
    assert first.last_stamp_us == 149 * 4000
    # the second client is re-sent the step the first one left unanswered
    assert second.first_stamp_us == 150 * 4000
    assert summary["stats"]["steps"] == 400
    assert summary["stats"]["client_connects"] == 2


def test_same_seed_gives_byte_identical_sensor_streams_over_the_wire(plant_factory):
    streams = []
    for _ in range(2):
        plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--steps", "2000")
        streams.append(run_minimal_client(plant.listening["hil"], 2000, keep_frames=True).sensor_frames)
        plant.finished()
    assert len(streams[0]) == 2000
    assert streams[0] == streams[1]


def _wire_digest(address: str, steps: int, script) -> str:
    """SHA-256 of what crossed the wire, as the plant's ``hil_sha256`` states it: per step the
    HIL_GPS (when one came) and HIL_SENSOR bytes, then the controls answered (float32 on the wire)."""
    link = open_link(address, listen=False, source_system=1, source_component=1)
    link.spin_s = 0.001
    mav, d = link.mav, dialect()
    link.send(mav.heartbeat_encode(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, 0, 0, d.MAV_STATE_ACTIVE))
    h, answered, pending = hashlib.sha256(), 0, b""
    try:
        while answered < steps:
            msgs = link.recv(30.0)
            assert msgs, "no frame from the plant"
            for msg in msgs:
                pending += bytes(msg.get_msgbuf())
                if msg.get_msgId() != d.MAVLINK_MSG_ID_HIL_SENSOR:
                    continue
                roll, pitch, yaw = (struct.unpack("<f", struct.pack("<f", v))[0] for v in script(msg.time_usec))
                h.update(pending + struct.pack("<3d", roll, pitch, yaw))
                pending = b""
                link.send(mav.hil_actuator_controls_encode(msg.time_usec, [roll, pitch, yaw] + [0.0] * 13, 128, 1))
                answered += 1
    finally:
        link.close()
    return h.hexdigest()


def test_the_hil_digest_is_what_crossed_the_wire_and_differs_when_anything_does(plant_factory):
    def run(*args, script=lambda t: (0.1, -0.05, 0.0)):
        plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--steps", "1500", *args)
        seen = _wire_digest(plant.listening["hil"], 1500, script)
        summary = plant.finished()
        assert summary["hil_steps"] == 1500
        assert summary["hil_sha256"] == seen  # the plant's digest is the wire's
        return seen

    a, b = run(), run()
    assert a == b
    assert run(script=lambda t: (0.1, -0.05, 0.0) if t != 800 * 4000 else (0.1, -0.05, 1e-3)) != a  # one step
    assert run("--scenario", "cruise") != a


def test_clock_and_truth_are_published_on_zenoh(plant_factory):
    endpoint = free_tcp_endpoint()
    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--zenoh-listen", endpoint, "--steps", "2500",
                          "--vehicle-id", "hil-test")
    keys = Keys("hil-test")
    clocks, truths = [], []
    with zenoh.open(session_config(connect=[endpoint])) as session:
        session.declare_subscriber(keys.sim_clock, lambda s: clocks.append(decode_clock(s.payload.to_bytes())))
        session.declare_subscriber(keys.sim_truth, lambda s: truths.append(decode_truth(s.payload.to_bytes())))
        # the plant waits in lockstep for this client, so nothing runs before we subscribe
        result = run_minimal_client(plant.listening["hil"], 2500)
        summary = plant.finished()
    assert result.steps == 2500
    assert summary["stats"]["clock_published"] == 2500 // 5
    assert clocks, "no sim/clock sample arrived"
    assert clocks == sorted(clocks) and clocks[-1] == 2495 * 4000
    assert truths and truths[-1].time_usec == clocks[-1]
    assert 1000_000 < truths[-1].alt < 1_900_000  # mm: the vehicle is still flying


def _flight_software(hil_address: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "flight_sw", "run", "--hil", hil_address],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_an_idle_client_cannot_block_the_flight_software(plant_factory):
    """A client that connects first and never sends is replaced by the next connection."""
    import socket

    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--steps", "1000")
    host, port = plant.listening["hil"].removeprefix("tcp:").rsplit(":", 1)
    idle = socket.create_connection((host, int(port)))
    idle.settimeout(120.0)
    assert idle.recv(1)  # the plant serves it (sends it step 0) before the real client comes
    fsw = _flight_software(plant.listening["hil"])
    try:
        summary = plant.finished()
        fsw_out, fsw_err = fsw.communicate(timeout=60)
    finally:
        if fsw.poll() is None:
            fsw.kill()
            fsw.communicate()
        idle.close()
    stats = summary["stats"]
    assert stats["steps"] == 1000 and stats["controls_accepted"] == 1000
    assert stats["client_connects"] == 2 and stats["client_takeovers"] == 1
    finished = json.loads(fsw_out.strip().splitlines()[-1])
    assert finished["steps"] == 1000, fsw_err


def test_the_plant_counts_a_gap_in_the_clients_sequence(plant_factory):
    """Answers carry advancing seqs; one answer's seq skipped (a frame lost on the line) is one gap."""
    from protocols.framing import pack

    plant = plant_factory("--hil", "tcp:127.0.0.1:0", "--no-zenoh", "--steps", "300")
    link = open_link(plant.listening["hil"], listen=False, source_system=1, source_component=1)
    mav, answered = link.mav, 0
    while answered < 300:
        msgs = link.recv(10.0)
        assert msgs, "plant stalled"
        for msg in msgs:
            if msg.get_type() != "HIL_SENSOR":
                continue
            if answered == 100:
                pack(mav, mav.hil_actuator_controls_encode(msg.time_usec, [0.0] * 16, 128, 1))  # lost
            link.send_bytes(pack(mav, mav.hil_actuator_controls_encode(msg.time_usec, [0.0] * 16, 128, 1)))
            answered += 1
    summary = plant.finished()
    link.close()
    assert summary["stats"]["controls_accepted"] == 300
    assert (summary["stats"]["seq_gaps"], summary["stats"]["seq_lost"]) == (1, 1)


def test_the_flight_software_counts_a_gap_in_the_plants_sequence():
    """A stand-in plant (a real TCP server) sends HIL_SENSOR with one seq skipped."""
    from protocols.framing import pack

    server = open_link("tcp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
    fsw = _flight_software(f"tcp:127.0.0.1:{server.local_port}")
    try:
        while not server.connected():  # the flight software designs its controller, then connects
            server.recv(0.1)
            assert fsw.poll() is None, fsw.communicate()[1]
        mav = server.mav
        answers = 0
        for k in range(50):
            frame = pack(mav, mav.hil_sensor_encode(4000 * k, 0.0, 0.0, -3.7, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                    6.0, 0.5, 2000.0, -60.0, 0x1E3F, 0))
            if k == 20:
                continue  # lost on the line (the next step's frame comes anyway)
            server.send_bytes(frame)
            while True:  # lockstep: wait for the answer to this stamp
                msgs = server.recv(60.0)
                assert msgs, "flight software did not answer"
                if any(m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == 4000 * k for m in msgs):
                    answers += 1
                    break
        server.close()
        out, err = fsw.communicate(timeout=60)
    finally:
        server.close()
        if fsw.poll() is None:
            fsw.kill()
            fsw.communicate()
    assert answers == 49
    finished = json.loads(out.strip().splitlines()[-1])
    assert (finished["hil_seq_gaps"], finished["hil_seq_lost"]) == (1, 1), err


def test_every_message_of_a_read_is_counted_and_nonfinite_controls_are_neutral_and_counted(plant_factory):
    """Fuzz found it: messages read together with the accepted answer (one datagram holding
    the answer, a HEARTBEAT and a repeated answer) went uncounted, and NaN/inf controls were
    applied without a count."""
    mod = dialect()
    steps = 40
    plant = plant_factory("--hil", "udp:127.0.0.1:0", "--no-zenoh", "--steps", str(steps), "--spin-us", "0")
    link = open_link(plant.listening["hil"], listen=False, source_system=1, source_component=1)
    mav = link.mav
    link.send(mav.heartbeat_encode(1, 0, 0, 0, 0))  # the plant learns its peer from this datagram
    answered = 0
    while answered < steps:
        msgs = link.recv(10.0)
        assert msgs, "plant stalled"
        for msg in msgs:
            if msg.get_msgId() != mod.MAVLINK_MSG_ID_HIL_SENSOR:
                continue
            controls = [float("nan") if answered % 2 else float("inf")] + [0.0] * 15
            answer = bytes(mav.hil_actuator_controls_encode(msg.time_usec, controls, 128, 1).pack(mav))
            extra = bytes(mav.heartbeat_encode(1, 0, 0, 0, 0).pack(mav))
            link.send_bytes(answer + extra + answer)  # one datagram: three frames, one read
            answered += 1
    summary = plant.finished()
    link.close()
    stats = summary["stats"]
    assert stats["steps"] == steps
    assert stats["controls_accepted"] == steps
    assert stats["other_messages"] == steps + 1  # each step's HEARTBEAT and the first one
    assert stats["wrong_stamp"] == steps  # each step's repeated answer
    assert stats["controls_nonfinite"] == steps
    assert summary["final_altitude_m"] is not None  # the plant's state stayed finite
