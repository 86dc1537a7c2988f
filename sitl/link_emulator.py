"""The Mars radio link emulator: pure logic, simulation time only (no sockets, no clocks).

:class:`LinkEmulator` carries frames (opaque ``bytes``; in practice one MAVLink 2 frame
each) through two independent :class:`Direction` objects, ``down`` (vehicle → ground)
and ``up`` (ground → vehicle), sharing one :class:`ContactSchedule`::

    emu = LinkEmulator(LinkParams.defaults("relay"), seed=1)
    emu.down.offer(frame, now_us)          # the vehicle radiated a frame at now_us
    frames = emu.down.deliver(now_us)      # frames whose delivery time is <= now_us
    emu.down.pop_due(now_us)               # the same with their delivery times [(t_us, bytes)]

Times are integer microseconds of simulation time; calls must come with non-decreasing
``now_us`` per direction. Results depend only on the parameters, the seed and the
(offer, time) sequence, never on how often :meth:`Direction.deliver` is called: every
event (queue entry, start of transmission, delivery) is computed at its own time.

Model of one direction (in this order):

1. *delay before the queue* (uplink only: light time + store-and-forward, + jitter):
   the ground's frames cross space first and wait at the orbiter (relay) or the ground
   station (dte) for contact with the vehicle;
2. *queue* bounded in bytes (``queue_bytes``). A frame that does not fit is dropped
   (``queue_full = "drop_newest"``, the default) or makes room by dropping the oldest
   waiting frames (``"drop_oldest"``); counted as ``queue_full``. A frame entering the
   queue out of contact waits for the next contact (``out_of_contact = "queue"``) or is
   dropped and counted as ``out_of_contact`` (``"drop"``);
3. *transmission* at the link rate: a frame occupies ``(len + overhead_bytes) * 8 / rate``
   seconds, frames back to back, only inside a contact window and only if it ends inside
   it. Rate 0 means unlimited (no serialisation time). At the start of its transmission a
   frame may be lost (Gilbert–Elliott two-state chain, one transition per frame: counted
   ``loss``) or get bit errors (independent per bit with ``bit_error_rate``; delivered
   *corrupted*, counted; the receiver's CRC rejects it);
4. *delay after the queue* (downlink only: light time + store-and-forward + jitter).

Jitter is uniform in ``[0, jitter_s]`` on top of the fixed delay (light time is a floor);
deliveries keep their order unless ``reorder = true``.

Contact profiles (``profile``):

``interactive``  always in contact, no delay, no loss, unlimited rate (for MAVSDK/QGC).
``dte``          direct to Earth: windows of local time per sol (``windows_h``, default
                 09:00–17:00: Earth up and power available, an assumption), 0.1–8 kbps
                 (default 2 kbps), light time + 1 s, packet error ~1e-3.
``relay``        UHF to an orbiter: passes centred at ``pass_centers_h`` (MRO: 03:00 and
                 15:00 local) lasting ``pass_duration_s`` (480 s). Through a pass the
                 elevation goes as ``e = sin(pi x)`` (x = fraction of the pass) and the
                 rate rises from ``rate_min_bps`` (32 kbps) to ``rate_max_bps`` (2 Mbps)
                 as ``rate_min (rate_max/rate_min)^e``; loss probabilities and the bit
                 error rate are multiplied by ``1 + (edge_error_factor - 1)(1 - e)``
                 (worse at the start and end). Store-and-forward: what the vehicle sends in
                 a pass reaches Earth after light time + ``store_forward_s``; nothing
                 reaches the vehicle or leaves it outside a pass.

Local time: a sol is 88,775 s, one local hour is 1/24 sol; sim time 0 is
``start_local_time_h`` local.
"""

from __future__ import annotations

import heapq
import math
import random
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from sitl.config import ConfigError, Section

__all__ = ["PROFILES", "SOL_S", "ContactSchedule", "Direction", "DirectionParams",
           "LinkEmulator", "LinkParams", "merge_changes", "parse_link", "with_direction"]

SOL_S = 88_775.0
HOUR_S = SOL_S / 24.0  # one Mars local hour
PROFILES = ("interactive", "dte", "relay")
QUEUE_FULL_POLICIES = ("drop_newest", "drop_oldest")
OUT_OF_CONTACT_POLICIES = ("queue", "drop")
_INF = math.inf


