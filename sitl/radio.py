"""The radio's I/O: the flight software's radio socket and Zenoh, around the link emulator.

:class:`RadioBridge` is what :class:`sitl.hil.HilServer` polls once per step with the
simulation time (``poll(now_us)``). Each poll:

1. drains the flight software's radio socket (only when its fd is readable): every datagram
   waiting is read, its frames checked (header, CRC) but not decoded
   (:meth:`protocols.link.Link.recv_frames`), and each frame offered to the downlink at
   ``now_us``. The socket's receive buffer (:data:`protocols.link.UDP_RCVBUF_BYTES`) holds a
   burst between two steps; what the kernel still drops is counted (``io`` in the
   statistics: ``radio_rx_socket_drops``, with ``radio_rx_frames`` and ``radio_rx_buffer_bytes``);
2. handles the ground-sync items (:mod:`sitl.ground_sync`) that are due: each ``radio/up``
   sample tagged ``FRAME``, ``LINK_SET``, ``FAULT_SET`` or ``HOLD`` with ``t_us <= now_us``,
   in arrival order (a ``HOLD`` at once while the plant is held): a frame is offered to the
   uplink, a link change is handled as a ``link/set`` payload (below), a fault or hold request
   goes to the harness's inbox (:class:`sitl.harness.Harness`, polled after the radio at the
   same step). An item first seen after its ``t_us`` is handled at once and counted ``late``;
3. offers every sample without an attachment that arrived on Zenoh ``radio/up`` (one frame's
   bytes each: the bridge, MAVSDK, QGroundControl) to the uplink at ``now_us``, and handles
   the ``link/set`` requests that arrived, answering each on ``link/ack``: applied at
   ``now_us``, or, with a future ``at_s``, ``scheduled`` now and ``applied`` at the first poll
   at or after ``at_s`` (validated both times: against the link now, and against the link as
   it is then); a bad request is ``rejected`` with the reason;
4. publishes on ``radio/down`` the frames the downlink delivers: one frame as it is, several
   as frame batches (:func:`protocols.zenoh_net.encode_frame_batch`: one Zenoh ``put`` costs
   ~10 µs of CPU whatever its size, so a step's frames go in one), and writes each frame the
   uplink delivers to the radio socket (as is: a corrupted frame is written corrupted and the
   flight software's CRC rejects it);
5. publishes ``link/stats`` at ``stats_rate_hz`` of simulation time.

Between steps (:meth:`RadioBridge.wake`, called by the HIL link's wait for the flight
software's answer whenever the radio socket is readable, see :meth:`protocols.link.Link.watch`):
the frames waiting are read and offered to the downlink at the time of the *next* poll
(:attr:`RadioBridge.next_poll_us`, set by the HIL server for the wait), which is when the poll
would have offered them: the link model sees the same (frame, time) sequence as without the
wake. When the downlink releases a frame at its offer time (:attr:`RadioBridge.immediate_down`:
no delay, no jitter, unlimited rate, always in contact: the ``interactive`` profile) and
:attr:`RadioBridge.publish_early` is set (the HIL server sets it unless ground sync is on, whose
``seq`` order must not depend on wall time), the released frames are published at once, tagged
with that next poll's time, instead of one lockstep step later; a poll then also publishes
what each read of the socket (:data:`READ_CHUNK_FRAMES`) released before the next read. So on
``interactive`` a frame
waits for the plant's next wakeup, not its next step; the wall clock only decides how soon a
frame the model has already released is handed on. With no next poll known (the server clears
it outside the wait) the frames read are kept and offered by the next poll.

Every publication (``radio/down``, ``link/stats``, ``link/ack``) goes through the plant's
:class:`sitl.ground_sync.PlantStream`, tagged with its sim time: for a downlink frame the
``now_us`` of the poll that delivered it. All three block rather than drop under congestion
(:meth:`sitl.ground_sync.PlantStream.declare`: a synchronised ground waits for every ``seq``);
``radio/down`` is also ``express`` (Zenoh sends each sample at once instead of waiting to fill
a transport batch: the plant batches itself).

With nothing to do a poll costs one ``epoll`` with zero timeout and a few comparisons.
Zenoh callbacks only append to deques (thread-safe) and raise the ground-sync grant;
everything else runs in the caller's thread, on simulation time.
"""

from __future__ import annotations

import select
from collections import OrderedDict, deque
from typing import Any

from protocols.ground_sync import FAULT_SET, FRAME, HOLD, LINK_SET
from protocols.link import Link
from protocols.zenoh_net import (Keys, LinkAck, LinkSet, LinkSetError, close_quietly, decode_link_set,
                                 encode_frame_batch, encode_link_ack, encode_link_set, encode_link_stats)
