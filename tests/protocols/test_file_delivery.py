"""CFDP class 2 over SAILPLANE_CFDP_PDU frames (protocols/file_delivery.py), on sim time.

An in-memory channel per direction: one-way latency, a Gilbert-Elliott bursty loss chain
(10 % average loss), optional outage window; every PDU crosses as a packed and parsed
MAVLink 2 frame. Time advances in fixed sim steps; the wall clock is made unreadable.
"""

from __future__ import annotations

import hashlib
import random
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from protocols.file_delivery import (
    MAX_PDU_LEN,
    CfdpLimits,
    FileDestination,
    FileSource,
    pdu_frame_fields,
    pdu_from_message,
)
from protocols.mavlink import FrameParser, dialect, new_mav

VEHICLE, GROUND = 1, 2
LIMITS = CfdpLimits(ack_interval_s=5.0, ack_limit=10, nak_interval_s=5.0, nak_limit=10, inactivity_s=600.0,
                    retry_delay_s=60.0)


@pytest.fixture(autouse=True)
def no_wall_clock(monkeypatch):
    """cfdp-py's timers read spacepackets.countdown.time_ms (time.time): forbid it."""
    import spacepackets.countdown

    def forbidden() -> int:
        raise AssertionError("CFDP read the wall clock")

    monkeypatch.setattr(spacepackets.countdown, "time_ms", forbidden)


@dataclass
class Channel:
    """One direction: MAVLink frames, latency, bursty loss (Gilbert-Elliott), an outage."""

    seed: int
    latency_s: float = 1.0
    p_good_bad: float = 0.05  # stationary P(bad) = 0.05 / (0.05 + 0.2) = 0.2
    p_bad_good: float = 0.2
    loss_bad: float = 0.5  # average loss 0.2 * 0.5 = 10 %
    outage_s: tuple[float, float] | None = None
    sent: int = 0
    lost: int = 0
    _bad: bool = False
    _queue: list[tuple[int, bytes]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)
        self._mav = new_mav(VEHICLE, 1)
        self._parser = FrameParser(new_mav(GROUND, 1))
        self._d = dialect()

    def send(self, pdu: bytes, now_us: int) -> None:
        self.sent += 1
        self._bad = (self._rng.random() < self.p_good_bad) if not self._bad else (self._rng.random() >= self.p_bad_good)
        in_outage = self.outage_s is not None and self.outage_s[0] * 1e6 <= now_us < self.outage_s[1] * 1e6
        if in_outage or (self._bad and self._rng.random() < self.loss_bad):
            self.lost += 1
            return
        frame = self._d.MAVLink_sailplane_cfdp_pdu_message(target_system=GROUND, target_component=0,
                                                            **pdu_frame_fields(pdu)).pack(self._mav)
        self._queue.append((now_us + int(self.latency_s * 1e6), frame))

    def due(self, now_us: int) -> list[bytes]:
        ready = [f for t, f in self._queue if t <= now_us]
        self._queue = [(t, f) for t, f in self._queue if t > now_us]
        out = []
        for frame in ready:
            for msg in self._parser.feed(frame):
                pdu = pdu_from_message(msg)
                assert pdu is not None
                out.append(pdu)
        return out


def _file(tmp_path: Path, size: int, seed: int = 1) -> Path:
    path = tmp_path / "onboard" / "rec_000001.bin"
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(random.Random(seed).randbytes(size))
    return path


