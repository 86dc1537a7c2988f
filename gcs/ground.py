"""What the ground knows of the vehicle, as one typed value; and the station interface that serves it.

:class:`GroundState` is the single declaration of everything the ground station knows at one
instant: :meth:`gcs.station.Station.state` builds it, the operator console
(:mod:`gcs.console`) shows it, and the sequence runner (:mod:`gcs.sequence`) evaluates its
predicates on it. A predicate key is a field name of this class (``altitude_m``), a field of
:class:`LinkState` (``link.in_contact``), of :class:`TruthState` (``truth.roll_deg``) or of
the record count :class:`gcs.records.RecordSummary` (``records.missing``, ``records.received``),
``event.<NAME>`` (occurrences of a flight-software event received, by its name in the
catalogue :mod:`protocols.events`: 0 until one arrives, unknown only before any telemetry), or
``command.<id>``; :data:`PREDICATE_KEYS` is derived from the declarations, so a key that is
not declared here cannot be used in a sequence (it is a load error).

Every value is a :class:`Reading`: the value, the station sim time at which the message
carrying it arrived, and the message's name. ``None`` means no such message has arrived yet:
the value is unknown, not false. Telemetry is as old as the downlink latency, and older
during a blackout: :meth:`Reading.age_s` is what the console shows as staleness.

:class:`GroundStation` is the station's interface as the sequence runner uses it, a
:class:`typing.Protocol` that :class:`gcs.station.Station` and the tests' fake both implement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Callable, Generic, Iterable, Mapping, Protocol, TypeVar, runtime_checkable

from gcs.records import RecordSummary
from protocols.attitude import euler_from_quat
from protocols.events import catalogue

__all__ = [
    "EVENT_KEYS",
    "GroundState",
    "GroundStation",
    "LINK_KEYS",
    "LinkState",
    "PREDICATE_KEYS",
    "RECORD_KEYS",
    "Reading",
    "STATE_KEYS",
    "TRUTH_KEYS",
    "TruthState",
]

G_MARS_M_S2 = 3.72         # Mars surface gravity, for the truth load factor
MILLI_G_M_S2 = 9.80665e-3  # HIL_STATE_QUATERNION acceleration unit (Earth milli-g)

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Reading(Generic[T]):
    """One value as the ground received it."""

    value: T
    #: station sim time (s) at which the message carrying the value arrived
    received_s: float
    #: the message (``VFR_HUD``, ``link/stats``, ``sim/truth``, ...) or ``computed``
    source: str

    def age_s(self, now_s: float) -> float:
        """Sim seconds since the value arrived (0 if it arrived "in the future" of a late clock)."""
        return max(0.0, now_s - self.received_s)


@dataclass(frozen=True, slots=True)
class LinkState:
    """The radio link emulator's latest ``link/stats`` sample (``link.<field>`` keys).

    ``None`` for a field the sample does not carry. Per-direction counters are prefixed
    ``down_`` (vehicle to ground) and ``up_``.
    """

    time_s: float | None = None  # plant sim time of the sample
    profile: str | None = None
    in_contact: bool | None = None
    light_time_s: float | None = None
    one_way_latency_s: float | None = None  # the longer direction: light time + store-and-forward
    down_queue_frames: int | None = None
    up_queue_frames: int | None = None
    down_delivered_frames: int | None = None
    up_delivered_frames: int | None = None
    down_dropped_frames: int | None = None
    up_dropped_frames: int | None = None
    down_corrupted_frames: int | None = None
    up_corrupted_frames: int | None = None
    down_rate_bps: float | None = None
    up_rate_bps: float | None = None
    down_latency_s: float | None = None
    up_latency_s: float | None = None
    changes_applied: int | None = None
    changes_rejected: int | None = None

    @classmethod
    def from_stats(cls, stats: Mapping[str, Any]) -> LinkState:
        """From a decoded ``link/stats`` object (fields of the wrong type read as ``None``)."""

        def num(v: Any) -> float | None:
            return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None

        def count(v: Any) -> int | None:
            return int(v) if isinstance(v, int) and not isinstance(v, bool) else None

        def table(name: str) -> Mapping[str, Any]:
            sub = stats.get(name)
            return sub if isinstance(sub, Mapping) else {}

        down, up, changes = table("down"), table("up"), table("changes")
        latencies = [x for x in (num(stats.get("light_time_s")), num(down.get("latency_s")),
                                 num(up.get("latency_s"))) if x is not None]
        time_us = count(stats.get("time_us"))
        contact = stats.get("in_contact")
        return cls(
            time_s=None if time_us is None else time_us * 1e-6,
            profile=stats.get("profile") if isinstance(stats.get("profile"), str) else None,
            in_contact=contact if isinstance(contact, bool) else None,
            light_time_s=num(stats.get("light_time_s")),
            one_way_latency_s=max(latencies) if latencies else None,
            down_queue_frames=count(down.get("queue_frames")), up_queue_frames=count(up.get("queue_frames")),
            down_delivered_frames=count(down.get("delivered_frames")),
            up_delivered_frames=count(up.get("delivered_frames")),
            down_dropped_frames=count(down.get("dropped_frames")), up_dropped_frames=count(up.get("dropped_frames")),
            down_corrupted_frames=count(down.get("corrupted_frames")),
            up_corrupted_frames=count(up.get("corrupted_frames")),
            down_rate_bps=num(down.get("rate_bps")), up_rate_bps=num(up.get("rate_bps")),
            down_latency_s=num(down.get("latency_s")), up_latency_s=num(up.get("latency_s")),
            changes_applied=count(changes.get("applied")), changes_rejected=count(changes.get("rejected")),
        )


@dataclass(frozen=True, slots=True)
class TruthState:
    """GROUND TRUTH from the plant's ``HIL_STATE_QUATERNION`` on ``sim/truth`` (``truth.<field>``
    keys): for test oracles and plots, never what the vehicle or the operator sees."""

    altitude_m: float
    airspeed_m_s: float
    load_factor: float  # lift over Mars weight, from the body z specific force
    roll_deg: float
    pitch_deg: float
    heading_deg: float
    climb_m_s: float

    @classmethod
    def from_message(cls, msg: Any) -> TruthState:
        roll, pitch, yaw = euler_from_quat(*msg.attitude_quaternion)
        return cls(altitude_m=msg.alt * 1e-3, airspeed_m_s=msg.true_airspeed * 1e-2,
                   load_factor=-msg.zacc * MILLI_G_M_S2 / G_MARS_M_S2, roll_deg=math.degrees(roll),
                   pitch_deg=math.degrees(pitch), heading_deg=math.degrees(yaw) % 360.0, climb_m_s=-msg.vz * 1e-2)


@dataclass(frozen=True, slots=True)
class GroundState:
    """Everything the ground station knows at ``sim_time_s``; ``None``: never received.

    Vehicle values come from the vehicle's own telemetry through the emulated radio (the
    ``source`` of each :class:`Reading` names the message); ``link`` from the plant's link
    emulator statistics; ``truth`` is the plant's ground truth (oracles only).
    """

    sim_time_s: float  # the station's clock (latest sim/clock)
    mode: Reading[str] | None = None  # SAILPLANE_MODE name (GLIDE, LOITER, ...)
    altitude_m: Reading[float] | None = None
    airspeed_m_s: Reading[float] | None = None
    total_energy_j: Reading[float] | None = None
    bank_rad: Reading[float] | None = None
    bank_deg: Reading[float] | None = None
    in_contact: Reading[bool] | None = None
    one_way_latency_s: Reading[float] | None = None
    interactive: Reading[bool] | None = None  # in contact and one-way latency < 1 s
    down_queue_frames: Reading[int] | None = None
    up_queue_frames: Reading[int] | None = None
    commands_pending: Reading[int] | None = None  # the vehicle's command queue
    last_executed_seq: Reading[int] | None = None
    mission_seq: Reading[int] | None = None  # the vehicle's current mission item (MISSION_CURRENT)
    mission_total: Reading[int] | None = None
    wind_gradient_per_s: Reading[float] | None = None  # from SOARING_STATUS
    planned_gain_j: Reading[float] | None = None
    measured_gain_j: Reading[float] | None = None
    cycle_index: Reading[int] | None = None
    cycle_phase: Reading[float] | None = None
    link: Reading[LinkState] | None = None
    truth: Reading[TruthState] | None = None
    #: occurrences received of each flight-software event, by catalogue name (``event.<NAME>``
    #: keys); present once any telemetry arrived, received_s = the latest SAILPLANE_EVENT's arrival
    events: Reading[Mapping[str, int]] | None = None
    #: the on-board records and what of them reached the ground (present once the vehicle reported its store)
    records: Reading[RecordSummary] | None = None

    def value(self, key: str) -> Any:
        """The value of a plain or ``link.``/``truth.`` key, or None if it has not arrived."""
        r = self.reading(key)
        return None if r is None else r.value

    def reading(self, key: str) -> Reading[Any] | None:
        """The :class:`Reading` of a plain, ``link.<field>``, ``truth.<field>`` or ``event.<NAME>`` key
        (None: no value)."""
        if key == "sim_time_s":
            return Reading(self.sim_time_s, self.sim_time_s, "sim/clock")
        head, _, sub = key.partition(".")
        if head == "event" and sub:
            ev = self.events
            return None if ev is None else Reading(int(ev.value.get(sub, 0)), ev.received_s, ev.source)
        if sub:
            outer = getattr(self, head) if head in ("link", "truth", "records") else None
            if outer is None:
                return None
            v = getattr(outer.value, sub, None)
            return None if v is None else Reading(v, outer.received_s, outer.source)
        r = getattr(self, key, None)
        return r if isinstance(r, Reading) else None

    def values(self) -> dict[str, Any]:
        """Plain field values (``None`` for unknown), for logs and history samples."""
        return {k: self.value(k) for k in STATE_KEYS}


#: plain predicate keys (GroundState fields other than the nested link and truth)
STATE_KEYS: tuple[str, ...] = tuple(f.name for f in fields(GroundState)
                                    if f.name not in ("link", "truth", "events", "records"))
LINK_KEYS: tuple[str, ...] = tuple(f.name for f in fields(LinkState))
TRUTH_KEYS: tuple[str, ...] = tuple(f.name for f in fields(TruthState))
#: the record count's scalar fields (``records.<field>``)
RECORD_KEYS: tuple[str, ...] = tuple(f.name for f in fields(RecordSummary)
                                     if f.name not in ("rejected", "transfer_events"))
#: ``event.<NAME>`` for every event of the shipped catalogue
EVENT_KEYS: tuple[str, ...] = tuple(f"event.{name}" for name in catalogue().names)
#: every declared predicate key except ``command.<id>`` (validated against the sequence's ids)
PREDICATE_KEYS: tuple[str, ...] = (STATE_KEYS + tuple(f"link.{k}" for k in LINK_KEYS)
                                   + tuple(f"truth.{k}" for k in TRUTH_KEYS) + EVENT_KEYS
                                   + tuple(f"records.{k}" for k in RECORD_KEYS))


@runtime_checkable
class GroundStation(Protocol):
    """The station as the sequence runner uses it (:class:`gcs.station.Station`, tests' fakes).

    Waits are in simulation time; ``wall_guard_s`` only guards against a dead stack.
    """

    @property
    def sim_time_us(self) -> int: ...

    @property
    def commands(self) -> Any: ...  # the command records of this station (for the report)

    @property
    def history(self) -> Any: ...  # samples for the report's plots

    def state(self) -> GroundState: ...

    def wait_until(self, predicate: Callable[..., Any], timeout_sim_s: float | None, *,
                   wall_guard_s: float | None = None) -> bool: ...

    def wait_sim(self, seconds: float, *, wall_guard_s: float | None = None) -> int: ...

    def send_command(self, command: int | str, params: Iterable[Any] = (), *, at_s: float | None = None,
                     after_s: float | None = None) -> Any: ...

    def set_param(self, name: str, value: float) -> Any: ...

    def set_link(self, *, at_s: float | None = None, **changes: Any) -> Any: ...  # a record: done, state, reason

    def set_fault(self, unit: str, type: str, at_s: float | None = None,
                  params: dict | None = None) -> Any: ...  # a record: done, state, reason, ack_time_us

    def hold(self, at_s: float | None = None, *, wait: bool = False,
             wall_guard_s: float | None = None) -> Any: ...  # a record: done, state, reason

    def resume(self, *, wait: bool = False, wall_guard_s: float | None = None) -> Any: ...

    def require_interactive(self, what: str) -> None: ...
