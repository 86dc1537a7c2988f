"""The plant's test-harness channel: fault/set and sim/hold, in process and over a real Zenoh
session against the real plant process (``python -m sitl run``) with a hand-stepped HIL client."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
from types import SimpleNamespace

import pytest
import zenoh

from protocols.link import Link, open_link
from protocols.mavlink import dialect
from protocols.zenoh_net import (FaultAck, Keys, LinkAck, SimHeld, decode_fault_ack, decode_sim_held,
                                 encode_fault_set, encode_sim_hold, free_tcp_endpoint, session_config)
from sitl.faults import FaultInjector
from sitl.harness import Harness
from sitl.plant import ALL_FIELDS_UPDATED

S = 1_000_000
DT_US = 4000
GYRO_BITS = 0x38
WALL_S = 20.0  # wall guard of every wait on the plant process: only a dead plant hits it


# -- in process -------------------------------------------------------------------------------

def test_a_scheduled_fault_is_acknowledged_then_applied_at_its_sim_time():
    h = Harness(FaultInjector(0))
    ack = h.request_fault("gyro", "off", 10 * DT_US, at_s=0.1, request_id="f1")
    assert ack == FaultAck("f1", "scheduled", None, 10 * DT_US, "gyro", "off")
    for k in range(11, 25):
        h.poll(k * DT_US)
        assert h.last_fault_ack == ack
    h.poll(25 * DT_US)  # 0.1 s
    assert h.last_fault_ack == FaultAck("f1", "applied", None, 100_000, "gyro", "off")
    assert h.faults.failure("gyro").type == "off"
    again = h.request_fault("gyro", "off", 30 * DT_US, at_s=0.1, request_id="f1")  # a repeat: answered, not reapplied
    assert again == h.last_fault_ack and h.faults.applied == 1


def test_a_bad_fault_request_is_rejected_with_the_reason_and_counted():
    h = Harness(FaultInjector(0))
    ack = h.request_fault("gyro", "delayed", 0, params={"delay_s": 100}, request_id="f2")
    assert ack == FaultAck("f2", "rejected", "fault/set: param 'delay_s': must be > 0 and <= 60, got 100", 0,
                           "gyro", "delayed")
    h._handle_fault_set(b'{"id": "f3", "unit": "gyro", "type": "off", "instance": 1}', 0)
    assert h.last_fault_ack.reason == "fault/set: instance 1: the vehicle has one gyro (instance 0)"
    h._handle_fault_set(b"not json", 0)
    assert h.last_fault_ack.request_id is None and h.faults_rejected == 3 and h.faults.applied == 0
    assert h.snapshot()["rejected"] == 3


def test_holds_are_scheduled_reached_resumed_and_refused_when_they_make_no_sense():
    h = Harness(FaultInjector(0))
    assert h.request_hold(0, resume=True, request_id="r0").status == "rejected"
    assert h.request_hold(0, at_s=0.008, request_id="h1") == SimHeld("h1", "scheduled", None, 0)
    assert not h.hold_due(4000) and h.hold_due(8000) and h.held
    assert h.request_hold(8000, request_id="h2").reason == "sim/hold: already held by h1"
    assert h.request_hold(8000, at_s=1.0, request_id="h3").status == "scheduled"  # a later one, while held
    assert not h.poll_held(8000)
    assert h.request_hold(8000, resume=True, request_id="r1") == SimHeld("r1", "resumed", None, 8000)
    assert h.poll_held(8000) and not h.hold_due(8000)
    snap = h.snapshot()["holds"]
    assert (snap["held"], snap["resumed"], snap["rejected"]) == (1, 1, 2)
    assert snap["log"] == [{"id": "h1", "held_s": 0.008, "resumed_s": 0.008}]
    assert snap["scheduled"] == [{"id": "h3", "at_s": 1.0}]


class FakeSession:
    """A Zenoh session's declare_publisher / declare_subscriber, in memory."""

    def __init__(self) -> None:
        self.published: list[tuple[str, bytes]] = []
        self.callbacks: dict[str, object] = {}

    def declare_publisher(self, key, **_options):
        return SimpleNamespace(put=lambda payload, attachment=None: self.published.append((key, payload)),
                               undeclare=lambda: None)

    def declare_subscriber(self, key, callback):
        self.callbacks[key] = callback
        return SimpleNamespace(undeclare=lambda: None)

    def deliver(self, key: str, payload: bytes) -> None:
        self.callbacks[key](SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload)))