# -- parameters ----------------------------------------------------------------------------

@dataclass(frozen=True)
class DirectionParams:
    """One direction's parameters (see the module docstring)."""

    rate_bps: float = 0.0            # fixed-rate profiles; 0 = unlimited
    rate_min_bps: float = 32_000.0   # relay: at the pass edges
    rate_max_bps: float = 2_000_000.0  # relay: at culmination
    store_forward_s: float = 0.0     # added to the light time (relay orbiter, DTE ~1 s)
    jitter_s: float = 0.0
    reorder: bool = False
    overhead_bytes: int = 0          # per frame on the air (framing, sync, coding headers)
    queue_bytes: int = 16 * 1024 * 1024
    queue_full: str = "drop_newest"
    out_of_contact: str = "queue"
    p_good_bad: float = 0.0          # Gilbert–Elliott transition probabilities per frame
    p_bad_good: float = 1.0
    loss_good: float = 0.0           # loss probability in each state
    loss_bad: float = 0.0
    bit_error_rate: float = 0.0
    edge_error_factor: float = 1.0   # relay: error multiplier at the pass edges

    @property
    def stationary_loss(self) -> float:
        """Long-run loss probability of the Gilbert–Elliott chain (no edge factor)."""
        s = self.p_good_bad + self.p_bad_good
        pi_bad = self.p_good_bad / s if s > 0 else 0.0
        return (1.0 - pi_bad) * self.loss_good + pi_bad * self.loss_bad


@dataclass(frozen=True)
class LinkParams:
    """The whole link: profile, schedule, light time and the two directions."""

    profile: str = "interactive"
    start_local_time_h: float = 12.0
    light_time_s: float = 0.0
    pass_centers_h: tuple[float, ...] = (3.0, 15.0)
    pass_duration_s: float = 480.0
    windows_h: tuple[tuple[float, float], ...] = ((9.0, 17.0),)
    stats_rate_hz: float = 1.0
    seed: int | None = None          # None: the scenario seed
    down: DirectionParams = field(default_factory=DirectionParams)
    up: DirectionParams = field(default_factory=DirectionParams)
    #: the ``[link]`` table as written (what mid-run changes are merged onto)
    table: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def defaults(cls, profile: str) -> LinkParams:
        """The profile's defaults (what ``[link] profile = "..."`` gives)."""
        base, down, up = _profile_defaults(profile)
        return cls(profile=profile, **base, down=DirectionParams(**down), up=DirectionParams(**up),
                   table={"profile": profile})

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("table", None)
        d["pass_centers_h"] = list(self.pass_centers_h)
        d["windows_h"] = [list(w) for w in self.windows_h]
        return d


def _profile_defaults(profile: str) -> tuple[dict, dict, dict]:
    if profile == "interactive":
        return {"light_time_s": 0.0}, {}, {}
    if profile == "dte":
        d = dict(rate_bps=2000.0, store_forward_s=1.0, overhead_bytes=8, queue_bytes=256 * 1024,
                 loss_good=1e-3, bit_error_rate=1e-7)
        return {"light_time_s": 750.0}, d, dict(d)
    if profile == "relay":
        down = dict(store_forward_s=3600.0, overhead_bytes=16, queue_bytes=4 * 1024 * 1024,
                    p_good_bad=0.01, p_bad_good=0.3, loss_good=1e-3, loss_bad=0.3,
                    bit_error_rate=1e-7, edge_error_factor=10.0)
        up = dict(down, store_forward_s=0.0)
        return {"light_time_s": 750.0}, down, up
    raise ValueError(f"unknown link profile {profile!r}")


_DIRECTION_KEYS = tuple(f for f in DirectionParams.__dataclass_fields__)
_TOP_KEYS = ("profile", "start_local_time_h", "light_time_s", "pass_centers_h", "pass_duration_s",
             "windows_h", "stats_rate_hz", "seed")


