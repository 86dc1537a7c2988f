"""The on-board record segment format, shared by the vehicle that writes it and the ground that reads it.

Public surface
--------------
:data:`RECORD_HEADER`
    One record's header: record number (u32), simulation time µs (u64), frame length (u16),
    little endian; the MAVLink 2 frame follows.
:func:`read_segment`
    The whole records of a segment's bytes, and how many trailing bytes make no whole record.

A segment file (``rec-<first record number, 10 digits>.seg``) is a concatenation of records
with consecutive numbers (``flight_sw/record_store.py`` writes them, ``gcs/records.py`` reads
the ones file delivery brought down).
"""

from __future__ import annotations

import struct

__all__ = ["RECORD_HEADER", "read_segment"]

#: record number (u32), sim time µs (u64), frame length (u16), little endian
RECORD_HEADER = struct.Struct("<IQH")


def read_segment(data: bytes) -> tuple[list[tuple[int, int, bytes]], int]:
    """The whole records of a segment's bytes as (number, sim µs, MAVLink frame), and the count
    of trailing bytes that do not make a whole record."""
    out: list[tuple[int, int, bytes]] = []
    pos, size = 0, RECORD_HEADER.size
    while pos + size <= len(data):
        number, t_us, length = RECORD_HEADER.unpack_from(data, pos)
        end = pos + size + length
        if end > len(data):
            break
        out.append((number, t_us, bytes(data[pos + size:end])))
        pos = end
    return out, len(data) - pos