def _fly(src: FileSource, dst: FileDestination, down: Channel, up: Channel, t0_s: float, until_s: float,
         pdus_per_step: int = 40, dt_s: float = 0.1, stop=lambda: False) -> float:
    """Step both ends and both channels in sim time; returns the sim time at the end."""
    now_s = t0_s
    while now_s < until_s and not stop():
        now_us = int(now_s * 1e6)
        for pdu in src.poll(now_us, pdus_per_step):
            down.send(pdu, now_us)
        for pdu in down.due(now_us):
            dst.receive(pdu, now_us)
        for pdu in dst.poll(now_us):
            up.send(pdu, now_us)
        for pdu in up.due(now_us):
            src.receive(pdu, now_us)
        now_s += dt_s
    return now_s


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_file_crosses_bursty_loss_both_ways(tmp_path):
    path = _file(tmp_path, 300_000)
    src = FileSource(VEHICLE, GROUND, tmp_path / "src.json", LIMITS)
    dst = FileDestination(GROUND, VEHICLE, tmp_path / "ground", LIMITS)
    src.offer(path, "records/rec_000001.bin")
    down, up = Channel(seed=11), Channel(seed=12)
    end_s = _fly(src, dst, down, up, 0.0, 600.0, stop=lambda: not src.pending)
    assert not src.pending and src.confirmed == [str(path)]
    assert len(dst.received) == 1
    got = dst.received[0].path
    assert got == tmp_path / "ground" / "records" / "rec_000001.bin"
    assert _digest(got) == _digest(path)
    # The loss was real, in both directions, and recovered by NAKs (not by luck).
    assert down.lost > 0.05 * down.sent and up.lost > 0
    assert src.stats.pdus_sent > 300_000 // MAX_PDU_LEN * 1.05
    assert not dst.stats.rejected["malformed"] and not src.stats.rejected["malformed"]
    assert end_s < 600.0


def test_file_crosses_a_long_outage(tmp_path):
    """Link gone 20-700 s, far longer than ack_interval x ack_limit (50 s) and the NAK limit:
    the transaction in progress is cancelled, and a new one delivers the file after the outage."""
    path = _file(tmp_path, 200_000, seed=2)
    src = FileSource(VEHICLE, GROUND, tmp_path / "src.json", LIMITS)
    dst = FileDestination(GROUND, VEHICLE, tmp_path / "ground", LIMITS)
    src.offer(path, "rec.bin")
    down, up = Channel(seed=21, outage_s=(20.0, 700.0)), Channel(seed=22, outage_s=(20.0, 700.0))
    end_s = _fly(src, dst, down, up, 0.0, 2000.0, pdus_per_step=5, dt_s=0.5, stop=lambda: not src.pending)
    assert not src.pending, (src.stats, dst.stats)
    assert 700.0 < end_s < 1000.0
    assert src.stats.events["retry"] >= 1 and src.stats.events["fault_positive_ack_limit_reached"] >= 1
    # Whole-file repeats into the outage are spaced by retry_delay_s: fewer than 5 file sizes sent.
    assert down.sent < 5 * 200_000 / 200
    assert [_digest(r.path) for r in dst.received] == [_digest(path)]


def test_transfer_resumes_after_source_restart(tmp_path):
    """The source is dropped mid-transfer and built again from its state file: the unconfirmed
    file goes again by a new transaction, which supersedes the receiver's unfinished one."""
    path = _file(tmp_path, 150_000, seed=3)
    second = tmp_path / "onboard" / "rec_000002.bin"
    second.write_bytes(b"second record file\n" * 100)
    state = tmp_path / "src.json"
    src = FileSource(VEHICLE, GROUND, state, LIMITS)
    dst = FileDestination(GROUND, VEHICLE, tmp_path / "ground", LIMITS)
    src.offer(path, "a.bin")
    src.offer(second, "b.bin")
    down, up = Channel(seed=31), Channel(seed=32)
    t_s = _fly(src, dst, down, up, 0.0, 10.0)
    assert dst.stats.transactions_started == 1 and not dst.received  # part-way
    (first_seq,) = dst.active
    del src  # the flight software restarts: nothing survives but the state file
    src = FileSource(VEHICLE, GROUND, state, LIMITS)
    assert src.pending == [str(path), str(second)]
    _fly(src, dst, down, up, t_s, 600.0, stop=lambda: not src.pending)
    assert not src.pending
    assert [r.path.name for r in dst.received] == ["a.bin", "b.bin"]
    assert _digest(dst.received[0].path) == _digest(path)
    assert dst.received[0].seq != first_seq[1]  # a new transaction, not a reused seq
    assert dst.stats.events["superseded"] == 1
    # A late PDU of the superseded transaction starts nothing.
    dst.receive(_metadata("late.bin", seq=first_seq[1]), int(600e6))
    assert dst.stats.rejected["closed_transaction"] == 1 and len(dst.received) == 2


def _delivered_pair(tmp_path):
    src = FileSource(VEHICLE, GROUND, tmp_path / "src.json", LIMITS)
    dst = FileDestination(GROUND, VEHICLE, tmp_path / "ground", LIMITS)
    return src, dst


