"""The deep-space command path: SAILPLANE_COMMAND into the command queue, statuses back.

Public surface
--------------
``CMDQ_REFUSED``
    Event 0x0102.
:class:`DeepSpace`
    Handles ``SAILPLANE_COMMAND``; ``queue`` (the :class:`flight_sw.command_queue.CommandQueue`,
    ``RadioLink.cmdq``); ``finished(command, result, text)`` for a queued command the vehicle
    answered IN_PROGRESS; ``summary()`` (HIGH_LATENCY2's custom fields); ``poll(now_us)``
    runs the queue and the status repetition; ``periodic``: the repetition's plan entry.

``SAILPLANE_COMMAND`` (dialect 42501) is executed at most once per ``seq`` of each sender
(the frame's source system and component, each with its own sequence window), at its time
tag, through the same path as COMMAND_LONG (the ``execute`` given: local commands, else
the vehicle), and never answered with COMMAND_ACK. With a signing key the frame's signature
was checked before it got here (:mod:`flight_sw.radio.signing`): an unsigned one is never
queued. Every state change and every repeat of a known seq sends a
``SAILPLANE_COMMAND_STATUS`` (42502) at once, addressed to the command's sender (its
``target_system`` / ``target_component``); besides, one of the ``CMDQ_STAT_N`` most recently
changed statuses is sent again every 1/``CMDQ_STAT_HZ`` s of sim time (as the plan grants
it), in turn, so a status lost on the link comes round again. A refusal's text also goes as
the ``CMDQ_REFUSED`` event. The ``CMDQ_*`` parameters are optional in the store (declared
defaults otherwise). Counted in ``stats.command_statuses`` and ``stats.command_status_repeats``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flight_sw.command_queue import CommandQueue, CommandStatus, Executor, State, sender_key
from flight_sw.events import EventDef, Severity
from flight_sw.radio.interface import Periodic, RadioPort, Service
from flight_sw.rate_groups import RoundRobin
from flight_sw.tlm_plan import REPEAT_STATUS
from protocols.mavlink import dialect

__all__ = ["CMDQ_REFUSED", "DeepSpace"]

CMDQ_REFUSED = EventDef(0x0102, "CMDQ_REFUSED", Severity.WARNING, "cmd seq {seq}: {text}",
                        "A deep-space command was refused, expired or rejected as stale: seq, command, "
                        "state, text (why).")

_d = dialect()


class DeepSpace(Service):
    """SAILPLANE_COMMAND and SAILPLANE_COMMAND_STATUS (see the module docstring)."""

    def __init__(self, port: RadioPort, execute: Executor) -> None:
        self._port = port
        self.queue = CommandQueue(port.params, execute)
        self._repeats = RoundRobin()  # the CMDQ_STAT_N most recent statuses, in turn
        #: the repetitions hold while this is true (the streams' RAD_DL_PAUSE rule; set by RadioLink)
        self.paused: Callable[[], bool] = lambda: False
        self.handlers = {"SAILPLANE_COMMAND": self._handle_sailplane_command}
        self.periodic = (Periodic(REPEAT_STATUS, _d.MAVLINK_MSG_ID_SAILPLANE_COMMAND_STATUS,
                                  self._requested_repeat_us),)

    def finished(self, command: int, result: int, text: str = "") -> bool:
        """A queued command the vehicle answered IN_PROGRESS ended: its status goes down. False if none."""
        status = self.queue.finish(command, result, self._port.now_us, text)
        if status is None:
            return False
        self._send_status(status)
        return True

    def summary(self) -> tuple[int, int, int]:
        """HIGH_LATENCY2 custom0..2: pending commands, last executed seq and refusals (low bytes, int8)."""
        q = self.queue
        refused = q.stats.expired + sum(q.stats.refused_by_reason.values())
        return min(q.pending, 127), _int8(q.last_executed_seq & 0xFF), _int8(refused & 0xFF)

    def poll(self, now_us: int) -> None:
        for status in self.queue.poll(now_us):
            self._send_status(status)
        n = int(self.queue.param("CMDQ_STAT_N"))
        interval = self._port.plan_interval_us(REPEAT_STATUS)  # CMDQ_STAT_HZ, unless the budget cuts it
        if interval <= 0 or n <= 0 or self.paused():
            # (an outage: repeats would queue in the radio ahead of the next fresh status; a
            # status change still goes, above)
            self._repeats.stop()
            return
        again = self._repeats.take(now_us, interval, self.queue.recent(n))
        if again is not None:
            self._send_status(again, repeat=True)

    def _requested_repeat_us(self) -> int:
        rate_hz = self.queue.param("CMDQ_STAT_HZ")
        if self.queue.param("CMDQ_STAT_N") <= 0 or rate_hz <= 0:
            return -1
        return int(round(1e6 / rate_hz))

    def _handle_sailplane_command(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        for status in self.queue.receive(msg.seq, msg.command, params, msg.execute_at_usec,
                                         msg.time_reference, self._port.now_us,
                                         sender_key(msg.get_srcSystem(), msg.get_srcComponent())):
            self._send_status(status)

    def _send_status(self, status: CommandStatus, *, repeat: bool = False) -> None:
        port = self._port
        if repeat:
            port.stats.command_status_repeats += 1
        else:
            port.stats.command_statuses += 1
            if status.text and status.state in (State.REFUSED, State.EXPIRED, State.REJECTED_STALE) \
                    and status.changed_us == port.now_us:
                port.report(CMDQ_REFUSED, seq=status.seq, command=status.command, state=status.state.name,
                            text=status.text)
        msg = _d.MAVLink_sailplane_command_status_message(
            status.changed_us, status.seq & 0xFFFFFFFF, status.command & 0xFFFF, int(status.state),
            status.result & 0xFF, int(status.reason), max(0, status.execute_at_us),
            self.queue.last_executed_seq & 0xFFFFFFFF, min(self.queue.pending, 0xFFFF),
            (status.sender >> 8) & 0xFF, status.sender & 0xFF)
        port.send(msg)
        if not repeat:
            port.record(msg, port.now_us)  # every change of state is an on-board record, not its repetitions


def _int8(byte: int) -> int:
    return byte - 256 if byte > 127 else byte
