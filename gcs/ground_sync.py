"""The station's side of ground sync (:mod:`protocols.ground_sync`): the plant's publications
handled in the plant's order, and a tagged uplink.

- :class:`PlantStream` collects the samples of the plant's tagged keys from Zenoh's threads and
  hands them out one by one in the plant's publication order (``seq``), whatever order the keys
  arrived in. It starts at the first ``sim/clock`` sample it receives (before the plant's first
  grant it publishes nothing else) and drops what came before. A ``seq`` that does not arrive
  while later ones have waited ``GAP_WALL_S`` of wall time (Zenoh lost it: a transport fault,
  not a model timeout) is skipped and counted in ``gaps``: the run is no longer exact and says so.
- :class:`TaggedUplink` publishes what the station sends on ``radio/up``, each sample tagged with
  its kind and the sim time it is for (the station's logical time plus its turnaround), and the
  grants; it is also the ``file`` of a pymavlink ``MAVLink`` object, so that packed frames
  (sequence numbers, signing) go out tagged.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from protocols.ground_sync import FRAME, GRANT, SyncTagError, decode_plant_tag, encode_up_tag

__all__ = ["GAP_WALL_S", "PlantStream", "TaggedUplink"]

#: Wall seconds a missing seq may be waited for while later ones are pending (transport guard).
GAP_WALL_S = 5.0


class PlantStream:
    """Samples of the plant's tagged keys, in the plant's publication order.

    :meth:`callback` makes the Zenoh callback of one key (``name`` is what :meth:`next` returns
    with each of its samples). Counters: ``received``, ``untagged`` (no attachment: not the
    plant's stream, ignored), ``bad_tag``, ``stale`` (a seq already handed out, or before the
    start), ``gaps`` (seqs given up as lost).
    """

    def __init__(self, gap_wall_s: float = GAP_WALL_S) -> None:
        self.gap_wall_s = gap_wall_s
        self._cond = threading.Condition()
        self._pending: dict[int, tuple[str, bytes, int]] = {}
        self._next: int | None = None
        self._gap_since: float | None = None
        self._closed = False
        self.received = self.untagged = self.bad_tag = self.stale = self.gaps = 0
        self.handed = 0

    def callback(self, name: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            att = sample.attachment
            if att is None:
                self.untagged += 1
                return
            try:
                seq, t_us = decode_plant_tag(att)
            except SyncTagError:
                self.bad_tag += 1
                return
            payload = sample.payload.to_bytes()
            with self._cond:
                self.received += 1
                if (self._next is not None and seq < self._next) or seq in self._pending:
                    self.stale += 1
                    return
                self._pending[seq] = (name, payload, t_us)
                self._cond.notify_all()
        return on_sample

    def next(self, timeout_s: float) -> tuple[str, bytes, int] | None:
        """The next sample in the plant's order as ``(name, payload, t_us)``; None after
        ``timeout_s`` wall seconds without it (or once closed)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self._closed:
                pending = self._pending
                if self._next is None:
                    clocks = [s for s, item in pending.items() if item[0] == "clock"]
                    if clocks:
                        self._next = start = min(clocks)
                        for s in [s for s in pending if s < start]:
                            del pending[s]
                            self.stale += 1
                if self._next is not None:
                    item = pending.pop(self._next, None)
                    if item is not None:
                        self._next += 1
                        self._gap_since = None
                        self.handed += 1
                        return item
                    if pending:  # later ones came, this one did not (yet)
                        now = time.monotonic()
                        if self._gap_since is None:
                            self._gap_since = now
                        elif now - self._gap_since > self.gap_wall_s:
                            self.gaps += 1
                            self._next = min(pending)
                            self._gap_since = None
                            continue
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(min(remaining, self.gap_wall_s))
        return None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def counters(self) -> dict[str, int]:
        return {"received": self.received, "handled": self.handed, "untagged": self.untagged,
                "bad_tag": self.bad_tag, "stale": self.stale, "gaps": self.gaps}


class TaggedUplink:
    """``radio/up`` in sync mode: each item tagged ``(kind, now_us() + turnaround_us)``.

    ``now_us`` is the station's logical time (the plant time of the sample it is handling).
    As a pymavlink ``file``, :meth:`write` sends one packed frame tagged ``FRAME``.
    """

    def __init__(self, publisher: Any, turnaround_us: int, now_us: Callable[[], int]) -> None:
        if turnaround_us <= 0:
            raise ValueError(f"the ground's turnaround must be > 0 us, got {turnaround_us}")
        self._pub = publisher
        self.turnaround_us = turnaround_us
        self._now_us = now_us
        self.sent: dict[str, int] = {}
        self.last_grant_us: int | None = None

    def put(self, kind: bytes, payload: bytes) -> int:
        """Publish ``payload`` as ``kind``; the sim time (µs) it is tagged for."""
        t = self._now_us() + self.turnaround_us
        self._pub.put(payload, attachment=encode_up_tag(kind, t))
        name = kind.decode()
        self.sent[name] = self.sent.get(name, 0) + 1
        return t

    def write(self, data: bytes) -> None:
        self.put(FRAME, bytes(data))

    def grant(self, t_us: int, *, again: bool = False) -> None:
        """Let the plant step below ``t_us + turnaround`` (the station has handled everything to
        ``t_us``); a grant not above the last is published only ``again`` (a repeat)."""
        g = t_us + self.turnaround_us
        if self.last_grant_us is not None and g < self.last_grant_us or (g == self.last_grant_us and not again):
            return
        self._pub.put(b"", attachment=encode_up_tag(GRANT, g))
        self.last_grant_us = g
        self.sent["G"] = self.sent.get("G", 0) + 1
