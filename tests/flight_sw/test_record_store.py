"""The on-board record store and its delivery to the ground by CFDP, without processes.

The vehicle's :class:`flight_sw.radio.records.RecordService` and the ground's
:class:`gcs.records.RecordReceiver` talk through real MAVLink 2 frames (packed by one
``MAVLink`` object, parsed by another) over a channel with Gilbert-Elliott bursty loss in
both directions, on simulation time.
"""

from __future__ import annotations

import os
import random
from pathlib import Path

import pytest

from flight_sw.app import all_params
from flight_sw.events import EventDef
from flight_sw.params import ParamStore
from flight_sw.radio.records import REC_FULL, RECORDED_STREAMS, RecordService
from flight_sw.record_store import RECORD_HEADER, RecordStore, read_segment
from gcs.records import RecordReceiver
from protocols.file_delivery import CfdpLimits
from protocols.mavlink import dialect, new_mav

d = dialect()


def _params(**overrides: float) -> ParamStore:
    store = ParamStore(all_params())
    for name, value in overrides.items():
        store.set(name, value)
    return store


def _frame(i: int) -> bytes:
    return bytes(d.MAVLink_heartbeat_message(6, 8, 0, i & 0xFFFFFFFF, 4, 3).pack(new_mav(1, 1)))


# -- the store ------------------------------------------------------------------------------


def test_records_are_numbered_in_segments_that_close_at_their_limits(tmp_path):
    store = RecordStore(tmp_path, _params(REC_SEG_N=5, REC_SEG_S=100.0))
    numbers = []
    for i in range(12):
        numbers.append(store.append(_frame(i), i * 1_000_000))
        store.maybe_close(i * 1_000_000)
    assert numbers == list(range(12))
    segs = store.closed_segments()
    assert [p.name for p in segs] == ["rec-0000000000.seg", "rec-0000000005.seg"]
    recs, torn = read_segment(segs[1].read_bytes())
    assert torn == 0 and [r[0] for r in recs] == [5, 6, 7, 8, 9] and recs[0][2] == _frame(5)
    assert store.stats.closed_records == 10 and store.open_records == 2
    # by age: the open segment (first record at 10 s) closes 100 s later
    assert store.maybe_close(109_000_000) is None
    assert store.maybe_close(110_000_000) is not None and store.stats.closed_records == 12


def test_a_killed_writer_loses_no_record_and_a_torn_one_is_cut(tmp_path):
    params = _params(REC_SEG_N=100)
    store = RecordStore(tmp_path, params)
    for i in range(7):
        store.append(_frame(i), i)
    # no shutdown (SIGKILL): the records are in the kernel; then a write cut short
    open_file = next(tmp_path.glob("*.open"))
    with open(open_file, "ab") as f:
        f.write(RECORD_HEADER.pack(7, 7, 40) + b"\x01\x02")
    again = RecordStore(tmp_path, params)
    assert again.stats.torn == 1 and again.stats.next_record == 7 and again.open_records == 7
    assert again.append(_frame(7), 7) == 7
    again.close(8)
    recs, torn = read_segment(again.closed_segments()[0].read_bytes())
    assert [r[0] for r in recs] == list(range(8)) and torn == 0


def test_full_store_drops_the_oldest_segment_not_in_transfer_and_counts_it(tmp_path):
    frame_b = RECORD_HEADER.size + len(_frame(0))
    cap = 65536
    busy: set[str] = set()
    store = RecordStore(tmp_path, _params(REC_SEG_N=100, REC_CAP_B=cap), busy=lambda p: p.name in busy)
    busy.add("rec-0000000000.seg")  # the first segment is in transfer: it must stay
    n = 0
    while store.stats.dropped_records == 0:
        store.append(_frame(n), n)
        store.maybe_close(n)
        n += 1
        assert n < 10 * cap // frame_b
    names = [p.name for p in store.closed_segments()]
    assert "rec-0000000000.seg" in names and "rec-0000000100.seg" not in names  # the oldest not busy went
    assert store.stats.dropped_records == 100 and store.bytes_used <= cap
    assert store.stats.refused_records == 0


# -- the service and the ground over a lossy channel --------------------------------------


class _Channel:
    """MAVLink frames one way, with Gilbert-Elliott bursty loss (about ``loss`` on average)."""

    def __init__(self, src: tuple[int, int], rng: random.Random, loss: float) -> None:
        self.mav = new_mav(*src)
        self.parser = new_mav(0, 0)
        self.rng = rng
        # P(bad) = p_gb / (p_gb + p_bg) = 1/7; loss in bad 7 x loss: mean = loss
        self.p_gb, self.p_bg, self.loss_bad = 0.05, 0.3, min(1.0, 7 * loss)
        self.bad = False
        self.frames: list = []
        self.lost = 0

    def send(self, msg) -> None:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.bad = (self.rng.random() < self.p_gb) if not self.bad else (self.rng.random() >= self.p_bg)
        if self.bad and self.rng.random() < self.loss_bad:
            self.lost += 1
            return
        self.frames.extend(self.parser.parse_buffer(buf) or [])

    def take(self) -> list:
        out, self.frames = self.frames, []
        return out