def _read_direction(sec: Section, base: Mapping[str, Any]) -> dict:
    """Per-direction fields present in ``sec`` (validated), over ``base``."""
    out = dict(base)
    for key in _DIRECTION_KEYS:
        if not sec.has(key):
            continue
        if key in ("rate_bps",):
            out[key] = sec.number(key, min=0.0, max=1e9)
        elif key in ("rate_min_bps", "rate_max_bps"):
            out[key] = sec.number(key, min=1.0, max=1e9)
        elif key == "store_forward_s":
            out[key] = sec.number(key, min=0.0, max=10 * SOL_S)
        elif key == "jitter_s":
            out[key] = sec.number(key, min=0.0, max=3600.0)
        elif key == "reorder":
            out[key] = sec.boolean(key)
        elif key == "overhead_bytes":
            out[key] = sec.integer(key, min=0, max=65536)
        elif key == "queue_bytes":
            out[key] = sec.integer(key, min=0, max=2**40)
        elif key == "queue_full":
            out[key] = sec.string(key, choices=QUEUE_FULL_POLICIES)
        elif key == "out_of_contact":
            out[key] = sec.string(key, choices=OUT_OF_CONTACT_POLICIES)
        elif key in ("p_good_bad", "p_bad_good", "loss_good", "loss_bad"):
            out[key] = sec.number(key, min=0.0, max=1.0)
        elif key == "bit_error_rate":
            out[key] = sec.number(key, min=0.0, max=0.5)
        elif key == "edge_error_factor":
            out[key] = sec.number(key, min=1.0, max=1e6)
    return out


def parse_link(sec: Section) -> LinkParams:
    """Read a ``[link]`` table (with optional ``[link.down]``/``[link.up]``).

    Per-direction fields given in ``[link]`` apply to both directions; ``[link.down]`` and
    ``[link.up]`` override them. Unset fields take the profile's defaults. Raises
    :class:`ConfigError` naming the field.
    """
    profile = sec.string("profile", "interactive", choices=PROFILES)
    base, down_d, up_d = _profile_defaults(profile)
    top: dict[str, Any] = {"profile": profile, **base}
    if sec.has("start_local_time_h"):
        top["start_local_time_h"] = sec.number("start_local_time_h", min=0.0, max=24.0)
    if sec.has("light_time_s"):
        top["light_time_s"] = sec.number("light_time_s", min=0.0, max=1400.0)
    if sec.has("pass_centers_h"):
        top["pass_centers_h"] = _hours_list(sec, "pass_centers_h")
    if sec.has("pass_duration_s"):
        top["pass_duration_s"] = sec.number("pass_duration_s", min=0.0, max=6 * HOUR_S, min_exclusive=True)
    if sec.has("windows_h"):
        top["windows_h"] = _windows(sec, "windows_h")
    if sec.has("stats_rate_hz"):
        top["stats_rate_hz"] = sec.number("stats_rate_hz", min=0.0, max=1000.0)
    if sec.has("seed"):
        top["seed"] = sec.integer("seed", min=0, max=2**63 - 1)
    common_down = _read_direction(sec, down_d)
    common_up = _read_direction(sec, up_d)
    dirs = {}
    for name, common in (("down", common_down), ("up", common_up)):
        sub = sec.section(name, optional=True)
        d = _read_direction(sub, common)
        sub.finish()
        if d.get("rate_max_bps", 2e6) < d.get("rate_min_bps", 32e3):
            raise sub.error("rate_max_bps", f"must be >= rate_min_bps ({d['rate_min_bps']:g})")
        dirs[name] = DirectionParams(**d)
    sec.finish()
    if profile == "relay":
        centres = sorted(top.get("pass_centers_h", LinkParams.pass_centers_h))
        dur_h = top.get("pass_duration_s", LinkParams.pass_duration_s) / HOUR_S
        gaps = [b - a for a, b in zip(centres, centres[1:] + [centres[0] + 24.0])]
        if len(centres) > 1 and min(gaps) < dur_h:
            raise sec.error("pass_centers_h", "passes overlap: centres closer than pass_duration_s")
    import copy

    return LinkParams(**top, down=dirs["down"], up=dirs["up"], table=copy.deepcopy(dict(sec._data)))


