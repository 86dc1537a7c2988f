"""The on-board record store: every telemetry record and event, numbered, kept until the ground has it.

Public surface
--------------
``PARAMS``
    ``REC_SEG_S`` / ``REC_SEG_N`` (a segment closes after this much sim time or this many
    records) and ``REC_CAP_B`` (the store's capacity in bytes). What is recorded, and how it
    goes down, is :mod:`flight_sw.radio.records`'s.
:class:`RecordStore`
    ``append(frame, t_us)`` numbers one record and writes it; ``close(t_us)`` closes the
    open segment; ``closed_segments()`` lists the segments waiting for the ground;
    ``confirm(path)`` deletes one the ground has confirmed; ``maybe_close(t_us)`` applies
    the segment limits; ``stats`` (:class:`StoreStats`).
:func:`read_segment`, ``RECORD_HEADER``
    The segment format (:mod:`protocols.records`, shared with the ground).

Records and segments
--------------------
A record is one MAVLink 2 frame as the vehicle packed it, with a record number (from 0,
one per record, never reused, across restarts) and the sim time it was made. Records go
into segment files in ``folder``: ``rec-<first record number, 10 digits>.open`` while
written, renamed to ``.seg`` when closed, in the format of :mod:`protocols.records`.
Every record is written by one ``os.write`` on an append-only descriptor, so a killed
process loses nothing it appended (the kernel has it); after a crash the open segment is
read again on start: a torn last record (the write cut short) is cut off and counted
(``torn``), and numbering goes on after the last whole record.

Capacity
--------
The bytes of all segment files (open and closed, not yet confirmed) never exceed
``REC_CAP_B``. When a record does not fit, the oldest closed segment that is not in
transfer is deleted and its records are counted ``dropped`` (the policy of a flight
recorder: the newest data is the most valuable; the ground sees the gap in record numbers
and the count); when no closed segment can go, the new record is refused and counted
``refused``. Both are reported by the caller (the ``REC_FULL`` event).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

from flight_sw.params import Param
from protocols.records import RECORD_HEADER, read_segment

__all__ = ["PARAMS", "RECORD_HEADER", "RecordStore", "StoreStats", "read_segment"]

PARAMS = (
    Param("REC_SEG_S", 600.0, "s", 1.0, 86400.0,
          "An on-board record segment closes (and is offered to file delivery) this long after its first record."),
    Param("REC_SEG_N", 4096, "", 1, 1_000_000,
          "An on-board record segment closes when it holds this many records.", integer=True),
    Param("REC_CAP_B", 64 * 1024 * 1024, "B", 65536, 4 * 1024 ** 3,
          "Capacity of the on-board record store; when full the oldest closed segment not in transfer "
          "is deleted (its records counted dropped).", integer=True),
)

_OPEN, _CLOSED = ".open", ".seg"
_STATE = "store.json"


@dataclass
class StoreStats:
    """Counters of the store (persisted across restarts in ``store.json``)."""

    next_record: int = 0  # records numbered so far (the next record's number)
    closed_records: int = 0  # records in segments closed so far (delivered or not)
    confirmed_records: int = 0  # records in segments the ground confirmed (then deleted)
    dropped_records: int = 0  # records deleted unconfirmed to make room
    refused_records: int = 0  # records not stored: no room and nothing to delete
    torn: int = 0  # torn last records cut off after a crash
    segments_closed: int = 0
    segments_confirmed: int = 0
    segments_dropped: int = 0


class RecordStore:
    """The segment files of one vehicle's records in ``folder`` (created if missing).

    ``params`` is any mapping of the ``PARAMS`` names (the flight software's ParamStore);
    ``busy(path)`` tells whether a closed segment is in transfer (not to be dropped).
    """

    def __init__(self, folder: Path, params: object, busy: Callable[[Path], bool] = lambda p: False) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.params = params
        self.busy = busy
        self.stats = self._load_stats()
        self._fd: int | None = None
        self._open_path: Path | None = None
        self._open_first_us = 0
        self._open_records = 0
        self._bytes = 0
        self._recover()

    # -- writing -------------------------------------------------------------------------

    def append(self, frame: bytes, t_us: int) -> int | None:
        """Number and store one record; its number, or None if refused (no room)."""
        record = RECORD_HEADER.pack(self.stats.next_record & 0xFFFFFFFF, max(0, int(t_us)), len(frame)) + frame
        cap = int(self.params["REC_CAP_B"])  # type: ignore[index]
        while self._bytes + len(record) > cap:
            if not self._drop_oldest():
                self.stats.refused_records += 1
                self._save_stats()
                return None
        if self._fd is None:
            self._open(t_us)
        assert self._fd is not None
        os.write(self._fd, record)
        self._bytes += len(record)
        self._open_records += 1
        number = self.stats.next_record
        self.stats.next_record += 1
        return number

    def maybe_close(self, t_us: int) -> Path | None:
        """Close the open segment if it reached ``REC_SEG_N`` records or ``REC_SEG_S`` of age."""
        if self._fd is None:
            return None
        if (self._open_records >= int(self.params["REC_SEG_N"])  # type: ignore[index]
                or t_us - self._open_first_us >= float(self.params["REC_SEG_S"]) * 1e6):  # type: ignore[index]
            return self.close(t_us)
        return None

    def close(self, t_us: int) -> Path | None:
        """Close the open segment now (None if there is none); the closed file's path."""
        if self._fd is None or self._open_path is None:
            return None
        os.close(self._fd)
        closed = self._open_path.with_suffix(_CLOSED)
        os.replace(self._open_path, closed)
        self.stats.closed_records += self._open_records
        self.stats.segments_closed += 1
        self._fd, self._open_path, self._open_records = None, None, 0
        self._save_stats()
        return closed

    # -- the ground's side ----------------------------------------------------------------

    def closed_segments(self) -> list[Path]:
        """Closed segments not yet confirmed, oldest first."""
        return sorted(self.folder.glob("rec-*" + _CLOSED))

    def confirm(self, path: Path) -> None:
        """The ground has ``path`` whole: delete it (idempotent)."""
        path = Path(path)
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            return
        records, _ = read_segment(path.read_bytes())
        path.unlink()
        self._bytes -= size
        self.stats.confirmed_records += len(records)
        self.stats.segments_confirmed += 1
        self._save_stats()

    @property
    def bytes_used(self) -> int:
        return self._bytes

    @property
    def open_records(self) -> int:
        return self._open_records

    def shutdown(self) -> None:
        """Close the descriptor (the open segment stays open on disk, resumed at the next start)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        self._save_stats()

    # -- internals ---------------------------------------------------------------------------

    def _open(self, t_us: int) -> None:
        self._open_path = self.folder / f"rec-{self.stats.next_record:010d}{_OPEN}"
        self._fd = os.open(self._open_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._open_first_us = int(t_us)
        self._open_records = 0

    def _drop_oldest(self) -> bool:
        for path in self.closed_segments():
            if self.busy(path):
                continue
            size = path.stat().st_size
            records, _ = read_segment(path.read_bytes())
            path.unlink()
            self._bytes -= size
            self.stats.dropped_records += len(records)
            self.stats.segments_dropped += 1
            self._save_stats()
            return True
        return False

    def _recover(self) -> None:
        """After a start: count the bytes held, resume the open segment, cut a torn record."""
        self._bytes = sum(p.stat().st_size for p in self.closed_segments())
        opened = sorted(self.folder.glob("rec-*" + _OPEN))
        for stale in opened[:-1]:  # only ever one is open; older ones would be a defect: close them
            closed = stale.with_suffix(_CLOSED)
            os.replace(stale, closed)
            self._bytes += closed.stat().st_size
            self.stats.closed_records += len(read_segment(closed.read_bytes())[0])
            self.stats.segments_closed += 1
        if not opened:
            return
        path = opened[-1]
        data = path.read_bytes()
        records, torn = read_segment(data)
        if torn:
            with open(path, "r+b") as f:
                f.truncate(len(data) - torn)
            self.stats.torn += 1
        if records:
            # the numbers written are the truth: store.json may be older than the last records
            self.stats.next_record = max(self.stats.next_record, records[-1][0] + 1)
        self._open_path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_APPEND)
        self._open_records = len(records)
        self._open_first_us = records[0][1] if records else 0
        self._bytes += len(data) - torn
        self._save_stats()

    def _load_stats(self) -> StoreStats:
        try:
            data = json.loads((self.folder / _STATE).read_text())
        except FileNotFoundError:
            return StoreStats()
        known = set(StoreStats.__dataclass_fields__)
        return StoreStats(**{k: int(v) for k, v in data.items() if k in known})

    def _save_stats(self) -> None:
        tmp = self.folder / (_STATE + ".tmp")
        tmp.write_text(json.dumps(asdict(self.stats)))
        os.replace(tmp, self.folder / _STATE)

    def __iter__(self) -> Iterator[Path]:
        return iter(self.closed_segments())
