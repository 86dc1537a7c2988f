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
- One transaction at a time per direction (cfdp-py's handlers are single-transaction);
  files go in offer order.
- cfdp-py 0.7 / spacepackets 0.32 defects worked around here: an EOF's condition code is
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

# The simulation time (ms) of the receive/poll call in progress; None outside one.
_sim_now_ms: contextvars.ContextVar[int | None] = contextvars.ContextVar("cfdp_sim_now_ms", default=None)


@contextlib.contextmanager
def _sim_time(now_us: int) -> Iterator[None]:
    token = _sim_now_ms.set(int(now_us) // 1000)
    try:
        yield
    finally:
        _sim_now_ms.reset(token)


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

    def timed_out(self) -> bool:
        return _now_ms() - self._start_time_ms >= self._timeout_ms

    def start(self) -> None:
        self._start_time_ms = _now_ms()

    def remaining_time(self) -> timedelta:
        return timedelta(milliseconds=max(0, self._start_time_ms + self._timeout_ms - _now_ms()))


# cfdp-py builds its positive-ACK and NAK timers by this module-level name (see the docstring).
_cfdp_source.Countdown = SimCountdown
_cfdp_dest.Countdown = SimCountdown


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
        for name in ("ack_limit", "nak_limit", "check_limit"):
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


class FileSource:
    """The file sender of one CFDP entity towards one remote entity (class 2).

    ``state_path`` (JSON) keeps the next transaction seq and the unconfirmed files across
    restarts; without it the first seq is ``first_seq``, or random if None. ``offer``
    returns at once, files go in order.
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
        self._user = _User()
        self._handler = SourceHandler(
            cfg=LocalEntityConfig(ByteFieldU16(local_id), IndicationConfig(), _Faults(self.stats.events)),
            user=self._user,
            remote_cfg_table=RemoteEntityConfigTable([_remote(remote_id, self.limits)]),
            check_timer_provider=_SimCheckTimers(self.limits.check_interval_s),
            seq_num_provider=self._seq,
        )
        self._current: tuple[str, str] | None = None
        self._last_heard_us = 0
        # Finished PDUs answered already, so a repeat (our ACK lost) is acknowledged again.
        self._done: dict[int, bool] = {}
        self._out: deque[bytes] = deque()  # PDUs made, not yet handed out by poll
        self._retry_at_us = 0  # no new transaction before (after one ended unconfirmed)

    @property
    def pending(self) -> list[str]:
        """Paths offered and not yet confirmed (the one in transfer first)."""
        cur = [self._current[0]] if self._current else []
        return cur + [p for p, _ in self._pending]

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
        with _sim_time(now_us):
            if getattr(packet, "directive_type", None) == DirectiveType.FINISHED_PDU and (
                self._handler.state == CfdpState.IDLE
                or packet.transaction_seq_num.value != self._handler.transaction_seq_num.value
            ):
                self._repeat_finished_ack(packet)
                return
            try:
                self._handler.state_machine(packet)
            except tuple(_REFUSALS) as exc:
                self.stats.rejected[_refusal(exc)] += 1
                return
            except Exception:  # parsed, but unusable by the handler (e.g. a NAK beyond the file)
                self.stats.rejected["refused"] += 1
                return
            finally:
                self._drain()
            self._last_heard_us = now_us
            self._settle(now_us)

    def poll(self, now_us: int, max_pdus: int) -> list[bytes]:
        """Advance the transfer at ``now_us``; at most ``max_pdus`` PDUs (flow control)."""
        with _sim_time(now_us):
            while len(self._out) < max_pdus:
                if self._handler.state == CfdpState.IDLE and not self._start(now_us):
                    break
                if (
                    self._handler.state != CfdpState.IDLE
                    and now_us - self._last_heard_us > self.limits.inactivity_s * 1e6
                ):
                    # No PDU from the receiver for the inactivity limit: give up this
                    # transaction; the file stays pending and goes again.
                    self.stats.events["inactivity"] += 1
                    self._handler.reset()
                    self._settle(now_us)
                    continue
                before = (self._handler.step, len(self._out))
                self._handler.state_machine()
                self._drain()
                self._settle(now_us)
                if (self._handler.step, len(self._out)) == before:
                    break
        n = min(max_pdus, len(self._out))
        out = [self._out.popleft() for _ in range(n)]
        self.stats.pdus_sent += len(out)
        return out

    # internals

    def _start(self, now_us: int) -> bool:
        if not self._pending or now_us < self._retry_at_us:
            return False
        src, dest = self._pending.popleft()
        self._current = (src, dest)
        self._save()
        if not Path(src).is_file():
            self.stats.events["file_vanished"] += 1
            self._current = None
            self._save()
            return bool(self._pending)
        self._handler.put_request(
            PutRequest(
                destination_id=ByteFieldU16(self.remote_id),
                source_file=Path(src),
                dest_file=Path(dest),
                trans_mode=TransmissionMode.ACKNOWLEDGED,
                closure_requested=True,
            )
        )
        self.stats.transactions_started += 1
        self._last_heard_us = now_us
        return True

    def _drain(self) -> None:
        # Always empty the handler's queue: cfdp-py refuses to run with PDUs left in it.
        while self._handler.packets_ready:
            holder = self._handler.get_next_packet()
            assert holder is not None and holder.pdu is not None
            self._out.append(holder.pdu.pack())

    def _settle(self, now_us: int) -> None:
        """After the handler has run: account for a transaction that ended."""
        for params in self._user.finished:
            fp = params.finished_params
            ok = (
                fp.condition_code == ConditionCode.NO_ERROR
                and fp.delivery_code == DeliveryCode.DATA_COMPLETE
                and fp.file_status == FileStatus.FILE_RETAINED
            )
            self._done[params.transaction_id.seq_num.value] = ok
            if self._current is not None and ok:
                self.confirmed.append(self._current[0])
                self.stats.transactions_completed += 1
                self._current = None
        self._user.finished.clear()
        if self._handler.state == CfdpState.IDLE and self._current is not None:
            # Ended without confirmation (cancelled, abandoned, inactive): send it again.
            self.stats.events["retry"] += 1
            self._pending.appendleft(self._current)
            self._current = None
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
        pending = ([list(self._current)] if self._current else []) + [list(p) for p in self._pending]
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


class FileDestination:
    """The file receiver of one CFDP entity (class 2), writing into ``folder``."""

    def __init__(self, local_id: int, remote_id: int, folder: Path, limits: CfdpLimits | None = None):
        self.limits = limits or CfdpLimits()
        self.local_id, self.remote_id = local_id, remote_id
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.stats = TransferStats()
        self.received: list[ReceivedFile] = []
        self._user = _User(RestrictedFilestore(self.folder))
        self._handler = DestHandler(
            cfg=LocalEntityConfig(ByteFieldU16(local_id), IndicationConfig(), _Faults(self.stats.events)),
            user=self._user,
            remote_cfg_table=RemoteEntityConfigTable([_remote(remote_id, self.limits)]),
            check_timer_provider=_SimCheckTimers(self.limits.check_interval_s),
        )
        self._closed_tids: set[tuple[int, int]] = set()  # finished or superseded transactions
        self._current_tid: tuple[int, int] | None = None
        self._dest_name: dict[tuple[int, int], str] = {}
        self._eof: dict[tuple[int, int], Any] = {}  # last EOF PDU per transaction
        self._last_heard_us = 0
        self._out: list[bytes] = []

    def receive(self, pdu: bytes, now_us: int) -> None:
        """Take one PDU from the sender (Metadata, file data, EOF, ACK of Finished, Prompt)."""
        self.stats.pdus_received += 1
        packet = _parse(pdu, self.stats.rejected)
        if packet is None:
            return
        tid = _tid(packet)
        with _sim_time(now_us):
            if tid in self._closed_tids and tid != self._current_tid:
                # A late PDU of a transaction finished or superseded: starting it again
                # would make a second, bogus transaction.
                self.stats.rejected["closed_transaction"] += 1
                return
            if isinstance(packet, MetadataPdu):
                try:
                    _check_name(packet.dest_file_name or "")
                except ValueError:
                    self.stats.rejected["bad_file_name"] += 1
                    return
                self._dest_name[tid] = packet.dest_file_name or ""
            if self._handler.state != CfdpState.IDLE and self._current_tid is not None and tid != self._current_tid:
                if tid[0] == self._current_tid[0] and _newer(tid[1], self._current_tid[1]):
                    # The source restarted and sends its unconfirmed file by a new transaction.
                    self.stats.events["superseded"] += 1
                    self._closed_tids.add(self._current_tid)
                    self._handler.reset()
                else:
                    self.stats.rejected["other_transaction"] += 1
                    return
            try:
                self._handler.state_machine(packet)
            except tuple(_REFUSALS) as exc:
                self.stats.rejected[_refusal(exc)] += 1
                return
            except Exception:  # parsed, but unusable here (cfdp-py raises ValueError etc.)
                self.stats.rejected["refused"] += 1
                self._run(now_us)
                return
            if self._handler.state != CfdpState.IDLE and self._current_tid != tid:
                self._current_tid = tid
                self.stats.transactions_started += 1
            self._last_heard_us = now_us
            n_out = len(self._out)
            self._run(now_us)
            if isinstance(packet, EofPdu):
                self._eof[tid] = packet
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
                and tid in self._eof
                and self._current_tid == tid
                and self._handler.step == _DestStep.RECEIVING_FILE_DATA
            ):
                # cfdp-py 0.7: a Metadata PDU arriving after the EOF (the first Metadata was
                # lost) puts the receiver back to receiving data with the EOF forgotten, and
                # nothing would ever ask for the missing data. Give it the EOF again.
                self.stats.events["eof_replayed"] += 1
                self._handler.state_machine(self._eof[tid])
                self._run(now_us)

    def poll(self, now_us: int) -> list[bytes]:
        """Run the receiver's timers at ``now_us``; the PDUs to send (ACK, NAK, Finished)."""
        with _sim_time(now_us):
            if (
                self._handler.state != CfdpState.IDLE
                and now_us - self._last_heard_us > self.limits.inactivity_s * 1e6
            ):
                self.stats.events["inactivity"] += 1
                self._handler.reset()
                self._current_tid = None
            self._run(now_us)
        out, self._out = self._out, []
        self.stats.pdus_sent += len(out)
        return out

    def _run(self, now_us: int) -> None:
        while True:
            while self._handler.packets_ready:
                holder = self._handler.get_next_packet()
                assert holder is not None and holder.pdu is not None
                self._out.append(holder.pdu.pack())
            if self._handler.state == CfdpState.IDLE:
                break
            before = (self._handler.step, self._handler.num_packets_ready)
            self._handler.state_machine()
            if not self._handler.packets_ready and self._handler.step == before[0]:
                break
        for params in self._user.finished:
            tid = (params.transaction_id.source_id.value, params.transaction_id.seq_num.value)
            self._closed_tids.add(tid)
            self._eof.pop(tid, None)
            fp = params.finished_params
            if fp.condition_code == ConditionCode.NO_ERROR and fp.delivery_code == DeliveryCode.DATA_COMPLETE:
                path = self.folder / self._dest_name.pop(tid, "")
                self.received.append(ReceivedFile(path, tid[0], tid[1], path.stat().st_size, now_us))
                self.stats.transactions_completed += 1
            else:
                self.stats.events[f"ended_{fp.condition_code.name.lower()}"] += 1
        self._user.finished.clear()
        if self._handler.state == CfdpState.IDLE:
            self._current_tid = None


def _is_eof_ack(pdu: bytes) -> bool:
    packet = PduFactory.from_raw(pdu)
    return isinstance(packet, AckPdu) and packet.directive_code_of_acked_pdu == DirectiveType.EOF_PDU


def _newer(seq: int, than: int) -> bool:
    """16-bit serial-number comparison (RFC 1982): ``seq`` is after ``than``."""
    return 0 < (seq - than) % 0x10000 < 0x8000