def _hours_list(sec: Section, key: str) -> tuple[float, ...]:
    value = sec._get(key, None)
    if (not isinstance(value, (list, tuple)) or not value
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
        raise sec.error(key, f"must be a non-empty list of hours, got {value!r}")
    if any(not (0.0 <= float(v) < 24.0) for v in value):
        raise sec.error(key, f"hours must be in [0, 24), got {value!r}")
    return tuple(float(v) for v in value)


def _windows(sec: Section, key: str) -> tuple[tuple[float, float], ...]:
    value = sec._get(key, None)
    ok = isinstance(value, (list, tuple)) and all(
        isinstance(w, (list, tuple)) and len(w) == 2
        and all(not isinstance(v, bool) and isinstance(v, (int, float)) for v in w) for w in value)
    if not ok:
        raise sec.error(key, f"must be a list of [start_h, end_h] pairs, got {value!r}")
    out = []
    for i, (a, b) in enumerate(value):
        if not (0.0 <= a < 24.0 and 0.0 <= b <= 24.0) or a == b:
            raise ConfigError(sec.source, f"{sec.path(key)}[{i}]",
                              f"start and end must be distinct hours in [0, 24], got {[a, b]!r}")
        out.append((float(a), float(b)))
    return tuple(out)


def merge_changes(raw: Mapping[str, Any], changes: Mapping[str, Any]) -> dict:
    """``raw`` (a ``[link]`` table as a dict) with ``changes`` applied (``down``/``up`` merged).

    Fields set explicitly stay set across a change of ``profile``; the others take the new
    profile's defaults.
    """
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in raw.items()}
    for k, v in changes.items():
        if k in ("down", "up") and isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


# -- contact schedule ----------------------------------------------------------------------

class ContactSchedule:
    """When the vehicle is in contact, and the rate and error factors through a contact.

    Windows repeat every sol. ``window(t_us)`` gives the current or next window
    ``(start_us, end_us, kind_start_us)`` as floats.
    """

    def __init__(self, params: LinkParams) -> None:
        self.profile = params.profile
        self._always = params.profile == "interactive"
        self._relay = params.profile == "relay"
        offset = params.start_local_time_h * HOUR_S  # local seconds of day at sim time 0
        if self._relay:
            half = params.pass_duration_s / 2.0
            wins = [(c * HOUR_S - half, c * HOUR_S + half) for c in params.pass_centers_h]
        elif self._always:
            wins = []
        else:
            wins = [(a * HOUR_S, (b if b > a else b + 24.0) * HOUR_S) for a, b in params.windows_h]
        # in sim seconds relative to the sol that started offset seconds before t=0
        self._wins = sorted((a - offset, b - offset) for a, b in wins)
        self._cache = (_INF, -_INF)  # the last window found (start_us, end_us)

    def window(self, t_us: float) -> tuple[float, float]:
        """The window containing ``t_us`` or the next one: ``(start_us, end_us)``."""
        if self._always:
            return (-_INF, _INF)
        a, b = self._cache
        if a <= t_us < b:
            return self._cache
        t = t_us * 1e-6
        k = math.floor(t / SOL_S)
        best = None
        for kk in (k - 2, k - 1, k, k + 1, k + 2):
            for s, e in self._wins:
                s2, e2 = (s + kk * SOL_S) * 1e6, (e + kk * SOL_S) * 1e6
                if e2 > t_us and (best is None or s2 < best[0]):
                    best = (s2, e2)
        assert best is not None
        self._cache = best
        return best

    def in_contact(self, t_us: float) -> bool:
        a, _ = self.window(t_us)
        return a <= t_us

    def elevation(self, t_us: float) -> float:
        """Normalised elevation in [0, 1] through a relay pass (1 elsewhere)."""
        if not self._relay:
            return 1.0
        a, b = self.window(t_us)
        if t_us < a:
            return 0.0
        return math.sin(math.pi * min(1.0, max(0.0, (t_us - a) / (b - a))))

    def passes(self, t0_us: float, t1_us: float) -> list[tuple[float, float]]:
        """Every window overlapping ``[t0_us, t1_us)``."""
        out = []
        t = t0_us
        while t < t1_us:
            a, b = self.window(t)
            if a >= t1_us or b == _INF:
                if b == _INF:
                    out.append((a, b))
                break
            out.append((a, b))
            t = b
        return out


