"""The plant's test-harness channel: device failures (``fault/set``) and lockstep holds (``sim/hold``).

:class:`Harness` is what :class:`sitl.hil.HilServer` polls once per step with the simulation
time (``poll(now_us)``), before the step's sensor frame is sampled. Each poll:

1. reads every ``fault/set`` that arrived on Zenoh: a readable, valid request is scheduled in
   the plant's :class:`sitl.faults.FaultInjector` at its ``at_s`` (now if absent or past) and
   answered on ``fault/ack``: ``scheduled`` at once when ``at_s`` is in the future, ``applied``
   at the sim time it takes effect (the first step at or after ``at_s``: that step's sample is
   the first to fail). A bad request is answered ``rejected`` with the reason and counted; the
   plant keeps running;
2. reads every ``sim/hold``: a hold is answered ``scheduled``, then ``held`` when the step at
   or after its ``at_s`` is reached (while held, only a later hold can be scheduled); a
   resume ends the current hold (``resumed``) or, when none is in force, cancels the
   scheduled ones; a resume with nothing to resume is ``rejected``;
3. applies the failures due now and acknowledges them.

Holding is the server's (:meth:`sitl.hil.HilServer.run`): when :meth:`hold_due` says so it
sends no further step and polls :meth:`poll_held` (Zenoh, and its links' reconnections) until
resumed. No sim time passes while held, and nothing here waits on the wall clock; while held
the server repeats the ``held`` answer every ``resend_idle_s`` of wall time (:meth:`keepalive`)
so the ground can tell a held plant from a dead one.

The same requests also come from a synchronised ground on ``radio/up``, tagged with their sim
time: the radio bridge hands each to :meth:`offer_fault_set` / :meth:`offer_hold` at the step
of its tag, before this channel is polled at that step. Every answer on ``fault/ack`` and
``sim/held`` is published through the plant's :class:`sitl.ground_sync.PlantStream`, tagged
with the sim time it is made at (a keepalive: the held time).

A repeated request id is answered again with its latest answer and never applied twice.
Zenoh callbacks only append to deques (thread-safe); everything else runs in the caller's
thread, on simulation time. Without a Zenoh session the same requests can be made in process
(:meth:`request_fault`, :meth:`request_hold`), e.g. by tests.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from typing import Any

from protocols.zenoh_net import (FaultAck, FaultSet, HarnessRequestError, Keys, SimHeld, SimHold, close_quietly,
                                 decode_fault_set, decode_sim_hold, encode_fault_ack, encode_fault_set,
                                 encode_sim_held, encode_sim_hold)
from sitl.faults import FaultError, FaultInjector, make_fault
from sitl.ground_sync import PlantStream

__all__ = ["Harness"]

#: request ids whose answer is kept to answer a repeated request without applying it twice
ACKS_KEPT = 256


class Harness:
    """``fault/set`` ⇄ the plant's :class:`FaultInjector`, ``sim/hold`` ⇄ the lockstep.

    Parameters
    ----------
    faults : FaultInjector
        The plant's (``plant.faults``).
    zenoh_session : zenoh.Session or None
        Without one, only the in-process requests work.
    vehicle_id : str
    stream : PlantStream or None
        The plant's numbered publications (a new one if None).
    """

    def __init__(self, faults: FaultInjector, *, zenoh_session: Any = None, vehicle_id: str = "sp1",
                 stream: PlantStream | None = None) -> None:
        self.faults = faults
        self.stream = stream if stream is not None else PlantStream()
        self._fault_inbox: deque = deque()
        self._hold_inbox: deque = deque()
        self._subs: list = []
        self._fault_pub = self._held_pub = None
        self._fault_acks: OrderedDict[str, FaultAck] = OrderedDict()
        self._hold_acks: OrderedDict[str, SimHeld] = OrderedDict()
        self.faults_rejected = 0
        self.last_fault_error: str | None = None
        self.last_fault_ack: FaultAck | None = None
        #: scheduled holds: (at_us, request id), earliest first
        self._holds: list[tuple[int, str]] = []
        self.held_id: str | None = None     # the hold in force, if any
        self.held_since_us: int | None = None
        self.holds = 0
        self.resumes = 0
        self.holds_rejected = 0
        self.hold_log: list[dict] = []
        if zenoh_session is not None:
            keys = Keys(vehicle_id)
            self._fault_pub = self.stream.declare(zenoh_session, keys.fault_ack)
            self._held_pub = self.stream.declare(zenoh_session, keys.sim_held)
            self._subs.append(zenoh_session.declare_subscriber(
                keys.fault_set, lambda s: self._fault_inbox.append(s.payload.to_bytes())))
            self._subs.append(zenoh_session.declare_subscriber(
                keys.sim_hold, lambda s: self._hold_inbox.append(s.payload.to_bytes())))

    # -- the per-step hook -----------------------------------------------------------------
    def poll(self, now_us: int) -> None:
        """Handle what arrived and apply the failures due at ``now_us`` (sim time)."""
        if self._fault_inbox:
            while self._fault_inbox:
                self._handle_fault_set(self._fault_inbox.popleft(), now_us)
        if self._hold_inbox:
            while self._hold_inbox:
                self._handle_hold(self._hold_inbox.popleft(), now_us)
        if self.faults.next_us <= now_us:
            self.faults.activate_due(now_us)
        if self.faults.undrained:
            self._ack_applied(now_us)

    def offer_fault_set(self, payload: bytes) -> None:
        """A ``fault/set`` payload to handle at the next :meth:`poll` (a tagged ``radio/up`` item)."""
        self._fault_inbox.append(payload)

    def offer_hold(self, payload: bytes) -> None:
        """A ``sim/hold`` payload to handle at the next :meth:`poll` (a tagged ``radio/up`` item)."""
        self._hold_inbox.append(payload)

    def hold_due(self, now_us: int) -> bool:
        """True if a scheduled hold is due at ``now_us``: it is then in force (answered ``held``)."""
        if self.held_id is not None:
            return True
        if not self._holds or self._holds[0][0] > now_us:
            return False
        _, rid = self._holds.pop(0)
        self.held_id, self.held_since_us = rid, now_us
        self.holds += 1
        self.hold_log.append({"id": rid, "held_s": now_us / 1e6, "resumed_s": None})
        self._answer_hold(SimHeld(rid, "held", None, now_us), now_us)
        return True

    @property
    def held(self) -> bool:
        return self.held_id is not None

    def poll_held(self, now_us: int) -> bool:
        """One poll while held (sim time stays ``now_us``); True once resumed."""
        self.poll(now_us)
        return self.held_id is None

    def keepalive(self) -> None:
        """Repeat the hold's ``held`` answer (while held: the plant is alive, sim time stands)."""
        if self.held_id is not None and self.held_id in self._hold_acks and self.held_since_us is not None:
            self._publish_held(self._hold_acks[self.held_id], self.held_since_us)

    # -- fault/set --------------------------------------------------------------------------
    def _handle_fault_set(self, payload: bytes, now_us: int) -> FaultAck:
        rid = unit = type_ = None
        try:
            req: FaultSet = decode_fault_set(payload)
            rid, unit, type_ = req.request_id, req.unit, req.type
            if rid in self._fault_acks:  # a repeat (the sender did not hear the answer): answer again
                return self._publish_fault_ack(self._fault_acks[rid], now_us)
            if req.instance != 0:
                raise FaultError(f"instance {req.instance}: the vehicle has one {req.unit} (instance 0)")
            fault = make_fault(req.unit, req.type, req.params)
        except (HarnessRequestError, FaultError) as exc:
            if isinstance(exc, HarnessRequestError):
                rid = exc.request_id
            reason = str(exc) if isinstance(exc, HarnessRequestError) else f"fault/set: {exc}"
            self.faults_rejected += 1
            self.last_fault_error = reason
            return self._fault_answer(FaultAck(rid, "rejected", reason, int(now_us), unit, type_), now_us)
        at_us = now_us if req.at_s is None else max(now_us, round(req.at_s * 1e6))
        self.faults.schedule(fault, at_us, tag=rid)
        if at_us > now_us:
            return self._fault_answer(FaultAck(rid, "scheduled", None, int(now_us), unit, type_), now_us)
        self.faults.activate_due(now_us)
        return next(a for a in self._ack_applied(now_us) if a.request_id == rid)

    def _ack_applied(self, now_us: int) -> list[FaultAck]:
        return [self._fault_answer(FaultAck(tag, "applied", None, int(t_us), fault.unit, fault.type), now_us)
                for tag, fault, t_us in self.faults.drain_applied()]

    def _fault_answer(self, ack: FaultAck, now_us: int) -> FaultAck:
        self.last_fault_ack = ack
        if ack.request_id is not None:
            self._fault_acks[ack.request_id] = ack
            self._fault_acks.move_to_end(ack.request_id)
            while len(self._fault_acks) > ACKS_KEPT:
                self._fault_acks.popitem(last=False)
        return self._publish_fault_ack(ack, now_us)

    def _publish_fault_ack(self, ack: FaultAck, now_us: int) -> FaultAck:
        """Publish ``ack``, tagged with ``now_us``: the sim time the answer is made at."""
        if self._fault_pub is not None:
            self.stream.put(self._fault_pub, encode_fault_ack(ack), now_us)
        return ack

    def request_fault(self, unit: str, type: str, now_us: int, *, at_s: float | None = None,
                      params: dict | None = None, request_id: str | None = None) -> FaultAck:
        """A ``fault/set`` made in process (tests); returns the first answer."""
        return self._handle_fault_set(encode_fault_set(unit, type, request_id, at_s=at_s, params=params), now_us)

    # -- sim/hold ---------------------------------------------------------------------------
    def _handle_hold(self, payload: bytes, now_us: int) -> SimHeld:
        rid = None
        try:
            req: SimHold = decode_sim_hold(payload)
            rid = req.request_id
        except HarnessRequestError as exc:
            self.holds_rejected += 1
            return self._answer_hold(SimHeld(exc.request_id, "rejected", str(exc), int(now_us)), now_us)
        if rid in self._hold_acks:
            return self._publish_held(self._hold_acks[rid], now_us)
        if req.resume:
            if self.held_id is not None:
                self.resumes += 1
                self.hold_log[-1]["resumed_s"] = now_us / 1e6
                self.held_id = self.held_since_us = None
                return self._answer_hold(SimHeld(rid, "resumed", None, int(now_us)), now_us)
            if self._holds:
                cancelled = ", ".join(h[1] for h in self._holds)
                self._holds.clear()
                return self._answer_hold(SimHeld(rid, "resumed", f"cancelled the scheduled hold {cancelled}",
                                                 int(now_us)), now_us)
            self.holds_rejected += 1
            return self._answer_hold(SimHeld(rid, "rejected", "sim/hold: resume: the plant is not held",
                                             int(now_us)), now_us)
        at_us = now_us if req.at_s is None else max(now_us, round(req.at_s * 1e6))
        if self.held_id is not None and at_us <= now_us:
            self.holds_rejected += 1
            return self._answer_hold(SimHeld(rid, "rejected", f"sim/hold: already held by {self.held_id}",
                                             int(now_us)), now_us)
        self._holds.append((at_us, rid))
        self._holds.sort()
        return self._answer_hold(SimHeld(rid, "scheduled", None, int(now_us)), now_us)

    def _answer_hold(self, held: SimHeld, now_us: int) -> SimHeld:
        if held.request_id is not None:
            self._hold_acks[held.request_id] = held
            self._hold_acks.move_to_end(held.request_id)
            while len(self._hold_acks) > ACKS_KEPT:
                self._hold_acks.popitem(last=False)
        return self._publish_held(held, now_us)

    def _publish_held(self, held: SimHeld, now_us: int) -> SimHeld:
        """Publish ``held``, tagged with ``now_us``: the sim time the answer is made at."""
        if self._held_pub is not None:
            self.stream.put(self._held_pub, encode_sim_held(held), now_us)
        return held

    def request_hold(self, now_us: int, *, at_s: float | None = None, resume: bool = False,
                     request_id: str | None = None) -> SimHeld:
        """A ``sim/hold`` made in process (tests); returns the answer."""
        return self._handle_hold(encode_sim_hold(request_id, at_s=at_s, resume=resume), now_us)

    # -- statistics -------------------------------------------------------------------------
    def snapshot(self) -> dict:
        """For the plant's ``finished`` summary: the injector's state and the channel's counters."""
        s = self.faults.snapshot()
        s["rejected"] = self.faults_rejected
        s["last_error"] = self.last_fault_error
        s["holds"] = {"held": self.holds, "resumed": self.resumes, "rejected": self.holds_rejected,
                      "scheduled": [{"id": rid, "at_s": at / 1e6} for at, rid in self._holds],
                      "log": list(self.hold_log)}
        return s

    def close(self) -> None:
        close_quietly(*self._subs)
        self._subs.clear()
