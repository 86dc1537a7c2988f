"""Telemetry streams, the telemetry plan, and the commands that ask for messages.

Public surface
--------------
``PARAMS``
    The default rate of every stream (``RAD_*_HZ``, 0 = off). The downlink budget
    (``RAD_DL_*``) is :mod:`flight_sw.tlm_plan`'s.
:class:`Stream`, ``STREAMS``
    The periodic messages and the parameter holding each one's default rate.
``MIN_INTERVAL_US``
    The fastest interval SET_MESSAGE_INTERVAL may ask for.
:class:`Streams`
    ``plan`` (the :class:`flight_sw.tlm_plan.Plan`), ``interval_us(msg_id)``,
    ``requested_interval_us(msg_id)``; ``poll(now_us)`` tells a new plan (``TLM_PLAN``),
    announces mission and mode changes and sends the streams that are due;
    ``local_commands``: SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL (510),
    REQUEST_MESSAGE (512, incl. AVAILABLE_MODES), REQUEST_AUTOPILOT_CAPABILITIES (520),
    GET_HOME_POSITION (410, superseded by REQUEST_MESSAGE; MAVProxy sends it on connect).

Streams and the telemetry plan
------------------------------
The periodic messages (the streams, and the :class:`~flight_sw.radio.interface.Periodic`
entries other services declare: the repetitions of command statuses and of events) are
sent by a :class:`flight_sw.tlm_plan.Plan`: each stream asks for its interval (its
``RAD_*_HZ``, or the ground's SET_MESSAGE_INTERVAL, which overrides a rate until it is reset
with interval 0 or the process restarts), and with a downlink budget (``RAD_DL_BPS`` > 0)
the plan grants what fits in ``RAD_DL_BPS * (1 - RAD_DL_MARGIN)`` in a stated priority
(:data:`flight_sw.tlm_plan.PRIORITY`): command-status and event repetitions first, then the
streams the ground set, then HIGH_LATENCY2, HEARTBEAT, CURRENT_MODE, MISSION_CURRENT,
SOARING_STATUS, SYS_STATUS, GLOBAL_POSITION_INT, VFR_HUD, WIND_COV, HOME_POSITION,
ATTITUDE. The first that does not fit gets a longer interval, the rest are off. Frame sizes
are those of MAVLink 2 frames (header, full payload, CRC, signature when the link signs)
plus ``RAD_DL_OVH_B``. Without a budget every stream gets its interval. The plan is made
again whenever a parameter or an interval changes; GET_MESSAGE_INTERVAL answers the planned
interval; the plan's rate, limit and the number of streams it cut or turned off go down as
the ``TLM_PLAN`` event (at the first poll when a budget is set, and whenever an interval
changes). MISSION_CURRENT is also sent at once when the current item or the mission
changes, CURRENT_MODE at once on every mode change. Schedules run on simulation time; when
it goes backwards (a new run) they restart.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from flight_sw.mission import MissionStore
from flight_sw.params import Param
from flight_sw.radio.interface import LocalCommand, Periodic, RadioPort, Service
from flight_sw.radio.standard_modes import MODES, as_int, available_modes_index, available_modes_message
from flight_sw.radio.telemetry import TelemetryBuilders
from flight_sw.tlm_plan import TLM_PLAN, Plan, Request, frame_bytes, make_plan
from flight_sw.types import Mode
from protocols.mavlink import dialect

__all__ = ["MIN_INTERVAL_US", "PARAMS", "STREAMS", "Stream", "Streams"]

PARAMS = (
    Param("RAD_HB_HZ", 1.0, "Hz", 0.0, 50.0, "Default HEARTBEAT rate (0: off)."),
    Param("RAD_SYS_HZ", 1.0, "Hz", 0.0, 50.0, "Default SYS_STATUS rate (0: off)."),
    Param("RAD_ATT_HZ", 10.0, "Hz", 0.0, 250.0, "Default ATTITUDE rate (0: off)."),
    Param("RAD_POS_HZ", 5.0, "Hz", 0.0, 250.0, "Default GLOBAL_POSITION_INT rate (0: off)."),
    Param("RAD_VFR_HZ", 4.0, "Hz", 0.0, 250.0, "Default VFR_HUD rate (0: off)."),
    Param("RAD_WIND_HZ", 1.0, "Hz", 0.0, 50.0, "Default WIND_COV rate (0: off)."),
    Param("RAD_HOME_HZ", 0.2, "Hz", 0.0, 10.0, "Default HOME_POSITION rate (0: off; sent on request anyway)."),
    Param("RAD_HL2_HZ", 0.1, "Hz", 0.0, 10.0, "Default HIGH_LATENCY2 rate: the deep-space summary (0: off)."),
    Param("RAD_SOAR_HZ", 1.0, "Hz", 0.0, 50.0, "Default SOARING_STATUS rate (0: off)."),
    Param("RAD_MCUR_HZ", 1.0, "Hz", 0.0, 50.0, "Default MISSION_CURRENT rate (0: off; also sent on every change)."),
    Param("RAD_CMODE_HZ", 0.5, "Hz", 0.0, 50.0,
          "Default CURRENT_MODE rate (0: off; also sent on every mode change). The spec's nominal 0.5 Hz."),
)

_d = dialect()

#: Fastest stream a SET_MESSAGE_INTERVAL may ask for (1 kHz); faster is DENIED.
MIN_INTERVAL_US = 1000


@dataclass(frozen=True)
class Stream:
    """A periodic telemetry message and the parameter holding its default rate."""

    msg_id: int
    name: str
    rate_param: str


STREAMS = (
    Stream(_d.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT", "RAD_HB_HZ"),
    Stream(_d.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS", "RAD_SYS_HZ"),
    Stream(_d.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", "RAD_ATT_HZ"),
    Stream(_d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "GLOBAL_POSITION_INT", "RAD_POS_HZ"),
    Stream(_d.MAVLINK_MSG_ID_VFR_HUD, "VFR_HUD", "RAD_VFR_HZ"),
    Stream(_d.MAVLINK_MSG_ID_WIND_COV, "WIND_COV", "RAD_WIND_HZ"),
    Stream(_d.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION", "RAD_HOME_HZ"),
    Stream(_d.MAVLINK_MSG_ID_HIGH_LATENCY2, "HIGH_LATENCY2", "RAD_HL2_HZ"),
    Stream(_d.MAVLINK_MSG_ID_SOARING_STATUS, "SOARING_STATUS", "RAD_SOAR_HZ"),
    Stream(_d.MAVLINK_MSG_ID_MISSION_CURRENT, "MISSION_CURRENT", "RAD_MCUR_HZ"),
    Stream(_d.MAVLINK_MSG_ID_CURRENT_MODE, "CURRENT_MODE", "RAD_CMODE_HZ"),
)


class Streams(Service):
    """The periodic telemetry and its plan (see the module docstring).

    ``periodic`` are the other services' plan entries, planned after the streams in the
    order given (their priority is :data:`flight_sw.tlm_plan.PRIORITY`'s).
    """

    def __init__(self, port: RadioPort, builders: TelemetryBuilders, mission: MissionStore,
                 periodic: Sequence[Periodic] = (), link_lost: Callable[[], bool] = lambda: False) -> None:
        self._port = port
        self._link_lost = link_lost
        #: polls whose due streams were held back: the link lost and RAD_DL_PAUSE = 1
        self.paused_polls = 0
        self._builders = builders
        self._mission = mission
        self._others = tuple(periodic)
        self._streams = {s.msg_id: s for s in STREAMS}
        self._override_us: dict[int, int] = {}  # msg id -> interval (-1 off); absent = param default
        self._next_due_us: dict[int, int] = {}
        self._last_poll_us = 0
        self._plan: Plan | None = None  # the telemetry plan; None: to be made again (a rate changed)
        self._shortest_for: Plan | None = None  # the plan _shortest_us was taken from
        self._shortest_us = 0
        self._plan_told: tuple[tuple[str, int], ...] | None = None  # the intervals last told by TLM_PLAN
        self._last_mission = (-1, -1)  # (store version, current seq) last announced
        self._last_mode: Mode | None = None  # mode last announced in CURRENT_MODE
        self.local_commands = {
            _d.MAV_CMD_SET_MESSAGE_INTERVAL: LocalCommand(self._cmd_set_message_interval),
            _d.MAV_CMD_GET_MESSAGE_INTERVAL: LocalCommand(self._cmd_get_message_interval,
                                                          self._after_get_message_interval),
            _d.MAV_CMD_REQUEST_MESSAGE: LocalCommand(self._cmd_request_message, self._after_request_message),
            _d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: LocalCommand(self._cmd_request_autopilot_capabilities,
                                                                    self._after_request_autopilot_capabilities),
            _d.MAV_CMD_GET_HOME_POSITION: LocalCommand(self._cmd_get_home_position, self._after_get_home_position),
        }
        port.params.on_change(self._on_param_change)

    # -- intervals and the plan ---------------------------------------------------------

    def add_periodic(self, periodic: Sequence[Periodic]) -> None:
        """More plan entries (a service plugged in later); the plan is made again."""
        if periodic:
            self._others += tuple(periodic)
            self._plan = None

    def interval_us(self, msg_id: int) -> int:
        """Current interval of a stream in µs as the telemetry plan gives it: -1 off, 0 not a stream of ours."""
        stream = self._streams.get(msg_id)
        if stream is None:
            return 0
        return self.plan.interval_us(stream.name)

    def requested_interval_us(self, msg_id: int) -> int:
        """A stream's interval before the plan: the ground's SET_MESSAGE_INTERVAL, else its
        ``RAD_*_HZ`` (-1 off, 0 not a stream of ours)."""
        stream = self._streams.get(msg_id)
        if stream is None:
            return 0
        if msg_id in self._override_us:
            return self._override_us[msg_id]
        rate_hz = self._port.params[stream.rate_param]
        return int(round(1e6 / rate_hz)) if rate_hz > 0 else -1

    @property
    def plan(self) -> Plan:
        """The telemetry plan, made again after any change of a rate, the budget or a SET_MESSAGE_INTERVAL."""
        if self._plan is None:
            self._plan = self._make_plan()
        return self._plan

    def shortest_interval_us(self) -> int:
        """The shortest interval in the plan [µs] (0: no periodic message): how often the radio
        must run its services to serve every stream at its rate."""
        plan = self.plan
        if plan is not self._shortest_for:
            self._shortest_for = plan
            self._shortest_us = min((e.interval_us for e in plan.entries if e.interval_us > 0), default=0)
        return self._shortest_us

    def _make_plan(self) -> Plan:
        signed = self._port.signs_downlink
        ovh = int(self._param("RAD_DL_OVH_B", 0.0))

        def size(msg_id: int) -> int:
            return frame_bytes(msg_id, signed=signed, overhead_bytes=ovh)

        requests = [Request(s.name, self.requested_interval_us(s.msg_id), size(s.msg_id), s.msg_id in self._override_us)
                    for s in STREAMS]
        requests += [Request(p.name, p.requested_us(), size(p.msg_id)) for p in self._others]
        return make_plan(requests, self._param("RAD_DL_BPS", 0.0), self._param("RAD_DL_MARGIN", 0.0))

    def _param(self, name: str, default: float) -> float:
        params = self._port.params
        return params[name] if name in params else default

    def _on_param_change(self, name: str, value: float) -> None:
        self._plan = None  # a rate, the budget or the overhead may have changed

    # -- poll -----------------------------------------------------------------------------

    def poll(self, now_us: int) -> None:
        if now_us < self._last_poll_us:  # time went backwards (a new run): restart the schedules
            self._next_due_us.clear()
        self._last_poll_us = now_us
        self._tell_plan()
        self._announce_mission_changes()
        self._announce_mode_changes()
        if self.paused():
            # an outage: what is due now would wait in the radio's queue and, on a slow link,
            # delay the fresh statuses and events after it by the whole backlog (blackout-2h);
            # the schedules resume with the link
            self.paused_polls += 1
            return
        self._send_due_streams(now_us)

    def paused(self) -> bool:
        """The link is lost and ``RAD_DL_PAUSE`` = 1: periodic downlink holds (the deep-space
        status and event repetitions too, which read this)."""
        params = self._port.params
        return bool("RAD_DL_PAUSE" in params and int(params["RAD_DL_PAUSE"]) and self._link_lost())

    def _tell_plan(self) -> None:
        """TLM_PLAN when the plan changed: from the first poll with a budget, on every change after."""
        plan = self.plan
        if plan.budget_bps <= 0 and self._plan_told is None:
            return
        told = tuple((e.name, e.interval_us) for e in plan.entries)
        if told != self._plan_told:  # any interval changed, even if the totals did not
            self._plan_told = told
            self._port.report(TLM_PLAN, **plan.summary())

    def _announce_mission_changes(self) -> None:
        state = (self._mission.version, self._mission.current_seq)
        if state != self._last_mission:
            if self._last_mission != (-1, -1):
                msg = self._builders.mission_current()
                if msg is not None:
                    self._port.send(msg)
            self._last_mission = state

    def _announce_mode_changes(self) -> None:
        tel = self._port.telemetry()
        if tel is None or tel.mode == self._last_mode:
            return
        if self._last_mode is not None:  # spec: "emitted on any mode change"
            msg = self._builders.build(_d.MAVLINK_MSG_ID_CURRENT_MODE)
            if msg is not None:
                self._port.send(msg)
        self._last_mode = tel.mode

    def _send_due_streams(self, now: int) -> None:
        for msg_id in self._streams:
            interval = self.interval_us(msg_id)
            if interval <= 0:
                continue
            due = self._next_due_us.get(msg_id, now)
            if due - now > interval:  # the plan shortened the interval: not after the old one
                due = now
            if now < due:
                continue
            msg = self._builders.build(msg_id)
            if msg is not None:
                self._port.send(msg)
            due += interval
            self._next_due_us[msg_id] = due if due > now else now + interval  # no bursts after a jump

    # -- local commands ---------------------------------------------------------------------

    def _cmd_set_message_interval(self, p: tuple[float, ...]) -> tuple[int, str]:
        msg_id, interval = as_int(p[0]), as_int(p[1])
        if msg_id is None or msg_id not in self._streams:
            return _d.MAV_RESULT_DENIED, f"SET_MESSAGE_INTERVAL: message {p[0]:g} is not a stream of this vehicle"
        if interval is None or interval < -1 or 0 < interval < MIN_INTERVAL_US:
            return _d.MAV_RESULT_DENIED, f"SET_MESSAGE_INTERVAL: interval {p[1]:g} us (-1, 0 or >= {MIN_INTERVAL_US})"
        if interval == 0:
            self._override_us.pop(msg_id, None)
        else:
            self._override_us[msg_id] = interval
        self._plan = None
        self._next_due_us[msg_id] = self._port.now_us
        return _d.MAV_RESULT_ACCEPTED, ""

    def _cmd_get_message_interval(self, p: tuple[float, ...]) -> tuple[int, str]:
        msg_id = as_int(p[0])
        if msg_id is None or not 0 <= msg_id <= 0xFFFFFF:
            return _d.MAV_RESULT_DENIED, f"GET_MESSAGE_INTERVAL: bad message id {p[0]:g}"
        return _d.MAV_RESULT_ACCEPTED, ""

    def _after_get_message_interval(self, p: tuple[float, ...]) -> None:
        msg_id = int(p[0])
        self._port.send(_d.MAVLink_message_interval_message(msg_id, self.interval_us(msg_id)))

    def _cmd_request_message(self, p: tuple[float, ...]) -> tuple[int, str]:
        msg_id = as_int(p[0])
        if msg_id == _d.MAVLINK_MSG_ID_AVAILABLE_MODES:
            index = available_modes_index(p[1])
            if index is None:
                return (_d.MAV_RESULT_DENIED,
                        f"REQUEST_MESSAGE AVAILABLE_MODES: mode index {p[1]:g} (0 all, 1..{len(MODES)})")
            return _d.MAV_RESULT_ACCEPTED, ""
        if msg_id is None or msg_id not in self._builders.ids:
            return _d.MAV_RESULT_DENIED, f"REQUEST_MESSAGE: message {p[0]:g} not available"
        if self._builders.build(msg_id) is None:
            return _d.MAV_RESULT_TEMPORARILY_REJECTED, f"REQUEST_MESSAGE: message {msg_id} has no data yet"
        return _d.MAV_RESULT_ACCEPTED, ""

    def _after_request_message(self, p: tuple[float, ...]) -> None:
        if int(p[0]) == _d.MAVLINK_MSG_ID_AVAILABLE_MODES:
            index = available_modes_index(p[1])
            for i in range(1, len(MODES) + 1) if not index else (index,):
                self._port.send(available_modes_message(i))
            return
        msg = self._builders.build(int(p[0]))
        if msg is not None:
            self._port.send(msg)

    def _cmd_request_autopilot_capabilities(self, p: tuple[float, ...]) -> tuple[int, str]:
        if as_int(p[0]) != 1:
            return _d.MAV_RESULT_DENIED, "REQUEST_AUTOPILOT_CAPABILITIES: param1 must be 1"
        return _d.MAV_RESULT_ACCEPTED, ""

    def _after_request_autopilot_capabilities(self, p: tuple[float, ...]) -> None:
        self._port.send(self._builders.autopilot_version())

    def _cmd_get_home_position(self, p: tuple[float, ...]) -> tuple[int, str]:
        """The superseded form of REQUEST_MESSAGE(HOME_POSITION); MAVProxy sends it on connect."""
        return self._cmd_request_message((float(_d.MAVLINK_MSG_ID_HOME_POSITION),) + tuple(p[1:]))

    def _after_get_home_position(self, p: tuple[float, ...]) -> None:
        self._after_request_message((float(_d.MAVLINK_MSG_ID_HOME_POSITION),) + (0.0,) * 6)
