"""Ground-facing MAVLink on the radio port: telemetry, commands, parameters, missions.

Public surface
--------------
``PARAMS``
    ``RAD_LOSS_S`` (ground heartbeat timeout), the default rate of every telemetry
    stream (``RAD_*_HZ``, 0 = off; ``MAV_CMD_SET_MESSAGE_INTERVAL`` overrides a rate
    until it is reset, interval 0, or the process restarts) and the event repetition
    (``RAD_EVT_N``, ``RAD_EVT_HZ``), ``RAD_SIGN_ALL`` (below). The downlink budget
    (``RAD_DL_*``) is :mod:`flight_sw.tlm_plan`'s.
``EVENTS``
    What the radio reports (block 0x01): command refusals, uplink frames dropped (signing),
    internal errors, link loss and return.
:class:`Vehicle`
    What the flight-software core provides: a :class:`flight_sw.types.Telemetry`
    snapshot and vehicle-level command execution.
:class:`RadioLink`
    ``poll(now_us)`` reads everything the link has, answers it, and sends the telemetry
    that is due; ``link_ok(now_us)``; ``notify_mission_item_reached(seq)``;
    ``status_text(severity, text)``; ``command_finished(...)`` for commands the vehicle
    answered ``MAV_RESULT_IN_PROGRESS``; ``stats`` (:class:`RadioStats`); ``plan`` (the
    telemetry plan, below) and ``interval_us(msg_id)`` / ``requested_interval_us(msg_id)``.

What goes down
--------------
From system ``system_id``, component 1 (``MAV_COMP_ID_AUTOPILOT1``, which MAVSDK needs to
see an autopilot): HEARTBEAT (``MAV_TYPE_FIXED_WING``, ``MAV_AUTOPILOT_GENERIC``,
``custom_mode`` = SAILPLANE_MODE, ``base_mode`` = CUSTOM_MODE_ENABLED | SAFETY_ARMED |
STABILIZE_ENABLED plus AUTO/GUIDED by mode: a sailplane is always flying), SYS_STATUS,
ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD, WIND_COV, HOME_POSITION, HIGH_LATENCY2,
SOARING_STATUS, MISSION_CURRENT (also at once when the current item changes),
CURRENT_MODE (also at once on every mode change), MISSION_ITEM_REACHED, SAILPLANE_EVENT and
STATUSTEXT (below); on
request AUTOPILOT_VERSION, AVAILABLE_MODES, MESSAGE_INTERVAL, PARAM_VALUE, PING replies,
COMMAND_ACK, the mission protocol's messages.

Streams and the telemetry plan
------------------------------
The periodic messages (the streams above, and the repetitions of command statuses and of
events) are sent by a :class:`flight_sw.tlm_plan.Plan`: each stream asks for its interval
(its ``RAD_*_HZ``, or the ground's SET_MESSAGE_INTERVAL), and with a downlink budget
(``RAD_DL_BPS`` > 0) the plan grants what fits in ``RAD_DL_BPS * (1 - RAD_DL_MARGIN)`` in
a stated priority: command-status and event repetitions first, then the streams the ground
set, then HIGH_LATENCY2, HEARTBEAT, CURRENT_MODE, MISSION_CURRENT, SOARING_STATUS,
SYS_STATUS, GLOBAL_POSITION_INT, VFR_HUD, WIND_COV, HOME_POSITION, ATTITUDE. The first that
does not fit gets a longer interval, the rest are off, so on a 2 kbps link the deep-space
summaries go down and the high-rate streams do not. Frame sizes are those of MAVLink 2
frames (header, full payload, CRC, signature when the link signs) plus ``RAD_DL_OVH_B``.
Without a budget every stream gets its interval (the interactive link). The plan is made
again whenever a parameter or an interval changes: the ground changes it by
SET_MESSAGE_INTERVAL (COMMAND_LONG, or a SAILPLANE_COMMAND on a deep-space link: its status
comes down in the plan's margin), by PARAM_SET of a ``RAD_*_HZ`` or ``RAD_DL_*``.
GET_MESSAGE_INTERVAL answers the planned interval; the plan's rate, limit and the number of
streams it cut or turned off go down as the ``TLM_PLAN`` event (at the first poll when a
budget is set, and whenever an interval changes). Replies, events and command statuses are
sent at once, outside the plan: the margin is theirs.

Events
------
The flight software's :class:`~flight_sw.events.EventLog` (``events``) is drained at every
poll, and at once when the radio reports one of its own: each occurrence goes down as
``SAILPLANE_EVENT`` (dialect 42503: time_boot_ms = HIL stamp / 1000, event id, the log's
sequence number, MAV_SEVERITY, the arguments as at most 40 bytes of JSON,
:func:`protocols.events.encode_args`) followed by the STATUSTEXT rendered from the event's
format. Both are sent at once, like replies, never through a stream schedule: on a slow
deep-space link they wait in the link's queue instead of being skipped. Besides, one of the
``RAD_EVT_N`` most recent SAILPLANE_EVENTs is sent again every 1/``RAD_EVT_HZ`` s of sim
time, in turn, so that one the link lost arrives later (the ground keeps the first copy).
Counted in ``stats``: ``events_sent``, ``event_repeats``, ``events_unsent`` (the link had no
peer), ``events_overflowed`` (the log's backlog bound); the ground counts sequence gaps.

Modes (MAVLink standard modes, https://mavlink.io/en/services/standard_modes.html)
--------------------------------------------------------------------------------
``MODES`` lists every SAILPLANE_MODE with its name, custom mode and the MAV_STANDARD_MODE
that fits (GLIDE = CRUISE, LOITER = ORBIT, MISSION = MISSION; none for DEPLOY, SOAR,
SAFE). REQUEST_MESSAGE(AVAILABLE_MODES, 0) sends one AVAILABLE_MODES per mode (index from
1; param2 = i sends only the i-th); DEPLOY and SOAR carry
``MAV_MODE_PROPERTY_NOT_USER_SELECTABLE``. The set never changes, so
AVAILABLE_MODES_MONITOR is never sent (the spec: "only emitted after the first change").
CURRENT_MODE carries ``intended_custom_mode``: the mode the ground last commanded (0
until it commands one; DEPLOY, custom mode 0, cannot be commanded).
MAV_CMD_DO_SET_STANDARD_MODE becomes MAV_CMD_SAILPLANE_SET_MODE of the fitting mode;
a standard mode with no fit is answered ``MAV_RESULT_FAILED`` (the spec's answer).
HEARTBEAT carries ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``; MAVLink has no capability bit
for standard modes (pymavlink 2.4.50): a ground station finds them by asking.

Deep-space commands
-------------------
``SAILPLANE_COMMAND`` (dialect 42501) goes to a :class:`flight_sw.command_queue.CommandQueue`
(``radio.cmdq``): executed at most once per ``seq`` of each sender (the frame's source system
and component, each with its own sequence window), at its time tag, through the same path
as COMMAND_LONG (local commands here, else :meth:`Vehicle.command`), and never answered
with COMMAND_ACK. Every state change and every repeat of a known seq sends a
``SAILPLANE_COMMAND_STATUS`` (42502) at once, addressed to the command's sender (its
``target_system`` / ``target_component``); besides, one of the ``CMDQ_STAT_N`` most
recently changed statuses is sent again every 1/``CMDQ_STAT_HZ`` s of sim time, in turn,
so a status lost on the link comes round again. A refusal's text also goes as STATUSTEXT.

HIGH_LATENCY2 carries the queue's summary in its custom fields: ``custom0`` = commands
pending onboard (clamped to 127), ``custom1`` = low 8 bits of ``last_executed_seq``
(two's complement int8; -1 = none yet when the seq is UINT32_MAX), ``custom2`` = low 8
bits of the count of commands refused or expired (int8, wraps). ``failure_flags`` stays 0
(no HL_FAILURE_FLAG applies to the queue). The ``CMDQ_*`` parameters are optional in the
store (declared defaults otherwise).

Signing
-------
With a signing key (``--signing-key``, :mod:`protocols.signing`) every uplink frame must
carry a valid MAVLink 2 signature that is not a replay (:class:`protocols.signing.UplinkVerifier`:
per (system, component, link id) a window of the newest accepted timestamps). ``RAD_SIGN_ALL``
= 0 relaxes this for everything but ``SAILPLANE_COMMAND``: unsigned interactive protocols
(COMMAND_LONG, parameters, missions: MAVSDK cannot sign) are then accepted, signed frames
are still checked; the launcher allows 0 only on an ``interactive`` link and sets 1 on
``dte`` and ``relay``. A frame that fails is dropped before anything handles it (a command
cannot burn a seq, a forged HEARTBEAT cannot keep the link "up"), counted in
``stats.uplink_unsigned`` / ``uplink_bad_signature`` / ``uplink_replayed`` (and
``stats.commands_unsigned`` for SAILPLANE_COMMANDs among them), reported as the
``UPLINK_DROPPED`` event (SAILPLANE_EVENT + STATUSTEXT: the first, then every 100th) and
sent down in SYS_STATUS: ``errors_count1`` unsigned, ``errors_count2`` bad signature,
``errors_count3`` replayed (saturating at 65535). Without a key nothing is checked. The
window's floors persist across restarts (:meth:`RadioLink.signing_state`,
:meth:`RadioLink.restore_signing_state`, kept by :mod:`flight_sw.persist`).

Parameters travel with ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``: an INT32
parameter's bits sit in ``param_value``'s four bytes. MAVSDK uses byte-wise encoding
for every autopilot except ArduPilot, so this is what its param plugin expects.

Commands
--------
Handled here: SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL (510), REQUEST_MESSAGE
(512), REQUEST_AUTOPILOT_CAPABILITIES (520), DO_SET_MISSION_CURRENT (224),
DO_SET_PARAMETER (180: param1 the parameter's index, param2 the value; DENIED with the
reason when unknown or refused, PARAM_VALUE announces the change),
GET_HOME_POSITION (410, superseded by REQUEST_MESSAGE; MAVProxy sends it on connect), and
DO_SET_STANDARD_MODE (262) translated as above. Before any of them, a parameter a handler
reads as an integer (``_INTEGER_PARAMS``: the mode commands, MISSION_START, the local
ones) that is not finite, not integral or out of range is ``MAV_RESULT_DENIED`` with a
STATUSTEXT and counted (``stats.commands_bad_param``), on the COMMAND_LONG/INT and the
SAILPLANE_COMMAND path alike; so is a DO_SET_MODE with a custom sub mode (param3 other
than 0 or NaN: PX4 numbering, which would otherwise pick whichever SAILPLANE_MODE has the
main mode's number). Everything else goes to :meth:`Vehicle.command`, whose ``(MAV_RESULT, text)`` is sent back as
COMMAND_ACK (with a STATUSTEXT carrying ``text`` when the result is not ACCEPTED). A
COMMAND_INT reaches the vehicle in the COMMAND_LONG form: ``params[4:6]`` are degrees
for global frames (x, y / 1e7), metres for local frames (/ 1e4), as sent otherwise. A
repeated COMMAND_LONG (``confirmation`` > 0, same parameters) is answered with the
first result and not executed twice.

Bad input
---------
Nothing raises out of :meth:`RadioLink.poll`. Frames that do not parse are counted by the
link (mirrored in ``stats.rx_bad``); messages for another system or component are
ignored and counted (``stats.wrong_target``: routing rules forbid answering for
another system); out-of-range arguments get ``MAV_RESULT_DENIED``, unknown commands
``MAV_RESULT_UNSUPPORTED``, out-of-range or mistyped PARAM_SET the old value echoed plus
a STATUSTEXT; a handler that fails is counted (``stats.handler_errors``) and reported
in a STATUSTEXT.

Time
----
Every timer (stream schedules, link loss, mission re-requests) runs on the simulation
time given to :meth:`RadioLink.poll`; no wall clock is read.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from flight_sw.command_queue import CommandQueue, CommandStatus, State, sender_key
from flight_sw.events import Event, EventDef, EventLog, Severity
from flight_sw.mission import MissionProtocol, MissionStats, MissionStore
from flight_sw.params import PARAM_SET_REFUSED, PARAM_UNKNOWN, Param, ParamError, ParamStore
from flight_sw.radio_records import RecordService
from flight_sw.tlm_plan import REPEAT_EVENT, REPEAT_STATUS, TLM_PLAN, Plan, Request, frame_bytes, make_plan
from flight_sw.types import Mode, SensorFault, Telemetry
from protocols.events import encode_args
from protocols.mavlink import dialect
from protocols.signing import UplinkVerifier, Verdict

__all__ = ["CMD_REFUSED", "CMDQ_REFUSED", "EVENTS", "LINK_LOST", "LINK_UP", "MODES", "PARAMS",
           "RADIO_ERROR", "STREAMS", "UPLINK_DROPPED", "ModeInfo", "RadioLink", "RadioStats", "Stream", "Vehicle"]

CMD_REFUSED = EventDef(0x0101, "CMD_REFUSED", Severity.WARNING, "{text}",
                       "A COMMAND_LONG/INT was not accepted (COMMAND_ACK result other than ACCEPTED or "
                       "IN_PROGRESS): command, result (MAV_RESULT name), text (why).")
CMDQ_REFUSED = EventDef(0x0102, "CMDQ_REFUSED", Severity.WARNING, "cmd seq {seq}: {text}",
                        "A deep-space command was refused, expired or rejected as stale: seq, command, "
                        "state, text (why).")
UPLINK_DROPPED = EventDef(0x0103, "UPLINK_DROPPED", Severity.WARNING, "dropped {count} uplink frames: {reason}",
                          "Uplink frames failed the signature check (signing on) and were dropped: count so far "
                          "(all causes), reason of the latest (unsigned, bad signature, replayed). Reported for "
                          "the first, then every 100th; the counts by cause are in SYS_STATUS errors_count1..3.")
RADIO_ERROR = EventDef(0x0104, "RADIO_ERROR", Severity.ERROR, "{text}",
                       "An internal error in the radio (a handler or a telemetry builder raised): text. All are "
                       "counted; reported at most once per ERROR_TEXT_INTERVAL_US of sim time.")
LINK_LOST = EventDef(0x0105, "LINK_LOST", Severity.WARNING, "ground link lost: no heartbeat for {timeout_s:g} s",
                     "No ground-station HEARTBEAT within RAD_LOSS_S of sim time (told when the link returns).")
LINK_UP = EventDef(0x0106, "LINK_UP", Severity.INFO, "ground link up",
                   "A ground-station HEARTBEAT arrived: the first one, or the first after the link was lost.")
EVENTS = (CMD_REFUSED, CMDQ_REFUSED, UPLINK_DROPPED, RADIO_ERROR, LINK_LOST, LINK_UP)

PARAMS = (
    Param("RAD_LOSS_S", 5.0, "s", 0.5, 86400.0,
          "Link lost when no ground-station HEARTBEAT arrived for this much simulation time."),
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
    Param("RAD_EVT_N", 8, "", 0, 64,
          "SAILPLANE_EVENTs repeated: the most recent this many are sent again in turn (0: none), so that "
          "one lost on the link arrives later; the ground keeps the first copy of each.", integer=True),
    Param("RAD_EVT_HZ", 0.2, "Hz", 0.0, 10.0, "Rate of the SAILPLANE_EVENT repetition, in sim time (0: off)."),
    Param("RAD_SIGN_ALL", 1, "", 0, 1,
          "With a signing key: 1 = every uplink frame needs a valid, fresh signature; 0 = only SAILPLANE_COMMAND "
          "(unsigned interactive protocols allowed, for MAVSDK; the launcher allows 0 on interactive links only).",
          integer=True),
)

_d = dialect()
# SYS_STATUS onboard_control_sensors_health bit of each device the health monitor judges
_SENSOR_HEALTH_BITS = (
    (SensorFault.GYRO, _d.MAV_SYS_STATUS_SENSOR_3D_GYRO),
    (SensorFault.ACCEL, _d.MAV_SYS_STATUS_SENSOR_3D_ACCEL),
    (SensorFault.BARO, _d.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE),
    (SensorFault.AIRSPEED, _d.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE),
    (SensorFault.NAV, _d.MAV_SYS_STATUS_SENSOR_GPS),
)

#: Fastest stream a SET_MESSAGE_INTERVAL may ask for (1 kHz); faster is DENIED.
MIN_INTERVAL_US = 1000
#: PARAM_VALUEs sent per poll while answering PARAM_REQUEST_LIST (paces the burst).
PARAM_VALUES_PER_POLL = 8
#: Protocol version of this flight software, AUTOPILOT_VERSION.flight_sw_version
#: (major, minor, patch, FIRMWARE_VERSION_TYPE_DEV = 0).
FLIGHT_SW_VERSION = (0, 1, 0, 0)

#: Internal errors are reported in STATUSTEXT at most this often (sim µs); all are counted.
ERROR_TEXT_INTERVAL_US = 1_000_000

_MAV_COMP_ID_ALL = 0
_RESULT_NAMES = {v: e.name.removeprefix("MAV_RESULT_") for v, e in _d.enums["MAV_RESULT"].items()}
_STATUSTEXT_LEN = 50
_INT_TYPES = {  # MAV_PARAM_TYPE -> struct format of the value in the low bytes (byte-wise)
    _d.MAV_PARAM_TYPE_UINT8: "<B", _d.MAV_PARAM_TYPE_INT8: "<b",
    _d.MAV_PARAM_TYPE_UINT16: "<H", _d.MAV_PARAM_TYPE_INT16: "<h",
    _d.MAV_PARAM_TYPE_UINT32: "<I", _d.MAV_PARAM_TYPE_INT32: "<i",
}

CAPABILITIES = (
    _d.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _d.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _d.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | _d.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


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


@dataclass(frozen=True)
class ModeInfo:
    """One entry of AVAILABLE_MODES: a SAILPLANE_MODE as a ground station learns it."""

    mode: Mode
    name: str  # the dialect's SAILPLANE_MODE entry without its prefix
    standard_mode: int  # MAV_STANDARD_MODE; 0 (NON_STANDARD) where none fits
    selectable: bool  # False: the vehicle enters it itself (MAV_MODE_PROPERTY_NOT_USER_SELECTABLE)


#: Standard modes that fit ours (common.xml MAV_STANDARD_MODE): GLIDE holds the track it had
#: when entered (CRUISE: "level orientation and maintain current track"), LOITER circles a point
#: (ORBIT), MISSION flies the mission (MISSION). None fits DEPLOY, SOAR or SAFE (SAFE_RECOVERY
#: goes to a safe location; SAFE circles where it is). A glider holds no altitude in any mode.
_STANDARD_MODE_OF = {
    Mode.GLIDE: _d.MAV_STANDARD_MODE_CRUISE,
    Mode.LOITER: _d.MAV_STANDARD_MODE_ORBIT,
    Mode.MISSION: _d.MAV_STANDARD_MODE_MISSION,
}
#: DEPLOY happens once at release; SOAR is entered by MAV_CMD_SAILPLANE_DYNAMIC_SOARING.
_NOT_SELECTABLE = frozenset({Mode.DEPLOY, Mode.SOAR})
_SAILPLANE_MODE_ENUM = _d.enums["SAILPLANE_MODE"]

#: Every SAILPLANE_MODE in enum order: AVAILABLE_MODES index i + 1 is ``MODES[i]``.
MODES = tuple(
    ModeInfo(Mode(value), _SAILPLANE_MODE_ENUM[value].name.removeprefix("SAILPLANE_MODE_"),
             _STANDARD_MODE_OF.get(Mode(value), _d.MAV_STANDARD_MODE_NON_STANDARD), Mode(value) not in _NOT_SELECTABLE)
    for value in sorted(_SAILPLANE_MODE_ENUM) if not _SAILPLANE_MODE_ENUM[value].name.endswith("_ENUM_END"))
_MODE_OF_STANDARD = {info.standard_mode: info.mode for info in MODES if info.standard_mode}

#: Commands whose parameters are integers: (index, lowest, highest) of each. A value that is
#: not finite, not integral or out of range is DENIED (with a STATUSTEXT, counted in
#: ``stats.commands_bad_param``) before any handler converts it, on every command path.
_INTEGER_PARAMS: dict[int, tuple[tuple[int, int, int], ...]] = {
    _d.MAV_CMD_DO_SET_MODE: ((0, 0, 0xFF), (1, 0, 0xFFFFFFFF)),  # base_mode (uint8), custom_mode (uint32)
    _d.MAV_CMD_SAILPLANE_SET_MODE: ((0, 0, 0xFF),),
    _d.MAV_CMD_DO_SET_STANDARD_MODE: ((0, 0, 0xFF),),
    _d.MAV_CMD_MISSION_START: ((0, 0, 0xFFFF), (1, 0, 0xFFFF)),  # first, last item
    _d.MAV_CMD_DO_SET_MISSION_CURRENT: ((0, -1, 0xFFFF),),
    _d.MAV_CMD_SET_MESSAGE_INTERVAL: ((0, 0, 0xFFFFFF), (1, -1, 2**31 - 1)),
    _d.MAV_CMD_GET_MESSAGE_INTERVAL: ((0, 0, 0xFFFFFF),),
    _d.MAV_CMD_REQUEST_MESSAGE: ((0, 0, 0xFFFFFF),),
    _d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: ((0, 0, 1),),
    _d.MAV_CMD_DO_SET_PARAMETER: ((0, 0, 0xFFFF),),  # parameter index
}
#: Commands that select a mode when accepted: the mode they select (None: the one in the params).
_MODE_COMMANDS: dict[int, Mode | None] = {
    _d.MAV_CMD_DO_SET_MODE: None,
    _d.MAV_CMD_SAILPLANE_SET_MODE: None,
    _d.MAV_CMD_DO_SET_STANDARD_MODE: None,
    _d.MAV_CMD_MISSION_START: Mode.MISSION,
    _d.MAV_CMD_NAV_RETURN_TO_LAUNCH: Mode.LOITER,
    _d.MAV_CMD_NAV_LOITER_UNLIM: Mode.LOITER,
    _d.MAV_CMD_DO_REPOSITION: Mode.LOITER,
}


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
    mission: MissionStats = field(default_factory=MissionStats)


@dataclass
class _CommandRecord:
    params: tuple[float, ...]
    result: int
    progress: int


class RadioLink:
    """The radio-port MAVLink endpoint of the flight software.

    Parameters
    ----------
    link : protocols.link.Link
        Opened with our ids (its ``mav`` stamps ``system_id``/``component_id``).
    params : ParamStore
        Every flight-software parameter (the table served by the parameter protocol);
        must hold this module's and :mod:`flight_sw.mission`'s ``PARAMS``.
    vehicle : Vehicle
        The core: telemetry snapshots and command execution.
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
        self._verifier = UplinkVerifier(signing_key) if signing_key is not None else None
        self.params = params
        self.vehicle = vehicle
        self.mission = mission
        self.system_id = system_id
        self.component_id = component_id
        self.stats = RadioStats()
        self.missions = MissionProtocol(mission, params, self._send, self._report)
        self.stats.mission = self.missions.stats
        self._now_us = 0
        self._boot_us: int | None = None
        self._tel: Telemetry | None = None  # this poll's snapshot, fetched lazily
        self._tel_failed = False
        self._last_error_text_us: int | None = None
        self._override_us: dict[int, int] = {}  # msg id -> interval (-1 off); absent = param default
        self._next_due_us: dict[int, int] = {}
        self._last_ground_hb_us: int | None = None
        self._was_ok = False
        self._param_queue: deque[int] = deque()
        self._param_echo_pending = False  # inside PARAM_SET: on_change must not echo twice
        self._statustext_id = 0
        self._last_mission = (-1, -1)  # (store version, current seq) last announced
        self._last_mode: Mode | None = None  # mode last announced in CURRENT_MODE
        self._intended_mode = 0  # custom mode last commanded by the ground (CURRENT_MODE; 0 unknown)
        self._commands: dict[tuple[int, int, int], _CommandRecord] = {}
        self._in_progress: dict[int, tuple[int, int]] = {}  # command -> requester
        self.cmdq = CommandQueue(params, self._execute_queued)
        self._cmdq_next_repeat_us: int | None = None
        self._cmdq_cursor = 0
        self._sent_events: deque[Event] = deque(maxlen=64)  # the repetition cycle's material
        self._evt_next_repeat_us: int | None = None
        self._evt_cursor = 0
        self._handlers: dict[str, Callable[[Any], None]] = {
            "HEARTBEAT": self._handle_heartbeat,
            "PING": self._handle_ping,
            "COMMAND_LONG": self._handle_command_long,
            "COMMAND_INT": self._handle_command_int,
            "SAILPLANE_COMMAND": self._handle_sailplane_command,
            "PARAM_REQUEST_LIST": self._handle_param_request_list,
            "PARAM_REQUEST_READ": self._handle_param_request_read,
            "PARAM_SET": self._handle_param_set,
            "MISSION_COUNT": self._mission_handler(self.missions.handle_mission_count),
            "MISSION_ITEM_INT": self._mission_handler(self.missions.handle_mission_item_int),
            "MISSION_ITEM": self._mission_handler(self.missions.handle_mission_item),
            "MISSION_REQUEST_LIST": self._mission_handler(self.missions.handle_mission_request_list),
            "MISSION_REQUEST_INT": self._mission_handler(self.missions.handle_mission_request_int),
            "MISSION_REQUEST": self._mission_handler(self.missions.handle_mission_request),
            "MISSION_ACK": self._mission_handler(self.missions.handle_mission_ack),
            "MISSION_CLEAR_ALL": self._mission_handler(self.missions.handle_mission_clear_all),
            "MISSION_SET_CURRENT": self._mission_handler(self.missions.handle_mission_set_current),
        }
        self._builders: dict[int, Callable[[], Any]] = {
            _d.MAVLINK_MSG_ID_HEARTBEAT: self._build_heartbeat,
            _d.MAVLINK_MSG_ID_SYS_STATUS: self._build_sys_status,
            _d.MAVLINK_MSG_ID_ATTITUDE: self._build_attitude,
            _d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._build_global_position_int,
            _d.MAVLINK_MSG_ID_VFR_HUD: self._build_vfr_hud,
            _d.MAVLINK_MSG_ID_WIND_COV: self._build_wind_cov,
            _d.MAVLINK_MSG_ID_HOME_POSITION: self._build_home_position,
            _d.MAVLINK_MSG_ID_HIGH_LATENCY2: self._build_high_latency2,
            _d.MAVLINK_MSG_ID_SOARING_STATUS: self._build_soaring_status,
            _d.MAVLINK_MSG_ID_MISSION_CURRENT: self._build_mission_current,
            _d.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._build_autopilot_version,
            _d.MAVLINK_MSG_ID_CURRENT_MODE: self._build_current_mode,
        }
        self._streams = {s.msg_id: s for s in STREAMS}
        self._plan: Plan | None = None  # the telemetry plan; None: to be made again (a rate changed)
        self._plan_told: tuple[tuple[str, int], ...] | None = None  # the intervals last told by TLM_PLAN
        #: the record service (:mod:`flight_sw.radio_records`), once attach_records gave it a folder
        self.records: RecordService | None = None
        params.on_change(self._on_param_change)

    def attach_records(self, folder: Path) -> RecordService:
        """Store every telemetry record and event in ``folder`` and send them down as files
        (:mod:`flight_sw.radio_records`); the process does this when it has a state folder."""
        self.records = RecordService(folder, self.params, system_id=self.system_id, component_id=self.component_id,
                                     build=self._build, send=self._send, report=self._report)
        self._handlers["SAILPLANE_CFDP_PDU"] = lambda msg: self.records.handle_pdu(msg, self._now_us)  # type: ignore[union-attr]
        return self.records

    # -- public API ---------------------------------------------------------------

    def poll(self, now_us: int) -> None:
        """Handle everything received, run the timers, send what is due at ``now_us`` (sim µs)."""
        if now_us < self._now_us:  # time went backwards (a new run): restart the schedules
            self._next_due_us.clear()
        self._now_us = now_us
        if self._boot_us is None:
            self._boot_us = now_us
        self._tel = None
        self._tel_failed = False
        for msg in self.link.recv(0.0):
            self._dispatch(msg)
        self.stats.rx_bad = self.link.stats.rx_bad
        self._watch_link(now_us)
        self._guard(self.missions.update, now_us)
        self._guard(self._poll_command_queue, now_us)
        self._send_queued_params()
        self._tell_plan()
        self._announce_mission_changes()
        self._announce_mode_changes()
        self._send_due_streams()
        self._send_events()
        self._repeat_events(now_us)
        if self.records is not None:
            self._guard(self.records.poll, now_us)

    def link_ok(self, now_us: int) -> bool:
        """True if a ground-station HEARTBEAT arrived within ``RAD_LOSS_S`` of simulation time."""
        last = self._last_ground_hb_us
        return last is not None and now_us - last <= self.params["RAD_LOSS_S"] * 1e6

    def _watch_link(self, now_us: int) -> None:
        ok = self.link_ok(now_us)
        if self._was_ok and not ok:
            self.stats.link_losses += 1
            self._report(LINK_LOST, timeout_s=self.params["RAD_LOSS_S"])
        elif ok and not self._was_ok:
            self._report(LINK_UP)
        self._was_ok = ok

    def _report(self, definition: EventDef, **args: Any) -> None:
        """Log an occurrence of the radio's own (or the mission protocol's) event and send it at once."""
        self.events.emit(definition, self._now_us, **args)
        self._send_events()

    def _send_events(self) -> None:
        """Each occurrence in the log as SAILPLANE_EVENT then the STATUSTEXT of its format.

        Both go out at once like every reply, never through a stream schedule, so a slow
        deep-space link queues them (the link emulator's queue) instead of the radio skipping
        them; what the link drops is counted (``events_unsent`` here, sequence gaps on the ground).
        """
        log = self.events
        if log.overflowed != self.stats.events_overflowed:
            self.stats.events_overflowed = log.overflowed
        if not log.pending:
            return
        for event in log.drain():
            self._send_event(event)

    def _send_event(self, event: Event) -> None:
        dropped = getattr(self.link.stats, "tx_dropped", 0)
        msg = _event_message(event)
        self._send(msg)
        if self.records is not None:
            self._guard(self.records.store_message, msg, event.time_us)
        self.status_text(int(event.definition.severity), event.text)
        self.stats.events_sent += 1
        self._sent_events.append(event)
        if getattr(self.link.stats, "tx_dropped", 0) != dropped:
            self.stats.events_unsent += 1

    def _repeat_events(self, now_us: int) -> None:
        """One of the ``RAD_EVT_N`` most recent events again every 1/``RAD_EVT_HZ`` s, in turn."""
        n = int(self.params["RAD_EVT_N"]) if "RAD_EVT_N" in self.params else 0
        interval = self.plan.interval_us(REPEAT_EVENT)  # RAD_EVT_HZ, unless the budget cuts it
        if interval <= 0 or n <= 0 or not self._sent_events:
            self._evt_next_repeat_us = None
            return
        due = self._evt_next_repeat_us
        if due is None or due - now_us > interval:  # first time, a faster rate, or time went back
            due = self._evt_next_repeat_us = now_us + interval
        if now_us < due:
            return
        recent = list(self._sent_events)[-n:]
        self._evt_cursor %= len(recent)
        self._send(_event_message(recent[self._evt_cursor]))
        self._evt_cursor += 1
        self.stats.event_repeats += 1
        due += interval
        self._evt_next_repeat_us = due if due > now_us else now_us + interval

    def notify_mission_item_reached(self, seq: int) -> None:
        """Broadcast MISSION_ITEM_REACHED (guidance calls this when it passes an item)."""
        self.mission.reached_seq = seq
        self._send(_d.MAVLink_mission_item_reached_message(seq))

    def status_text(self, severity: int, text: str) -> None:
        """Send STATUSTEXT (MAV_SEVERITY); texts over 50 characters go in numbered chunks."""
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= _STATUSTEXT_LEN:
            self._send(_d.MAVLink_statustext_message(severity, raw, 0, 0))
            self.stats.statustexts += 1
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i:i + _STATUSTEXT_LEN] for i in range(0, len(raw), _STATUSTEXT_LEN)]
        for n, chunk in enumerate(chunks[:256]):
            self._send(_d.MAVLink_statustext_message(severity, chunk, self._statustext_id, n))
        if len(chunks[-1]) == _STATUSTEXT_LEN and len(chunks) < 256:  # spec: a full last chunk needs a terminator
            self._send(_d.MAVLink_statustext_message(severity, b"", self._statustext_id, len(chunks)))
        self.stats.statustexts += 1

    def command_finished(self, command: int, result: int, text: str = "") -> bool:
        """Final COMMAND_ACK of a command the vehicle answered IN_PROGRESS. False if none pending."""
        queued = self.cmdq.finish(command, result, self._now_us, text)
        if queued is not None:
            self._send_command_status(queued)
        requester = self._in_progress.pop(command, None)
        if requester is None:
            return queued is not None
        self._ack(command, result, requester, text=text)
        return True

    def command_progress(self, command: int, progress_pct: int) -> bool:
        """Another IN_PROGRESS COMMAND_ACK with ``progress`` (0..100) for a pending command."""
        requester = self._in_progress.get(command)
        if requester is None:
            return False
        self._ack(command, _d.MAV_RESULT_IN_PROGRESS, requester, progress=max(0, min(100, int(progress_pct))))
        return True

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
        rate_hz = self.params[stream.rate_param]
        return int(round(1e6 / rate_hz)) if rate_hz > 0 else -1

    @property
    def plan(self) -> Plan:
        """The telemetry plan (:mod:`flight_sw.tlm_plan`), made again after any change of a rate,
        the budget or a SET_MESSAGE_INTERVAL."""
        if self._plan is None:
            self._plan = self._make_plan()
        return self._plan

    def _make_plan(self) -> Plan:
        signing = getattr(getattr(self.link, "mav", None), "signing", None)
        signed = bool(getattr(signing, "sign_outgoing", False))
        ovh = int(self._param("RAD_DL_OVH_B", 0.0))

        def size(msg_id: int) -> int:
            return frame_bytes(msg_id, signed=signed, overhead_bytes=ovh)

        def every_us(rate_hz: float) -> int:
            return int(round(1e6 / rate_hz)) if rate_hz > 0 else -1

        requests = [Request(s.name, self.requested_interval_us(s.msg_id), size(s.msg_id), s.msg_id in self._override_us)
                    for s in STREAMS]
        requests.append(Request(REPEAT_STATUS, every_us(self.cmdq.param("CMDQ_STAT_HZ"))
                                if self.cmdq.param("CMDQ_STAT_N") > 0 else -1,
                                size(_d.MAVLINK_MSG_ID_SAILPLANE_COMMAND_STATUS)))
        requests.append(Request(REPEAT_EVENT, every_us(self._param("RAD_EVT_HZ", 0.0))
                                if self._param("RAD_EVT_N", 0.0) > 0 else -1,
                                size(_d.MAVLINK_MSG_ID_SAILPLANE_EVENT)))
        return make_plan(requests, self._param("RAD_DL_BPS", 0.0), self._param("RAD_DL_MARGIN", 0.0))

    def _param(self, name: str, default: float) -> float:
        return self.params[name] if name in self.params else default

    def _tell_plan(self) -> None:
        """TLM_PLAN when the plan changed: from the first poll with a budget, on every change after."""
        plan = self.plan
        if plan.budget_bps <= 0 and self._plan_told is None:
            return
        told = tuple((e.name, e.interval_us) for e in plan.entries)
        if told != self._plan_told:  # any interval changed, even if the totals did not
            self._plan_told = told
            self._report(TLM_PLAN, **plan.summary())

    # -- dispatch -----------------------------------------------------------------

    def _dispatch(self, msg: Any) -> None:
        name = msg.get_type()
        self.stats.rx_by_type[name] = self.stats.rx_by_type.get(name, 0) + 1
        if msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == self.component_id:
            self.stats.unhandled += 1  # our own frames looped back
            return
        if self._verifier is not None and not self._signature_accepted(msg, name):
            return
        if not self._for_us(msg):
            self.stats.wrong_target += 1
            return
        handler = self._handlers.get(name)
        if handler is None:
            self.stats.unhandled += 1
            return
        self._guard(handler, msg)

    def _signature_accepted(self, msg: Any, name: str) -> bool:
        """Signing on: False (counted, reported) if the frame must be dropped.

        Signed frames are always checked (a bad or replayed one is dropped even where an
        unsigned one would do); unsigned ones pass only for ``RAD_SIGN_ALL`` = 0 and not for
        SAILPLANE_COMMAND.
        """
        assert self._verifier is not None
        verdict = self._verifier.check(msg.get_msgbuf())
        if verdict is Verdict.OK:
            return True
        if verdict is Verdict.UNSIGNED and name != "SAILPLANE_COMMAND" and not self._sign_all():
            return True
        st = self.stats
        if verdict is Verdict.UNSIGNED:
            st.uplink_unsigned += 1
        elif verdict is Verdict.BAD_SIGNATURE:
            st.uplink_bad_signature += 1
        else:
            st.uplink_replayed += 1
        if name == "SAILPLANE_COMMAND" and verdict is not Verdict.REPLAYED:
            st.commands_unsigned += 1  # never queued: a forged frame must not burn a seq the station has not used yet
        n = st.uplink_unsigned + st.uplink_bad_signature + st.uplink_replayed
        if n == 1 or n % 100 == 0:
            self._report(UPLINK_DROPPED, count=n, reason=verdict.value)
        return False

    def signing_state(self) -> dict[str, int] | None:
        """The replay window's floors to persist (None without a key)."""
        return self._verifier.export_state() if self._verifier is not None else None

    def restore_signing_state(self, state: dict) -> None:
        """Resume: frames at or below the saved timestamps are replays (ValueError if malformed)."""
        if self._verifier is not None:
            self._verifier.restore_state(state)

    def _sign_all(self) -> bool:
        return "RAD_SIGN_ALL" not in self.params or int(self.params["RAD_SIGN_ALL"]) != 0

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
            self._report_error(f"radio: {type(exc).__name__}: {exc}")

    def _report_error(self, text: str) -> None:
        """Count an internal error; tell the ground at most once per ERROR_TEXT_INTERVAL_US of sim time."""
        self.stats.handler_errors += 1
        if self._last_error_text_us is not None and self._now_us - self._last_error_text_us < ERROR_TEXT_INTERVAL_US:
            return
        self._last_error_text_us = self._now_us
        try:
            self._report(RADIO_ERROR, text=text)
        except Exception:
            pass

    def _mission_handler(self, fn: Callable[[Any, int], None]) -> Callable[[Any], None]:
        return lambda msg: fn(msg, self._now_us)

    def _send(self, msg: Any) -> None:
        name = msg.get_type()
        self.stats.tx_by_type[name] = self.stats.tx_by_type.get(name, 0) + 1
        self.link.send(msg)

    # -- handlers: link -------------------------------------------------------------

    def _handle_heartbeat(self, msg: Any) -> None:
        if msg.type == _d.MAV_TYPE_GCS:
            self.stats.ground_heartbeats += 1
            self._last_ground_hb_us = self._now_us

    def _handle_ping(self, msg: Any) -> None:
        self._send(_d.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    # -- handlers: commands -----------------------------------------------------------

    def _handle_command_long(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, params, (msg.get_srcSystem(), msg.get_srcComponent()), msg.confirmation)

    def _handle_command_int(self, msg: Any) -> None:
        if msg.frame in (_d.MAV_FRAME_GLOBAL, _d.MAV_FRAME_GLOBAL_INT, _d.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                         _d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _d.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                         _d.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            x, y = msg.x * 1e-7, msg.y * 1e-7
        elif msg.frame in (_d.MAV_FRAME_LOCAL_NED, _d.MAV_FRAME_LOCAL_OFFSET_NED, _d.MAV_FRAME_LOCAL_ENU,
                           _d.MAV_FRAME_LOCAL_FRD, _d.MAV_FRAME_LOCAL_FLU, _d.MAV_FRAME_BODY_NED,
                           _d.MAV_FRAME_BODY_OFFSET_NED, _d.MAV_FRAME_BODY_FRD):
            x, y = msg.x * 1e-4, msg.y * 1e-4
        else:
            x, y = float(msg.x), float(msg.y)
        params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
        self._command(msg.command, params, (msg.get_srcSystem(), msg.get_srcComponent()), 0)

    def _command(self, command: int, params: tuple[float, ...], requester: tuple[int, int], confirmation: int) -> None:
        key = (requester[0], requester[1], command)
        record = self._commands.get(key)
        if confirmation > 0 and record is not None and _same_params(record.params, params):
            self.stats.commands_duplicate += 1  # a retransmission: answer again, do not execute twice
            self._ack(command, record.result, requester, progress=record.progress, count=False)
            return
        result, text, local = self._execute(command, params)
        if result == _d.MAV_RESULT_IN_PROGRESS:
            self._in_progress[command] = requester
        self._commands[key] = _CommandRecord(params, result, 0)
        if len(self._commands) > 256:
            self._commands.pop(next(iter(self._commands)))
        self._ack(command, result, requester, text=text)
        if local and result == _d.MAV_RESULT_ACCEPTED:
            self._after_local_command(command, params)

    def _execute(self, command: int, params: tuple[float, ...]) -> tuple[int, str, bool]:
        """The one execution path of COMMAND_LONG/INT and SAILPLANE_COMMAND: (result, text, local)."""
        bad = _bad_integer_param(command, params)
        if bad:
            self.stats.commands_bad_param += 1
            return _d.MAV_RESULT_DENIED, bad, False
        local = self._local_commands().get(command)
        if local is not None:
            result, text = local(params)
            return int(result), text, True
        vehicle_command, vehicle_params = command, params
        if command == _d.MAV_CMD_DO_SET_STANDARD_MODE:
            mode = _MODE_OF_STANDARD.get(int(params[0]))
            if mode is None:  # the spec's answer to a standard mode the vehicle does not support
                return _d.MAV_RESULT_FAILED, f"standard mode {int(params[0])} not supported (AVAILABLE_MODES)", False
            vehicle_command, vehicle_params = _d.MAV_CMD_SAILPLANE_SET_MODE, (float(mode),) + (0.0,) * 6
        try:
            result, text = self.vehicle.command(vehicle_command, vehicle_params, self._now_us)
        except Exception as exc:
            self.stats.handler_errors += 1  # explained in the ACK's / status's STATUSTEXT
            return _d.MAV_RESULT_FAILED, f"command {command} failed: {type(exc).__name__}: {exc}", False
        if int(result) == _d.MAV_RESULT_ACCEPTED and command in _MODE_COMMANDS:
            selected = _MODE_COMMANDS[command]
            self._intended_mode = int(vehicle_params[1] if command == _d.MAV_CMD_DO_SET_MODE else
                                      vehicle_params[0]) if selected is None else int(selected)
        return int(result), text, False

    # -- handlers: deep-space commands --------------------------------------------------

    def _handle_sailplane_command(self, msg: Any) -> None:
        # with a signing key the signature was checked in _dispatch (never queued without one)
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        for status in self.cmdq.receive(msg.seq, msg.command, params, msg.execute_at_usec,
                                        msg.time_reference, self._now_us,
                                        sender_key(msg.get_srcSystem(), msg.get_srcComponent())):
            self._send_command_status(status)

    def _execute_queued(self, command: int, params: tuple[float, ...], time_us: int) -> tuple[int, str]:
        result, text, local = self._execute(command, params)
        if local and result == _d.MAV_RESULT_ACCEPTED:
            self._after_local_command(command, params)
        return result, text

    def _poll_command_queue(self, now_us: int) -> None:
        for status in self.cmdq.poll(now_us):
            self._send_command_status(status)
        n = int(self.cmdq.param("CMDQ_STAT_N"))
        interval = self.plan.interval_us(REPEAT_STATUS)  # CMDQ_STAT_HZ, unless the budget cuts it
        if interval <= 0 or n <= 0:
            self._cmdq_next_repeat_us = None
            return
        due = self._cmdq_next_repeat_us
        if due is None or due - now_us > interval:  # first time, a faster rate, or time went back
            due = self._cmdq_next_repeat_us = now_us + interval
        if now_us < due:
            return
        recent = self.cmdq.recent(n)
        if recent:
            status = recent[self._cmdq_cursor % len(recent)]
            self._cmdq_cursor = (self._cmdq_cursor + 1) % len(recent)
            self._send_command_status(status, repeat=True)
        due += interval
        self._cmdq_next_repeat_us = due if due > now_us else now_us + interval

    def _send_command_status(self, status: CommandStatus, *, repeat: bool = False) -> None:
        if repeat:
            self.stats.command_status_repeats += 1
        else:
            self.stats.command_statuses += 1
            if status.text and status.state in (State.REFUSED, State.EXPIRED, State.REJECTED_STALE) \
                    and status.changed_us == self._now_us:
                self._report(CMDQ_REFUSED, seq=status.seq, command=status.command, state=status.state.name,
                             text=status.text)
        msg = _d.MAVLink_sailplane_command_status_message(
            status.changed_us, status.seq & 0xFFFFFFFF, status.command & 0xFFFF, int(status.state),
            status.result & 0xFF, int(status.reason), max(0, status.execute_at_us),
            self.cmdq.last_executed_seq & 0xFFFFFFFF, min(self.cmdq.pending, 0xFFFF),
            (status.sender >> 8) & 0xFF, status.sender & 0xFF)
        self._send(msg)
        if not repeat and self.records is not None:
            self._guard(self.records.store_message, msg, self._now_us)

    def _ack(self, command: int, result: int, requester: tuple[int, int], *, text: str = "",
             progress: int = 0, count: bool = True) -> None:
        if count:
            self.stats.commands_by_result[result] = self.stats.commands_by_result.get(result, 0) + 1
        self._send(_d.MAVLink_command_ack_message(command, result, progress, 0, requester[0], requester[1]))
        if text and result not in (_d.MAV_RESULT_ACCEPTED, _d.MAV_RESULT_IN_PROGRESS):
            self._report(CMD_REFUSED, command=command, result=_RESULT_NAMES.get(result, result), text=text)

    def _local_commands(self) -> dict[int, Callable[[tuple[float, ...]], tuple[int, str]]]:
        return {
            _d.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            _d.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            _d.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            _d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_autopilot_capabilities,
            _d.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_do_set_mission_current,
            _d.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home_position,
            _d.MAV_CMD_DO_SET_PARAMETER: self._cmd_do_set_parameter,
            _d.MAV_CMD_SAILPLANE_RECORD_CLOSE: self._cmd_record_close,
        }

    def _cmd_record_close(self, p: tuple[float, ...]) -> tuple[int, str]:
        if self.records is None:
            return _d.MAV_RESULT_UNSUPPORTED, "no record store (the flight software runs without --state-dir)"
        return self.records.close_now(self._now_us)

    def _cmd_set_message_interval(self, p: tuple[float, ...]) -> tuple[int, str]:
        msg_id, interval = _as_int(p[0]), _as_int(p[1])
        if msg_id is None or msg_id not in self._streams:
            return _d.MAV_RESULT_DENIED, f"SET_MESSAGE_INTERVAL: message {p[0]:g} is not a stream of this vehicle"
        if interval is None or interval < -1 or 0 < interval < MIN_INTERVAL_US:
            return _d.MAV_RESULT_DENIED, f"SET_MESSAGE_INTERVAL: interval {p[1]:g} us (-1, 0 or >= {MIN_INTERVAL_US})"
        if interval == 0:
            self._override_us.pop(msg_id, None)
        else:
            self._override_us[msg_id] = interval
        self._plan = None
        self._next_due_us[msg_id] = self._now_us
        return _d.MAV_RESULT_ACCEPTED, ""

    def _cmd_get_message_interval(self, p: tuple[float, ...]) -> tuple[int, str]:
        msg_id = _as_int(p[0])
        if msg_id is None or not 0 <= msg_id <= 0xFFFFFF:
            return _d.MAV_RESULT_DENIED, f"GET_MESSAGE_INTERVAL: bad message id {p[0]:g}"
        return _d.MAV_RESULT_ACCEPTED, ""

    def _cmd_request_message(self, p: tuple[float, ...]) -> tuple[int, str]:
        msg_id = _as_int(p[0])
        if msg_id == _d.MAVLINK_MSG_ID_AVAILABLE_MODES:
            index = _available_modes_index(p[1])
            if index is None:
                return _d.MAV_RESULT_DENIED, f"REQUEST_MESSAGE AVAILABLE_MODES: mode index {p[1]:g} (0 all, 1..{len(MODES)})"
            return _d.MAV_RESULT_ACCEPTED, ""
        if msg_id is None or msg_id not in self._builders:
            return _d.MAV_RESULT_DENIED, f"REQUEST_MESSAGE: message {p[0]:g} not available"
        if self._build(msg_id) is None:
            return _d.MAV_RESULT_TEMPORARILY_REJECTED, f"REQUEST_MESSAGE: message {msg_id} has no data yet"
        return _d.MAV_RESULT_ACCEPTED, ""

    def _cmd_request_autopilot_capabilities(self, p: tuple[float, ...]) -> tuple[int, str]:
        if _as_int(p[0]) != 1:
            return _d.MAV_RESULT_DENIED, "REQUEST_AUTOPILOT_CAPABILITIES: param1 must be 1"
        return _d.MAV_RESULT_ACCEPTED, ""

    def _cmd_get_home_position(self, p: tuple[float, ...]) -> tuple[int, str]:
        """The superseded form of REQUEST_MESSAGE(HOME_POSITION); MAVProxy sends it on connect."""
        return self._cmd_request_message((float(_d.MAVLINK_MSG_ID_HOME_POSITION),) + tuple(p[1:]))

    def _cmd_do_set_parameter(self, p: tuple[float, ...]) -> tuple[int, str]:
        """PARAM_SET as a command (param1 the parameter's index, param2 its value, SI): the deep-space
        path to a parameter, sequenced and time-tagged like any SAILPLANE_COMMAND. The new value
        is announced by PARAM_VALUE, as any change onboard."""
        index = int(p[0])
        if index >= len(self.params):
            self.stats.param_unknown += 1
            return _d.MAV_RESULT_DENIED, f"DO_SET_PARAMETER: index {index} unknown ({len(self.params)} parameters)"
        name = self.params.by_index(index).name
        try:
            self.params.set(name, p[1])
        except ParamError as exc:
            self.stats.param_sets_refused += 1
            return _d.MAV_RESULT_DENIED, f"DO_SET_PARAMETER: {exc}"
        self.stats.param_sets_ok += 1
        return _d.MAV_RESULT_ACCEPTED, ""

    def _cmd_do_set_mission_current(self, p: tuple[float, ...]) -> tuple[int, str]:
        seq = _as_int(p[0])
        if seq is None or not self.missions.set_current(seq):
            return _d.MAV_RESULT_DENIED, ""  # set_current already explained why
        return _d.MAV_RESULT_ACCEPTED, ""

    def _after_local_command(self, command: int, p: tuple[float, ...]) -> None:
        """Messages a local command promises, sent after its ACK (spec order)."""
        if command == _d.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0])
            self._send(_d.MAVLink_message_interval_message(msg_id, self.interval_us(msg_id)))
        elif command == _d.MAV_CMD_REQUEST_MESSAGE and int(p[0]) == _d.MAVLINK_MSG_ID_AVAILABLE_MODES:
            index = _available_modes_index(p[1])
            for i in range(1, len(MODES) + 1) if not index else (index,):
                self._send(_available_modes_message(i))
        elif command == _d.MAV_CMD_REQUEST_MESSAGE:
            msg = self._build(int(p[0]))
            if msg is not None:
                self._send(msg)
        elif command == _d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(self._build_autopilot_version())
        elif command == _d.MAV_CMD_GET_HOME_POSITION:
            self._after_local_command(_d.MAV_CMD_REQUEST_MESSAGE, (float(_d.MAVLINK_MSG_ID_HOME_POSITION),) + (0.0,) * 6)

    # -- handlers: parameters -------------------------------------------------------

    def _handle_param_request_list(self, msg: Any) -> None:
        self._param_queue.clear()
        self._param_queue.extend(range(len(self.params)))

    def _handle_param_request_read(self, msg: Any) -> None:
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                self._param_unknown(f"param index {msg.param_index} unknown ({len(self.params)} parameters)")
                return
            self._send_param(msg.param_index)
            return
        name = msg.param_id
        if name not in self.params:
            self._param_unknown(f"param {name!r} unknown")
            return
        self._send_param(self.params.index(name))

    def _handle_param_set(self, msg: Any) -> None:
        name = msg.param_id
        if name not in self.params:
            self._param_unknown(f"param set {name!r}: unknown parameter")
            return
        decl = self.params.declaration(name)
        index = self.params.index(name)
        try:
            value = _decode_param(decl, msg.param_value, msg.param_type)
            self._param_echo_pending = True
            try:
                self.params.set(name, value)
            finally:
                self._param_echo_pending = False
        except ParamError as exc:
            self.stats.param_sets_refused += 1
            self._report(PARAM_SET_REFUSED, name=name, text=str(exc))
            self._send_param(index)  # the old value: the spec's way of saying no
            return
        self.stats.param_sets_ok += 1
        if index in self._param_queue:
            self._param_queue.remove(index)
        self._send_param(index)

    def _param_unknown(self, text: str) -> None:
        self.stats.param_unknown += 1
        self._report(PARAM_UNKNOWN, text=text)

    def _on_param_change(self, name: str, value: float) -> None:
        self._plan = None  # a rate, the budget or the overhead may have changed
        if not self._param_echo_pending:  # changed onboard: tell the ground (spec)
            index = self.params.index(name)
            if index not in self._param_queue:
                self._param_queue.append(index)

    def _send_queued_params(self) -> None:
        for _ in range(min(PARAM_VALUES_PER_POLL, len(self._param_queue))):
            self._send_param(self._param_queue.popleft())

    def _send_param(self, index: int) -> None:
        decl = self.params.by_index(index)
        value, ptype = _encode_param(decl, self.params[decl.name])
        self._send(_d.MAVLink_param_value_message(decl.name.encode("ascii"), value, ptype, len(self.params), index))

    # -- telemetry --------------------------------------------------------------------

    def _telemetry(self) -> Telemetry | None:
        if self._tel is None and not self._tel_failed:
            try:
                self._tel = self.vehicle.telemetry()
            except Exception as exc:
                self._tel_failed = True
                self._report_error(f"radio: telemetry: {type(exc).__name__}: {exc}")
        return self._tel

    def _send_due_streams(self) -> None:
        now = self._now_us
        for msg_id in self._streams:
            interval = self.interval_us(msg_id)
            if interval <= 0:
                continue
            due = self._next_due_us.get(msg_id, now)
            if due - now > interval:  # the plan shortened the interval: not after the old one
                due = now
            if now < due:
                continue
            msg = self._build(msg_id)
            if msg is not None:
                self._send(msg)
            due += interval
            self._next_due_us[msg_id] = due if due > now else now + interval  # no bursts after a jump

    def _announce_mission_changes(self) -> None:
        state = (self.mission.version, self.mission.current_seq)
        if state != self._last_mission:
            if self._last_mission != (-1, -1):
                msg = self._build_mission_current()
                if msg is not None:
                    self._send(msg)
            self._last_mission = state

    def _announce_mode_changes(self) -> None:
        tel = self._telemetry()
        if tel is None or tel.mode == self._last_mode:
            return
        if self._last_mode is not None:  # spec: "emitted on any mode change"
            msg = self._build(_d.MAVLINK_MSG_ID_CURRENT_MODE)
            if msg is not None:
                self._send(msg)
        self._last_mode = tel.mode

    def _build(self, msg_id: int) -> Any:
        try:
            return self._builders[msg_id]()
        except Exception as exc:  # a telemetry value the message cannot carry
            self._report_error(f"radio: message {msg_id}: {type(exc).__name__}: {exc}")
            return None

    def _time_boot_ms(self) -> int:
        return ((self._now_us - (self._boot_us or 0)) // 1000) & 0xFFFFFFFF

    def _build_heartbeat(self) -> Any:
        tel = self._telemetry()
        mode = tel.mode if tel is not None else Mode.SAFE
        base = (_d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _d.MAV_MODE_FLAG_SAFETY_ARMED
                | _d.MAV_MODE_FLAG_STABILIZE_ENABLED | _BASE_MODE_BY_MODE.get(mode, 0))
        state = _d.MAV_STATE_CRITICAL if mode == Mode.SAFE else _d.MAV_STATE_ACTIVE
        return _d.MAVLink_heartbeat_message(_d.MAV_TYPE_FIXED_WING, _d.MAV_AUTOPILOT_GENERIC, base, int(mode), state, 3)

    def _build_sys_status(self) -> Any:
        tel = self._telemetry()
        est = tel.estimate if tel is not None else None
        s = _d
        present = (s.MAV_SYS_STATUS_SENSOR_3D_GYRO | s.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | s.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | s.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
                   | s.MAV_SYS_STATUS_SENSOR_GPS | s.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | s.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | s.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | s.MAV_SYS_STATUS_AHRS)
        health = present
        if est is None or not est.aligned:
            health &= ~s.MAV_SYS_STATUS_AHRS
        if est is None or not est.nav_valid:
            health &= ~(s.MAV_SYS_STATUS_SENSOR_GPS | s.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
        if est is not None and est.sensor_faults:
            # the sensor-health monitor's verdict (flight_sw.health): a failed device's bit
            for fault, bit in _SENSOR_HEALTH_BITS:
                if est.sensor_faults & fault:
                    health &= ~bit
        errors = min(self.link.stats.rx_bad, 0xFFFF)
        st = self.stats  # uplink frames dropped by the signature check, by cause (module docstring)
        unsigned, bad, replayed = (min(n, 0xFFFF) for n in (st.uplink_unsigned, st.uplink_bad_signature,
                                                            st.uplink_replayed))
        # No battery model on the wire: voltage UINT16_MAX, current and remaining -1 (unknown).
        return _d.MAVLink_sys_status_message(present, present, health, 0, 0xFFFF, -1, -1, 0, errors,
                                             unsigned, bad, replayed, 0)

    def _estimate(self) -> Any:
        tel = self._telemetry()
        return None if tel is None else tel.estimate

    def _build_attitude(self) -> Any:
        est = self._estimate()
        if est is None:
            return None
        r, p, y = est.euler_rad
        return _d.MAVLink_attitude_message(self._time_boot_ms(), r, p, y, *est.rates_body_rad_s)

    def _build_global_position_int(self) -> Any:
        tel = self._telemetry()
        est = tel.estimate if tel is not None else None
        if tel is None or est is None:
            return None
        home_alt = tel.home_alt_m if tel.home_alt_m is not None else est.alt_m
        vn, ve, vd = est.vel_ned_m_s
        return _d.MAVLink_global_position_int_message(
            self._time_boot_ms(), _deg_e7(est.lat_rad), _deg_e7(est.lon_rad), _clamp_i32(est.alt_m * 1000),
            _clamp_i32((est.alt_m - home_alt) * 1000), _clamp_i16(vn * 100), _clamp_i16(ve * 100),
            _clamp_i16(vd * 100), _cdeg(est.euler_rad[2]))

    def _build_vfr_hud(self) -> Any:
        est = self._estimate()
        if est is None:
            return None
        vn, ve, vd = est.vel_ned_m_s
        heading = int(round(math.degrees(est.euler_rad[2]))) % 360
        return _d.MAVLink_vfr_hud_message(est.airspeed_m_s, math.hypot(vn, ve), heading, 0, est.alt_m, -vd)

    def _build_wind_cov(self) -> Any:
        est = self._estimate()
        if est is None:
            return None
        var = est.wind_sigma_m_s**2
        wn, we, wd = est.wind_ned_m_s
        return _d.MAVLink_wind_cov_message(self._now_us, wn, we, wd, var, var, est.alt_m, est.wind_sigma_m_s,
                                           est.wind_sigma_m_s)

    def _build_home_position(self) -> Any:
        tel = self._telemetry()
        if tel is None or tel.home_lat_rad is None or tel.home_lon_rad is None or tel.home_alt_m is None:
            return None
        return _d.MAVLink_home_position_message(
            _deg_e7(tel.home_lat_rad), _deg_e7(tel.home_lon_rad), _clamp_i32(tel.home_alt_m * 1000),
            0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, self._now_us)

    def _build_high_latency2(self) -> Any:
        tel = self._telemetry()
        if tel is None:
            return None
        est = tel.estimate
        item = self.mission.current_item()
        if est is None:
            lat = lon = 0
            alt = airspeed = groundspeed = windspeed = climb = 0
            heading = wind_heading = eph = epv = 0
        else:
            vn, ve, vd = est.vel_ned_m_s
            wn, we, _ = est.wind_ned_m_s
            lat, lon = _deg_e7(est.lat_rad), _deg_e7(est.lon_rad)
            alt = _clamp(round(est.alt_m), -32768, 32767)
            heading = int(math.degrees(est.euler_rad[2]) % 360.0 / 2) % 180
            airspeed = _clamp(round(est.airspeed_m_s * 5), 0, 255)
            groundspeed = _clamp(round(math.hypot(vn, ve) * 5), 0, 255)
            windspeed = _clamp(round(math.hypot(wn, we) * 5), 0, 255)
            # Direction the wind blows from, as a weather report gives it.
            wind_heading = int(math.degrees(math.atan2(-we, -wn)) % 360.0 / 2) % 180
            eph = _clamp(round(est.position_sigma_m * 10), 0, 255)
            epv = _clamp(round(est.position_sigma_m * 10), 0, 255)
            climb = _clamp(round(-vd * 10), -128, 127)
        target = item.alt_amsl_m(tel.home_alt_m) if item is not None and item.is_global else None
        target_alt = _clamp(round(target), -32768, 32767) if target is not None else 0
        return _d.MAVLink_high_latency2_message(
            (self._now_us // 1000) & 0xFFFFFFFF, _d.MAV_TYPE_FIXED_WING, _d.MAV_AUTOPILOT_GENERIC, int(tel.mode),
            lat, lon, alt, target_alt, heading, 0, 0, 0, airspeed, 0, groundspeed, windspeed, wind_heading,
            eph, epv, 0, climb, -1, self.mission.current_seq & 0xFFFF, 0, *self._hl2_command_fields())

    def _hl2_command_fields(self) -> tuple[int, int, int]:
        """HIGH_LATENCY2 custom0..2: pending commands, last executed seq and refusals (low bytes, int8)."""
        q = self.cmdq
        refused = q.stats.expired + sum(q.stats.refused_by_reason.values())
        return min(q.pending, 127), _int8(q.last_executed_seq & 0xFF), _int8(refused & 0xFF)

    def _build_soaring_status(self) -> Any:
        tel = self._telemetry()
        if tel is None:
            return None
        est = tel.estimate
        nan = float("nan")
        return _d.MAVLink_soaring_status_message(
            tel.time_us, int(tel.mode),
            est.total_energy_j if est is not None else nan, est.energy_rate_w if est is not None else nan,
            est.wind_gradient_per_s if est is not None else nan,
            est.wind_gradient_sigma_per_s if est is not None else nan,
            tel.cycle_index, tel.cycle_phase, tel.planned_gain_j, tel.measured_gain_j)

    def _build_mission_current(self) -> Any:
        n = len(self.mission.items)
        tel = self._telemetry()
        if n == 0:
            state = _d.MISSION_STATE_NO_MISSION
        elif tel is not None and tel.mode == Mode.MISSION:
            state = _d.MISSION_STATE_ACTIVE
        elif self.mission.reached_seq == n - 1:
            state = _d.MISSION_STATE_COMPLETE
        elif self.mission.reached_seq >= 0:
            state = _d.MISSION_STATE_PAUSED
        else:
            state = _d.MISSION_STATE_NOT_STARTED
        in_mission = 1 if tel is not None and tel.mode == Mode.MISSION else 2
        return _d.MAVLink_mission_current_message(self.mission.current_seq, n if n else 0xFFFF, state, in_mission)

    def _build_current_mode(self) -> Any:
        tel = self._telemetry()
        if tel is None:
            return None
        return _d.MAVLink_current_mode_message(_STANDARD_MODE_OF.get(tel.mode, _d.MAV_STANDARD_MODE_NON_STANDARD),
                                               int(tel.mode), self._intended_mode)

    def _build_autopilot_version(self) -> Any:
        major, minor, patch, kind = FLIGHT_SW_VERSION
        version = major << 24 | minor << 16 | patch << 8 | kind
        return _d.MAVLink_autopilot_version_message(
            CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            self.system_id << 8 | self.component_id)


_BASE_MODE_BY_MODE = {
    Mode.DEPLOY: _d.MAV_MODE_FLAG_AUTO_ENABLED,
    Mode.GLIDE: _d.MAV_MODE_FLAG_GUIDED_ENABLED,
    Mode.LOITER: _d.MAV_MODE_FLAG_GUIDED_ENABLED,
    Mode.MISSION: _d.MAV_MODE_FLAG_AUTO_ENABLED | _d.MAV_MODE_FLAG_GUIDED_ENABLED,
    Mode.SOAR: _d.MAV_MODE_FLAG_AUTO_ENABLED,
    Mode.SAFE: _d.MAV_MODE_FLAG_AUTO_ENABLED,
}


def _event_message(event: Event) -> Any:
    """SAILPLANE_EVENT of one occurrence: time_boot_ms = HIL stamp / 1000, the log's sequence (16 bits)."""
    return _d.MAVLink_sailplane_event_message((event.time_us // 1000) & 0xFFFFFFFF, event.definition.id,
                                              event.seq & 0xFFFF, int(event.definition.severity),
                                              encode_args(event.args))


def _encode_param(decl: Param, value: float) -> tuple[float, int]:
    """(param_value, MAV_PARAM_TYPE) with byte-wise encoding of integers."""
    if decl.integer:
        bits = struct.pack("<i", int(value))
        return struct.unpack("<f", bits)[0], _d.MAV_PARAM_TYPE_INT32
    return float(value), _d.MAV_PARAM_TYPE_REAL32


def _decode_param(decl: Param, value: float, param_type: int) -> float:
    """A PARAM_SET value in SI units; ParamError if it cannot be this parameter's."""
    if param_type in _INT_TYPES:
        if not decl.integer:
            raise ParamError(f"{decl.name}: is REAL32, PARAM_SET said type {param_type}")
        raw = struct.pack("<f", value)
        fmt = _INT_TYPES[param_type]
        size = struct.calcsize(fmt)
        return float(struct.unpack(fmt, raw[:size])[0])
    if param_type == _d.MAV_PARAM_TYPE_REAL32 or param_type == 0:
        return decl.check(value)  # a REAL32 for an integer parameter must be integral (C-cast tools)
    raise ParamError(f"{decl.name}: unsupported PARAM_SET type {param_type}")


def _bad_integer_param(command: int, params: tuple[float, ...]) -> str:
    """Why an integer parameter of ``command`` cannot be used ("" if they all can)."""
    for index, lo, hi in _INTEGER_PARAMS.get(command, ()):
        value = params[index] if index < len(params) else 0.0
        if not math.isfinite(value) or value != int(value) or not lo <= value <= hi:
            return f"command {command}: param{index + 1} {value:g} must be an integer in {lo}..{hi}"
    if command == _d.MAV_CMD_DO_SET_MODE and len(params) > 2 and math.isfinite(params[2]) and params[2] != 0:
        # PX4 numbering (MAVSDK's Action.hold(): main mode 4 in param2, sub mode 3 in param3)
        # would otherwise select the SAILPLANE_MODE that happens to have that number.
        return (f"DO_SET_MODE: custom sub mode {params[2]:g}: sailplane modes have none; "
                f"param2 is the SAILPLANE_MODE (AVAILABLE_MODES)")
    return ""


def _available_modes_index(value: float) -> int | None:
    """REQUEST_MESSAGE param2 for AVAILABLE_MODES: 0 (or NaN, unset) all, else 1..len(MODES)."""
    if math.isnan(value):
        return 0
    index = _as_int(value)
    return index if index is not None and 0 <= index <= len(MODES) else None


def _available_modes_message(index: int) -> Any:
    """AVAILABLE_MODES for ``MODES[index - 1]`` (the spec indexes modes from 1)."""
    info = MODES[index - 1]
    properties = 0 if info.selectable else _d.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    return _d.MAVLink_available_modes_message(len(MODES), index, info.standard_mode, int(info.mode), properties,
                                              info.name.encode("ascii"))


def _int8(byte: int) -> int:
    return byte - 256 if byte > 127 else byte


def _as_int(value: float) -> int | None:
    if not math.isfinite(value) or value != int(value):
        return None
    return int(value)


def _same_params(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


def _clamp(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return 0
    return int(max(lo, min(hi, v)))


def _clamp_i32(v: float) -> int:
    return _clamp(round(v) if math.isfinite(v) else 0, -(2**31), 2**31 - 1)


def _clamp_i16(v: float) -> int:
    return _clamp(round(v) if math.isfinite(v) else 0, -32768, 32767)


def _deg_e7(angle_rad: float) -> int:
    return _clamp_i32(math.degrees(angle_rad) * 1e7) if math.isfinite(angle_rad) else 0


def _cdeg(angle_rad: float) -> int:
    if not math.isfinite(angle_rad):
        return 0xFFFF  # unknown
    return int(round(math.degrees(angle_rad) * 100)) % 36000
