"""Ground sync, the station's side: the plant's samples handled in the plant's order whatever
order the keys arrive in; a station under ground sync tags what it sends for its logical time
plus its turnaround and grants the plant only once its consumer has seen each clock sample.
The plant is played by a test Zenoh peer that publishes tagged samples and reads radio/up."""

from __future__ import annotations

import queue
import threading

import pytest
import zenoh

from gcs.ground_sync import PlantStream
from gcs.station import Station, StationError
from protocols.ground_sync import FRAME, GRANT, LINK_SET, decode_up_tag, encode_plant_tag
from protocols.zenoh_net import Keys, close_quietly, encode_clock, free_tcp_endpoint, session_config


class _Sample:
    def __init__(self, payload: bytes, attachment: bytes | None) -> None:
        self.payload = zenoh.ZBytes(payload)
        self.attachment = None if attachment is None else zenoh.ZBytes(attachment)


def _feed(stream: PlantStream, name: str, seq: int, t_us: int, payload: bytes = b"x") -> None:
    stream.callback(name)(_Sample(payload, encode_plant_tag(seq, t_us)))


def test_the_stream_hands_samples_out_in_the_plants_order():
    s = PlantStream()
    _feed(s, "down", 1, 10)   # arrives before the clock sample published before it
    _feed(s, "clock", 3, 20)
    _feed(s, "clock", 0, 0)
    _feed(s, "stats", 2, 15)
    assert [s.next(0.5)[:3:2] for _ in range(4)] == [("clock", 0), ("down", 10), ("stats", 15), ("clock", 20)]
    assert s.next(0.01) is None
    _feed(s, "down", 2, 15)  # a repeat of a seq already handed out
    assert s.stale == 1 and s.next(0.01) is None


def test_the_stream_starts_at_its_first_clock_sample_and_counts_what_it_cannot_use():
    s = PlantStream()
    _feed(s, "down", 4, 5)     # before the first clock this station saw: dropped
    _feed(s, "clock", 7, 8)
    _feed(s, "down", 8, 9)
    s.callback("down")(_Sample(b"y", None))            # no attachment: not the plant's stream
    s.callback("down")(_Sample(b"y", b"\x01\x02"))     # a malformed one
    assert [s.next(0.5)[2] for _ in range(2)] == [8, 9]
    assert (s.stale, s.untagged, s.bad_tag) == (1, 1, 1)


def test_a_lost_sample_is_given_up_after_the_transport_guard_and_counted():
    s = PlantStream(gap_wall_s=0.05)
    _feed(s, "clock", 0, 0)
    _feed(s, "clock", 2, 40)   # seq 1 never comes
    assert s.next(0.5)[2] == 0
    assert s.next(1.0)[2] == 40
    assert s.gaps == 1


class FakePlant:
    """A Zenoh peer with the plant's tagged keys: publishes clock samples, records radio/up."""

    def __init__(self) -> None:
        self.endpoint = free_tcp_endpoint()
        self.session = zenoh.open(session_config(listen=[self.endpoint]))
        self.keys = Keys("sp1")
        self.clock = self.session.declare_publisher(self.keys.sim_clock)
        self.up: queue.Queue = queue.Queue()
        self.sub = self.session.declare_subscriber(self.keys.radio_up, self._on_up)
        self.seq = 0

    def _on_up(self, sample) -> None:
        kind, t = decode_up_tag(sample.attachment)
        self.up.put((kind, t, sample.payload.to_bytes()))

    def tick(self, t_us: int) -> None:
        self.clock.put(encode_clock(t_us), attachment=encode_plant_tag(self.seq, t_us))
        self.seq += 1

    def first_grant(self) -> tuple[int, list]:
        """Publish clock(0) until the station answers (as the plant does while it waits for a
        first grant: the station's subscription is matched a moment after it starts)."""
        for _ in range(100):
            self.tick(0)
            try:
                return self.until_grant(0.2)
            except queue.Empty:
                continue
        raise AssertionError("no grant from the station")

    def until_grant(self, timeout_s: float = 10.0) -> tuple[int, list]:
        """Items up to and including the next grant: (grant time, [(kind, t) before it])."""
        items: list = []
        while True:
            kind, t, _payload = self.up.get(timeout=timeout_s)
            if kind == GRANT:
                return t, items
            items.append((kind, t))

    def close(self) -> None:
        close_quietly(self.sub, self.clock, self.session)


