"""MAVLink frame layout, written once: packing, lengths, splitting, signatures, sequence gaps.

Every process that handles raw MAVLink bytes uses this module instead of its own copy of
the header layout: the plant's HIL frames (:mod:`sitl.hil`), the flight software's
actuator answers (:class:`flight_sw.app.ActuatorEncoder`), the bridge's tlog splitting
(:mod:`gcs.bridge`), the signature check (:mod:`protocols.signing`) and the resynchronising
parser (:class:`protocols.mavlink.FrameParser`).

- :class:`Framer` packs unsigned MAVLink 2 frames of one message type from a ``struct``
  payload, byte for byte what pymavlink's ``msg.pack(mav)`` gives, at a fraction of the
  cost (the lockstep loop packs thousands per second); it advances ``mav.seq``.
- :func:`pack` packs a pymavlink message object and advances ``mav.seq`` (``msg.pack(mav)``
  alone does not; only ``mav.send`` did), for signing links and low-rate frames.
- :func:`frame_length`, :func:`is_signed`, :func:`split_frames`: the frame layout.
- :class:`SequenceTracker` counts gaps in a peer's sequence numbers (frames lost on the
  line), per source (system, component).

Frame layout (MAVLink 2): ``STX=0xFD, len, incompat_flags, compat_flags, seq, sysid,
compid, msgid (3 bytes LE), payload[len], crc (2 bytes LE)`` and, when ``incompat_flags``
has bit 0x01, a 13-byte signature. MAVLink 1: ``STX=0xFE, len, seq, sysid, compid, msgid,
payload[len], crc``.
"""

from __future__ import annotations

import struct
from typing import Any

__all__ = [
    "IFLAG_SIGNED",
    "SIGNATURE_LEN",
    "STX_V1",
    "STX_V2",
    "V1_OVERHEAD",
    "V2_OVERHEAD",
    "Framer",
    "SequenceTracker",
    "frame_length",
    "is_signed",
    "pack",
    "split_frames",
]

STX_V1 = 0xFE
STX_V2 = 0xFD
V1_OVERHEAD = 8  # 6 header + 2 CRC
V2_OVERHEAD = 12  # 10 header + 2 CRC
V2_HEADER_LEN = 10
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def frame_length(buf: bytes | bytearray | memoryview, i: int = 0) -> int:
    """Total length of the frame starting at ``buf[i]``, read from its header.

    Returns 0 if the header is not complete yet (fewer than 3 bytes of a MAVLink 2 header
    or 2 of a MAVLink 1 one) and -1 if ``buf[i]`` is not a start-of-frame byte.
    """
    n = len(buf) - i
    if n < 1:
        return 0
    stx = buf[i]
    if stx == STX_V2:
        if n < 3:
            return 0
        return buf[i + 1] + (V2_OVERHEAD + SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else V2_OVERHEAD)
    if stx == STX_V1:
        return buf[i + 1] + V1_OVERHEAD if n >= 2 else 0
    return -1


def is_signed(frame: bytes | bytearray | memoryview) -> bool:
    """True if ``frame`` is a MAVLink 2 frame whose incompat flags say it carries a signature."""
    return len(frame) >= 3 and frame[0] == STX_V2 and bool(frame[2] & IFLAG_SIGNED)


def split_frames(data: bytes | bytearray | memoryview) -> list[bytes] | None:
    """Split back-to-back MAVLink frames by their header lengths (no CRC check).

    Returns the frames, or None if ``data`` is empty or does not split exactly into whole
    MAVLink 1/2 frames (a truncated tail, or a byte that is not a start-of-frame).
    """
    out = []
    i, n = 0, len(data)
    while i < n:
        length = frame_length(data, i)
        if length <= 0 or i + length > n:
            return None
        out.append(bytes(data[i : i + length]))
        i += length
    return out or None


def pack(mav: Any, msg: Any) -> bytes:
    """``msg`` packed by ``mav`` (its ids, its signing), then ``mav.seq`` advanced.

    pymavlink's ``msg.pack(mav)`` stamps ``mav.seq`` but leaves it unchanged; only
    ``mav.send`` advances it. Use this wherever bytes are packed without ``mav.send``.
    """
    data: bytes = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return data


