"""Ground sync, plant side: the tagged stream, the radio/up demux, the gate (in process)."""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from types import SimpleNamespace
from typing import Callable

import pytest
import zenoh

from protocols.ground_sync import (FAULT_SET, FRAME, GRANT, HOLD, LINK_SET, decode_plant_tag, encode_up_tag)
from protocols.link import open_link
from protocols.mavlink import dialect, new_mav
from protocols.zenoh_net import (Keys, decode_clock, decode_fault_ack, decode_link_ack, decode_sim_held,
                                 encode_fault_set, encode_link_set, encode_sim_hold, free_tcp_endpoint,
                                 session_config)
from sitl.config import ConfigError
from sitl.ground_sync import PlantStream
from sitl.hil import HilServer
from sitl.link_emulator import LinkParams
from sitl.plant import ALL_FIELDS_UPDATED, Plant
from sitl.radio import RadioBridge
from sitl.scenario import SCENARIO_DIR, load_scenario

DT_US = 4000        # deploy: 250 Hz
CLOCK_EVERY = 5     # 50 Hz sim/clock
GYRO_BITS = 0x38
WALL_S = 20.0       # wall guard of every wait: only a stuck plant hits it
KEYS = Keys("sp1")
TAGGED_KEYS = {KEYS.radio_down, KEYS.sim_clock, KEYS.link_stats, KEYS.link_ack, KEYS.fault_ack, KEYS.sim_held}


class Bus:
    """An in-memory Zenoh session: publications recorded in order (with attachments), samples delivered."""

    def __init__(self) -> None:
        self.published: list[tuple[str, bytes, object]] = []
        self.callbacks: dict[str, Callable] = {}
        #: the options each publisher was declared with, by key
        self.publisher_options: dict[str, dict] = {}
        self.cond = threading.Condition()
        #: called in the publisher's thread after each put: on_put(key, payload, attachment)
        self.on_put: Callable | None = None

    def declare_publisher(self, key, **options):
        self.publisher_options[key] = options
        return SimpleNamespace(put=lambda payload, attachment=None: self._put(key, payload, attachment),
                               undeclare=lambda: None)

    def declare_subscriber(self, key, callback):
        self.callbacks[key] = callback
        return SimpleNamespace(undeclare=lambda: None)

    def _put(self, key, payload, attachment) -> None:
        with self.cond:
            self.published.append((key, bytes(payload), attachment))
            self.cond.notify_all()
        if self.on_put is not None:
            self.on_put(key, bytes(payload), attachment)

    def deliver(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        self.callbacks[key](SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload), attachment=attachment))

    def up(self, kind: bytes, t_us: int, payload: bytes = b"") -> None:
        """A tagged radio/up sample, as a synchronised ground sends it."""
        self.deliver(KEYS.radio_up, payload, encode_up_tag(kind, t_us))

    def wait_for(self, predicate: Callable[[], bool]) -> None:
        with self.cond:
            assert self.cond.wait_for(predicate, timeout=WALL_S), "the plant did not publish what was awaited"

    def on(self, key: str) -> list[tuple[bytes, tuple[int, int]]]:
        """(payload, (seq, t_us)) of what was published on ``key``."""
        with self.cond:
            return [(p, decode_plant_tag(a)) for k, p, a in self.published if k == key]