@pytest.fixture
def plant():
    p = FakePlant()
    yield p
    p.close()


def test_a_synced_station_grants_after_each_clock_sample_and_tags_its_sends(plant):
    """The consumer (a sequence's thread) waits for t >= 40 ms, then asks for a link change: the
    station grants 20 ms + turnaround only after the consumer saw clock(20 ms), and the request
    goes up tagged 40 ms + turnaround, before the grant of clock(40 ms)."""
    st = Station(plant.endpoint, ground_sync_s=0.1, heartbeat_s=1.0)
    seen: list[int] = []
    started = threading.Event()

    def consume():
        with st.consumer():
            st.start()
            started.set()
            st.wait_until(lambda s: s.sim_time_us >= 40_000, None)
            seen.append(st.sim_time_us)
            st.set_link(light_time_s=3.0)  # sent at the sample the wait returned on
            try:
                st.wait_sim(1.0)
            except StationError:  # closed at the end of the test
                pass

    waiter = threading.Thread(target=consume, daemon=True)
    try:
        waiter.start()
        assert started.wait(10)
        grant, items = plant.first_grant()
        # the first heartbeat goes out at t=0, tagged for 0 + the turnaround; then the grant
        assert grant == 100_000 and items == [(FRAME, 100_000)]
        plant.tick(20_000)
        assert plant.until_grant() == (120_000, [])
        assert seen == []
        plant.tick(40_000)
        grant, items = plant.until_grant()
        assert seen == [40_000]
        assert grant == 140_000 and items == [(LINK_SET, 140_000)]
    finally:
        st.close()
        waiter.join(5)


def _as_consumer(st: Station, fn) -> None:
    with st.consumer():
        fn()


def test_a_second_thread_cannot_pace_a_station():
    st = Station("tcp/127.0.0.1:1", ground_sync_s=0.1)
    with st.consumer():
        errors = []
        t = threading.Thread(target=lambda: errors.append(_try_consumer(st)))
        t.start()
        t.join()
        assert isinstance(errors[0], StationError)


def _try_consumer(st: Station):
    try:
        with st.consumer():
            return None
    except StationError as exc:
        return exc


@pytest.mark.parametrize("bad", [0, -0.1, float("nan"), float("inf")])
def test_a_turnaround_must_be_a_positive_sim_time(bad):
    with pytest.raises(StationError, match="ground_sync_s"):
        Station("tcp/127.0.0.1:1", ground_sync_s=bad)


def test_a_synced_wait_longer_than_the_stall_guard_runs_while_sim_time_advances(plant, monkeypatch):
    """The dead-stack guard fires only when sim time stands still: under ground sync every clock
    sample that advances counts (a defect let only the plant's repeated samples count, so a wait
    that took longer than STALL_WALL_S of wall time failed on a loaded machine)."""
    import gcs.station as station_module

    monkeypatch.setattr(station_module, "STALL_WALL_S", 0.5)
    st = Station(plant.endpoint, ground_sync_s=0.02, heartbeat_s=100.0)
    result: list = []
    started = threading.Event()

    def consume():
        with st.consumer():
            st.start()
            started.set()
            try:
                result.append(st.wait_until(lambda s: False, 1.0))  # 1 s of sim: False at its end
            except StationError as exc:
                result.append(exc)

    waiter = threading.Thread(target=consume, daemon=True)
    try:
        waiter.start()
        assert started.wait(10)
        plant.first_grant()
        t_us = 0
        wall_s = 0.0
        while not result and t_us < 3_000_000:
            t_us += 20_000
            plant.tick(t_us)  # 20 ms of sim per ~50 ms of wall: 1 s of sim takes ~2.5 s > the guard
            plant.until_grant()
            threading.Event().wait(0.05)
            wall_s += 0.05
        waiter.join(10)
        assert result == [False], result
        assert wall_s > 2 * 0.5  # the wait did outlast the guard
    finally:
        st.close()
        waiter.join(5)