class Framer:
    """Unsigned MAVLink 2 frames of one message type, packed with ``struct``.

    The bytes are exactly pymavlink's ``msg.pack(mav)`` for an unsigned ``mav`` (payload
    trailing zeros trimmed, header with ``mav.seq`` and the source ids, CRC-16/MCRF4XX with
    the message's CRC_EXTRA), without building a message or header object. Each frame
    advances ``mav.seq``. A ``mav`` that signs must use :func:`pack` instead
    (:meth:`usable` says which).

    Parameters
    ----------
    msg_class : type
        The dialect's message class (``d.MAVLink_hil_sensor_message``): its id and CRC_EXTRA.
    """

    __slots__ = ("msg_id", "_id_lo", "_id_hi", "_extra", "_mcrf4xx", "_header", "_crc")

    def __init__(self, msg_class: Any) -> None:
        from protocols.mavlink import dialect

        self.msg_id: int = msg_class.id
        self._id_lo, self._id_hi = msg_class.id & 0xFFFF, msg_class.id >> 16
        self._extra = bytes((msg_class.crc_extra,))
        self._mcrf4xx = getattr(dialect(), "mcrf4xx", None)  # pymavlink's fastcrc, when installed
        self._header = _HEADER.pack
        self._crc = _CRC.pack

    def usable(self, mav: Any) -> bool:
        """True if frames for ``mav`` can be packed here (it does not sign; fast CRC present)."""
        return self._mcrf4xx is not None and not mav.signing.sign_outgoing

    def frame(self, mav: Any, payload: bytes) -> bytes:
        """One frame of ``payload`` (the full ``struct``-packed payload) from ``mav``."""
        body = payload.rstrip(b"\0") or payload[:1]
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        header = self._header(0xFD, len(body), 0, 0, seq, mav.srcSystem, mav.srcComponent,
                              self._id_lo, self._id_hi)
        mcrf: Any = self._mcrf4xx  # not None: the caller checked usable()
        return header + body + self._crc(mcrf(self._extra, mcrf(header[1:] + body, 0xFFFF)))


class SequenceTracker:
    """Gaps in the sequence numbers of received frames, per source (system, component).

    A frame whose seq is not the previous one from that source plus 1 (mod 256) means
    ``(seq - previous - 1) mod 256`` frames were lost in between: one *gap*, that many
    *lost*. A frame repeating the previous seq is a *duplicate* (a transport retry sends
    the same bytes again), not a gap of 255. The first frame from a source sets its
    reference. :meth:`reset` forgets every source (a new connection: a new peer starts
    its own count).
    """

    __slots__ = ("_last", "gaps", "lost", "duplicates")

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self.gaps = 0
        self.lost = 0
        self.duplicates = 0

    def observe(self, system: int, component: int, seq: int) -> int:
        """Note one frame; returns the number of frames lost just before it (0 if none)."""
        key = system << 8 | component
        last = self._last.get(key)
        self._last[key] = seq
        if last is None:
            return 0
        missing = (seq - last - 1) & 0xFF
        if missing == 0:
            return 0
        if missing == 0xFF:
            self.duplicates += 1
            return 0
        self.gaps += 1
        self.lost += missing
        return missing

    def observe_frames(self, frames: list[bytes]) -> None:
        """:meth:`observe` each raw MAVLink 1/2 frame of ``frames`` (whole frames, header read)."""
        for f in frames:
            if f[0] == STX_V2:
                self.observe(f[5], f[6], f[4])
            else:
                self.observe(f[3], f[4], f[2])

    def observe_messages(self, msgs: list[Any]) -> None:
        """:meth:`observe` each decoded pymavlink message of ``msgs``."""
        for msg in msgs:
            h = msg._header
            self.observe(h.srcSystem, h.srcComponent, h.seq)

    def reset(self) -> None:
        self._last.clear()