class Fsw:
    """The flight software's two sockets, in a thread: answers each HIL_SENSOR, records what arrives.

    At each new HIL_SENSOR stamp it first reads the radio socket: the plant writes a step's
    uplink frames before that step's sensor frame, so a frame read here was written at that step
    or before. It can also send frames on the radio socket (the downlink).
    """

    def __init__(self, hil_address: str, radio_address: str) -> None:
        self.d = dialect()
        self.hil = open_link(hil_address, listen=False, source_system=1, source_component=1)
        self.radio = open_link(radio_address, listen=False, source_system=1, source_component=1)
        self.stamps: list[int] = []
        self.fields: dict[int, int] = {}
        self.radio_rx: list[tuple[int, object]] = []  # (stamp at which it was read, message)
        self.send_radio_at: set[int] = set()           # stamps after which a HEARTBEAT goes down
        self.before_answer: Callable[[int], None] | None = None  # called with the stamp before answering
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        mav = self.hil.mav
        while not self._stop.is_set():
            for m in self.hil.recv(0.05):
                if m.get_msgId() != self.d.MAVLINK_MSG_ID_HIL_SENSOR:
                    continue
                if self.stamps and m.time_usec == self.stamps[-1]:  # a re-sent frame
                    continue
                t = m.time_usec
                self.radio_rx += [(t, r) for r in self.radio.recv(0.0)]
                self.stamps.append(t)
                self.fields[t] = m.fields_updated
                if t in self.send_radio_at:
                    self.radio.send(self.radio.mav.heartbeat_encode(1, 0, 0, 0, 0))
                if self.before_answer is not None:
                    self.before_answer(t)
                self.hil.send(mav.hil_actuator_controls_encode(t, [0.0] * 16, 128, 1))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(WALL_S)
        self.hil.close()
        self.radio.close()


def _frame(n: int) -> bytes:
    """A ground MAVLink frame the test can recognise: HEARTBEAT with custom_mode = n."""
    mav = new_mav(255, 190)
    return mav.heartbeat_encode(6, 8, 0, n, 0).pack(mav)