def test_requests_arrive_on_the_keys_and_a_held_plant_repeats_its_answer():
    session, keys = FakeSession(), Keys("sp1")
    h = Harness(FaultInjector(0), zenoh_session=session)
    session.deliver(keys.sim_hold, encode_sim_hold("h1", at_s=0.004))
    session.deliver(keys.fault_set, encode_fault_set("nav", "off", "f1"))
    h.poll(0)  # handled once per step, in the caller's thread
    assert [(k, decode_fault_ack(p) if k == keys.fault_ack else decode_sim_held(p)) for k, p in session.published] \
        == [(keys.fault_ack, FaultAck("f1", "applied", None, 0, "nav", "off")),
            (keys.sim_held, SimHeld("h1", "scheduled", None, 0))]
    assert h.hold_due(4000)
    h.keepalive()
    h.keepalive()
    assert [decode_sim_held(p) for _, p in session.published[2:]] == [SimHeld("h1", "held", None, 4000)] * 3


def test_a_link_change_at_a_sim_time_is_scheduled_then_applied_then(bridge):
    ack = bridge.apply_changes({"light_time_s": 3.0}, 1 * S, request_id="l1", at_s=5.0)
    assert ack == LinkAck("l1", "scheduled", None, 1 * S)
    bad = bridge.apply_changes({"loss_good": 7}, 1 * S, request_id="l2", at_s=5.0)
    assert bad.status == "rejected" and "link.loss_good: must be <= 1" in bad.reason  # refused at once
    bridge.poll(4_996_000)
    assert bridge.emulator.params.light_time_s == 0.0 and bridge.last_ack.request_id == "l2"
    bridge.poll(5 * S)
    assert bridge.last_ack == LinkAck("l1", "applied", None, 5 * S)
    assert bridge.emulator.params.light_time_s == 3.0
    assert bridge.snapshot(5 * S)["changes"]["last"]["time_us"] == 5 * S


# -- the plant process over Zenoh --------------------------------------------------------------

class Client:
    """A HIL client stepped by the test: each :meth:`step` answers one new HIL_SENSOR."""

    def __init__(self, address: str) -> None:
        self.d = dialect()
        self.link: Link = open_link(address, listen=False, source_system=1, source_component=1)
        self.last: int | None = None

    def next_frame(self, timeout_s: float | None = None):
        """The next HIL_SENSOR with a new stamp; None if the plant closed the connection or, with
        ``timeout_s``, none came within it (wall)."""
        while True:
            msgs = self.link.recv(WALL_S if timeout_s is None else timeout_s)
            if not msgs:
                assert timeout_s is not None or not self.link.connected(), "the plant sent nothing"
                return None
            for m in msgs:
                if m.get_msgId() == self.d.MAVLINK_MSG_ID_HIL_SENSOR and m.time_usec != self.last:
                    self.last = m.time_usec
                    return m

    def answer(self) -> None:
        mav = self.link.mav
        self.link.send(mav.hil_actuator_controls_encode(self.last, [0.0] * 16, 128, 1))

    def close(self) -> None:
        self.link.close()


class Ground:
    """The test's Zenoh session: publishes requests, queues the plant's answers."""

    def __init__(self, endpoint: str) -> None:
        keys = Keys("sp1")
        self.session = zenoh.open(session_config(connect=[endpoint]))
        self.acks: queue.Queue = queue.Queue()
        self.subs = [
            self.session.declare_subscriber(keys.fault_ack, lambda s: self.acks.put(decode_fault_ack(s.payload))),
            self.session.declare_subscriber(keys.sim_held, lambda s: self.acks.put(decode_sim_held(s.payload))),
        ]
        self.fault_pub = self.session.declare_publisher(keys.fault_set)
        self.hold_pub = self.session.declare_publisher(keys.sim_hold)
        self.answers: dict[str, list] = {}

    def answer(self, request_id: str, status: str | None = None, timeout_s: float = WALL_S):
        """The plant's answer to ``request_id`` (with ``status``), from what has arrived or arrives."""
        def found():
            return next((a for a in self.answers.get(request_id, []) if status in (None, a.status)), None)
        while found() is None:
            a = self.acks.get(timeout=timeout_s)
            self.answers.setdefault(a.request_id, []).append(a)
        return found()

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


