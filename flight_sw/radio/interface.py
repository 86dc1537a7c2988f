"""What the radio's services are given, and what each offers the radio.

Public surface
--------------
:class:`Vehicle`
    The flight-software core as the radio sees it: a :class:`flight_sw.types.Telemetry`
    snapshot and vehicle-level command execution (a ``typing.Protocol``; test fakes are
    plain classes).
:class:`VehicleCalls`
    A :class:`Vehicle` made of exactly those two functions: what the flight software hands
    the radio instead of itself, so nothing else of the core is reachable from the radio.
:class:`RadioStats`
    The radio's counters (``RadioLink.stats``); each service counts in its own fields.
:class:`RadioPort`
    What every service receives from the radio: ids, parameters, counters, sim time, this
    poll's telemetry snapshot, vehicle commands, a send function, the event reporter and
    the telemetry plan's grants. Services talk to the link and to the ground through it
    only, and never to each other's state.
:class:`Service`, :class:`LocalCommand`, :class:`Periodic`
    What a service declares: the MAVLink messages it handles (``handlers``), the commands
    it answers itself on the COMMAND_LONG/INT and SAILPLANE_COMMAND path
    (``local_commands``), what it sends periodically within the telemetry plan
    (``periodic``), and its ``poll(now_us)`` hook, called once per radio poll in the
    order :class:`flight_sw.radio.RadioLink` lists its services.

Time: ``now_us`` is the simulation time of the poll in progress; nothing here reads a clock.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from flight_sw.events import EventDef
from flight_sw.mission import MissionStats
from flight_sw.params import ParamStore
from flight_sw.types import Telemetry

__all__ = ["Handler", "LocalCommand", "Periodic", "RadioPort", "RadioStats", "Service", "Vehicle", "VehicleCalls"]

#: A message handler: one decoded MAVLink message addressed to us (signature checked).
Handler = Callable[[Any], None]


class Vehicle(Protocol):
    """The flight-software core as the radio sees it."""

    def telemetry(self) -> Telemetry:
        """The latest snapshot (called at most once per :meth:`RadioLink.poll`, only when needed)."""
        ...

    def command(self, command: int, params: tuple[float, ...], time_us: int) -> tuple[int, str]:
        """Execute a vehicle-level command (7 params, COMMAND_LONG form).

        Returns ``(MAV_RESULT, text)``: ``text`` explains a refusal and is sent as a
        STATUSTEXT. Unknown commands: ``MAV_RESULT_UNSUPPORTED``. A command that takes
        time answers ``MAV_RESULT_IN_PROGRESS`` and later calls
        :meth:`RadioLink.command_finished`.
        """
        ...


@dataclass(frozen=True)
class VehicleCalls:
    """A :class:`Vehicle` of two functions (``FlightSoftware.telemetry`` and ``.command``)."""

    telemetry: Callable[[], Telemetry]
    command: Callable[[int, tuple[float, ...], int], tuple[int, str]]


@dataclass(slots=True)
class RadioStats:
    """Counters since the radio started."""

    rx_by_type: dict[str, int] = field(default_factory=dict)
    tx_by_type: dict[str, int] = field(default_factory=dict)
    rx_bad: int = 0  # runs of bytes that did not parse (the link's count)
    wrong_target: int = 0  # addressed to another system/component: ignored
    unhandled: int = 0  # messages the radio has no use for
    handler_errors: int = 0  # a handler raised: caught, counted, reported
    commands_by_result: dict[int, int] = field(default_factory=dict)
    commands_duplicate: int = 0
    commands_bad_param: int = 0  # an integer parameter not finite, fractional or out of range: DENIED
    param_sets_ok: int = 0
    param_sets_refused: int = 0  # out of range or mistyped: old value echoed
    param_unknown: int = 0  # unknown id or index in a read or set
    ground_heartbeats: int = 0
    link_losses: int = 0
    statustexts: int = 0
    command_statuses: int = 0  # SAILPLANE_COMMAND_STATUS sent on a change or a repeat of a seq
    command_status_repeats: int = 0  # ... sent again by the repetition cycle
    commands_unsigned: int = 0  # SAILPLANE_COMMAND without a valid signature (signing on): dropped
    uplink_unsigned: int = 0  # frames without a signature where one is required (signing on): dropped
    uplink_bad_signature: int = 0  # signed with another key or altered: dropped
    uplink_replayed: int = 0  # a valid signature seen before (or older than the window): dropped
    events_sent: int = 0  # SAILPLANE_EVENTs sent (each with its STATUSTEXT)
    events_unsent: int = 0  # ... that the link dropped at once (no peer): counted, not repeated
    events_overflowed: int = 0  # occurrences the event log discarded before the radio drained it
    event_repeats: int = 0  # SAILPLANE_EVENTs sent again by the repetition cycle (no STATUSTEXT)
    service_polls: int = 0  # polls that ran the services (SCH_RADIO_HZ, or a frame or an event waiting)
    mission: MissionStats = field(default_factory=MissionStats)


class RadioPort(Protocol):
    """What a service of the radio is given (implemented by :class:`flight_sw.radio.link.RadioLink`'s port)."""

    @property
    def system_id(self) -> int: ...

    @property
    def component_id(self) -> int: ...

    @property
    def params(self) -> ParamStore: ...

    @property
    def stats(self) -> RadioStats: ...

    @property
    def now_us(self) -> int:
        """Simulation time of the poll in progress (µs)."""
        ...

    @property
    def boot_us(self) -> int:
        """Simulation time of the first poll (µs): time_boot_ms counts from it."""
        ...

    @property
    def link_stats(self) -> Any:
        """The link's own counters (:class:`protocols.link.LinkStats`: ``rx_bad``, ``tx_dropped``), read only."""
        ...

    @property
    def signs_downlink(self) -> bool:
        """True if the link signs what it sends (13 more bytes a frame, for the plan)."""
        ...

    def telemetry(self) -> Telemetry | None:
        """This poll's vehicle snapshot, fetched once; None if the vehicle failed (counted, reported)."""
        ...

    def vehicle_command(self, command: int, params: tuple[float, ...]) -> tuple[int, str]:
        """:meth:`Vehicle.command` at ``now_us``; what it raises is the caller's to answer."""
        ...

    def send(self, msg: Any) -> None:
        """Put a dialect message on the link now (counted in ``stats.tx_by_type``)."""
        ...

    def report(self, definition: EventDef, **args: Any) -> None:
        """Log an occurrence of an event at ``now_us`` and send it at once (SAILPLANE_EVENT + STATUSTEXT)."""
        ...

    def report_error(self, text: str) -> None:
        """Count an internal error (``stats.handler_errors``) and report it as RADIO_ERROR, rate-limited."""
        ...

    def status_text(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (MAV_SEVERITY), chunked when longer than 50 characters."""
        ...

    def plan_interval_us(self, name: str) -> int:
        """The telemetry plan's interval for a periodic message (µs; -1 off), see :class:`Periodic`."""
        ...

    def plan_spare_bps(self) -> float:
        """What the telemetry plan leaves unused of its usable rate, bit/s (inf without a budget)."""
        ...

    def build(self, msg_id: int) -> Any:
        """A telemetry message as the streams would send it now (None without data)."""
        ...

    def record(self, msg: Any, t_us: int) -> None:
        """Keep ``msg`` as an on-board record made at ``t_us`` (:mod:`flight_sw.radio.records`, when
        the radio has a record store; else nothing)."""
        ...


@dataclass(frozen=True)
class LocalCommand:
    """A command a service answers itself (not :meth:`Vehicle.command`).

    ``run(params)`` returns ``(MAV_RESULT, text)``; ``after(params)``, if given, sends what
    an accepted command promises, after its COMMAND_ACK or SAILPLANE_COMMAND_STATUS (spec
    order). ``params`` are the 7 COMMAND_LONG-form parameters, already checked by the
    integer-parameter table of :mod:`flight_sw.radio.commands`.
    """

    run: Callable[[tuple[float, ...]], tuple[int, str]]
    after: Callable[[tuple[float, ...]], None] | None = None


@dataclass(frozen=True)
class Periodic:
    """Something a service sends periodically within the telemetry plan's budget.

    ``name`` is its entry in :mod:`flight_sw.tlm_plan` (its priority there), ``msg_id`` the
    message whose frame size it costs, ``requested_us()`` the interval it asks for now (µs;
    -1 off). The service reads what it was granted with ``port.plan_interval_us(name)``.
    """

    name: str
    msg_id: int
    requested_us: Callable[[], int]


class Service:
    """A service of the radio: override what applies (the defaults declare nothing, do nothing).

    A service keeps its own state, receives a :class:`RadioPort` and talks to the link and
    the ground only through it. ``handlers`` maps MAVLink message names to handlers (one
    service per message name: the radio refuses a second at wiring), ``local_commands``
    MAV_CMD ids to :class:`LocalCommand`, ``periodic`` lists its plan entries. ``poll`` is
    called once per radio poll, after every received message was handled; an exception
    from it or a handler is counted and reported (``RADIO_ERROR``), never raised.
    """

    handlers: Mapping[str, Handler] = {}
    local_commands: Mapping[int, LocalCommand] = {}
    periodic: tuple[Periodic, ...] = ()

    def poll(self, now_us: int) -> None:
        """Run the service's timers and send what is due at ``now_us`` (sim µs)."""
