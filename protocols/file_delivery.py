"""CCSDS File Delivery Protocol class 2 over MAVLink, on simulation time.

Files cross the radio link as CFDP PDUs (CCSDS 727.0-B-5, acknowledged mode with deferred
NAK: the receiver asks for what is missing once the EOF has arrived, and again on its NAK
timer) made and checked by ``cfdp-py`` (``cfdppy``), one PDU per ``SAILPLANE_CFDP_PDU``
frame (dialect 42504). Public surface:

- :class:`CfdpLimits`: the timers and limits of both ends, in simulation seconds
  (``CfdpLimits.for_link(round_trip_s, longest_outage_s)`` for a deep-space link).
- :class:`FileSource` (the vehicle's file sender): ``offer(path, dest_name)`` queues a file,
  ``receive(pdu, now_us)`` takes a PDU from the receiver (ACK, NAK, Finished),
  ``poll(now_us, max_pdus)`` runs the protocol and returns the PDUs to send.
  ``pending`` / ``confirmed`` list the files; ``stats`` counts.
- :class:`FileDestination` (the ground's file receiver): ``receive(pdu, now_us)``,
  ``poll(now_us)``, ``received`` (files whose checksum the receiver verified).
- :func:`pdu_frame_fields` / :func:`pdu_from_message`: a PDU as ``SAILPLANE_CFDP_PDU``
  fields and back; :data:`MAX_PDU_LEN` (252 bytes, one frame).

Semantics:

- **Simulation time only.** Every call that may start, check or restart a timer takes
  ``now_us`` (the plant's time base). cfdp-py 0.7 lets the user supply only the check timer
  (``CheckTimerProvider``); its positive-ACK and NAK timers are built inside the handlers as
  ``spacepackets.countdown.Countdown``, which reads ``time.time()``. This module therefore
  rebinds the name ``Countdown`` inside ``cfdppy.handler.source`` and ``cfdppy.handler.dest``
  to :class:`SimCountdown`, which reads the simulation time of the step in progress (a
  context variable set by ``receive``/``poll``) and raises if used outside one. The wall
  clock is never read (a test replaces it with one that fails).
- **Step functions without sockets or clocks**: bytes and ``now_us`` in, bytes out. The only
  I/O is the file store: the source reads the offered files and writes its state file, the
  destination writes into its folder (``RestrictedFilestore``; a name that is absolute or
  has ``..`` is refused).
- **Bad input is counted, never raised**: a PDU that does not parse (length, CRC-16,
  fields), has no CRC-16 (both ends always send it), is for another entity or for a
  transaction already finished or superseded, or that the handler refuses in its state, is
  dropped and counted in ``stats.rejected[cause]``.
- **Restarts.** cfdp-py cannot save and restore a transaction in progress. The nearest
  honest thing: the source persists, at every change, its next transaction sequence number
  and the files it has not yet seen confirmed (a Finished PDU with no error, data complete,
  file retained). A restarted source (same ``state_path``) sends each unconfirmed file again
  as a new transaction, from its start. The destination lets a newer transaction from the
  same source supersede an unfinished older one (the same name: the partial file is
  written again).
  A transaction that ends any other way (cancelled, abandoned, inactive for
  ``inactivity_s``) leaves its file pending, and it is sent again by a new transaction.
- Transactions in parallel (cfdp-py's handlers are single-transaction: one handler per
  transaction): the source keeps up to ``CfdpLimits.max_transactions`` files in flight,
  started in offer order, a new one only when those in progress have nothing to send in the
  poll's budget (on a link whose round trip is longer than a contact, a pass then carries
  many files instead of one); the destination keeps up to ``max_receiving``. A transaction
  that only waits for its peer is run again at its next timer's expiry (or a PDU): an idle
  cfdp-py handler costs ~45 us a call.
- cfdp-py 0.7 / spacepackets 0.32 defects worked around here: every destination handler
  shares one lost-segment tracker (a mutable dataclass default); an EOF's condition code is
  unpacked unshifted; a Metadata PDU after the EOF makes the receiver forget the EOF; a
  repeated EOF is not acknowledged again; a Finished PDU repeated after the transaction
  ended is not acknowledged again.
"""

from __future__ import annotations

import contextlib
import contextvars
import copy
import json
import math
import os
import weakref
from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path, PurePosixPath
from typing import Any

