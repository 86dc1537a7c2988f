"""The radio-port endpoint: :class:`RadioLink` wires the services and runs the poll loop.

Public surface
--------------
:class:`RadioLink`
    ``poll(now_us)`` reads everything the link has, hands each message to the service that
    handles it, then calls every service's ``poll(now_us)`` in order; ``link_ok(now_us)``;
    ``notify_mission_item_reached(seq)``; ``status_text(severity, text)``;
    ``command_finished(...)`` / ``command_progress(...)`` for commands the vehicle answered
    ``MAV_RESULT_IN_PROGRESS``; ``signing_state()`` / ``restore_signing_state(state)``;
    ``stats`` (:class:`~flight_sw.radio.interface.RadioStats`), ``cmdq`` (the deep-space
    :class:`~flight_sw.command_queue.CommandQueue`), ``events`` (the event log drained),
    ``missions`` (the :class:`~flight_sw.mission.MissionProtocol`), ``plan`` (the telemetry
    plan), ``interval_us(msg_id)`` / ``requested_interval_us(msg_id)``, ``intended_mode``;
    ``add_service(make)`` plugs in one more service (:mod:`flight_sw.radio`, "Adding a service").

Dispatch
--------
Every received message is counted (``stats.rx_by_type``); our own frames looped back are
ignored (``stats.unhandled``); with a signing key the frame's signature is checked first
(:mod:`flight_sw.radio.signing`: a dropped frame reaches no service); a message for another
system or component is ignored and counted (``stats.wrong_target``: routing rules forbid
answering for another system; a PING with a target is a reply to someone else); a message no
service handles is counted (``stats.unhandled``). A handler or a service's poll that raises
is counted (``stats.handler_errors``) and reported (``RADIO_ERROR``): nothing raises out of
:meth:`RadioLink.poll`. Frames that do not parse are counted by the link (mirrored in
``stats.rx_bad``).

The services, in poll order: commands (no timers), link watch, missions, deep-space queue,
parameters, streams, events (last: it drains what the others logged); signing is a filter
of the dispatch. :meth:`RadioLink.add_service` plugs in one more, before the events. Everything they are
given is the :class:`_Port` (:class:`~flight_sw.radio.interface.RadioPort`); every timer runs
on the simulation time given to :meth:`RadioLink.poll`, no wall clock is read.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from flight_sw.events import EventDef, EventLog
from flight_sw.mission import MissionStore
from flight_sw.params import ParamStore
from flight_sw.radio.commands import Commands
from flight_sw.radio.deep_space import DeepSpace
from flight_sw.radio.events_service import EventsService
from flight_sw.radio.interface import Handler, RadioPort, RadioStats, Service, Vehicle
from flight_sw.radio.link_watch import LinkWatch
from flight_sw.radio.mission_service import MissionService
from flight_sw.radio.params_service import ParamService
from flight_sw.radio.records import RecordService
from flight_sw.radio.signing import UplinkSigning
from flight_sw.radio.streams import Streams
from flight_sw.radio.telemetry import TelemetryBuilders
from flight_sw.rate_groups import RateGroup
from flight_sw.tlm_plan import Plan
from flight_sw.types import Telemetry

__all__ = ["RadioLink"]

_MAV_COMP_ID_ALL = 0
_S = TypeVar("_S", bound=Service)


class _Port:
    """The :class:`~flight_sw.radio.interface.RadioPort` of one :class:`RadioLink`."""

    def __init__(self, link: Any, params: ParamStore, vehicle: Vehicle, stats: RadioStats, system_id: int,
                 component_id: int) -> None:
        self._link = link
        self._vehicle = vehicle
        self.params = params
        self.stats = stats
        self.system_id = system_id
        self.component_id = component_id
        self.now_us = 0
        self._boot_us: int | None = None
        self._tel: Telemetry | None = None  # this poll's snapshot, fetched lazily
        self._tel_failed = False
        self._events: EventsService | None = None  # wired by RadioLink
        self._streams: Streams | None = None
        self._builders: TelemetryBuilders | None = None
        #: the record service's ``record`` once RadioLink.attach_records plugged it in
        self.recorder: Callable[[Any, int], object] | None = None

    def wire(self, events: EventsService, streams: Streams, builders: TelemetryBuilders) -> None:
        self._events, self._streams, self._builders = events, streams, builders

    def begin_poll(self, now_us: int) -> None:
        self.now_us = now_us
        if self._boot_us is None:
            self._boot_us = now_us
        self._tel = None
        self._tel_failed = False

    @property
    def boot_us(self) -> int:
        return self._boot_us or 0

    @property
    def link_stats(self) -> Any:
        return self._link.stats

    @property
    def signs_downlink(self) -> bool:
        signing = getattr(getattr(self._link, "mav", None), "signing", None)
        return bool(getattr(signing, "sign_outgoing", False))

    def telemetry(self) -> Telemetry | None:
        if self._tel is None and not self._tel_failed:
            try:
                self._tel = self._vehicle.telemetry()
            except Exception as exc:
                self._tel_failed = True
                self.report_error(f"radio: telemetry: {type(exc).__name__}: {exc}")
        return self._tel

    def vehicle_command(self, command: int, params: tuple[float, ...]) -> tuple[int, str]:
        return self._vehicle.command(command, params, self.now_us)

    def send(self, msg: Any) -> None:
        name = msg.get_type()
        self.stats.tx_by_type[name] = self.stats.tx_by_type.get(name, 0) + 1
        self._link.send(msg)

    def report(self, definition: EventDef, **args: Any) -> None:
        assert self._events is not None, "RadioLink wires the event service first"
        self._events.report(definition, **args)

    def report_error(self, text: str) -> None:
        assert self._events is not None, "RadioLink wires the event service first"
        self._events.report_error(text)

    def status_text(self, severity: int, text: str) -> None:
        assert self._events is not None, "RadioLink wires the event service first"
        self._events.status_text(severity, text)

    def plan_interval_us(self, name: str) -> int:
        assert self._streams is not None, "RadioLink wires the streams first"
        return self._streams.plan.interval_us(name)

    def plan_spare_bps(self) -> float:
        assert self._streams is not None, "RadioLink wires the streams first"
        plan = self._streams.plan
        return max(0.0, plan.usable_bps - plan.bps) if plan.budget_bps > 0 else math.inf

    def build(self, msg_id: int) -> Any:
        assert self._builders is not None, "RadioLink wires the builders first"
        return self._builders.build(msg_id)

    def record(self, msg: Any, t_us: int) -> None:
        if self.recorder is not None:
            self.recorder(msg, t_us)


class RadioLink:
    """The radio-port MAVLink endpoint of the flight software.

    Parameters
    ----------
    link : protocols.link.Link
        Opened with our ids (its ``mav`` stamps ``system_id``/``component_id``).
    params : ParamStore
        Every flight-software parameter (the table served by the parameter protocol);
        must hold :data:`flight_sw.radio.PARAMS` and :mod:`flight_sw.mission`'s ``PARAMS``.
    vehicle : Vehicle
        The core: telemetry snapshots and command execution
        (:class:`~flight_sw.radio.interface.VehicleCalls`, or any object with both methods).
    mission : MissionStore
        The mission the radio uploads into and serves.
    events : EventLog, optional
        The flight software's event log: drained at every poll (and at once when the radio
        reports), each occurrence sent as SAILPLANE_EVENT plus its STATUSTEXT. Default: its own.
    """

    def __init__(self, link: Any, params: ParamStore, vehicle: Vehicle, mission: MissionStore, *,
                 system_id: int = 1, component_id: int = 1, signing_key: bytes | None = None,
                 events: EventLog | None = None) -> None:
        self.link = link
        self.events = events if events is not None else EventLog()
        self.signing_key = signing_key  # None: nothing needs a signature
        self.params = params
        self.vehicle = vehicle
        self.mission = mission
        self.system_id = system_id
        self.component_id = component_id
        self.stats = RadioStats()
        self._services_group = RateGroup()
        port = self._port = _Port(link, params, vehicle, self.stats, system_id, component_id)
        self._events = EventsService(port, self.events)
        self._signing = UplinkSigning(port, signing_key)
        self._link_watch = LinkWatch(port)
        self._missions = MissionService(port, mission)
        self.missions = self._missions.protocol
        self.stats.mission = self.missions.stats
        self._commands = Commands(port)
        self._deep_space = DeepSpace(port, self._commands.execute_queued)
        self.cmdq = self._deep_space.queue
        builders = TelemetryBuilders(port, mission, self._deep_space.summary, lambda: self._commands.intended_mode)
        self._streams = Streams(port, builders, mission, self._deep_space.periodic + self._events.periodic,
                                link_lost=lambda: self._link_watch.link_lost(port.now_us))
        # repetitions of statuses and events hold in an outage as the streams do (blackout-2h)
        self._deep_space.paused = self._events.paused = self._streams.paused
        port.wire(self._events, self._streams, builders)
        self._param_service = ParamService(port)
        #: Every service in poll order; the events service stays last (it drains what the others logged).
        #: the record service (:mod:`flight_sw.radio.records`), once attach_records gave it a folder
        self.records: RecordService | None = None
        self._services: tuple[Service, ...] = (self._commands, self._link_watch, self._missions, self._deep_space,
                                               self._param_service, self._streams, self._events)
        self._handlers: dict[str, Handler] = {}
        for service in self._services:
            self._take(service)

    def add_service(self, make: Callable[[RadioPort], _S]) -> _S:
        """Plug in one more service: ``make(port)`` builds it with this radio's
        :class:`~flight_sw.radio.interface.RadioPort`; its handlers, local commands and plan
        entries are taken (ValueError if a message or command is already handled), and its
        ``poll`` runs after the others', before the events are drained. Returns the service."""
        service = make(self._port)
        self._take(service)
        self._streams.add_periodic(service.periodic)
        last = self._services.index(self._events)
        self._services = self._services[:last] + (service,) + self._services[last:]
        return service

    def attach_records(self, folder: Path) -> RecordService:
        """Keep every telemetry record and event in ``folder`` and send them down as files
        (:mod:`flight_sw.radio.records`); the process does this when it has a state folder."""
        self.records = self.add_service(lambda port: RecordService(
            port, folder, in_contact=lambda: self._link_watch.link_ok(port.now_us)))
        self._port.recorder = self.records.record
        return self.records

    def _take(self, service: Service) -> None:
        """A service's handlers and local commands (ValueError if a message is handled twice)."""
        taken = set(service.handlers) & set(self._handlers)
        if taken:
            raise ValueError(f"{type(service).__name__}: messages already handled: {sorted(taken)}")
        self._commands.add_local_commands(service.local_commands)
        self._handlers.update(service.handlers)

    # -- public API ---------------------------------------------------------------

    def poll(self, now_us: int) -> None:
        """Handle everything received; run the services' timers and send what is due at
        ``now_us`` (sim µs) when their rate group is due (``SCH_RADIO_HZ``,
        :mod:`flight_sw.rate_groups`), when a frame arrived, or when an event waits."""
        self._port.begin_poll(now_us)
        received = False
        for msg in self.link.recv(0.0):
            self._dispatch(msg)
            received = True
        self.stats.rx_bad = self.link.stats.rx_bad
        if not (received or self.events.pending or self._services_group.due(now_us)):
            return
        for service in self._services:
            self._guard(service.poll, now_us)
        self.stats.service_polls += 1
        self._services_group.ran(now_us, self._services_interval_us())

    def _services_interval_us(self) -> int:
        """``1 / SCH_RADIO_HZ``, shortened to the fastest stream of the telemetry plan (0: every poll)."""
        params = self.params
        if "SCH_RADIO_HZ" not in params:
            return 0  # a radio wired without the rate groups' parameters: every poll
        interval = int(1e6 / params["SCH_RADIO_HZ"])
        shortest = self._streams.shortest_interval_us()
        return min(interval, shortest) if shortest > 0 else interval

    def link_ok(self, now_us: int) -> bool:
        """True if a ground-station HEARTBEAT arrived within ``RAD_LOSS_S`` of simulation time."""
        return self._link_watch.link_ok(now_us)

    def notify_mission_item_reached(self, seq: int) -> None:
        """Broadcast MISSION_ITEM_REACHED (guidance calls this when it passes an item)."""
        self._missions.item_reached(seq)

    def status_text(self, severity: int, text: str) -> None:
        """Send STATUSTEXT (MAV_SEVERITY); texts over 50 characters go in numbered chunks."""
        self._events.status_text(severity, text)

    def command_finished(self, command: int, result: int, text: str = "") -> bool:
        """Final COMMAND_ACK (or SAILPLANE_COMMAND_STATUS) of a command the vehicle answered
        IN_PROGRESS. False if none pending."""
        queued = self._deep_space.finished(command, result, text)
        return self._commands.finished(command, result, text) or queued

    def command_progress(self, command: int, progress_pct: int) -> bool:
        """Another IN_PROGRESS COMMAND_ACK with ``progress`` (0..100) for a pending command."""
        return self._commands.progress(command, progress_pct)

    def interval_us(self, msg_id: int) -> int:
        """Current interval of a stream in µs as the telemetry plan gives it: -1 off, 0 not a stream of ours."""
        return self._streams.interval_us(msg_id)

    def requested_interval_us(self, msg_id: int) -> int:
        """A stream's interval before the plan: the ground's SET_MESSAGE_INTERVAL, else its
        ``RAD_*_HZ`` (-1 off, 0 not a stream of ours)."""
        return self._streams.requested_interval_us(msg_id)

    @property
    def plan(self) -> Plan:
        """The telemetry plan (:mod:`flight_sw.tlm_plan`), made again after any change of a rate,
        the budget or a SET_MESSAGE_INTERVAL."""
        return self._streams.plan

    def signing_state(self) -> dict[str, int] | None:
        """The replay window's floors to persist (None without a key)."""
        return self._signing.state()

    def restore_signing_state(self, state: dict) -> None:
        """Resume: frames at or below the saved timestamps are replays (ValueError if malformed)."""
        self._signing.restore(state)

    @property
    def intended_mode(self) -> int:
        """The custom mode the ground last commanded (CURRENT_MODE; 0 none yet), persisted across restarts."""
        return self._commands.intended_mode

    @intended_mode.setter
    def intended_mode(self, mode: int) -> None:
        self._commands.intended_mode = int(mode)

    # -- dispatch -----------------------------------------------------------------

    def _dispatch(self, msg: Any) -> None:
        name = msg.get_type()
        self.stats.rx_by_type[name] = self.stats.rx_by_type.get(name, 0) + 1
        if msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == self.component_id:
            self.stats.unhandled += 1  # our own frames looped back
            return
        if not self._signing.accepts(msg, name):
            return
        if not self._for_us(msg):
            self.stats.wrong_target += 1
            return
        handler = self._handlers.get(name)
        if handler is None:
            self.stats.unhandled += 1
            return
        self._guard(handler, msg)

    def _for_us(self, msg: Any) -> bool:
        target_system = getattr(msg, "target_system", 0)
        if msg.get_type() == "PING":
            return target_system == 0  # a PING with a target is a reply to someone's request
        if target_system not in (0, self.system_id):
            return False
        return getattr(msg, "target_component", 0) in (_MAV_COMP_ID_ALL, self.component_id)

    def _guard(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # never let one bad message stop the flight software
            self._events.report_error(f"radio: {type(exc).__name__}: {exc}")