class Stack:
    """Plant, radio bridge and HIL server on a :class:`Bus`, with an :class:`Fsw` on real sockets."""

    def __init__(self, *, ground_sync: bool, resend_idle_s: float = 1.0) -> None:
        scenario = load_scenario("deploy")
        scenario = dataclasses.replace(scenario, hil=dataclasses.replace(scenario.hil, ground_sync=ground_sync))
        self.bus = Bus()
        self.hil_link = open_link("tcp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
        self.radio_link = open_link("tcp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
        self.radio = RadioBridge(LinkParams.defaults("interactive"), self.radio_link, zenoh_session=self.bus, seed=0)
        self.server = HilServer(Plant(scenario), self.hil_link, zenoh_session=self.bus, radio=self.radio,
                                resend_idle_s=resend_idle_s)
        self.fsw = Fsw(f"tcp:127.0.0.1:{self.hil_link.local_port}", f"tcp:127.0.0.1:{self.radio_link.local_port}")
        self.summary: dict | None = None
        self._thread: threading.Thread | None = None

    def run(self, steps: int) -> dict:
        self.summary = self.server.run(max_steps=steps)
        return self.summary

    def start(self, steps: int) -> None:
        """Run in a thread (for a plant that waits at the gate)."""
        self._thread = threading.Thread(target=self.run, args=(steps,), daemon=True)
        self._thread.start()

    def join(self) -> dict:
        assert self._thread is not None
        self._thread.join(WALL_S)
        assert not self._thread.is_alive(), "the plant did not finish"
        assert self.summary is not None
        return self.summary

    def ground_frames(self) -> list[tuple[int, int]]:
        """(stamp at which the flight software read it, n) of each ground HEARTBEAT that reached its radio."""
        heartbeat = self.fsw.d.MAVLINK_MSG_ID_HEARTBEAT
        return [(t, m.custom_mode) for t, m in self.fsw.radio_rx if m.get_msgId() == heartbeat]

    def close(self) -> None:
        self.fsw.close()
        self.server.close()
        self.radio.close()
        self.hil_link.close()
        self.radio_link.close()


@pytest.fixture
def stacks():
    made: list[Stack] = []

    def make(**kw) -> Stack:
        s = Stack(**kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def _clock_grants(bus: Bus, horizon_us: int) -> None:
    """A ground inline in the plant's thread: grants each sim/clock sample's time plus ``horizon_us``."""
    def on_put(key, payload, attachment):
        if key == KEYS.sim_clock:
            bus.up(GRANT, decode_plant_tag(attachment)[1] + horizon_us)
    bus.on_put = on_put


# -- the tagged stream ----------------------------------------------------------------------------

def test_every_publication_but_truth_is_tagged_with_one_contiguous_seq_in_publication_order(stacks):
    s = stacks(ground_sync=False)
    s.fsw.send_radio_at = {8 * DT_US, 40 * DT_US}  # downlink frames
    s.bus.deliver(KEYS.link_set, encode_link_set({"light_time_s": 0.0}, "l1"))
    s.bus.deliver(KEYS.fault_set, encode_fault_set("gyro", "off", "f1", at_s=0.1))
    s.bus.deliver(KEYS.sim_hold, encode_sim_hold("h1", at_s=0.02))

    def resume_when_held(key, payload, attachment):
        if key == KEYS.sim_held and decode_sim_held(payload).status == "held":
            s.bus.deliver(KEYS.sim_hold, encode_sim_hold("r1", resume=True))
    s.bus.on_put = resume_when_held
    s.run(300)
    tagged = [(k, decode_plant_tag(a)) for k, _, a in s.bus.published if k != KEYS.sim_truth]
    assert {k for k, _ in tagged} == TAGGED_KEYS
    assert [seq for _, (seq, _) in tagged] == list(range(len(tagged)))
    times = [t for _, (_, t) in tagged]
    assert times == sorted(times) and times[-1] == 295 * DT_US  # the last clock sample
    assert all(a is None for k, _, a in s.bus.published if k == KEYS.sim_truth)
    assert s.summary["ground_sync"]["published"] == len(tagged)
    clocks = s.bus.on(KEYS.sim_clock)
    assert all(decode_clock(p) == t for p, (_, t) in clocks)
    # answers are tagged with the sim time they were made at
    assert all(decode_fault_ack(p).sim_time_us == t for p, (_, t) in s.bus.on(KEYS.fault_ack))
    assert all(decode_link_ack(p).sim_time_us == t for p, (_, t) in s.bus.on(KEYS.link_ack))
    # a downlink frame is tagged with the step that delivered it: the step after the one it was sent at
    assert [t for _, (_, t) in s.bus.on(KEYS.radio_down)] == [9 * DT_US, 41 * DT_US]


def test_every_plant_publication_blocks_rather_than_drops_under_congestion(stacks):
    # a synchronised ground waits for every seq: one sample Zenoh dropped stalls it (and the verdicts
    # are computed from sim/truth, untagged); under CI load the default DROP lost link/stats samples
    s = stacks(ground_sync=False)
    assert set(s.bus.publisher_options) == TAGGED_KEYS | {KEYS.sim_truth}
    for key, options in s.bus.publisher_options.items():
        assert options.get("congestion_control") == zenoh.CongestionControl.BLOCK, key
    assert s.bus.publisher_options[KEYS.radio_down].get("express") is True


def test_the_stream_declares_real_blocking_publishers():
    with zenoh.open(session_config(listen=[free_tcp_endpoint()])) as session:
        stream = PlantStream()
        pubs = [stream.declare(session, KEYS.sim_clock), stream.declare(session, KEYS.radio_down, express=True)]
        assert stream.publishers == pubs
        assert all(p.congestion_control == zenoh.CongestionControl.BLOCK for p in pubs)


def test_attachments_survive_a_real_zenoh_session(stacks):
    endpoint = free_tcp_endpoint()
    with zenoh.open(session_config(listen=[endpoint])) as session:
        got: queue.Queue = queue.Queue()
        for key in (KEYS.sim_clock, KEYS.link_stats):
            session.declare_subscriber(key, lambda smp: got.put(decode_plant_tag(smp.attachment)))
        link = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
        radio = RadioBridge(LinkParams.defaults("interactive"), link, zenoh_session=session, seed=0)
        try:
            radio.poll(0)
            radio.stream.put(radio.stream.declare(session, KEYS.sim_clock), b"x", 7)
            assert sorted([got.get(timeout=WALL_S), got.get(timeout=WALL_S)]) == [(0, 0), (1, 7)]
        finally:
            radio.close()
            link.close()


# -- the gate -------------------------------------------------------------------------------------

def test_without_a_grant_the_plant_stays_at_zero_and_repeats_its_clock_then_stops_below_each_grant(stacks):
    s = stacks(ground_sync=True, resend_idle_s=0.02)
    s.start(steps=40)
    s.bus.wait_for(lambda: len([k for k, _, _ in s.bus.published if k == KEYS.sim_clock]) >= 3)
    assert [t for _, (_, t) in s.bus.on(KEYS.sim_clock)][:3] == [0, 0, 0]
    assert s.server.stats.steps == 0 and s.fsw.stamps == []
    s.bus.up(GRANT, 10 * DT_US)  # steps 0..9 may run
    s.bus.wait_for(lambda: [t for _, (_, t) in s.bus.on(KEYS.sim_clock)].count(10 * DT_US) >= 2)
    assert s.fsw.stamps == [k * DT_US for k in range(10)] and s.server.stats.steps == 10
    s.bus.up(GRANT, 5 * DT_US)  # lower than the latest: changes nothing
    s.bus.up(GRANT, 10 * DT_US + 1)  # step 10 only
    s.bus.wait_for(lambda: s.server.stats.steps == 11)
    repeats = [t for _, (_, t) in s.bus.on(KEYS.sim_clock)].count(10 * DT_US)
    # waiting at step 11 (no clock due), the plant repeats its latest clock sample, 10: a
    # repeat on the wall clock tells the ground nothing new
    s.bus.wait_for(lambda: [t for _, (_, t) in s.bus.on(KEYS.sim_clock)].count(10 * DT_US) > repeats)
    assert s.fsw.stamps[-1] == 10 * DT_US and 11 * DT_US not in [t for _, (_, t) in s.bus.on(KEYS.sim_clock)]
    s.bus.up(GRANT, 1 << 40)
    summary = s.join()
    gs = summary["ground_sync"]
    assert gs["enabled"] and gs["grants"] == 4 and gs["granted_us"] == 1 << 40
    assert gs["gate_waits"] == 3 and gs["gate_clock_resends"] >= 3 and gs["gate_wall_s"] > 0
    assert summary["stats"]["gate_waits"] == 3 and len(s.fsw.stamps) == 40


def test_ground_sync_is_refused_in_real_time_mode_and_without_a_radio():
    scenario = load_scenario("deploy")
    scenario = dataclasses.replace(scenario, hil=dataclasses.replace(scenario.hil, ground_sync=True))
    link = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=51)
    try:
        with pytest.raises(ConfigError, match=r"hil.ground_sync: .*real-time mode"):
            HilServer(Plant(scenario), link, realtime=True)
        with pytest.raises(ConfigError, match=r"hil.ground_sync: ground sync needs the radio emulator"):
            HilServer(Plant(scenario), link)
    finally:
        link.close()


def test_the_plant_command_refuses_ground_sync_without_zenoh_and_the_radio(tmp_path, monkeypatch, capsys):
    import signal

    from sitl.__main__ import main
    text = (SCENARIO_DIR / "deploy.toml").read_text().replace("[hil]", "[hil]\nground_sync = true")
    text = text.replace('airframe = "../airframes/', f'airframe = "{SCENARIO_DIR.parent}/airframes/')
    path = tmp_path / "sync.toml"
    path.write_text(text)
    assert load_scenario(path).hil.ground_sync
    monkeypatch.setattr(signal, "signal", lambda *_: None)  # main's SIGTERM handler is the process's
    assert main(["run", "--scenario", str(path), "--no-zenoh", "--hil", "udp:127.0.0.1:0"]) == 2
    assert f"{path}: hil.ground_sync: ground sync needs Zenoh and the radio emulator" in capsys.readouterr().err


# -- tagged items at their sim time ----------------------------------------------------------------

def test_a_tagged_frame_reaches_the_radio_socket_at_its_step_and_an_untagged_one_at_arrival(stacks):
    s = stacks(ground_sync=True)
    _clock_grants(s.bus, 1 << 40)
    s.bus.up(FRAME, 37 * DT_US, _frame(1))
    s.bus.up(FRAME, 37 * DT_US + 1, _frame(2))  # between steps: the first step at or after it
    s.bus.deliver(KEYS.radio_up, _frame(3))     # no attachment: offered at the first poll, t = 0
    for n in (4, 5, 6):
        s.bus.up(FRAME, 50 * DT_US, _frame(n))  # one step: in arrival order
    s.run(60)
    assert s.ground_frames() == [(0, 3), (37 * DT_US, 1), (38 * DT_US, 2), (50 * DT_US, 4), (50 * DT_US, 5),
                                 (50 * DT_US, 6)]
    gs = s.summary["ground_sync"]
    assert gs["handled"]["frame"] == 5 and gs["untagged"] == 1 and gs["late"] == 0 and gs["waiting"] == 0


def test_tagged_link_and_fault_changes_take_effect_at_their_sim_time(stacks):
    s = stacks(ground_sync=True)
    _clock_grants(s.bus, 1 << 40)
    s.bus.up(LINK_SET, 20 * DT_US, encode_link_set({"light_time_s": 2.0}, "l1"))
    s.bus.up(FAULT_SET, 30 * DT_US, encode_fault_set("gyro", "off", "f1"))
    s.run(50)
    assert [(decode_link_ack(p), t) for p, (_, t) in s.bus.on(KEYS.link_ack)] == \
        [(decode_link_ack(p), 20 * DT_US) for p, _ in s.bus.on(KEYS.link_ack)]
    assert [decode_link_ack(p).status for p, _ in s.bus.on(KEYS.link_ack)] == ["applied"]
    assert s.radio.emulator.params.light_time_s == 2.0
    assert [(decode_fault_ack(p).status, decode_fault_ack(p).sim_time_us, t)
            for p, (_, t) in s.bus.on(KEYS.fault_ack)] == [("applied", 30 * DT_US, 30 * DT_US)]
    assert all(b == ALL_FIELDS_UPDATED for t, b in s.fsw.fields.items() if t < 30 * DT_US)
    assert all(b == ALL_FIELDS_UPDATED & ~GYRO_BITS for t, b in s.fsw.fields.items() if t >= 30 * DT_US)
    assert s.summary["ground_sync"]["handled"] == {"frame": 0, "link_set": 1, "fault_set": 1, "hold": 0}


def test_a_tagged_hold_holds_at_its_step_and_a_resume_tagged_later_gets_through_while_held(stacks):
    s = stacks(ground_sync=True)
    _clock_grants(s.bus, 20 * DT_US)
    clock_grants = s.bus.on_put

    def resume_when_held(key, payload, attachment):
        clock_grants(key, payload, attachment)
        if key == KEYS.sim_held and decode_sim_held(payload).status == "held":
            s.bus.up(HOLD, 10**9, encode_sim_hold("r1", resume=True))  # far ahead of the held time
    s.bus.on_put = resume_when_held
    s.bus.up(HOLD, 12 * DT_US, encode_sim_hold("h1"))
    s.start(steps=30)
    summary = s.join()
    held = [(decode_sim_held(p).request_id, decode_sim_held(p).status, t) for p, (_, t) in s.bus.on(KEYS.sim_held)]
    assert held[:3] == [("h1", "scheduled", 12 * DT_US), ("h1", "held", 12 * DT_US), ("r1", "resumed", 12 * DT_US)]
    assert summary["faults"]["holds"]["log"] == [{"id": "h1", "held_s": 0.048, "resumed_s": 0.048}]
    assert s.fsw.stamps == [k * DT_US for k in range(30)]


def test_late_items_and_bad_tags_are_counted_and_the_plant_keeps_running(stacks):
    s = stacks(ground_sync=False)

    def on_put(key, payload, attachment):
        if key == KEYS.sim_clock and decode_plant_tag(attachment)[1] == 20 * DT_US:
            s.bus.up(FRAME, 3 * DT_US, _frame(7))                      # for a step already gone
            s.bus.deliver(KEYS.radio_up, _frame(8), b"\x00bad")          # wrong length
            s.bus.deliver(KEYS.radio_up, _frame(9), b"X" + bytes(8))     # unknown kind
    s.bus.on_put = on_put
    summary = s.run(40)
    gs = summary["ground_sync"]
    assert gs["late"] == 1 and gs["bad_tag"] == 2 and "unknown ground-sync kind" in gs["last_bad_tag"]
    assert s.ground_frames() == [(20 * DT_US, 7)]  # the late one at once, the bad ones dropped
    assert len(s.fsw.stamps) == 40 and not gs["enabled"] and gs["gate_waits"] == 0


# -- determinism -------------------------------------------------------------------------------------

class ThreadedGround:
    """A scripted synchronised ground in its own thread: handles the plant's samples in seq order.

    At each sim/clock sample of time t it takes ``work_wall_s`` of wall time (a station on a busy
    executor: far slower than the plant's steps, so an ungated plant would run past its tags),
    sends the script's frames for t, tagged t + horizon, then grants t + horizon (the contract's
    order: items before the grant that covers them).
    """

    def __init__(self, bus: Bus, horizon_us: int, script: dict[int, int], work_wall_s: float = 0.002) -> None:
        self.bus, self.horizon_us, self.script, self.work_wall_s = bus, horizon_us, script, work_wall_s
        self.samples: queue.Queue = queue.Queue()
        bus.on_put = lambda key, payload, att: self.samples.put((key, att)) if att is not None else None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        expected = 0
        while True:
            key, att = self.samples.get()
            if key is None:
                return
            seq, t_us = decode_plant_tag(att)
            assert seq == expected
            expected += 1
            if key == KEYS.sim_clock:
                time.sleep(self.work_wall_s)  # the ground's processing time, not a synchronisation
                if t_us in self.script:
                    self.bus.up(FRAME, t_us + self.horizon_us, _frame(self.script[t_us]))
                self.bus.up(GRANT, t_us + self.horizon_us)

    def close(self) -> None:
        self.samples.put((None, None))
        self._thread.join(WALL_S)


def test_two_runs_with_the_same_threaded_ground_offer_its_frames_at_the_same_steps(stacks):
    horizon_us = CLOCK_EVERY * DT_US  # the ground's turnaround: one clock period
    script = {k * CLOCK_EVERY * DT_US: k for k in range(1, 40, 3)}
    runs = []
    for _ in range(2):
        s = stacks(ground_sync=True)
        ground = ThreadedGround(s.bus, horizon_us, script)
        summary = s.run(250)
        ground.close()
        assert summary["ground_sync"]["late"] == 0 and summary["ground_sync"]["gate_waits"] > 0
        runs.append(s.ground_frames())
    assert runs[0] == runs[1] == [(t + horizon_us, n) for t, n in sorted(script.items())]


def test_without_ground_sync_a_frame_radiated_during_a_step_goes_down_before_its_answer_at_the_next_step(stacks):
    """interactive: the plant reads its radio while it waits for the answer (not a step later) and
    publishes the frame tagged with the next step's time, the time the next poll would have given it."""
    s = stacks(ground_sync=False)
    at = 10 * DT_US
    published = threading.Event()
    s.bus.on_put = lambda key, payload, attachment: published.set() if key == KEYS.radio_down else None
    waited: list[bool] = []
    s.fsw.send_radio_at = {at}
    s.fsw.before_answer = lambda t: waited.append(published.wait(WALL_S / 4)) if t == at else None
    summary = s.run(20)
    assert waited == [True]  # before the answer: the plant was still waiting for it
    assert [t for _, (_, t) in s.bus.on(KEYS.radio_down)] == [at + DT_US]
    assert summary["radio"]["io"]["woken_between_steps"] == 1
