"""The radio's record service: every telemetry record and event kept on board and sent down as files.

Public surface
--------------
``PARAMS``
    ``REC_PERIOD_S`` (one telemetry record every this much sim time), ``REC_FD_BPS`` (the
    downlink rate file delivery may use), ``REC_FD_RTT_S`` (the link's round trip, for the
    CFDP timers; the launcher derives it from the scenario's light time), plus
    :mod:`flight_sw.record_store`'s ``REC_SEG_*`` / ``REC_CAP_B``.
``EVENTS``
    ``REC_SEGMENT`` (a segment closed), ``REC_DELIVERED`` (the ground confirmed one),
    ``REC_FULL`` (the store dropped or refused records).
:class:`RecordService`
    A radio service (:mod:`flight_sw.radio`, "Adding a service"), plugged in by
    ``RadioLink.attach_records(folder)`` when the flight-software process has a state folder:
    ``record(msg, t_us)`` stores one frame (the other services call ``port.record``);
    ``SAILPLANE_CFDP_PDU`` from the ground is its handler; ``poll(now_us)`` records telemetry
    when due, closes segments, sends file PDUs and ``SAILPLANE_RECORD_STATUS``;
    ``MAV_CMD_SAILPLANE_RECORD_CLOSE`` is its local command (``close_now``); ``shutdown()``.

What is a record
----------------
Every ``REC_PERIOD_S`` of sim time the radio's HIGH_LATENCY2, SYS_STATUS and SOARING_STATUS
as they would go down (one record each); every flight-software event (its SAILPLANE_EVENT,
when first sent, not its repetitions) and every command status change (SAILPLANE_COMMAND_STATUS,
not its repetitions). Each is packed as a MAVLink 2 frame of the vehicle's ids by a MAVLink
object of its own (its own frame sequence, unsigned: the file is checked by CFDP's
checksum), numbered by the :class:`flight_sw.record_store.RecordStore`, and written at once.
Live telemetry is independent: it goes down when the link carries it, and what it misses
is in the records.

How records come down
---------------------
A closed segment is offered to a :class:`protocols.file_delivery.FileSource` (CFDP class 2,
acknowledged, deferred NAK; entity id = the vehicle's system id, the ground's = 255) as
``<vehicle system id>/rec-<first record>.seg``; its state file lives beside the segments,
so a restarted flight software sends every unconfirmed segment again. Up to ``REC_FD_TXN``
segments are in flight at once (one CFDP transaction each; by default as many as close while
one waits out the contact plan's longest gap and two round trips), so that on a link whose
round trip is longer than a contact (relay) each contact carries every segment closed since
the last, not one. PDUs go down only in
contact (a ground HEARTBEAT within ``RAD_LOSS_S``: the link watch), as
``SAILPLANE_CFDP_PDU`` at no more than ``REC_FD_BPS`` (a token bucket of one second;
0: what the telemetry plan leaves unused of its usable rate, ``port.plan_spare_bps()``, plus
half its margin, ``RAD_DL_BPS * RAD_DL_MARGIN / 2``; unlimited without a budget). When the ground's Finished PDU confirms a segment, it is deleted. The CFDP timers
come from ``REC_FD_RTT_S`` and the contact plan's longest gap ``MODE_LINK_GAP_S``
(:meth:`protocols.file_delivery.CfdpLimits.for_link`), so one transaction outlives a gap
between passes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from flight_sw.events import EventDef, Severity
from flight_sw.params import Param
from flight_sw.radio.interface import LocalCommand, RadioPort, Service
from flight_sw.record_store import RecordStore, read_segment
from protocols.file_delivery import MAX_PDU_LEN, CfdpLimits, FileSource, pdu_frame_fields, pdu_from_message
from protocols.mavlink import dialect, new_mav

__all__ = ["EVENTS", "GROUND_ENTITY", "PARAMS", "REC_DELIVERED", "REC_FULL", "REC_SEGMENT", "RECORDED_STREAMS",
           "RecordService"]

_d = dialect()

PARAMS = (
    Param("REC_PERIOD_S", 30.0, "s", 0.1, 3600.0,
          "One telemetry record (HIGH_LATENCY2, SYS_STATUS, SOARING_STATUS) is stored on board every this long."),
    Param("REC_FD_BPS", 0.0, "bit/s", 0.0, 1e9,
          "Downlink rate file delivery of the records may use (0: what the telemetry plan leaves unused "
          "of its usable rate plus half its margin, RAD_DL_BPS * RAD_DL_MARGIN / 2; unlimited without a "
          "budget)."),
    Param("REC_FD_RTT_S", 10.0, "s", 0.0, 10000.0,
          "Round trip of the link (2 x light time + store-and-forward) for the file-delivery timers; "
          "derived by the launcher from the scenario."),
    Param("REC_FD_TXN", 0, "", 0, 255,
          "Record segments in flight at once (CFDP transactions). 0: what one contact-plan gap and two "
          "round trips close, (MODE_LINK_GAP_S + 2 REC_FD_RTT_S) / REC_SEG_S + 4.", integer=True),
)

REC_SEGMENT = EventDef(0x0801, "REC_SEGMENT", Severity.INFO, "records {first}..{last} closed into a segment",
                       "A record segment closed and was offered to file delivery: its first and last record.")
REC_DELIVERED = EventDef(0x0802, "REC_DELIVERED", Severity.INFO, "segment from record {first} on the ground: "
                         "{records} records", "The ground confirmed a segment whole (CFDP Finished); it is deleted "
                         "on board: its first record, its record count.")
REC_FULL = EventDef(0x0803, "REC_FULL", Severity.WARNING,
                    "record store full: {dropped} records dropped, {refused} refused",
                    "The store reached REC_CAP_B: records of the oldest segments dropped, or new ones refused "
                    "(cumulative counts).")
EVENTS = (REC_SEGMENT, REC_DELIVERED, REC_FULL)

#: the periodic messages one telemetry record holds
RECORDED_STREAMS = (_d.MAVLINK_MSG_ID_HIGH_LATENCY2, _d.MAVLINK_MSG_ID_SYS_STATUS, _d.MAVLINK_MSG_ID_SOARING_STATUS)
#: the ground's CFDP entity id (its MAVLink system id)
GROUND_ENTITY = 255
_PDU_FRAME_OVERHEAD_B = 12 + 3  # MAVLink 2 header + CRC + the PDU frame's fixed fields


class RecordService(Service):
    """The records of one vehicle in ``folder``: the store, its file delivery, its status."""

    def __init__(self, port: RadioPort, folder: Path, in_contact: Callable[[], bool] = lambda: True) -> None:
        self._port = port
        self._in_contact = in_contact
        self.params = port.params
        self.folder = Path(folder)
        self.system_id = system_id = port.system_id
        self._build, self._send, self._report = port.build, port.send, port.report
        self._mav = new_mav(system_id, port.component_id)
        self.handlers = {"SAILPLANE_CFDP_PDU": lambda msg: self.handle_pdu(msg, port.now_us)}
        self.local_commands = {_d.MAV_CMD_SAILPLANE_RECORD_CLOSE: LocalCommand(lambda p: self.close_now(port.now_us))}
        self.source = FileSource(system_id, GROUND_ENTITY, self.folder / "cfdp_source.json", self._limits())
        self.store = RecordStore(self.folder / "segments", self.params, busy=self._in_transfer)
        self._offered = set(self.source.pending) | set(self.source.confirmed)
        for seg in self.store.closed_segments():  # closed before a restart, never offered
            self._offer(seg)
        self._next_record_us: int | None = None
        self._tokens_b = 0.0
        self._last_us: int | None = None
        self._full_told = (self.store.stats.dropped_records, self.store.stats.refused_records)
        self.pdus_sent = 0
        self.pdus_received = 0
        self.pdus_bad = 0
        self.paused_polls = 0  # polls without file PDUs: out of contact

    # -- recording ---------------------------------------------------------------------------

    def record(self, msg: Any, t_us: int) -> int | None:
        """Store one message as a record (its number, None if the store refused it)."""
        frame = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        number = self.store.append(bytes(frame), t_us)
        self._tell_full()
        return number

    def close_now(self, now_us: int) -> tuple[int, str]:
        """MAV_CMD_SAILPLANE_RECORD_CLOSE: close the open segment and offer it (MAV_RESULT, text)."""
        self._close(now_us, self.store.close(now_us))
        return _d.MAV_RESULT_ACCEPTED, ""

    # -- the ground's PDUs -----------------------------------------------------------------

    def handle_pdu(self, msg: Any, now_us: int) -> None:
        """A SAILPLANE_CFDP_PDU from the ground (ACK, NAK, Finished)."""
        self.pdus_received += 1
        pdu = pdu_from_message(msg)
        if pdu is None:
            self.pdus_bad += 1
            return
        self.source.receive(pdu, now_us)
        self._settle_confirmed()

    # -- the step ---------------------------------------------------------------------------

    def poll(self, now_us: int) -> None:
        period_us = int(float(self.params["REC_PERIOD_S"]) * 1e6)
        if self._next_record_us is None or now_us >= self._next_record_us or self._next_record_us - now_us > period_us:
            for msg_id in RECORDED_STREAMS:
                msg = self._build(msg_id)
                if msg is not None:
                    self.record(msg, now_us)
            self._send_status(now_us)
            self._next_record_us = now_us - now_us % period_us + period_us
        self._close(now_us, self.store.maybe_close(now_us))
        self._send_pdus(now_us)
        self._settle_confirmed()

    def shutdown(self) -> None:
        self.store.shutdown()

    # -- internals ---------------------------------------------------------------------------

    def _limits(self) -> CfdpLimits:
        rtt = float(self.params["REC_FD_RTT_S"])
        gap = float(self.params["MODE_LINK_GAP_S"]) if "MODE_LINK_GAP_S" in self.params else 0.0
        return CfdpLimits.for_link(rtt, gap, max_transactions=self._in_flight(rtt, gap))

    def _in_flight(self, rtt_s: float, gap_s: float) -> int:
        """REC_FD_TXN, or (0) the segments closed while one waits out a gap and two round trips:
        a contact then carries every segment closed since the last (plus a few being resent)."""
        n = int(self.params["REC_FD_TXN"])
        if n > 0:
            return n
        seg_s = float(self.params["REC_SEG_S"]) if "REC_SEG_S" in self.params else 600.0
        return min(255, math.ceil((gap_s + 2.0 * rtt_s) / max(seg_s, 1.0)) + 4)

    def _rate_bps(self) -> float:
        rate = float(self.params["REC_FD_BPS"])
        if rate > 0:
            return rate
        budget = float(self.params["RAD_DL_BPS"]) if "RAD_DL_BPS" in self.params else 0.0
        margin = float(self.params["RAD_DL_MARGIN"]) if "RAD_DL_MARGIN" in self.params else 0.25
        if budget <= 0:
            return math.inf
        return self._port.plan_spare_bps() + budget * margin / 2

    def _send_pdus(self, now_us: int) -> None:
        if not self._in_contact():
            # out of contact nothing is sent: PDUs would wait in the radio's queue behind the
            # live telemetry, and the timers' repeats (EOF) pile up there; the protocol's timers
            # resume with the link (the first expired one fires once)
            self._last_us = now_us
            self.paused_polls += 1
            return
        rate = self._rate_bps()
        frame_b = MAX_PDU_LEN + _PDU_FRAME_OVERHEAD_B
        if math.isinf(rate):
            budget = 64  # per step: unlimited, but a step is not one unbounded burst
        else:
            dt_s = 0.0 if self._last_us is None else max(0.0, (now_us - self._last_us) * 1e-6)
            self._tokens_b = min(self._tokens_b + rate / 8 * dt_s, max(rate / 8, frame_b))
            budget = int(self._tokens_b // frame_b)
        self._last_us = now_us
        if budget <= 0:
            return
        for pdu in self.source.poll(now_us, budget):
            fields = pdu_frame_fields(pdu)
            self._send(_d.MAVLink_sailplane_cfdp_pdu_message(0, 0, fields["length"], fields["data"]))
            self.pdus_sent += 1
            if not math.isinf(rate):
                self._tokens_b -= len(pdu) + _PDU_FRAME_OVERHEAD_B

    def _close(self, now_us: int, closed: Path | None) -> None:
        if closed is None:
            return
        records, _ = read_segment(closed.read_bytes())
        first, last = (records[0][0], records[-1][0]) if records else (-1, -1)
        self._report(REC_SEGMENT, first=first, last=last)
        self._offer(closed)

    def _offer(self, path: Path) -> None:
        if str(path) in self._offered:
            return
        self.source.offer(path, f"{self.system_id}/{path.name}")
        self._offered.add(str(path))

    def _in_transfer(self, path: Path) -> bool:
        return str(path) in self.source.active

    def _settle_confirmed(self) -> None:
        while self.source.confirmed:
            path = Path(self.source.confirmed.pop(0))
            before = self.store.stats.confirmed_records
            self.store.confirm(path)
            self._report(REC_DELIVERED, first=_first_record(path), records=self.store.stats.confirmed_records - before)

    def _tell_full(self) -> None:
        now = (self.store.stats.dropped_records, self.store.stats.refused_records)
        if now != self._full_told:
            self._full_told = now
            self._report(REC_FULL, dropped=now[0], refused=now[1])

    def _send_status(self, now_us: int) -> None:
        s = self.store.stats
        self._send(_d.MAVLink_sailplane_record_status_message(
            max(0, now_us), s.next_record & 0xFFFFFFFF, s.closed_records & 0xFFFFFFFF,
            s.confirmed_records & 0xFFFFFFFF, (s.dropped_records + s.refused_records) & 0xFFFFFFFF,
            min(self.store.bytes_used, 0xFFFFFFFF), min(len(self.store.closed_segments()), 0xFFFF)))


def _first_record(path: Path) -> int:
    """The first record number a segment's name carries (rec-<first>.seg), -1 if none."""
    try:
        return int(path.stem.removeprefix("rec-"))
    except ValueError:
        return -1