# -- one direction -------------------------------------------------------------------------

@dataclass
class DirectionStats:
    offered_frames: int = 0
    offered_bytes: int = 0
    delivered_frames: int = 0
    delivered_bytes: int = 0
    dropped_queue_full: int = 0
    dropped_loss: int = 0
    dropped_out_of_contact: int = 0
    dropped_bytes: int = 0
    corrupted_frames: int = 0
    waited_for_contact: int = 0      # frames that entered the queue out of contact
    last_latency_us: int = -1        # offer to delivery of the last delivered frame

    @property
    def dropped_frames(self) -> int:
        return self.dropped_queue_full + self.dropped_loss + self.dropped_out_of_contact


class Direction:
    """One direction of the link; see the module docstring for the model."""

    def __init__(self, name: str, params: DirectionParams, link: LinkParams, schedule: ContactSchedule,
                 seed: int, delay_before_queue: bool) -> None:
        self.name = name
        self.stats = DirectionStats()
        self._before = delay_before_queue
        self._loss_rng = random.Random(f"{seed}:{name}:loss")
        self._ber_rng = random.Random(f"{seed}:{name}:ber")
        self._jit_rng = random.Random(f"{seed}:{name}:jitter")
        self._bad_state = False
        self._pre: deque = deque()       # (arrive_us, offer_us, frame) before the queue (ordered)
        self._pre_heap: list = []        # same, when reordering
        self._queue: deque = deque()     # (enter_us, offer_us, frame)
        self.queue_bytes = 0
        self._free_us = -_INF             # transmitter busy until
        self._flight: list = []          # heap of (deliver_us, seq, offer_us, frame)
        self._seq = 0
        self._last_delivery_us = -_INF
        self.next_us = _INF              # earliest pending event (for a cheap poll)
        self.set_params(params, link, schedule)

    def set_params(self, params: DirectionParams, link: LinkParams, schedule: ContactSchedule) -> None:
        """New parameters from now on; frames already queued or in flight keep their fate."""
        self.p = params
        self.schedule = schedule
        self.delay_us = (link.light_time_s + params.store_forward_s) * 1e6
        self._jitter_us = params.jitter_s * 1e6
        self._relay = link.profile == "relay"
        self._loss_on = params.loss_good > 0 or (params.loss_bad > 0 and params.p_good_bad > 0) or self._bad_state
        self._update_next()

    # -- rates and errors through a contact
    def rate_bps(self, t_us: float) -> float:
        p = self.p
        if not self._relay:
            return p.rate_bps
        e = self.schedule.elevation(t_us)
        return p.rate_min_bps * (p.rate_max_bps / p.rate_min_bps) ** e

    def _error_factor(self, t_us: float) -> float:
        if not self._relay or self.p.edge_error_factor == 1.0:
            return 1.0
        return 1.0 + (self.p.edge_error_factor - 1.0) * (1.0 - self.schedule.elevation(t_us))

    # -- public API
    def offer(self, frame: bytes, now_us: int) -> None:
        """The frame enters the link at ``now_us``."""
        st = self.stats
        st.offered_frames += 1
        st.offered_bytes += len(frame)
        self._advance(now_us)
        if self._before:
            arrive = self._delayed(now_us)
            if self.p.reorder:
                heapq.heappush(self._pre_heap, (arrive, self._next_seq(), now_us, frame))
            else:
                self._pre.append((arrive, now_us, frame))
        else:
            self._enqueue(frame, now_us, now_us)
        self._advance(now_us)

    def pop_due(self, now_us: int) -> list[tuple[float, bytes]]:
        """Frames delivered at or before ``now_us``, with their delivery times (µs, float)."""
        if now_us < self.next_us:
            return []
        self._advance(now_us)
        out = []
        flight = self._flight
        st = self.stats
        while flight and flight[0][0] <= now_us:
            t, _, offer_us, frame = heapq.heappop(flight)
            st.delivered_frames += 1
            st.delivered_bytes += len(frame)
            st.last_latency_us = round(t - offer_us)
            out.append((t, frame))
        self._update_next()
        return out

    def deliver(self, now_us: int) -> list[bytes]:
        """Frames delivered at or before ``now_us``, in delivery order."""
        if now_us < self.next_us:
            return []
        return [f for _, f in self.pop_due(now_us)]

    @property
    def queue_frames(self) -> int:
        return len(self._queue)

    @property
    def pending_frames(self) -> int:
        """Offered frames not yet delivered nor dropped (before, in and after the queue)."""
        return len(self._pre) + len(self._pre_heap) + len(self._queue) + len(self._flight)

    def snapshot(self, now_us: int) -> dict:
        st = self.stats
        return {
            "offered_frames": st.offered_frames, "offered_bytes": st.offered_bytes,
            "delivered_frames": st.delivered_frames, "delivered_bytes": st.delivered_bytes,
            "dropped_frames": st.dropped_frames, "dropped_bytes": st.dropped_bytes,
            "dropped": {"queue_full": st.dropped_queue_full, "loss": st.dropped_loss,
                        "out_of_contact": st.dropped_out_of_contact},
            "corrupted_frames": st.corrupted_frames,
            "waited_for_contact": st.waited_for_contact,
            "queue_frames": len(self._queue), "queue_bytes": self.queue_bytes,
            "in_flight_frames": len(self._flight) + len(self._pre) + len(self._pre_heap),
            "in_contact": self.schedule.in_contact(now_us),
            "rate_bps": self.rate_bps(now_us) if self.schedule.in_contact(now_us) else 0.0,
            "latency_s": self.delay_us * 1e-6,
            "last_latency_s": st.last_latency_us * 1e-6 if st.last_latency_us >= 0 else None,
            "queue_full_policy": self.p.queue_full,
        }

    # -- internals
    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _delayed(self, t: float) -> float:
        d = t + self.delay_us
        if self._jitter_us > 0:
            d += self._jit_rng.random() * self._jitter_us
        if not self.p.reorder:
            d = max(d, self._last_delivery_us)
            self._last_delivery_us = d
        return d

    def _drop(self, frame: bytes, cause: str) -> None:
        st = self.stats
        st.dropped_bytes += len(frame)
        if cause == "queue_full":
            st.dropped_queue_full += 1
        elif cause == "loss":
            st.dropped_loss += 1
        else:
            st.dropped_out_of_contact += 1

    def _enqueue(self, frame: bytes, t: float, offer_us: float) -> None:
        p = self.p
        if not self.schedule.in_contact(t):
            if p.out_of_contact == "drop":
                self._drop(frame, "out_of_contact")
                return
            self.stats.waited_for_contact += 1
        n = len(frame)
        if self.queue_bytes + n > p.queue_bytes:
            if p.queue_full == "drop_oldest" and n <= p.queue_bytes:
                q = self._queue
                while self.queue_bytes + n > p.queue_bytes:
                    _, _, old = q.popleft()
                    self.queue_bytes -= len(old)
                    self._drop(old, "queue_full")
            else:
                self._drop(frame, "queue_full")
                return
        self._queue.append((t, offer_us, frame))
        self.queue_bytes += n

    def _tx_start(self) -> tuple[float, float]:
        """(start_us, duration_us) of the head-of-queue frame's transmission; start inf if never."""
        enter, _, frame = self._queue[0]
        t = max(self._free_us, enter)
        bits = (len(frame) + self.p.overhead_bytes) * 8
        for _ in range(8):
            a, b = self.schedule.window(t)
            t = max(t, a)
            rate = self.rate_bps(t)
            dur = bits * 1e6 / rate if rate > 0 else 0.0
            if t + dur <= b:
                return t, dur
            t = b
        return _INF, 0.0  # does not fit in any window

    def _transmit(self, start: float, dur: float) -> None:
        _, offer_us, frame = self._queue.popleft()
        self.queue_bytes -= len(frame)
        end = start + dur
        self._free_us = end
        p = self.p
        factor = self._error_factor(start)
        if self._loss_on:
            r = self._loss_rng.random
            if self._bad_state:
                if r() < p.p_bad_good:
                    self._bad_state = False
            elif p.p_good_bad > 0 and r() < p.p_good_bad:
                self._bad_state = True
            loss = (p.loss_bad if self._bad_state else p.loss_good) * factor
            if loss > 0 and r() < loss:
                self._drop(frame, "loss")
                return
        ber = p.bit_error_rate * factor
        if ber > 0:
            frame = self._corrupt(frame, min(0.5, ber))
        if self._before:
            deliver = end
        else:
            deliver = self._delayed(end)
        heapq.heappush(self._flight, (deliver, self._next_seq(), offer_us, frame))

    def _corrupt(self, frame: bytes, ber: float) -> bytes:
        """Flip each bit independently with probability ``ber`` (geometric gaps between errors)."""
        nbits = len(frame) * 8
        rng = self._ber_rng
        log1m = math.log1p(-ber)
        pos = int(math.log(1.0 - rng.random()) / log1m)
        if pos >= nbits:
            return frame
        buf = bytearray(frame)
        while pos < nbits:
            buf[pos >> 3] ^= 1 << (pos & 7)
            pos += 1 + int(math.log(1.0 - rng.random()) / log1m)
        self.stats.corrupted_frames += 1
        return bytes(buf)

    def _advance(self, now_us: float) -> None:
        """Run every queue event (arrival into the queue, transmission start) up to ``now_us``."""
        pre, pre_heap = self._pre, self._pre_heap
        while True:
            if pre_heap:
                ta = pre_heap[0][0]
            elif pre:
                ta = pre[0][0]
            else:
                ta = _INF
            if self._queue:
                ts, dur = self._tx_start()
            else:
                ts, dur = _INF, 0.0
            if ta <= ts and ta <= now_us:
                if pre_heap:
                    arrive, _, offer_us, frame = heapq.heappop(pre_heap)
                else:
                    arrive, offer_us, frame = pre.popleft()
                self._enqueue(frame, arrive, offer_us)
            elif ts <= now_us:
                self._transmit(ts, dur)
            else:
                break
        self._update_next()

    def _update_next(self) -> None:
        nxt = self._flight[0][0] if self._flight else _INF
        if self._pre_heap:
            nxt = min(nxt, self._pre_heap[0][0])
        elif self._pre:
            nxt = min(nxt, self._pre[0][0])
        if self._queue:
            nxt = min(nxt, self._tx_start()[0])
        self.next_us = nxt