class _Port:
    """The part of :class:`flight_sw.radio.interface.RadioPort` the record service uses."""

    system_id, component_id = 1, 1

    def __init__(self, params: ParamStore, build, send) -> None:
        self.params, self.build, self.send = params, build, send
        self.now_us = 0
        self.events: list[tuple[EventDef, dict]] = []

    def report(self, definition: EventDef, **args) -> None:
        self.events.append((definition, args))


class _Vehicle:
    def __init__(self, folder: Path, params: ParamStore, down: _Channel) -> None:
        self.port = _Port(params, self._build, down.send)
        self.events = self.port.events
        self.t_us = 0
        self.svc = RecordService(self.port, folder)  # type: ignore[arg-type]

    def _build(self, msg_id: int):
        assert msg_id in RECORDED_STREAMS
        if msg_id == d.MAVLINK_MSG_ID_SYS_STATUS:
            return d.MAVLink_sys_status_message(0, 0, 0, 500, 11000, -1, -1, 0, 0, 0, 0, 0, 0)
        if msg_id == d.MAVLINK_MSG_ID_SOARING_STATUS:
            return d.MAVLink_soaring_status_message(self.t_us, 1, 1.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0)
        return None  # HIGH_LATENCY2 not available: the record holds what can be built


def _fly(tmp_path: Path, *, loss: float, seconds: float, restart_at_s: float | None = None, seed: int = 3):
    params = _params(REC_PERIOD_S=1.0, REC_SEG_S=20.0, REC_FD_BPS=20000.0, REC_FD_RTT_S=2.0)
    rng = random.Random(seed)
    down, up = _Channel((1, 1), rng, loss), _Channel((255, 190), rng, loss)
    vehicle = _Vehicle(tmp_path / "vehicle", params, down)
    ground = RecordReceiver(tmp_path / "ground", CfdpLimits.for_link(2.0, 0.0))
    step_us = 100_000
    restarted = False
    t = 0
    while t <= seconds * 1e6:
        if restart_at_s is not None and not restarted and t >= restart_at_s * 1e6:
            # the flight software is killed (no shutdown) and a new one starts on the same folder
            vehicle = _Vehicle(tmp_path / "vehicle", params, down)
            restarted = True
        vehicle.t_us = vehicle.port.now_us = t
        for msg in up.take():
            vehicle.svc.handlers["SAILPLANE_CFDP_PDU"](msg)
        vehicle.svc.poll(t)
        if t == int(seconds * 1e6 * 0.6):  # the ground asks for everything so far
            vehicle.svc.local_commands[d.MAV_CMD_SAILPLANE_RECORD_CLOSE].run((0.0,) * 7)
        for msg in down.take():
            ground.handle(msg, t)
        for msg in ground.poll(t):
            up.send(msg)
        t += step_us
    return vehicle, ground, down


def test_every_record_reaches_the_ground_through_ten_percent_bursty_loss(tmp_path):
    vehicle, ground, down = _fly(tmp_path, loss=0.10, seconds=240.0)
    s = ground.summary()
    assert down.lost > 20  # the channel did lose frames
    closed_at_flush = vehicle.svc.store.stats.closed_records
    assert s.generated is not None and s.closed is not None
    assert s.missing == 0 and s.lost_on_board == 0 and s.complete
    # every number the vehicle closed is on the ground, each once
    assert [r[0] for r in ground.records()][:closed_at_flush] == list(range(closed_at_flush))
    assert s.received >= closed_at_flush - 0 and s.closed == closed_at_flush
    # the records are the vehicle's MAVLink frames, as it built them
    frames = [new_mav(0, 0).parse_buffer(r[2])[0] for r in ground.records()[:4]]
    assert {f.get_type() for f in frames} >= {"SYS_STATUS", "SOARING_STATUS"}
    assert all(f.get_srcSystem() == 1 for f in frames)
    # confirmed segments are deleted on board and said so
    assert vehicle.svc.store.stats.confirmed_records == closed_at_flush
    assert not vehicle.svc.store.closed_segments()


def test_a_transfer_interrupted_by_a_restart_completes(tmp_path):
    vehicle, ground, _ = _fly(tmp_path, loss=0.10, seconds=240.0, restart_at_s=30.5)
    s = ground.summary()
    assert s.complete and s.missing == 0
    closed = vehicle.svc.store.stats.closed_records
    assert [r[0] for r in ground.records()][:closed] == list(range(closed))
    assert vehicle.svc.source.stats.transactions_started >= 1  # the new process sent again


def test_a_full_store_is_reported_as_records_lost_on_board(tmp_path):
    params = _params(REC_CAP_B=65536, REC_SEG_N=50)
    sent: list = []
    port = _Port(params, lambda i: None, sent.append)
    events = port.events
    svc = RecordService(port, tmp_path)  # type: ignore[arg-type]
    hb = d.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    for i in range(5000):
        svc.record(hb, i)
        svc.store.maybe_close(i)
        if svc.store.stats.dropped_records:
            break
    assert svc.store.stats.dropped_records > 0
    assert any(defn is REC_FULL for defn, _ in events)
    svc._send_status(0)
    status = [m for m in sent if m.get_type() == "SAILPLANE_RECORD_STATUS"][-1]
    assert status.dropped_records == svc.store.stats.dropped_records
