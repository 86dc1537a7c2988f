"""The MAVLink parameter protocol over the flight software's :class:`flight_sw.params.ParamStore`.

Public surface
--------------
:class:`ParamService`
    Handles PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET; ``local_commands``:
    MAV_CMD_DO_SET_PARAMETER (180: param1 the parameter's index, param2 the value, SI);
    ``poll(now_us)`` sends the queued PARAM_VALUEs (at most :data:`PARAM_VALUES_PER_POLL`).
``PARAM_VALUES_PER_POLL``
    Pacing of a PARAM_REQUEST_LIST burst.

Parameters travel with ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``: an INT32
parameter's bits sit in ``param_value``'s four bytes. MAVSDK uses byte-wise encoding for
every autopilot except ArduPilot, so this is what its param plugin expects. An unknown id or
index is counted (``stats.param_unknown``) and reported (``PARAM_UNKNOWN``); an out-of-range
or mistyped PARAM_SET is counted (``stats.param_sets_refused``), reported
(``PARAM_SET_REFUSED``) and answered with the old value (the spec's way of saying no). A
parameter changed onboard (or by DO_SET_PARAMETER, the deep-space path: DENIED with the
reason when unknown or refused) is announced by PARAM_VALUE.
"""

from __future__ import annotations

import struct
from collections import deque
from typing import Any

from flight_sw.params import PARAM_SET_REFUSED, PARAM_UNKNOWN, Param, ParamError
from flight_sw.radio.interface import LocalCommand, RadioPort, Service
from protocols.mavlink import dialect

__all__ = ["PARAM_VALUES_PER_POLL", "ParamService"]

_d = dialect()

#: PARAM_VALUEs sent per poll while answering PARAM_REQUEST_LIST (paces the burst).
PARAM_VALUES_PER_POLL = 8
_INT_TYPES = {  # MAV_PARAM_TYPE -> struct format of the value in the low bytes (byte-wise)
    _d.MAV_PARAM_TYPE_UINT8: "<B", _d.MAV_PARAM_TYPE_INT8: "<b",
    _d.MAV_PARAM_TYPE_UINT16: "<H", _d.MAV_PARAM_TYPE_INT16: "<h",
    _d.MAV_PARAM_TYPE_UINT32: "<I", _d.MAV_PARAM_TYPE_INT32: "<i",
}


class ParamService(Service):
    """The parameter protocol (see the module docstring)."""

    def __init__(self, port: RadioPort) -> None:
        self._port = port
        self._params = port.params
        self._queue: deque[int] = deque()
        self._echo_pending = False  # inside PARAM_SET: on_change must not echo twice
        self.handlers = {
            "PARAM_REQUEST_LIST": self._handle_param_request_list,
            "PARAM_REQUEST_READ": self._handle_param_request_read,
            "PARAM_SET": self._handle_param_set,
        }
        self.local_commands = {_d.MAV_CMD_DO_SET_PARAMETER: LocalCommand(self._cmd_do_set_parameter)}
        self._params.on_change(self._on_param_change)

    def poll(self, now_us: int) -> None:
        for _ in range(min(PARAM_VALUES_PER_POLL, len(self._queue))):
            self._send_param(self._queue.popleft())

    def _handle_param_request_list(self, msg: Any) -> None:
        self._queue.clear()
        self._queue.extend(range(len(self._params)))

    def _handle_param_request_read(self, msg: Any) -> None:
        if msg.param_index >= 0:
            if msg.param_index >= len(self._params):
                self._unknown(f"param index {msg.param_index} unknown ({len(self._params)} parameters)")
                return
            self._send_param(msg.param_index)
            return
        name = msg.param_id
        if name not in self._params:
            self._unknown(f"param {name!r} unknown")
            return
        self._send_param(self._params.index(name))

    def _handle_param_set(self, msg: Any) -> None:
        name = msg.param_id
        params = self._params
        if name not in params:
            self._unknown(f"param set {name!r}: unknown parameter")
            return
        decl = params.declaration(name)
        index = params.index(name)
        try:
            value = _decode_param(decl, msg.param_value, msg.param_type)
            self._echo_pending = True
            try:
                params.set(name, value)
            finally:
                self._echo_pending = False
        except ParamError as exc:
            self._port.stats.param_sets_refused += 1
            self._port.report(PARAM_SET_REFUSED, name=name, text=str(exc))
            self._send_param(index)  # the old value: the spec's way of saying no
            return
        self._port.stats.param_sets_ok += 1
        if index in self._queue:
            self._queue.remove(index)
        self._send_param(index)

    def _cmd_do_set_parameter(self, p: tuple[float, ...]) -> tuple[int, str]:
        """PARAM_SET as a command (param1 the parameter's index, param2 its value, SI): the deep-space
        path to a parameter, sequenced and time-tagged like any SAILPLANE_COMMAND. The new value
        is announced by PARAM_VALUE, as any change onboard."""
        params, stats = self._params, self._port.stats
        index = int(p[0])
        if index >= len(params):
            stats.param_unknown += 1
            return _d.MAV_RESULT_DENIED, f"DO_SET_PARAMETER: index {index} unknown ({len(params)} parameters)"
        name = params.by_index(index).name
        try:
            params.set(name, p[1])
        except ParamError as exc:
            stats.param_sets_refused += 1
            return _d.MAV_RESULT_DENIED, f"DO_SET_PARAMETER: {exc}"
        stats.param_sets_ok += 1
        return _d.MAV_RESULT_ACCEPTED, ""

    def _unknown(self, text: str) -> None:
        self._port.stats.param_unknown += 1
        self._port.report(PARAM_UNKNOWN, text=text)

    def _on_param_change(self, name: str, value: float) -> None:
        if not self._echo_pending:  # changed onboard: tell the ground (spec)
            index = self._params.index(name)
            if index not in self._queue:
                self._queue.append(index)

    def _send_param(self, index: int) -> None:
        params = self._params
        decl = params.by_index(index)
        value, ptype = _encode_param(decl, params[decl.name])
        self._port.send(_d.MAVLink_param_value_message(decl.name.encode("ascii"), value, ptype, len(params), index))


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
