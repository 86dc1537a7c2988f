"""The ground's side of the on-board records: CFDP file reception, the record count, the report.

Public surface
--------------
:class:`RecordReceiver`
    ``handle(msg, now_us)`` takes a downlink ``SAILPLANE_CFDP_PDU`` or
    ``SAILPLANE_RECORD_STATUS``; ``poll(now_us)`` returns the ``SAILPLANE_CFDP_PDU``
    messages to send up (ACK, NAK, Finished); ``summary()`` (:class:`RecordSummary`) is what
    the run report states; ``records()`` reads every record received, in number order.
:data:`VEHICLE_ENTITY`, :data:`GROUND_ENTITY`
    The CFDP entity ids (the MAVLink system ids of the vehicle and of the station).

Semantics
---------
The vehicle numbers every record from 0 and puts consecutive numbers into segment files
(``flight_sw/record_store.py``); it reports in ``SAILPLANE_RECORD_STATUS`` how many it has
numbered (``next_record``), how many are in closed segments (``closed_records``: exactly
the numbers below it, since segments close in order) and how many it lost on board (the
store full). Segments come down as files by CCSDS File Delivery (class 2) into
``folder/<vehicle system id>/``; each received file's records are read and their numbers
kept (a number received twice, e.g. a segment sent again after a restart, counts once).
``summary()`` then says, from the numbers: generated on board, closed, received, lost on
board, still open on board (in the segment being written: not yet due), and ``missing``:
closed, not lost on board, and not received — what the link still owes. ``complete`` is
true only when the vehicle has reported, nothing closed is missing and nothing was lost on
board (``MAV_CMD_SAILPLANE_RECORD_CLOSE`` closes the open segment: after it and its
delivery, every record generated before it is on the ground).

The segment format is :mod:`protocols.records` (gcs never imports flight_sw).
"""

from __future__ import annotations

import bisect
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from protocols.file_delivery import CfdpLimits, FileDestination, pdu_frame_fields, pdu_from_message
from protocols.mavlink import dialect
from protocols.records import read_segment

__all__ = ["GROUND_ENTITY", "VEHICLE_ENTITY", "RecordReceiver", "RecordSummary", "read_segment"]