from sitl.config import ConfigError, Section
from sitl.ground_sync import KIND_NAMES, GroundSync, PlantStream
from sitl.link_emulator import LinkEmulator, LinkParams, merge_changes, parse_link

__all__ = ["READ_CHUNK_FRAMES", "RadioBridge"]

#: request ids whose answer is kept to answer a repeated ``link/set`` without applying it twice
ACKS_KEPT = 256
#: Frames read from the radio socket at a time between steps, and within a poll when they go
#: on at once: a frame waits for the read of its chunk (~0.5 ms of CPU), not of the whole burst
#: (a sender as fast as the reader keeps one unbounded read going for the burst's length)
READ_CHUNK_FRAMES = 64


class RadioBridge:
    """Flight software radio socket ⇄ :class:`LinkEmulator` ⇄ Zenoh ``radio/{down,up}``.

    Parameters
    ----------
    params : LinkParams
        The scenario's ``[link]`` (``LinkParams.defaults("interactive")`` if it has none).
    link : Link
        The flight software's radio port (the plant listens; see :func:`protocols.link.open_link`).
    zenoh_session : zenoh.Session or None
        Without one, delivered downlink frames are only counted.
    seed : int
        The scenario seed (used unless ``[link] seed`` is set).
    stream : PlantStream or None
        The plant's numbered publications (a new one if None; the HIL server and the harness
        share this bridge's).
    sync : GroundSync or None
        The tagged ``radio/up`` samples and the grant (a new one if None; the HIL server's gate
        reads this bridge's).
    """

    def __init__(self, params: LinkParams, link: Link, *, zenoh_session: Any = None,
                 vehicle_id: str = "sp1", seed: int = 0, stream: PlantStream | None = None,
                 sync: GroundSync | None = None) -> None:
        self.params = params
        self.stream = stream if stream is not None else PlantStream()
        self.sync = sync if sync is not None else GroundSync()
        #: where FAULT_SET and HOLD items go (:class:`sitl.harness.Harness`; set by the HIL server)
        self.harness: Any = None
        self._waiting_min_us: int | None = None  # earliest t_us in sync.waiting
        self.emulator = LinkEmulator(params, seed=seed)
        self.link = link
        self._epoll = select.epoll()
        self._epoll.register(link.fileno(), select.EPOLLIN)
        #: frames read between steps with no next poll known: offered by the next poll
        self._early: list[bytes] = []
        #: the sim time of the next poll while the HIL server waits for an answer (else None)
        self.next_poll_us: int | None = None
        #: publish what the downlink releases between steps (the HIL server: unless ground sync)
        self.publish_early = False
        #: the downlink releases a frame at its offer time (see :meth:`wake`)
        self.immediate_down = _immediate(params)
        self.down_samples = 0
        self.woken = 0
        self._up_inbox: deque = deque()
        self._set_inbox: deque = deque()
        self._subs: list = []
        self._down_pub = self._stats_pub = self._ack_pub = None
        self.changes_applied = 0
        self.changes_rejected = 0
        self.last_change: dict | None = None
        self.last_change_error: str | None = None
        self.last_ack: LinkAck | None = None
        self._acks: OrderedDict[str, LinkAck] = OrderedDict()  # recent request id -> its answer
        #: link/set requests with a future at_s: (at_us, arrival order, request), earliest first
        self._scheduled: list[tuple[int, int, LinkSet]] = []
        self._arrivals = 0
        self.up_written = 0
        self.down_published = 0
        self.stats_published = 0
        self._stats_every_us = round(1e6 / params.stats_rate_hz) if params.stats_rate_hz > 0 else None
        self._next_stats_us = 0
        if zenoh_session is not None:
            keys = Keys(vehicle_id)
            self._down_pub = self.stream.declare(zenoh_session, keys.radio_down, express=True)
            self._stats_pub = self.stream.declare(zenoh_session, keys.link_stats)
            self._ack_pub = self.stream.declare(zenoh_session, keys.link_ack)
            self._subs.append(zenoh_session.declare_subscriber(
                keys.radio_up, self._on_radio_up))
            self._subs.append(zenoh_session.declare_subscriber(
                keys.link_set, lambda s: self._set_inbox.append(s.payload.to_bytes())))

    def _on_radio_up(self, sample: Any) -> None:
        """Zenoh callback: a tagged sample to the ground-sync demux, an untagged one to the inbox."""
        payload = sample.payload.to_bytes()
        if sample.attachment is None:
            self._up_inbox.append(payload)
        else:
            self.sync.on_tagged(sample.attachment, payload)

    # -- the per-step hook -----------------------------------------------------------------
    def poll(self, now_us: int) -> None:
        emu = self.emulator
        if self._early:
            down, early, self._early = emu.down, self._early, []
            for frame in early:
                down.offer(frame, now_us)
        if self._epoll.poll(0):
            down = emu.down
            if self.publish_early and self.immediate_down:
                # released at once: publish each read's frames before the next read, so that a
                # burst read while a sender keeps up does not wait for its end
                recv = self.link.recv_frames
                while frames := recv(0.0, READ_CHUNK_FRAMES):
                    for frame in frames:
                        down.offer(frame, now_us)
                    self._publish_down(now_us)
            else:
                for frame in self.link.recv_frames(0.0):
                    down.offer(frame, now_us)
        sync = self.sync
        if sync.pending or (self._waiting_min_us is not None and (
                self._waiting_min_us <= now_us or (self.harness is not None and self.harness.held))):
            self._handle_tagged(now_us)
        if self._set_inbox:
            while self._set_inbox:
                self._apply_change(self._set_inbox.popleft(), now_us)
        if self._scheduled and self._scheduled[0][0] <= now_us:
            while self._scheduled and self._scheduled[0][0] <= now_us:
                self._apply_request(self._scheduled.pop(0)[2], now_us)
        if self._up_inbox:
            up, inbox = emu.up, self._up_inbox
            while inbox:
                up.offer(inbox.popleft(), now_us)
                sync.untagged += 1
        if now_us >= emu.down.next_us:
            self._publish_down(now_us)
        if now_us >= emu.up.next_us:
            for frame in emu.up.deliver(now_us):
                self.link.send_bytes(frame)
                self.up_written += 1
        if self._stats_every_us is not None and now_us >= self._next_stats_us:
            self._next_stats_us = now_us - now_us % self._stats_every_us + self._stats_every_us
            self.publish_stats(now_us)

    def _publish_down(self, now_us: int) -> None:
        """Publish what the downlink delivers by ``now_us``: one frame bare, several batched."""
        frames = self.emulator.down.deliver(now_us)
        pub = self._down_pub
        if pub is None or not frames:
            return
        put = self.stream.put
        for payload in (frames if len(frames) == 1 else encode_frame_batch(frames)):
            put(pub, payload, now_us)
            self.down_samples += 1
        self.down_published += len(frames)

    def wake(self) -> None:
        """Between steps: the radio socket is readable (see the module docstring)."""
        if not self._epoll.poll(0):  # called on every spin of the HIL wait: one syscall when idle
            return
        # one chunk a call: the wait calls again while the socket is readable, and sees its
        # answer in between
        frames = self.link.recv_frames(0.0, READ_CHUNK_FRAMES)
        if not frames:
            return
        self.woken += 1
        t_us = self.next_poll_us
        if t_us is None:
            self._early += frames
            return
        down = self.emulator.down
        if self._early:  # (read outside a wait: they came first)
            frames, self._early = self._early + frames, []
        for frame in frames:
            down.offer(frame, t_us)
        if self.publish_early and self.immediate_down and t_us >= down.next_us:
            self._publish_down(t_us)

    def _handle_tagged(self, now_us: int) -> None:
        """Handle the ground-sync items due at ``now_us`` (sim time), in arrival order."""
        sync = self.sync
        waiting, pending = sync.waiting, sync.pending
        while pending:  # first seen now
            item = pending.popleft()
            if item[1] < now_us:
                sync.late += 1
            waiting.append(item)
        held = self.harness is not None and self.harness.held
        keep = []
        for item in waiting:
            kind, t_us, payload = item
            if t_us <= now_us or (held and kind == HOLD):
                self._handle_item(kind, payload, now_us)
            else:
                keep.append(item)
        sync.waiting = keep
        self._waiting_min_us = min((t for _, t, _ in keep), default=None)

    def _handle_item(self, kind: bytes, payload: bytes, now_us: int) -> None:
        sync = self.sync
        sync.handled[KIND_NAMES[kind]] += 1
        if kind == FRAME:
            self.emulator.up.offer(payload, now_us)
        elif kind == LINK_SET:
            self._apply_change(payload, now_us)
        elif self.harness is None:
            sync.unrouted += 1
        elif kind == FAULT_SET:
            self.harness.offer_fault_set(payload)
        else:
            self.harness.offer_hold(payload)

    # -- link parameter changes ------------------------------------------------------------
    def _apply_change(self, payload: bytes, now_us: int) -> LinkAck:
        """Handle one ``link/set`` payload at ``now_us``: apply, schedule or reject it."""
        try:
            request = decode_link_set(payload)
        except LinkSetError as exc:
            return self._reject(exc.request_id, str(exc), now_us)
        if request.request_id in self._acks:  # a repeat (the sender did not hear the answer): answer again
            return self._publish_ack(self._acks[request.request_id], now_us)
        at_us = now_us if request.at_s is None else max(now_us, round(request.at_s * 1e6))
        if at_us <= now_us:
            return self._apply_request(request, now_us)
        try:
            self._validated(request)
        except ConfigError as exc:
            return self._reject(request.request_id, str(exc), now_us)
        self._scheduled.append((at_us, self._arrivals, request))
        self._arrivals += 1
        self._scheduled.sort(key=lambda e: (e[0], e[1]))
        return self._answer(LinkAck(request.request_id, "scheduled", None, int(now_us)), now_us)

    def _validated(self, request: LinkSet) -> LinkParams:
        """The link parameters with ``request``'s changes merged in; ConfigError if they are invalid."""
        table = merge_changes(self.params.table, request.changes)
        return parse_link(Section(table, source="link/set", prefix="link"))

    def _apply_request(self, request: LinkSet, now_us: int) -> LinkAck:
        try:
            params = self._validated(request)
        except ConfigError as exc:
            return self._reject(request.request_id, str(exc), now_us)
        self.emulator.set_params(params, now_us)
        self.params = params
        self.immediate_down = _immediate(params)
        self.changes_applied += 1
        self.last_change = {"time_us": int(now_us), "id": request.request_id, "changes": request.changes}
        self.last_change_error = None
        self._stats_every_us = round(1e6 / params.stats_rate_hz) if params.stats_rate_hz > 0 else None
        ack = self._answer(LinkAck(request.request_id, "applied", None, int(now_us)), now_us)
        self.publish_stats(now_us)  # the new parameters' statistics right away
        return ack

    def _reject(self, request_id: str | None, reason: str, now_us: int) -> LinkAck:
        self.changes_rejected += 1
        self.last_change_error = reason
        ack = self._answer(LinkAck(request_id, "rejected", reason, int(now_us)), now_us)
        self.publish_stats(now_us)
        return ack

    def _answer(self, ack: LinkAck, now_us: int) -> LinkAck:
        self.last_ack = ack
        if ack.request_id is not None:
            self._acks[ack.request_id] = ack
            self._acks.move_to_end(ack.request_id)
            while len(self._acks) > ACKS_KEPT:
                self._acks.popitem(last=False)
        return self._publish_ack(ack, now_us)

    def _publish_ack(self, ack: LinkAck, now_us: int) -> LinkAck:
        """Publish ``ack``, tagged with ``now_us``: the sim time the answer is made at."""
        if self._ack_pub is not None:
            self.stream.put(self._ack_pub, encode_link_ack(ack), now_us)
        return ack

    def apply_changes(self, changes: dict, now_us: int, request_id: str | None = None,
                      at_s: float | None = None) -> LinkAck:
        """A ``link/set`` made directly (in-process use, tests); returns the first acknowledgement."""
        return self._apply_change(encode_link_set(changes, request_id, at_s), now_us)

    # -- statistics -------------------------------------------------------------------------
    def snapshot(self, now_us: int) -> dict:
        s = self.emulator.snapshot(now_us)
        s["changes"] = {"applied": self.changes_applied, "rejected": self.changes_rejected,
                        "last": self.last_change, "last_error": self.last_change_error,
                        "scheduled": [{"id": r.request_id, "at_s": at * 1e-6} for at, _, r in self._scheduled]}
        ls = self.link.stats
        s["io"] = {"down_published": self.down_published, "down_samples": self.down_samples,
                   "woken_between_steps": self.woken, "up_written": self.up_written,
                   "radio_rx_frames": ls.rx_frames, "radio_rx_bad": ls.rx_bad,
                   "radio_rx_socket_drops": self.link.refresh_socket_drops(),
                   "radio_rx_buffer_bytes": ls.rx_buffer_bytes, "radio_tx_dropped_bytes": ls.tx_dropped}
        return s

    def publish_stats(self, now_us: int) -> None:
        if self._stats_pub is not None:
            self.stream.put(self._stats_pub, encode_link_stats(self.snapshot(now_us)), now_us)
            self.stats_published += 1

    def close(self) -> None:
        close_quietly(*self._subs)
        self._subs.clear()
        self._epoll.close()


def _immediate(params: LinkParams) -> bool:
    """True if the downlink releases every frame at the sim time it is offered (or drops it then)."""
    d = params.down
    return (params.profile == "interactive" and params.light_time_s == 0.0 and d.store_forward_s == 0.0
            and d.jitter_s == 0.0 and d.rate_bps == 0.0)
