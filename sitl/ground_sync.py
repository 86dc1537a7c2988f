"""Ground sync, plant side: one tagged stream of publications, the ``radio/up`` demux and the grant.

The wire contract is :mod:`protocols.ground_sync`. Here:

- :class:`PlantStream` numbers every sample the plant publishes on ``radio/down``,
  ``sim/clock``, ``link/stats``, ``link/ack``, ``fault/ack`` and ``sim/held``: one ``seq``
  per plant run (0, 1, 2, ... in publication order), sent with the sim time of the
  publication as the attachment :func:`protocols.ground_sync.encode_plant_tag`. It is always
  on; a ground that ignores attachments sees the same payloads as before. Its publishers
  come from :meth:`PlantStream.declare`, with congestion control ``BLOCK``: a synchronised
  ground waits for every ``seq``, so a sample Zenoh dropped under load would stall it (and,
  after its wall-time guard, cost the run its exactness). The plant waits for the network
  instead; nothing it numbers is lost.
- :class:`GroundSync` receives the tagged ``radio/up`` samples (from the Zenoh callback of
  :class:`sitl.radio.RadioBridge`): a ``GRANT`` raises :attr:`GroundSync.granted_us`
  (monotone) and wakes :meth:`GroundSync.wait_granted`; a ``FRAME``, ``LINK_SET``,
  ``FAULT_SET`` or ``HOLD`` is appended, in arrival order, to :attr:`GroundSync.pending`,
  which the radio bridge handles at the step of its tag. A malformed attachment is counted
  (``bad_tag``) and the sample dropped.

The gate itself (step ``t`` runs only once ``granted_us > t``) is the HIL server's
(:meth:`sitl.hil.HilServer.run`, scenario ``[hil] ground_sync``).

Publications run in the plant's one thread, so ``seq`` needs no lock; the Zenoh callback
thread only appends to :attr:`GroundSync.pending` and takes the lock for the grant and the
counters it changes.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

import zenoh

from protocols.ground_sync import (FAULT_SET, FRAME, GRANT, HOLD, LINK_SET, SyncTagError, decode_up_tag,
                                   encode_plant_tag)

__all__ = ["KIND_NAMES", "GroundSync", "PlantStream"]

#: summary names of the tagged ``radio/up`` kinds the plant handles
KIND_NAMES = {FRAME: "frame", LINK_SET: "link_set", FAULT_SET: "fault_set", HOLD: "hold"}


class PlantStream:
    """The plant's publications in one numbered stream (``seq`` 0, 1, 2, ...)."""

    def __init__(self) -> None:
        #: the ``seq`` of the next publication (= the number of publications so far)
        self.seq = 0
        #: every publisher :meth:`declare` made, in order
        self.publishers: list[Any] = []

    def declare(self, session: Any, key: str, *, express: bool = False) -> Any:
        """A Zenoh publisher on ``key`` for this stream: congestion control ``BLOCK``, never ``DROP``.

        ``express`` sends each sample at once rather than batched (``radio/down``).
        """
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                              express=express)
        self.publishers.append(publisher)
        return publisher

    def put(self, publisher: Any, payload: bytes, t_us: int) -> None:
        """Publish ``payload`` with the attachment ``(seq, t_us)``; ``t_us`` is sim time [us].

        ``publisher`` is one :meth:`declare` made (``BLOCK``).
        """
        publisher.put(payload, attachment=encode_plant_tag(self.seq, int(t_us)))
        self.seq += 1


class GroundSync:
    """The tagged ``radio/up`` samples: the latest grant and the items waiting for their sim time."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        #: steps with time < granted_us [us] may run (-1: nothing granted yet, not even t = 0)
        self.granted_us = -1
        #: (kind, t_us, payload) in arrival order, appended by the Zenoh callback
        self.pending: deque[tuple[bytes, int, bytes]] = deque()
        #: items seen by the plant and not yet due, in arrival order (the plant's thread only)
        self.waiting: list[tuple[bytes, int, bytes]] = []
        self.grants = 0
        self.bad_tag = 0
        self.last_bad_tag: str | None = None
        #: items handled, by :data:`KIND_NAMES` name (counted by the radio bridge)
        self.handled = {name: 0 for name in KIND_NAMES.values()}
        #: items first seen at a step later than their tag (handled at once: the run is not deterministic)
        self.late = 0
        #: FAULT_SET / HOLD items with no harness to hand them to (dropped)
        self.unrouted = 0
        #: radio/up samples without an attachment (offered at arrival, as without sync)
        self.untagged = 0

    # -- the Zenoh callback's side -----------------------------------------------------------
    def on_tagged(self, attachment: Any, payload: bytes) -> None:
        """One ``radio/up`` sample with an attachment, in arrival order."""
        try:
            kind, t_us = decode_up_tag(attachment)
        except SyncTagError as exc:
            with self._cond:
                self.bad_tag += 1
                self.last_bad_tag = str(exc)
            return
        if kind == GRANT:
            self.grant(t_us)
        else:
            self.pending.append((kind, t_us, payload))

    def grant(self, t_us: int) -> None:
        """A ``GRANT``: steps with time < ``t_us`` may run (a lower grant than the latest changes nothing)."""
        with self._cond:
            self.grants += 1
            if t_us > self.granted_us:
                self.granted_us = t_us
                self._cond.notify_all()

    # -- the plant's side --------------------------------------------------------------------
    def granted(self, t_us: int) -> bool:
        """True if the step at ``t_us`` may run."""
        return self.granted_us > t_us

    def wait_granted(self, t_us: int, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` of wall time for a grant above ``t_us``; True if there is one."""
        with self._cond:
            if self.granted_us <= t_us:
                self._cond.wait(timeout_s)
            return self.granted_us > t_us

    def snapshot(self) -> dict:
        """The counters, for the plant's ``finished`` summary."""
        with self._cond:
            return {"granted_us": self.granted_us, "grants": self.grants, "handled": dict(self.handled),
                    "late": self.late, "bad_tag": self.bad_tag, "last_bad_tag": self.last_bad_tag,
                    "unrouted": self.unrouted, "untagged": self.untagged,
                    "waiting": len(self.pending) + len(self.waiting)}
