"""The command service: COMMAND_LONG / COMMAND_INT, and the one execution path of every command.

Public surface
--------------
``CMD_REFUSED``
    Event 0x0101.
:class:`Commands`
    Handles COMMAND_LONG and COMMAND_INT; ``add_local_commands(table)`` (the other services'
    :class:`~flight_sw.radio.interface.LocalCommand` s, at wiring); ``execute(command,
    params)`` and ``execute_queued`` (the deep-space queue's executor): the checks, local
    commands, else the vehicle; ``finished`` / ``progress`` for a command the vehicle
    answered ``MAV_RESULT_IN_PROGRESS``; ``intended_mode`` (the custom mode the ground last
    commanded, CURRENT_MODE; persisted by :mod:`flight_sw.persist`).

Before any handler, a parameter a handler reads as an integer (the table below: the mode
commands, MISSION_START, the local ones) that is not finite, not integral or out of range is
``MAV_RESULT_DENIED`` with a STATUSTEXT and counted (``stats.commands_bad_param``), on the
COMMAND_LONG/INT and the SAILPLANE_COMMAND path alike; so is a DO_SET_MODE with a custom sub
mode (param3 other than 0 or NaN: PX4 numbering, which would otherwise pick whichever
SAILPLANE_MODE has the main mode's number). MAV_CMD_DO_SET_STANDARD_MODE becomes
MAV_CMD_SAILPLANE_SET_MODE of the fitting mode (:mod:`flight_sw.radio.standard_modes`); a
standard mode with no fit is ``MAV_RESULT_FAILED`` (the spec's answer). A local command
answers itself; everything else goes to :meth:`Vehicle.command`, whose ``(MAV_RESULT,
text)`` is sent back as COMMAND_ACK (with the ``CMD_REFUSED`` event carrying ``text`` when
the result is not ACCEPTED or IN_PROGRESS); a vehicle that raises is ``MAV_RESULT_FAILED``
(counted in ``stats.handler_errors``). A COMMAND_INT reaches the vehicle in the COMMAND_LONG
form: ``params[4:6]`` are degrees for global frames (x, y / 1e7), metres for local frames
(/ 1e4), as sent otherwise. A repeated COMMAND_LONG (``confirmation`` > 0, same parameters)
is answered with the first result and not executed twice (``stats.commands_duplicate``).
Results are counted in ``stats.commands_by_result``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flight_sw.events import EventDef, Severity
from flight_sw.radio.interface import LocalCommand, RadioPort, Service
from flight_sw.radio.standard_modes import MODE_OF_STANDARD
from flight_sw.types import Mode
from protocols.mavlink import dialect

__all__ = ["CMD_REFUSED", "Commands", "bad_integer_param"]

CMD_REFUSED = EventDef(0x0101, "CMD_REFUSED", Severity.WARNING, "{text}",
                       "A COMMAND_LONG/INT was not accepted (COMMAND_ACK result other than ACCEPTED or "
                       "IN_PROGRESS): command, result (MAV_RESULT name), text (why).")

_d = dialect()
_RESULT_NAMES = {v: e.name.removeprefix("MAV_RESULT_") for v, e in _d.enums["MAV_RESULT"].items()}
#: COMMAND_LONG retransmission memory: (system, component, command) of the most recent this many.
_COMMANDS_REMEMBERED = 256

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
_GLOBAL_FRAMES = frozenset({_d.MAV_FRAME_GLOBAL, _d.MAV_FRAME_GLOBAL_INT, _d.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                            _d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _d.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                            _d.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
_LOCAL_FRAMES = frozenset({_d.MAV_FRAME_LOCAL_NED, _d.MAV_FRAME_LOCAL_OFFSET_NED, _d.MAV_FRAME_LOCAL_ENU,
                           _d.MAV_FRAME_LOCAL_FRD, _d.MAV_FRAME_LOCAL_FLU, _d.MAV_FRAME_BODY_NED,
                           _d.MAV_FRAME_BODY_OFFSET_NED, _d.MAV_FRAME_BODY_FRD})


@dataclass
class _CommandRecord:
    params: tuple[float, ...]
    result: int
    progress: int


class Commands(Service):
    """COMMAND_LONG / COMMAND_INT and the execution path shared with the deep-space queue."""

    def __init__(self, port: RadioPort) -> None:
        self._port = port
        self.intended_mode = 0  # custom mode last commanded by the ground (CURRENT_MODE; 0 unknown)
        self._local: dict[int, LocalCommand] = {}
        self._commands: dict[tuple[int, int, int], _CommandRecord] = {}
        self._in_progress: dict[int, tuple[int, int]] = {}  # command -> requester
        self.handlers = {"COMMAND_LONG": self._handle_command_long, "COMMAND_INT": self._handle_command_int}

    def add_local_commands(self, table: Mapping[int, LocalCommand]) -> None:
        """Commands a service answers itself (ValueError if one is already taken)."""
        taken = set(table) & set(self._local)
        if taken:
            raise ValueError(f"local commands declared twice: {sorted(taken)}")
        self._local.update(table)

    # -- execution --------------------------------------------------------------------

    def execute(self, command: int, params: tuple[float, ...]) -> tuple[int, str, bool]:
        """The one execution path of COMMAND_LONG/INT and SAILPLANE_COMMAND: (result, text, local)."""
        bad = bad_integer_param(command, params)
        if bad:
            self._port.stats.commands_bad_param += 1
            return _d.MAV_RESULT_DENIED, bad, False
        local = self._local.get(command)
        if local is not None:
            result, text = local.run(params)
            return int(result), text, True
        vehicle_command, vehicle_params = command, params
        if command == _d.MAV_CMD_DO_SET_STANDARD_MODE:
            mode = MODE_OF_STANDARD.get(int(params[0]))
            if mode is None:  # the spec's answer to a standard mode the vehicle does not support
                return _d.MAV_RESULT_FAILED, f"standard mode {int(params[0])} not supported (AVAILABLE_MODES)", False
            vehicle_command, vehicle_params = _d.MAV_CMD_SAILPLANE_SET_MODE, (float(mode),) + (0.0,) * 6
        try:
            result, text = self._port.vehicle_command(vehicle_command, vehicle_params)
        except Exception as exc:
            self._port.stats.handler_errors += 1  # explained in the ACK's / status's STATUSTEXT
            return _d.MAV_RESULT_FAILED, f"command {command} failed: {type(exc).__name__}: {exc}", False
        if int(result) == _d.MAV_RESULT_ACCEPTED and command in _MODE_COMMANDS:
            selected = _MODE_COMMANDS[command]
            self.intended_mode = int(vehicle_params[1] if command == _d.MAV_CMD_DO_SET_MODE else
                                     vehicle_params[0]) if selected is None else int(selected)
        return int(result), text, False

    def execute_queued(self, command: int, params: tuple[float, ...], time_us: int) -> tuple[int, str]:
        """The command queue's executor: :meth:`execute`, then what an accepted local command promises."""
        result, text, local = self.execute(command, params)
        if local and result == _d.MAV_RESULT_ACCEPTED:
            self._after_local(command, params)
        return result, text

    def _after_local(self, command: int, params: tuple[float, ...]) -> None:
        after = self._local[command].after
        if after is not None:
            after(params)

    # -- COMMAND_LONG / COMMAND_INT ------------------------------------------------------

    def _handle_command_long(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, params, (msg.get_srcSystem(), msg.get_srcComponent()), msg.confirmation)

    def _handle_command_int(self, msg: Any) -> None:
        if msg.frame in _GLOBAL_FRAMES:
            x, y = msg.x * 1e-7, msg.y * 1e-7
        elif msg.frame in _LOCAL_FRAMES:
            x, y = msg.x * 1e-4, msg.y * 1e-4
        else:
            x, y = float(msg.x), float(msg.y)
        params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
        self._command(msg.command, params, (msg.get_srcSystem(), msg.get_srcComponent()), 0)

    def _command(self, command: int, params: tuple[float, ...], requester: tuple[int, int], confirmation: int) -> None:
        key = (requester[0], requester[1], command)
        record = self._commands.get(key)
        if confirmation > 0 and record is not None and _same_params(record.params, params):
            self._port.stats.commands_duplicate += 1  # a retransmission: answer again, do not execute twice
            self._ack(command, record.result, requester, progress=record.progress, count=False)
            return
        result, text, local = self.execute(command, params)
        if result == _d.MAV_RESULT_IN_PROGRESS:
            self._in_progress[command] = requester
        self._commands[key] = _CommandRecord(params, result, 0)
        if len(self._commands) > _COMMANDS_REMEMBERED:
            self._commands.pop(next(iter(self._commands)))
        self._ack(command, result, requester, text=text)
        if local and result == _d.MAV_RESULT_ACCEPTED:
            self._after_local(command, params)

    def finished(self, command: int, result: int, text: str = "") -> bool:
        """Final COMMAND_ACK of a command the vehicle answered IN_PROGRESS. False if none pending."""
        requester = self._in_progress.pop(command, None)
        if requester is None:
            return False
        self._ack(command, result, requester, text=text)
        return True

    def progress(self, command: int, progress_pct: int) -> bool:
        """Another IN_PROGRESS COMMAND_ACK with ``progress`` (0..100) for a pending command."""
        requester = self._in_progress.get(command)
        if requester is None:
            return False
        self._ack(command, _d.MAV_RESULT_IN_PROGRESS, requester, progress=max(0, min(100, int(progress_pct))))
        return True

    def _ack(self, command: int, result: int, requester: tuple[int, int], *, text: str = "",
             progress: int = 0, count: bool = True) -> None:
        stats = self._port.stats
        if count:
            stats.commands_by_result[result] = stats.commands_by_result.get(result, 0) + 1
        self._port.send(_d.MAVLink_command_ack_message(command, result, progress, 0, requester[0], requester[1]))
        if text and result not in (_d.MAV_RESULT_ACCEPTED, _d.MAV_RESULT_IN_PROGRESS):
            self._port.report(CMD_REFUSED, command=command, result=_RESULT_NAMES.get(result, result), text=text)


def bad_integer_param(command: int, params: tuple[float, ...]) -> str:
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


def _same_params(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))