import cfdppy.handler.dest as _cfdp_dest
import cfdppy.handler.source as _cfdp_source
from cfdppy import (
    CfdpState,
    IndicationConfig,
    LocalEntityConfig,
    PutRequest,
    RemoteEntityConfig,
    RemoteEntityConfigTable,
    RestrictedFilestore,
)
from cfdppy.exceptions import (
    InvalidDestinationId,
    InvalidPduDirection,
    InvalidPduForDestHandler,
    InvalidPduForSourceHandler,
    InvalidSourceId,
    InvalidTransactionSeqNum,
    NoRemoteEntityConfigFound,
    PduIgnoredForDest,
    PduIgnoredForSource,
)
from cfdppy.handler.dest import DestHandler
from cfdppy.handler.dest import TransactionStep as _DestStep
from cfdppy.handler.source import SourceHandler
from cfdppy.mib import CheckTimerProvider, DefaultFaultHandlerBase, EntityType
from cfdppy.user import CfdpUserBase, TransactionFinishedParams, TransactionParams
from spacepackets.cfdp import (
    ChecksumType,
    ConditionCode,
    CrcFlag,
    DeliveryCode,
    Direction,
    DirectiveType,
    FileStatus,
    TransactionId,
    TransmissionMode,
)
from spacepackets.cfdp.pdu import AckPdu, EofPdu, MetadataPdu, PduFactory, TransactionStatus
from spacepackets.countdown import Countdown
from spacepackets.seqcount import ProvidesSeqCount
from spacepackets.util import ByteFieldU16, UnsignedByteField

__all__ = [
    "MAX_PDU_LEN",
    "CfdpLimits",
    "FileDestination",
    "FileSource",
    "ReceivedFile",
    "SimCountdown",
    "pdu_frame_fields",
    "pdu_from_message",
]

#: Bytes of one PDU in one SAILPLANE_CFDP_PDU frame (its ``data`` field).
MAX_PDU_LEN = 252
_METADATA_OVERHEAD = 40  # Metadata PDU bytes besides the two file names (20 measured), with margin
_QUIET_MAX_US = 10_000_000  # a transaction only waiting is looked at again at its next timer, at most this late

# The simulation time (ms) of the receive/poll call in progress; None outside one.
_sim_now_ms: contextvars.ContextVar[int | None] = contextvars.ContextVar("cfdp_sim_now_ms", default=None)
# Where the timers made while one transaction's handler runs are kept (its lane's), or None.
_timer_sink: contextvars.ContextVar[weakref.WeakSet | None] = contextvars.ContextVar("cfdp_timer_sink", default=None)


