"""Reading a ground bridge's tlog (8-byte big-endian µs stamp + one MAVLink 2 frame each)."""

from __future__ import annotations

import struct
from pathlib import Path

from protocols.mavlink import FrameParser, new_mav


def tlog_messages(path: Path, with_stamps: bool = False) -> list:
    """The frames of a tlog decoded with the sailplane dialect, in file order; frames the
    radio corrupted are skipped by the parser. ``with_stamps`` gives ``(stamp_us, msg)``."""
    data = path.read_bytes()
    parser = FrameParser(new_mav(0, 0))
    out, i = [], 0
    while i + 8 + 12 <= len(data):
        start = i + 8
        if data[start] != 0xFD:
            break
        n = 12 + data[start + 1] + (13 if data[start + 2] & 0x01 else 0)
        msgs = parser.feed_datagram(data[start:start + n])
        if with_stamps:
            (stamp,) = struct.unpack(">Q", data[i:start])
            out += [(stamp, m) for m in msgs]
        else:
            out += msgs
        i = start + n
    return out