VEHICLE_ENTITY = 1
GROUND_ENTITY = 255
@dataclass
class RecordSummary:
    """The record count of a run, as the report states it (None: the vehicle never reported)."""

    generated: int | None  # records the vehicle numbered (its latest SAILPLANE_RECORD_STATUS)
    closed: int | None  # of them, in closed segments (offered to file delivery)
    confirmed_on_board: int | None  # segments' records the vehicle knows the ground has
    lost_on_board: int | None  # dropped or refused by the full store (never sent)
    open_on_board: int | None  # generated, not yet closed into a segment (not yet due)
    received: int  # distinct record numbers in the files received
    missing: int | None  # closed, not lost on board, not received
    complete: bool
    files: int
    duplicate_records: int
    bad_files: int  # files whose content is not whole records (counted, kept)
    pdus_received: int
    pdus_sent: int
    rejected: dict[str, int] = field(default_factory=dict)
    transfer_events: dict[str, int] = field(default_factory=dict)  # the receiver's (superseded, inactivity, ...)
    status_time_s: float | None = None  # sim time of the latest SAILPLANE_RECORD_STATUS

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class RecordReceiver:
    """The ground's CFDP receiver of one vehicle's record segments, writing into ``folder``."""

    def __init__(self, folder: Path, limits: CfdpLimits | None = None, *, vehicle_entity: int = VEHICLE_ENTITY,
                 ground_entity: int = GROUND_ENTITY, target_system: int = 1, target_component: int = 1) -> None:
        self._d = dialect()
        self.folder = Path(folder)
        self.dest = FileDestination(ground_entity, vehicle_entity, self.folder, limits)
        self._target = (target_system, target_component)
        self._numbers: set[int] = set()
        self._sorted: list[int] = []  # the same numbers, ascending (bisect: how many below a bound)
        self._files_read = 0
        self.duplicate_records = 0
        self.bad_files = 0
        self.bad_pdus = 0
        self._status: Any = None
        self._status_us: int | None = None
        self._cached: tuple[tuple[Any, ...], RecordSummary] | None = None

    def handle(self, msg: Any, now_us: int) -> None:
        """A downlink frame: SAILPLANE_CFDP_PDU into the receiver, SAILPLANE_RECORD_STATUS kept."""
        name = msg.get_type()
        if name == "SAILPLANE_RECORD_STATUS":
            if self._status is None or msg.next_record >= self._status.next_record:
                self._status, self._status_us = msg, now_us
            return
        if name != "SAILPLANE_CFDP_PDU":
            return
        pdu = pdu_from_message(msg)
        if pdu is None:
            self.bad_pdus += 1
            return
        self.dest.receive(pdu, now_us)
        self._read_new_files()

    def poll(self, now_us: int) -> list[Any]:
        """The receiver's timers at ``now_us``: the messages to send up."""
        out = []
        for pdu in self.dest.poll(now_us):
            f = pdu_frame_fields(pdu)
            out.append(self._d.MAVLink_sailplane_cfdp_pdu_message(self._target[0], self._target[1], f["length"],
                                                                 f["data"]))
        self._read_new_files()
        return out

    def records(self) -> list[tuple[int, int, bytes]]:
        """Every record received (number, sim µs, frame), in number order, each once."""
        seen: dict[int, tuple[int, int, bytes]] = {}
        for rf in self.dest.received:
            try:
                recs, _ = read_segment(rf.path.read_bytes())
            except OSError:
                continue
            for r in recs:
                seen.setdefault(r[0], r)
        return [seen[n] for n in sorted(seen)]

    def summary(self) -> RecordSummary:
        self._read_new_files()
        key = (id(self._status), len(self._numbers), self.dest.stats.pdus_received, self.dest.stats.pdus_sent,
               self.bad_pdus, self.bad_files)
        if self._cached is not None and self._cached[0] == key:
            return self._cached[1]
        summary = self._summary()
        self._cached = (key, summary)
        return summary

    def _summary(self) -> RecordSummary:
        st = self._status
        received = len(self._numbers)
        if st is None:
            generated = closed = confirmed = lost = missing = open_ = None
            complete = False
        else:
            generated, closed = int(st.next_record), int(st.closed_records)
            confirmed, lost = int(st.confirmed_records), int(st.dropped_records)
            got_closed = bisect.bisect_left(self._sorted, closed)
            missing = max(0, closed - lost - got_closed)
            open_ = max(0, generated - closed)
            complete = missing == 0 and lost == 0 and got_closed == closed
        rejected = dict(self.dest.stats.rejected)
        if self.bad_pdus:
            rejected["bad_frame"] = self.bad_pdus
        return RecordSummary(
            generated=generated, closed=closed, confirmed_on_board=confirmed, lost_on_board=lost,
            open_on_board=open_, received=received, missing=missing, complete=complete, files=len(self.dest.received),
            duplicate_records=self.duplicate_records, bad_files=self.bad_files,
            pdus_received=self.dest.stats.pdus_received, pdus_sent=self.dest.stats.pdus_sent, rejected=rejected,
            transfer_events=dict(self.dest.stats.events),
            status_time_s=None if self._status_us is None else self._status_us * 1e-6)

    def _read_new_files(self) -> None:
        for rf in self.dest.received[self._files_read:]:
            self._files_read += 1
            try:
                recs, torn = read_segment(rf.path.read_bytes())
            except OSError:
                self.bad_files += 1
                continue
            if torn:
                self.bad_files += 1
            for number, _t, _frame in recs:
                if number in self._numbers:
                    self.duplicate_records += 1
                else:
                    self._numbers.add(number)
                    if not self._sorted or number > self._sorted[-1]:
                        self._sorted.append(number)
                    else:
                        bisect.insort(self._sorted, number)