# -- the link ------------------------------------------------------------------------------

class LinkEmulator:
    """Both directions and the contact schedule; parameters changeable at any sim time."""

    def __init__(self, params: LinkParams, seed: int = 0) -> None:
        self.seed = params.seed if params.seed is not None else seed
        self.params = params
        self.schedule = ContactSchedule(params)
        # downlink: queue at the vehicle, then space; uplink: space, then the orbiter's queue
        self.down = Direction("down", params.down, params, self.schedule, self.seed, delay_before_queue=False)
        self.up = Direction("up", params.up, params, self.schedule, self.seed, delay_before_queue=True)

    @property
    def next_us(self) -> float:
        """Earliest pending event in either direction (inf if idle)."""
        return min(self.down.next_us, self.up.next_us)

    def set_params(self, params: LinkParams, now_us: int) -> None:
        """Apply new parameters at ``now_us`` (events up to then run with the old ones)."""
        self.down._advance(now_us)
        self.up._advance(now_us)
        self.params = params
        self.schedule = ContactSchedule(params)
        self.down.set_params(params.down, params, self.schedule)
        self.up.set_params(params.up, params, self.schedule)

    def in_contact(self, now_us: int) -> bool:
        return self.schedule.in_contact(now_us)

    def snapshot(self, now_us: int) -> dict:
        """Statistics (the ``link/stats`` JSON object, without I/O counters)."""
        return {
            "time_us": int(now_us),
            "profile": self.params.profile,
            "in_contact": self.schedule.in_contact(now_us),
            "light_time_s": self.params.light_time_s,
            "down": self.down.snapshot(now_us),
            "up": self.up.snapshot(now_us),
        }


def with_direction(params: LinkParams, **changes: Any) -> LinkParams:
    """``params`` with the same per-direction changes in both directions (tests, scripts)."""
    return replace(params, down=replace(params.down, **changes), up=replace(params.up, **changes))