@contextlib.contextmanager
def _sim_time(now_us: int) -> Iterator[None]:
    token = _sim_now_ms.set(int(now_us) // 1000)
    try:
        yield
    finally:
        _sim_now_ms.reset(token)


@contextlib.contextmanager
def _timers_of(lane: _Lane) -> Iterator[None]:
    token = _timer_sink.set(lane.timers)
    try:
        yield
    finally:
        _timer_sink.reset(token)


def _next_wake_us(lane: _Lane, now_us: int) -> int:
    """When a transaction that made no progress at ``now_us`` can next move by itself: its
    earliest timer still running (a PDU from the peer wakes it anyway)."""
    now_ms = now_us // 1000
    deadline = min((t.deadline_ms for t in lane.timers if t.deadline_ms > now_ms), default=None)
    latest = now_us + _QUIET_MAX_US
    return latest if deadline is None else min(latest, deadline * 1000)


def _now_ms() -> int:
    now = _sim_now_ms.get()
    if now is None:
        raise RuntimeError("a CFDP timer was used outside a simulation-time step (receive/poll)")
    return now


class SimCountdown(Countdown):
    """``spacepackets`` ``Countdown`` on simulation time (ms of the step in progress)."""

    def __init__(self, init_timeout: timedelta | None):
        self._timeout_ms = 0 if init_timeout is None else int(init_timeout / timedelta(milliseconds=1))
        self._start_time_ms = _now_ms() if init_timeout is not None else 0
        sink = _timer_sink.get()
        if sink is not None:
            sink.add(self)

    @property
    def deadline_ms(self) -> int:
        """The simulation time (ms) at which it expires."""
        return self._start_time_ms + self._timeout_ms

    def timed_out(self) -> bool:
        return _now_ms() - self._start_time_ms >= self._timeout_ms

    def start(self) -> None:
        self._start_time_ms = _now_ms()

    def remaining_time(self) -> timedelta:
        return timedelta(milliseconds=max(0, self._start_time_ms + self._timeout_ms - _now_ms()))


# cfdp-py builds its positive-ACK and NAK timers by this module-level name (see the docstring).
_cfdp_source.Countdown = SimCountdown
_cfdp_dest.Countdown = SimCountdown


@dataclass
class _AckedModeParams(_cfdp_dest._AckedModeParams):
    """cfdp-py 0.7 declares ``lost_seg_tracker`` with ``field(default=LostSegmentTracker())``:
    one tracker shared by every destination handler, harmless with one handler and fatal with
    several (each NAKs and completes from the others' lost segments; files fail their
    checksum). Its handlers make these by the module-level name: a tracker each."""

    lost_seg_tracker: _cfdp_dest.LostSegmentTracker = field(default_factory=_cfdp_dest.LostSegmentTracker)


_cfdp_dest._AckedModeParams = _AckedModeParams


@dataclass(frozen=True)
class CfdpLimits:
    """Timers (simulation seconds) and limits of both CFDP ends (CCSDS 727.0-B-5 4.6, 4.7).

    A transfer survives an outage of up to about ``ack_interval_s * ack_limit`` (source, EOF
    not acknowledged) and ``nak_interval_s * nak_limit`` (destination, data still missing);
    beyond, the transaction is cancelled and the file sent again by a new one, no sooner
    than ``retry_delay_s`` later (so that an outage is not filled with whole-file repeats).
    Intervals must exceed the round trip (2 x light time + store-and-forward) or every PDU
    is re-requested before its answer can arrive. The defaults suit a link with a round trip
    well under a minute and outages of an hour or two; :meth:`for_link` derives them from a
    link's round trip and longest outage (the deep-space profiles need that).
    """

    ack_interval_s: float = 60.0
    ack_limit: int = 100
    nak_interval_s: float = 60.0
    nak_limit: int = 100
    check_interval_s: float = 60.0  # check timer (used by cfdp-py in unacknowledged mode)
    check_limit: int = 2
    inactivity_s: float = 7200.0  # no PDU from the peer for this long: transaction ends (4.6.3.2)
    retry_delay_s: float = 300.0  # after a transaction ended unconfirmed, wait before the next
    max_pdu_len: int = MAX_PDU_LEN
    max_transactions: int = 1  # source: transactions in progress at once (files in flight)
    max_receiving: int = 256  # destination: transactions it keeps at once (more are refused, counted)

    @classmethod
    def for_link(cls, round_trip_s: float, longest_outage_s: float, **overrides: Any) -> CfdpLimits:
        """Limits for a link with this round trip (2 x light time + store-and-forward, s) whose
        outages (gaps between contacts) last up to ``longest_outage_s``: timer intervals of
        1.5 round trips (at least 10 s), and limits such that one transaction outlives the
        outage plus two round trips (then a single transaction carries a file across it)."""
        if round_trip_s < 0 or longest_outage_s < 0:
            raise ValueError("CfdpLimits.for_link: round_trip_s and longest_outage_s must be >= 0")
        interval_s = max(10.0, 1.5 * round_trip_s)
        span_s = longest_outage_s + 2 * round_trip_s + interval_s
        limit = max(2, math.ceil(span_s / interval_s) + 1)
        values: dict[str, Any] = dict(ack_interval_s=interval_s, ack_limit=limit, nak_interval_s=interval_s,
                                      nak_limit=limit, inactivity_s=span_s + 2 * interval_s,
                                      retry_delay_s=interval_s)
        values.update(overrides)
        return cls(**values)

    def __post_init__(self) -> None:
        for name in ("ack_interval_s", "nak_interval_s", "check_interval_s", "inactivity_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CfdpLimits.{name}: must be > 0, got {getattr(self, name)}")
        if not self.retry_delay_s >= 0:
            raise ValueError(f"CfdpLimits.retry_delay_s: must be >= 0, got {self.retry_delay_s}")
        for name in ("ack_limit", "nak_limit", "check_limit", "max_transactions", "max_receiving"):
            if getattr(self, name) < 1:
                raise ValueError(f"CfdpLimits.{name}: must be >= 1, got {getattr(self, name)}")
        if not 64 <= self.max_pdu_len <= MAX_PDU_LEN:
            raise ValueError(f"CfdpLimits.max_pdu_len: must be in 64..{MAX_PDU_LEN}, got {self.max_pdu_len}")


# --- MAVLink carriage -------------------------------------------------------------------


def pdu_frame_fields(pdu: bytes) -> dict[str, Any]:
    """``SAILPLANE_CFDP_PDU`` fields ``length`` and ``data`` for one PDU (ValueError if too long)."""
    if not 1 <= len(pdu) <= MAX_PDU_LEN:
        raise ValueError(f"CFDP PDU of {len(pdu)} bytes does not fit one frame (1..{MAX_PDU_LEN})")
    return {"length": len(pdu), "data": list(pdu) + [0] * (MAX_PDU_LEN - len(pdu))}


def pdu_from_message(msg: Any) -> bytes | None:
    """The PDU bytes of a decoded ``SAILPLANE_CFDP_PDU``, or None if its length is invalid."""
    length = int(msg.length)
    data = bytes(msg.data)
    if not 1 <= length <= len(data):
        return None
    return data[:length]


# --- cfdp-py plumbing -------------------------------------------------------------------


class _SimCheckTimers(CheckTimerProvider):
    def __init__(self, interval_s: float):
        self.interval_s = interval_s

    def provide_check_timer(
        self, local_entity_id: UnsignedByteField, remote_entity_id: UnsignedByteField, entity_type: EntityType
    ) -> Countdown:
        return SimCountdown.from_seconds(self.interval_s)


class _Faults(DefaultFaultHandlerBase):
    def __init__(self, counts: Counter[str]):
        super().__init__()
        self.counts = counts

    def _count(self, cond: ConditionCode) -> None:
        self.counts[f"fault_{cond.name.lower()}"] += 1

    def notice_of_suspension_cb(self, transaction_id: TransactionId, cond: ConditionCode, progress: int) -> None:
        self._count(cond)

    def notice_of_cancellation_cb(self, transaction_id: TransactionId, cond: ConditionCode, progress: int) -> None:
        self._count(cond)

    def abandoned_cb(self, transaction_id: TransactionId, cond: ConditionCode, progress: int) -> None:
        self._count(cond)

    def ignore_cb(self, transaction_id: TransactionId, cond: ConditionCode, progress: int) -> None:
        self._count(cond)


class _User(CfdpUserBase):
    """Records the indications the wrappers act on; the rest are ignored on purpose."""

    def __init__(self, vfs: Any = None):
        super().__init__(vfs)
        self.finished: list[TransactionFinishedParams] = []

    def transaction_indication(self, transaction_indication_params: TransactionParams) -> None:
        pass

    def eof_sent_indication(self, transaction_id: TransactionId) -> None:
        pass

    def transaction_finished_indication(self, params: TransactionFinishedParams) -> None:
        self.finished.append(params)

    def metadata_recv_indication(self, params: Any) -> None:
        pass

    def file_segment_recv_indication(self, params: Any) -> None:
        pass

    def report_indication(self, transaction_id: TransactionId, status_report: Any) -> None:
        pass

    def suspended_indication(self, transaction_id: TransactionId, cond_code: ConditionCode) -> None:
        pass

    def resumed_indication(self, transaction_id: TransactionId, progress: int) -> None:
        pass

    def fault_indication(self, transaction_id: TransactionId, cond_code: ConditionCode, progress: int) -> None:
        pass

    def abandoned_indication(self, transaction_id: TransactionId, cond_code: ConditionCode, progress: int) -> None:
        pass

    def eof_recv_indication(self, transaction_id: TransactionId) -> None:
        pass


class _SeqCounter(ProvidesSeqCount):
    """Transaction sequence numbers (16 bit); the owner persists ``next_value``."""

    def __init__(self, next_value: int, on_change: Any):
        self.next_value = next_value
        self._on_change = on_change

    @property
    def max_bit_width(self) -> int:
        return 16

    @max_bit_width.setter
    def max_bit_width(self, width: int) -> None:
        raise ValueError("fixed at 16 bits")

    def get_and_increment(self) -> int:
        value = self.next_value
        self.next_value = (value + 1) % 0x10000
        self._on_change()
        return value


def _remote(entity_id: int, limits: CfdpLimits) -> RemoteEntityConfig:
    return RemoteEntityConfig(
        entity_id=ByteFieldU16(entity_id),
        max_file_segment_len=None,  # derived from max_packet_len
        max_packet_len=limits.max_pdu_len,
        closure_requested=True,
        crc_on_transmission=True,  # every PDU carries a CRC-16: end-to-end over the MAVLink hop
        default_transmission_mode=TransmissionMode.ACKNOWLEDGED,
        crc_type=ChecksumType.CRC_32,
        positive_ack_timer_interval_seconds=limits.ack_interval_s,
        positive_ack_timer_expiration_limit=limits.ack_limit,
        check_limit=limits.check_limit,
        immediate_nak_mode=False,  # deferred NAK: ask once the EOF says what should have come
        nak_timer_interval_seconds=limits.nak_interval_s,
        nak_timer_expiration_limit=limits.nak_limit,
    )


_REFUSALS: dict[type[Exception], str] = {
    InvalidPduDirection: "wrong_direction",
    InvalidSourceId: "wrong_entity",
    InvalidDestinationId: "wrong_entity",
    NoRemoteEntityConfigFound: "unknown_entity",
    InvalidTransactionSeqNum: "other_transaction",
    InvalidPduForSourceHandler: "wrong_direction",
    InvalidPduForDestHandler: "wrong_direction",
    PduIgnoredForSource: "ignored_in_state",
    PduIgnoredForDest: "ignored_in_state",
}


def _refusal(exc: Exception) -> str:
    for kind, cause in _REFUSALS.items():
        if isinstance(exc, kind):
            return cause
    return "refused"


def _parse(pdu: bytes, rejected: Counter[str]) -> Any | None:
    """The PDU object, or None (counted) when the bytes are not a valid PDU."""
    try:
        packet = PduFactory.from_raw(pdu)
    except Exception:  # spacepackets raises ValueError, IndexError, struct.error, its own errors
        rejected["malformed"] += 1
        return None
    if packet is None:
        rejected["malformed"] += 1
        return None
    if packet.pdu_header.crc_flag != CrcFlag.WITH_CRC:
        # Both ends always send the CRC-16; a PDU without one cannot be told from noise.
        rejected["no_crc"] += 1
        return None
    if isinstance(packet, EofPdu) and int(packet.condition_code) > 0x0F:
        # spacepackets 0.32 EofPdu.unpack keeps the condition code in the high nibble
        # (data & 0xF0, not shifted), so an EOF (cancel) would make an ACK it cannot pack.
        try:
            packet.condition_code = ConditionCode(int(packet.condition_code) >> 4)
        except ValueError:
            rejected["malformed"] += 1
            return None
    return packet


def _tid(packet: Any) -> tuple[int, int]:
    return (packet.source_entity_id.value, packet.transaction_seq_num.value)


@dataclass
class TransferStats:
    """Counters of one CFDP end (all cumulative since construction)."""

    pdus_sent: int = 0
    pdus_received: int = 0
    transactions_started: int = 0
    transactions_completed: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    events: Counter[str] = field(default_factory=Counter)


# --- Source (file sender) ---------------------------------------------------------------


class _Lane:
    """One transaction's cfdp-py handler (made inside the lane's timer collection, see
    :func:`_timers_of`), its user and the timers its handler made."""

    def __init__(self, user: _User) -> None:
        self.user = user
        self.last_heard_us = 0
        self.quiet_until_us = 0  # a handler that only waits is run again from then (or on a PDU)
        self.timers: weakref.WeakSet[SimCountdown] = weakref.WeakSet()


class _SourceLane(_Lane):
    """One transaction of a :class:`FileSource`: a cfdp-py source handler and its file."""

    handler: SourceHandler

    def __init__(self, user: _User) -> None:
        super().__init__(user)
        self.current: tuple[str, str] | None = None  # (path, dest name) in transfer


class FileSource:
    """The file sender of one CFDP entity towards one remote entity (class 2).

    ``state_path`` (JSON) keeps the next transaction seq and the unconfirmed files across
    restarts; without it the first seq is ``first_seq``, or random if None. ``offer``
    returns at once; files start in offer order, up to ``limits.max_transactions`` at once
    (a new one only when those in progress have nothing to send within the poll's budget).
    """

    def __init__(self, local_id: int, remote_id: int, state_path: Path, limits: CfdpLimits | None = None,
                 first_seq: int | None = None):
        self.limits = limits or CfdpLimits()
        self.local_id, self.remote_id = local_id, remote_id
        self.state_path = Path(state_path)
        self._saved_text: str | None = None
        self.stats = TransferStats()
        state = self._load()
        self._pending: deque[tuple[str, str]] = deque((p, d) for p, d in state.get("pending", []))
        self.confirmed: list[str] = list(state.get("confirmed", []))
        # A source without saved state starts at a random seq, so that one that lost its state
        # is unlikely to reuse a transaction id the receiver has closed (p ~ n/65536).
        start = state.get("next_seq", int.from_bytes(os.urandom(2), "big") if first_seq is None else first_seq)
        self._seq = _SeqCounter(int(start) % 0x10000, self._save)
        self._lanes: list[_SourceLane] = []
        # Finished PDUs answered already, so a repeat (our ACK lost) is acknowledged again.
        self._done: dict[int, bool] = {}
        self._out: deque[bytes] = deque()  # PDUs made, not yet handed out by poll
        self._retry_at_us = 0  # no new transaction before (after one ended unconfirmed)

    @property
    def active(self) -> list[str]:
        """Paths in transfer now (one per transaction in progress)."""
        return [lane.current[0] for lane in self._lanes if lane.current is not None]

    @property
    def pending(self) -> list[str]:
        """Paths offered and not yet confirmed (those in transfer first)."""
        return self.active + [p for p, _ in self._pending]

    def offer(self, path: Path, dest_name: str) -> None:
        """Queue ``path`` for delivery as ``dest_name`` (relative, in the receiver's folder)."""
        _check_name(dest_name)
        if not Path(path).is_file():
            raise FileNotFoundError(path)
        # Both names travel in the Metadata PDU, which must fit one frame (header, CRC and
        # fixed fields take about 30 bytes with 16-bit ids and the checksum type).
        if len(str(path).encode()) + len(dest_name.encode()) > self.limits.max_pdu_len - _METADATA_OVERHEAD:
            raise ValueError(f"CFDP names {str(path)!r} and {dest_name!r} do not fit one Metadata PDU "
                             f"({self.limits.max_pdu_len - _METADATA_OVERHEAD} bytes together)")
        self._pending.append((str(path), dest_name))
        self._save()

    def receive(self, pdu: bytes, now_us: int) -> None:
        """Take one PDU from the receiver (ACK of EOF, NAK, Finished)."""
        self.stats.pdus_received += 1
        packet = _parse(pdu, self.stats.rejected)
        if packet is None:
            return
        seq = packet.transaction_seq_num.value
        lane = next((ln for ln in self._lanes if ln.current is not None and ln.handler.state != CfdpState.IDLE
                     and ln.handler.transaction_seq_num.value == seq), None)
        with _sim_time(now_us):
            if lane is None:
                if getattr(packet, "directive_type", None) == DirectiveType.FINISHED_PDU:
                    self._repeat_finished_ack(packet)
                else:
                    self.stats.rejected[self._unmatched(packet)] += 1
                return
            try:
                with _timers_of(lane):
                    lane.handler.state_machine(packet)
            except tuple(_REFUSALS) as exc:
                self.stats.rejected[_refusal(exc)] += 1
                return
            except Exception:  # parsed, but unusable by the handler (e.g. a NAK beyond the file)
                self.stats.rejected["refused"] += 1
                return
            finally:
                self._drain(lane)
            lane.last_heard_us = now_us
            lane.quiet_until_us = 0
            self._settle(lane, now_us)

    def poll(self, now_us: int, max_pdus: int) -> list[bytes]:
        """Advance the transfers at ``now_us``; at most ``max_pdus`` PDUs (flow control)."""
        with _sim_time(now_us):
            for lane in self._lanes:  # the transactions in progress first
                if len(self._out) >= max_pdus:
                    break
                if lane.current is not None:
                    self._run(lane, now_us, max_pdus)
            while len(self._out) < max_pdus:  # then new ones, while the budget lasts
                free = self._free_lane()
                if free is None or not self._start(free, now_us):
                    break
                self._run(free, now_us, max_pdus)
        n = min(max_pdus, len(self._out))
        out = [self._out.popleft() for _ in range(n)]
        self.stats.pdus_sent += len(out)
        return out

    # internals

    def _run(self, lane: _SourceLane, now_us: int, max_pdus: int) -> None:
        if now_us - lane.last_heard_us > self.limits.inactivity_s * 1e6:
            # No PDU from the receiver for the inactivity limit: give up this transaction;
            # the file stays pending and goes again.
            self.stats.events["inactivity"] += 1
            lane.handler.reset()
            self._settle(lane, now_us)
            return
        if now_us < lane.quiet_until_us:
            return
        moved = False
        while len(self._out) < max_pdus and lane.current is not None:
            before = (lane.handler.step, len(self._out))
            with _timers_of(lane):
                lane.handler.state_machine()
            self._drain(lane)
            self._settle(lane, now_us)
            if (lane.handler.step, len(self._out)) == before:
                break
            moved = True
        if not moved and len(self._out) < max_pdus and lane.current is not None:
            # waiting for the receiver: nothing moves before its next timer or a PDU
            lane.quiet_until_us = _next_wake_us(lane, now_us)

    def _free_lane(self) -> _SourceLane | None:
        for lane in self._lanes:
            if lane.current is None and lane.handler.state == CfdpState.IDLE:
                return lane
        if len(self._lanes) >= self.limits.max_transactions:
            return None
        lane = _SourceLane(_User())
        with _timers_of(lane):
            lane.handler = SourceHandler(
                cfg=LocalEntityConfig(ByteFieldU16(self.local_id), IndicationConfig(), _Faults(self.stats.events)),
                user=lane.user,
                remote_cfg_table=RemoteEntityConfigTable([_remote(self.remote_id, self.limits)]),
                check_timer_provider=_SimCheckTimers(self.limits.check_interval_s),
                seq_num_provider=self._seq,
            )
        self._lanes.append(lane)
        return lane

    def _start(self, lane: _SourceLane, now_us: int) -> bool:
        while self._pending and now_us >= self._retry_at_us:
            src, dest = self._pending.popleft()
            if not Path(src).is_file():
                self.stats.events["file_vanished"] += 1
                self._save()
                continue
            lane.current = (src, dest)
            with _timers_of(lane):
                lane.handler.put_request(
                    PutRequest(
                        destination_id=ByteFieldU16(self.remote_id),
                        source_file=Path(src),
                        dest_file=Path(dest),
                        trans_mode=TransmissionMode.ACKNOWLEDGED,
                        closure_requested=True,
                    )
                )
            self.stats.transactions_started += 1
            lane.last_heard_us = now_us
            lane.quiet_until_us = 0
            self._save()
            return True
        return False

    def _unmatched(self, packet: Any) -> str:
        """The rejection cause of a PDU that belongs to no transaction in progress."""
        if packet.pdu_header.direction != Direction.TOWARDS_SENDER:
            return "wrong_direction"
        if packet.source_entity_id.value != self.local_id or packet.dest_entity_id.value != self.remote_id:
            return "wrong_entity"
        return "other_transaction"

    def _drain(self, lane: _SourceLane) -> None:
        # Always empty the handler's queue: cfdp-py refuses to run with PDUs left in it.
        while lane.handler.packets_ready:
            holder = lane.handler.get_next_packet()
            assert holder is not None and holder.pdu is not None
            self._out.append(holder.pdu.pack())

    def _settle(self, lane: _SourceLane, now_us: int) -> None:
        """After a handler has run: account for a transaction that ended."""
        for params in lane.user.finished:
            fp = params.finished_params
            ok = (
                fp.condition_code == ConditionCode.NO_ERROR
                and fp.delivery_code == DeliveryCode.DATA_COMPLETE
                and fp.file_status == FileStatus.FILE_RETAINED
            )
            self._done[params.transaction_id.seq_num.value] = ok
            if lane.current is not None and ok:
                self.confirmed.append(lane.current[0])
                self.stats.transactions_completed += 1
                lane.current = None
        lane.user.finished.clear()
        if lane.handler.state == CfdpState.IDLE and lane.current is not None:
            # Ended without confirmation (cancelled, abandoned, inactive): send it again.
            self.stats.events["retry"] += 1
            self._pending.appendleft(lane.current)
            lane.current = None
            self._retry_at_us = now_us + int(self.limits.retry_delay_s * 1e6)
        self._save()

    def _repeat_finished_ack(self, finished: Any) -> None:
        seq = finished.transaction_seq_num.value
        if seq not in self._done:
            self.stats.rejected["other_transaction"] += 1
            return
        ack = AckPdu(copy.copy(finished.pdu_header.pdu_conf), DirectiveType.FINISHED_PDU, finished.condition_code, TransactionStatus.TERMINATED)
        self._out.append(ack.pack())
        self.stats.events["finished_ack_repeated"] += 1

    def _load(self) -> dict[str, Any]:
        try:
            data = json.loads(self.state_path.read_text())
        except FileNotFoundError:
            return {}
        if not isinstance(data, dict):
            raise ValueError(f"{self.state_path}: not a CFDP source state")
        return data

    def _save(self) -> None:
        lanes = getattr(self, "_lanes", [])
        pending = [list(ln.current) for ln in lanes if ln.current is not None] + [list(p) for p in self._pending]
        state = {"next_seq": self._seq.next_value if hasattr(self, "_seq") else 0, "pending": pending,
                 "confirmed": self.confirmed}
        text = json.dumps(state)
        if text == self._saved_text:
            return  # unchanged: a rename per PDU would cost more than the PDU (~1 ms)
        tmp = self.state_path.with_name(self.state_path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, self.state_path)
        self._saved_text = text


def _check_name(name: str) -> None:
    p = PurePosixPath(name)
    if not name or p.is_absolute() or ".." in p.parts or "\\" in name:
        raise ValueError(f"CFDP destination name {name!r}: must be a relative path without '..'")


# --- Destination (file receiver) --------------------------------------------------------


@dataclass(frozen=True)
class ReceivedFile:
    """A file the receiver completed with its CRC-32 checksum verified."""

    path: Path
    source_id: int
    seq: int
    size_bytes: int
    received_at_us: int


class _DestLane(_Lane):
    """One transaction of a :class:`FileDestination`: a cfdp-py destination handler."""

    handler: DestHandler

    def __init__(self, user: _User, tid: tuple[int, int]) -> None:
        super().__init__(user)
        self.tid = tid
        self.dest_name: str | None = None
        self.eof: Any = None  # its last EOF PDU
        self.started = False


class FileDestination:
    """The file receiver of one CFDP entity (class 2), writing into ``folder``: any number of
    transactions at once, up to ``limits.max_receiving`` (one cfdp-py handler each)."""

    def __init__(self, local_id: int, remote_id: int, folder: Path, limits: CfdpLimits | None = None):
        self.limits = limits or CfdpLimits()
        self.local_id, self.remote_id = local_id, remote_id
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.stats = TransferStats()
        self.received: list[ReceivedFile] = []
        self._vfs = RestrictedFilestore(self.folder)
        self._closed_tids: set[tuple[int, int]] = set()  # finished or superseded transactions
        self._lanes: dict[tuple[int, int], _DestLane] = {}
        self._out: list[bytes] = []

    @property
    def active(self) -> list[tuple[int, int]]:
        """The transactions in progress, ``(source entity, seq)``."""
        return list(self._lanes)

    def receive(self, pdu: bytes, now_us: int) -> None:
        """Take one PDU from the sender (Metadata, file data, EOF, ACK of Finished, Prompt)."""
        self.stats.pdus_received += 1
        packet = _parse(pdu, self.stats.rejected)
        if packet is None:
            return
        tid = _tid(packet)
        with _sim_time(now_us):
            lane = self._lanes.get(tid)
            if lane is None and tid in self._closed_tids:
                # A late PDU of a transaction finished or superseded: starting it again
                # would make a second, bogus transaction.
                self.stats.rejected["closed_transaction"] += 1
                return
            name = None
            if isinstance(packet, MetadataPdu):
                name = packet.dest_file_name or ""
                try:
                    _check_name(name)
                except ValueError:
                    self.stats.rejected["bad_file_name"] += 1
                    return
            if lane is None:
                if len(self._lanes) >= self.limits.max_receiving:
                    self.stats.rejected["too_many_transactions"] += 1
                    return
                lane = self._new_lane(tid)
            if name is not None:
                lane.dest_name = name
                self._supersede(lane)
            try:
                with _timers_of(lane):
                    lane.handler.state_machine(packet)
            except tuple(_REFUSALS) as exc:
                self.stats.rejected[_refusal(exc)] += 1
                self._forget_if_idle(lane)
                return
            except Exception:  # parsed, but unusable here (cfdp-py raises ValueError etc.)
                self.stats.rejected["refused"] += 1
                self._run(lane, now_us)
                self._forget_if_idle(lane)
                return
            if lane.handler.state != CfdpState.IDLE and not lane.started:
                lane.started = True
                self._lanes[tid] = lane
                self.stats.transactions_started += 1
            lane.last_heard_us = now_us
            lane.quiet_until_us = 0
            n_out = len(self._out)
            self._run(lane, now_us)
            if isinstance(packet, EofPdu):
                lane.eof = packet
                if not any(_is_eof_ack(p) for p in self._out[n_out:]):
                    # CFDP 4.7: every EOF is acknowledged, a repeat too (its sender repeats it
                    # because our ACK was lost). cfdp-py 0.7 acknowledges only the first, and
                    # its sender, still waiting for that ACK, refuses our Finished.
                    ack = AckPdu(copy.copy(packet.pdu_header.pdu_conf), DirectiveType.EOF_PDU, packet.condition_code,
                                 TransactionStatus.ACTIVE)
                    self._out.append(bytes(ack.pack()))
                    self.stats.events["eof_ack_repeated"] += 1
            elif (
                isinstance(packet, MetadataPdu)
                and lane.eof is not None
                and tid in self._lanes
                and lane.handler.step == _DestStep.RECEIVING_FILE_DATA
            ):
                # cfdp-py 0.7: a Metadata PDU arriving after the EOF (the first Metadata was
                # lost) puts the receiver back to receiving data with the EOF forgotten, and
                # nothing would ever ask for the missing data. Give it the EOF again.
                self.stats.events["eof_replayed"] += 1
                with _timers_of(lane):
                    lane.handler.state_machine(lane.eof)
                self._run(lane, now_us)
            self._forget_if_idle(lane)

    def poll(self, now_us: int) -> list[bytes]:
        """Run the receivers' timers at ``now_us``; the PDUs to send (ACK, NAK, Finished)."""
        with _sim_time(now_us):
            for lane in list(self._lanes.values()):
                if now_us - lane.last_heard_us > self.limits.inactivity_s * 1e6:
                    self.stats.events["inactivity"] += 1
                    lane.handler.reset()
                    self._lanes.pop(lane.tid, None)
                    continue
                if now_us < lane.quiet_until_us:
                    continue
                n_out = len(self._out)
                step = lane.handler.step
                self._run(lane, now_us)
                if len(self._out) == n_out and lane.handler.step == step:
                    # waiting for the sender: nothing moves before its next timer or a PDU
                    lane.quiet_until_us = _next_wake_us(lane, now_us)
                self._forget_if_idle(lane)
        out, self._out = self._out, []
        self.stats.pdus_sent += len(out)
        return out

    def _new_lane(self, tid: tuple[int, int]) -> _DestLane:
        lane = _DestLane(_User(self._vfs), tid)
        with _timers_of(lane):
            lane.handler = DestHandler(
                cfg=LocalEntityConfig(ByteFieldU16(self.local_id), IndicationConfig(), _Faults(self.stats.events)),
                user=lane.user,
                remote_cfg_table=RemoteEntityConfigTable([_remote(self.remote_id, self.limits)]),
                check_timer_provider=_SimCheckTimers(self.limits.check_interval_s),
            )
        return lane

    def _supersede(self, lane: _DestLane) -> None:
        """A newer transaction from the same source for the same file (the source restarted and
        sends its unconfirmed file again) ends an unfinished older one."""
        for other in list(self._lanes.values()):
            if (other is not lane and other.tid[0] == lane.tid[0] and other.dest_name == lane.dest_name
                    and _newer(lane.tid[1], other.tid[1])):
                self.stats.events["superseded"] += 1
                self._closed_tids.add(other.tid)
                other.handler.reset()
                self._lanes.pop(other.tid, None)

    def _forget_if_idle(self, lane: _DestLane) -> None:
        if lane.handler.state == CfdpState.IDLE:
            self._lanes.pop(lane.tid, None)

    def _run(self, lane: _DestLane, now_us: int) -> None:
        handler = lane.handler
        while True:
            while handler.packets_ready:
                holder = handler.get_next_packet()
                assert holder is not None and holder.pdu is not None
                self._out.append(holder.pdu.pack())
            if handler.state == CfdpState.IDLE:
                break
            before = (handler.step, handler.num_packets_ready)
            with _timers_of(lane):
                handler.state_machine()
            if not handler.packets_ready and handler.step == before[0]:
                break
        for params in lane.user.finished:
            tid = (params.transaction_id.source_id.value, params.transaction_id.seq_num.value)
            self._closed_tids.add(tid)
            fp = params.finished_params
            if fp.condition_code == ConditionCode.NO_ERROR and fp.delivery_code == DeliveryCode.DATA_COMPLETE:
                path = self.folder / (lane.dest_name or "")
                self.received.append(ReceivedFile(path, tid[0], tid[1], path.stat().st_size, now_us))
                self.stats.transactions_completed += 1
            else:
                self.stats.events[f"ended_{fp.condition_code.name.lower()}"] += 1
        lane.user.finished.clear()


def _is_eof_ack(pdu: bytes) -> bool:
    packet = PduFactory.from_raw(pdu)
    return isinstance(packet, AckPdu) and packet.directive_code_of_acked_pdu == DirectiveType.EOF_PDU


def _newer(seq: int, than: int) -> bool:
    """16-bit serial-number comparison (RFC 1982): ``seq`` is after ``than``."""
    return 0 < (seq - than) % 0x10000 < 0x8000