@pytest.mark.parametrize(
    "pdu",
    [b"\x00", b"\xff" * 10, bytes(range(40)), b"\x20\x00\x05\x11\x00\x01\x00\x00\x02"],
    ids=["one_byte", "ones", "counting", "truncated_header"],
)
def test_malformed_pdus_are_counted_not_raised(tmp_path, pdu):
    src, dst = _delivered_pair(tmp_path)
    src.receive(pdu, 1_000_000)
    dst.receive(pdu, 1_000_000)
    assert sum(src.stats.rejected.values()) == 1
    assert sum(dst.stats.rejected.values()) == 1
    assert dst.poll(2_000_000) == [] and src.poll(2_000_000, 10) == []


def test_bit_flipped_pdus_are_rejected_by_their_crc(tmp_path):
    """Every PDU carries a CRC-16; one flipped bit anywhere gets it refused and counted."""
    path = _file(tmp_path, 5_000)
    src, dst = _delivered_pair(tmp_path)
    src.offer(path, "x.bin")
    pdus = src.poll(0, 5)
    rng = random.Random(4)
    for pdu in pdus:
        bad = bytearray(pdu)
        bit = rng.randrange(len(bad) * 8)
        bad[bit // 8] ^= 1 << (bit % 8)
        dst.receive(bytes(bad), 0)
    assert sum(dst.stats.rejected.values()) == len(pdus)
    assert dst.stats.transactions_started == 0 and not list((tmp_path / "ground").rglob("*.bin"))


def _metadata(dest_name: str, crc: bool = True, seq: int = 7) -> bytes:
    """A Metadata PDU made by hand (a sender that bypasses FileSource.offer)."""
    from spacepackets.cfdp import ChecksumType, CrcFlag, TransmissionMode
    from spacepackets.cfdp.conf import PduConfig
    from spacepackets.cfdp.pdu import MetadataParams, MetadataPdu
    from spacepackets.util import ByteFieldU16

    conf = PduConfig(source_entity_id=ByteFieldU16(VEHICLE), dest_entity_id=ByteFieldU16(GROUND),
                     transaction_seq_num=ByteFieldU16(seq), trans_mode=TransmissionMode.ACKNOWLEDGED,
                     crc_flag=CrcFlag.WITH_CRC if crc else CrcFlag.NO_CRC)
    return bytes(MetadataPdu(conf, MetadataParams(closure_requested=True, checksum_type=ChecksumType.CRC_32,
                                                  file_size=10, source_file_name="a",
                                                  dest_file_name=dest_name)).pack())


def test_pdus_without_crc_are_refused(tmp_path):
    _, dst = _delivered_pair(tmp_path)
    dst.receive(_metadata("ok.bin", crc=False), 0)
    assert dst.stats.rejected["no_crc"] == 1 and dst.stats.transactions_started == 0
    dst.receive(_metadata("ok.bin"), 0)  # the same with its CRC is taken
    assert dst.stats.transactions_started == 1


def test_destination_refuses_names_outside_its_folder(tmp_path):
    src, dst = _delivered_pair(tmp_path)
    with pytest.raises(ValueError, match="relative"):
        src.offer(_file(tmp_path, 100), "../escape.bin")
    dst.receive(_metadata("../../evil"), 0)
    dst.receive(_metadata("/etc/evil"), 0)
    assert dst.stats.rejected["bad_file_name"] == 2 and dst.stats.transactions_started == 0


def test_timers_run_on_sim_time_only(tmp_path):
    """No reply ever comes: the EOF is sent again only when sim time passes ack_interval_s,
    however many times poll runs in between."""
    path = _file(tmp_path, 100)
    src, _ = _delivered_pair(tmp_path)
    src.offer(path, "x.bin")
    first = src.poll(0, 100)
    assert len(first) == 3  # Metadata, one file data PDU, EOF
    for _ in range(1000):
        assert src.poll(4_999_000, 100) == []
    assert len(src.poll(5_000_000, 100)) == 1  # the EOF again


def test_relay_like_link_with_limits_for_it(tmp_path):
    """750 s light time each way and a 12 h gap between contacts (the relay profile's
    shape): with CfdpLimits.for_link one transaction carries the file across the gap."""
    limits = CfdpLimits.for_link(round_trip_s=1500.0, longest_outage_s=43_200.0)
    assert limits.ack_interval_s == 2250.0 and limits.ack_interval_s * limits.ack_limit > 43_200 + 3000
    path = _file(tmp_path, 60_000, seed=5)
    src = FileSource(VEHICLE, GROUND, tmp_path / "src.json", limits)
    dst = FileDestination(GROUND, VEHICLE, tmp_path / "ground", limits)
    src.offer(path, "rec.bin")
    gap = (100.0, 43_300.0)
    down = Channel(seed=51, latency_s=750.0, outage_s=gap)
    up = Channel(seed=52, latency_s=750.0, outage_s=gap)
    end_s = _fly(src, dst, down, up, 0.0, 60_000.0, pdus_per_step=20, dt_s=5.0, stop=lambda: not src.pending)
    assert not src.pending and [_digest(r.path) for r in dst.received] == [_digest(path)]
    assert gap[1] < end_s < gap[1] + 4 * 2250.0
    assert src.stats.transactions_started == 1 and not src.stats.events["retry"]


def _relay_passes(src: FileSource, dst: FileDestination, passes: int, *, pass_s: float = 480.0,
                  period_s: float = 44_387.5, latency_s: float = 750.0, loss: float = 0.1, seed: int = 0,
                  pdus_per_step: int = 5, dt_s: float = 2.0) -> list[int]:
    """Relay-like contacts: the vehicle sends and hears only in ``pass_s`` passes every
    ``period_s``; a PDU takes ``latency_s`` either way (down: reaches the ground after it; up:
    waits on the orbiter for a pass); ``loss`` of the PDUs each way are lost. Returns the
    number of files confirmed at the end of each pass."""
    rng = random.Random(seed)
    down: list[tuple[float, bytes]] = []
    up: list[tuple[float, bytes]] = []
    confirmed = []
    for k in range(passes):
        start = k * period_s
        t = start
        while t < start + pass_s:
            t_us = int(t * 1e6)
            for pdu in src.poll(t_us, pdus_per_step):
                if rng.random() >= loss:
                    down.append((t + latency_s, pdu))
            for pdu in [p for at, p in up if at <= t]:
                src.receive(pdu, t_us)
            up = [(at, p) for at, p in up if at > t]
            t += dt_s
        confirmed.append(len(src.confirmed))
        # between passes the ground hears what was sent and answers (into the orbiter's queue)
        t = start + pass_s
        while t < start + period_s:
            t_us = int(t * 1e6)
            for pdu in [p for at, p in down if at <= t]:
                dst.receive(pdu, t_us)
            down = [(at, p) for at, p in down if at > t]
            for pdu in dst.poll(t_us):
                if rng.random() >= loss:
                    up.append((t + latency_s, pdu))
            t += 20.0
    return confirmed


@pytest.mark.parametrize("in_flight", [1, 40])
def test_files_in_flight_fill_each_pass(tmp_path, in_flight):
    """A round trip (1500 s) longer than a pass (480 s), two passes a sol, 10 % loss each way:
    with one transaction at a time a pass confirms at most one file; with 40 in flight most are
    confirmed in the third pass (sent in the first, missing data asked for and sent again in the
    second), every one by the seventh, intact. (Before cfdp-py's shared lost-segment tracker
    was worked around, files in flight together failed their checksums.)"""
    limits = CfdpLimits.for_link(round_trip_s=1500.0, longest_outage_s=43_908.0, max_transactions=in_flight)
    src = FileSource(VEHICLE, GROUND, tmp_path / "src.json", limits)
    dst = FileDestination(GROUND, VEHICLE, tmp_path / "ground", limits)
    files = []
    for i in range(40):
        path = tmp_path / "onboard" / f"rec-{i:04d}.seg"
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(random.Random(i).randbytes(3000))
        src.offer(path, f"1/{path.name}")
        files.append(path)
    confirmed = _relay_passes(src, dst, passes=3 if in_flight == 1 else 7)
    if in_flight == 1:
        assert confirmed[-1] <= 3, confirmed
    else:
        assert confirmed[2] >= 30 and confirmed[-1] == 40, confirmed
        # (a file whose Finished was lost both ways goes again: received twice, the same bytes)
        assert {r.path.name for r in dst.received} == {p.name for p in files}
        assert all(_digest(r.path) == _digest(tmp_path / "onboard" / r.path.name) for r in dst.received)
        assert not dst.stats.events["fault_file_checksum_failure"]


def test_repeated_finished_is_acknowledged_again(tmp_path):
    """The receiver repeats its Finished when the sender's ACK was lost; a sender that has
    ended the transaction acknowledges the repeat (else the receiver faults at its limit)."""
    from spacepackets.cfdp.pdu import AckPdu, FinishedPdu, PduFactory

    src, dst = _delivered_pair(tmp_path)
    src.offer(_file(tmp_path, 500), "x.bin")
    finished = []
    for t_us in range(0, 3_000_000, 100_000):
        for pdu in src.poll(t_us, 50):
            dst.receive(pdu, t_us)
        for pdu in dst.poll(t_us):
            if isinstance(PduFactory.from_raw(pdu), FinishedPdu):
                finished.append(pdu)
            src.receive(pdu, t_us)
    assert src.confirmed and len(finished) == 1
    src.receive(finished[0], 4_000_000)
    (ack,) = src.poll(4_000_000, 10)
    ack_pdu = PduFactory.from_raw(ack)
    assert isinstance(ack_pdu, AckPdu)
    assert ack_pdu.transaction_seq_num.value == PduFactory.from_raw(finished[0]).transaction_seq_num.value
    assert src.stats.events["finished_ack_repeated"] == 1


def test_offer_refuses_names_that_do_not_fit_a_metadata_pdu(tmp_path):
    src, _ = _delivered_pair(tmp_path)
    with pytest.raises(ValueError, match="Metadata PDU"):
        src.offer(_file(tmp_path, 10), "d/" * 120 + "x.bin")


def test_frame_fields_refuse_oversized_pdus():
    with pytest.raises(ValueError, match="does not fit"):
        pdu_frame_fields(b"x" * (MAX_PDU_LEN + 1))
    with pytest.raises(ValueError, match="max_pdu_len"):
        CfdpLimits(max_pdu_len=MAX_PDU_LEN + 1)


@pytest.fixture(scope="module")
def busy_pair(tmp_path_factory):
    """A source and a destination mid-transfer (fuzz targets in a non-idle state)."""
    tmp = tmp_path_factory.mktemp("fuzz")
    path = _file(tmp, 20_000)
    src = FileSource(VEHICLE, GROUND, tmp / "src.json", LIMITS)
    dst = FileDestination(GROUND, VEHICLE, tmp / "ground", LIMITS)
    src.offer(path, "f.bin")
    valid = src.poll(0, 30)
    for pdu in valid[:20]:
        dst.receive(pdu, 0)
    return src, dst, valid


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(st.binary(max_size=MAX_PDU_LEN), st.tuples(st.integers(0, 29), st.integers(0, 10**6), st.integers(1, 40))))
def test_fuzzed_pdus_never_raise_and_are_counted(busy_pair, data):
    """Random bytes, truncations and bit flips of valid PDUs, into both ends mid-transfer."""
    src, dst, valid = busy_pair
    if isinstance(data, tuple):
        i, bit, cut = data
        raw = bytearray(valid[i])
        raw[(bit // 8) % len(raw)] ^= 1 << (bit % 8)
        pdu = bytes(raw[: max(1, len(raw) - cut)] if bit % 2 else raw)
    else:
        pdu = data
    before = (src.stats.pdus_received, sum(src.stats.rejected.values()), sum(dst.stats.rejected.values()))
    src.receive(pdu, 1_000_000)
    dst.receive(pdu, 1_000_000)
    src.poll(1_000_000, 5)
    dst.poll(1_000_000)
    assert src.stats.pdus_received == before[0] + 1
    # The source takes nothing from the sender's direction, so every input is a rejection there.
    assert sum(src.stats.rejected.values()) == before[1] + 1


def test_sim_countdown_refuses_use_outside_a_step():
    from protocols.file_delivery import SimCountdown

    with pytest.raises(RuntimeError, match="outside a simulation-time step"):
        SimCountdown.from_seconds(1.0)