@pytest.fixture
def plant_and_ground():
    endpoint = free_tcp_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "sitl", "run", "--hil", "tcp:127.0.0.1:0", "--zenoh-listen",
                             endpoint, "--duration", "1.6"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    ground = None
    try:
        listening = json.loads(proc.stdout.readline())
        ground = Ground(endpoint)
        yield proc, listening["hil"], ground
    finally:
        if ground is not None:
            ground.close()
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def test_faults_and_a_hold_on_the_wire_at_their_exact_sim_times(plant_and_ground):
    proc, hil, ground = plant_and_ground
    a = Client(hil)
    # hold the plant now: step by step until the Zenoh route carries the request and the answer
    first = a.next_frame()
    assert first.time_usec == 0 and first.fields_updated == ALL_FIELDS_UPDATED
    while ground.acks.empty():
        ground.hold_pub.put(encode_sim_hold("h0"))
        a.answer()
        while ground.acks.empty() and a.next_frame(timeout_s=0.05) is None:
            pass  # neither the next step nor the answer yet
    held0 = ground.answer("h0", "held")
    t0 = held0.sim_time_us  # held before sending this step's frame
    assert t0 == a.last + DT_US
    fault_at, hold_at = t0 + 40 * DT_US, t0 + 100 * DT_US
    ground.fault_pub.put(encode_fault_set("gyro", "off", "f1", at_s=fault_at / S))
    ground.fault_pub.put(b'{"id": "f2", "unit": "mag", "type": "off"}')  # no magnetometer on Mars
    ground.hold_pub.put(encode_sim_hold("h1", at_s=hold_at / S))
    assert ground.answer("f1") == FaultAck("f1", "scheduled", None, t0, "gyro", "off")
    bad = ground.answer("f2")
    assert bad.status == "rejected" and bad.reason.startswith("fault/set: field 'unit': must be one of gyro")
    assert ground.answer("h1") == SimHeld("h1", "scheduled", None, t0)
    ground.hold_pub.put(encode_sim_hold("r0", resume=True))
    assert ground.answer("r0") == SimHeld("r0", "resumed", None, t0)

    # the plant steps again from t0; the gyro is off from fault_at on, on the wire
    bits = {}
    while a.last is None or a.last < hold_at - DT_US:
        m = a.next_frame()
        bits[m.time_usec] = m.fields_updated
        if m.time_usec == t0 + 60 * DT_US:  # a bad request while stepping: rejected, the plant goes on
            ground.fault_pub.put(encode_fault_set("baro", "slow", "f3", params={"divisor": 0}))
        a.answer()
    assert ground.answer("h1", "held").sim_time_us == hold_at
    assert a.next_frame(timeout_s=0.2) is None  # held at hold_at: no frame of that step was sent
    assert sorted(bits) == list(range(t0, hold_at, DT_US))
    assert all(b == ALL_FIELDS_UPDATED for t, b in bits.items() if t < fault_at)
    assert all(b == ALL_FIELDS_UPDATED & ~GYRO_BITS for t, b in bits.items() if t >= fault_at)
    assert ground.answer("f1", "applied").sim_time_us == fault_at
    assert ground.answer("f3").reason == "fault/set: param 'divisor': must be an integer in [2, 10000], got 0"

    # a new flight-software connection while held takes over; after the resume it gets exactly that step
    b = Client(hil)
    ground.hold_pub.put(encode_sim_hold("r1", resume=True))
    assert ground.answer("r1").status == "resumed"
    m = b.next_frame()
    assert m.time_usec == hold_at and m.fields_updated == ALL_FIELDS_UPDATED & ~GYRO_BITS
    while m is not None:
        b.answer()
        m = b.next_frame()
    a.close()
    b.close()
    out, err = proc.communicate(timeout=WALL_S)
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    faults, stats = summary["faults"], summary["stats"]
    assert summary["sim_time_s"] == pytest.approx(1.6)
    assert faults["applied"] == 1 and faults["rejected"] == 2
    assert faults["active"] == [{"since_s": fault_at / S, "unit": "gyro", "type": "off", "params": {}}]
    assert [(h["held_s"], h["resumed_s"]) for h in faults["holds"]["log"]] == [(t0 / S, t0 / S),
                                                                              (hold_at / S, hold_at / S)]
    assert stats["holds"] == 2 and stats["client_takeovers"] == 1
    assert stats["frames_degraded"] == 400 - fault_at // DT_US
