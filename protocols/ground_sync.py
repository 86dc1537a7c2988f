"""Ground sync: the Zenoh attachments that make a run with a ground station deterministic.

In lockstep the plant and the flight software are deterministic for a seed; the ground is not,
by itself: it reads telemetry and sends frames and requests at whatever wall time its
threads run, and the plant, running ahead, used to offer them to the link at the step it
happened to be serving. Ground sync (scenario ``[hil] ground_sync = true``, a station made
with ``ground_sync_s``) makes the ground a participant of the simulation, by conservative
synchronisation:

- **Plant → ground.** Every sample the plant publishes on ``radio/down``, ``sim/clock``,
  ``link/stats``, ``link/ack``, ``fault/ack`` and ``sim/held`` carries the attachment
  :func:`encode_plant_tag` ``(seq, t_us)``: one sequence number over all these keys, in the
  order the plant published them, and the sim time of the publication (for a downlink frame,
  the time the link delivered it). ``sim/truth`` carries none: it is for oracles and plots.
  A ground that handles the samples in ``seq`` order sees exactly what the plant did, in
  the order it did it, whatever order Zenoh delivered the keys in.
- **Ground → plant.** In sync mode everything the station sends travels on ``radio/up``,
  one publisher, so it arrives in the order sent, each sample with :func:`encode_up_tag`
  ``(kind, t_us)``:

  ==============  ==================================================================
  ``FRAME``       a MAVLink frame (the payload), offered to the uplink at the first
                  step at or after ``t_us``
  ``LINK_SET``    a ``link/set`` payload, handled at the first step at or after ``t_us``
  ``FAULT_SET``   a ``fault/set`` payload, handled likewise
  ``HOLD``        a ``sim/hold`` payload, handled likewise; while the plant is held it
                  is handled at once (no sim time passes while held: a resume must get
                  through)
  ``GRANT``       empty payload: the plant may execute steps with time ``< t_us``
  ==============  ==================================================================

  The station tags what it sends with its logical time (the ``t_us`` of the plant sample it
  is handling) plus its turnaround ``ground_sync_s``, and grants ``t + ground_sync_s`` after it
  has handled the ``sim/clock`` sample of time ``t`` and everything before it. So everything
  tagged before a grant is at or after that grant's time, and it arrives before it: the
  plant, stepping only below the latest grant, never reaches a tagged time before its frame
  has arrived. A tagged item that arrives late anyway is handled at once and counted
  (``late``): the run is then no longer deterministic, and says so.

A sample without an attachment (``radio/up`` from the bridge: MAVSDK, QGroundControl) is
offered at arrival, as without sync.
"""

from __future__ import annotations

import struct
from typing import Any

__all__ = ["FAULT_SET", "FRAME", "GRANT", "HOLD", "KINDS", "LINK_SET", "SyncTagError", "decode_plant_tag",
           "decode_up_tag", "encode_plant_tag", "encode_up_tag"]

#: ``radio/up`` attachment kinds (one ASCII byte each)
FRAME = b"F"
LINK_SET = b"L"
FAULT_SET = b"D"
HOLD = b"H"
GRANT = b"G"
KINDS = frozenset((FRAME, LINK_SET, FAULT_SET, HOLD, GRANT))

_UP_TAG = struct.Struct("<cQ")
_PLANT_TAG = struct.Struct("<QQ")


class SyncTagError(ValueError):
    """A malformed ground-sync attachment."""


def _bytes(att: Any) -> bytes:
    if isinstance(att, (bytes, bytearray, memoryview)):
        return bytes(att)
    to_bytes = getattr(att, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is None:
        raise SyncTagError(f"attachment must be bytes, got {type(att).__name__}")
    return bytes(to_bytes())


def _check_us(t_us: Any, what: str) -> int:
    if not isinstance(t_us, int) or isinstance(t_us, bool) or not 0 <= t_us < 2**64:
        raise SyncTagError(f"{what} must be an int in [0, 2**64), got {t_us!r}")
    return t_us


def encode_up_tag(kind: bytes, t_us: int) -> bytes:
    """The ``radio/up`` attachment: what the sample is and the sim time it is for (9 bytes)."""
    if kind not in KINDS:
        raise SyncTagError(f"unknown ground-sync kind {kind!r} (one of {sorted(KINDS)})")
    return _UP_TAG.pack(kind, _check_us(t_us, "t_us"))


def decode_up_tag(att: Any) -> tuple[bytes, int]:
    """``(kind, t_us)`` of a ``radio/up`` attachment; :class:`SyncTagError` if malformed."""
    data = _bytes(att)
    if len(data) != _UP_TAG.size:
        raise SyncTagError(f"radio/up attachment must be {_UP_TAG.size} bytes, got {len(data)}")
    kind, t_us = _UP_TAG.unpack(data)
    if kind not in KINDS:
        raise SyncTagError(f"unknown ground-sync kind {kind!r}")
    return kind, t_us


def encode_plant_tag(seq: int, t_us: int) -> bytes:
    """The attachment of a plant publication: its place in the plant's stream and its sim time (16 bytes)."""
    return _PLANT_TAG.pack(_check_us(seq, "seq"), _check_us(t_us, "t_us"))


def decode_plant_tag(att: Any) -> tuple[int, int]:
    """``(seq, t_us)`` of a plant publication's attachment; :class:`SyncTagError` if malformed."""
    data = _bytes(att)
    if len(data) != _PLANT_TAG.size:
        raise SyncTagError(f"plant attachment must be {_PLANT_TAG.size} bytes, got {len(data)}")
    seq, t_us = _PLANT_TAG.unpack(data)
    return seq, t_us
