"""Events down the radio: SAILPLANE_EVENT + STATUSTEXT, their repetition, internal errors.

Public surface
--------------
``PARAMS``
    ``RAD_EVT_N``, ``RAD_EVT_HZ``: the repetition of recent SAILPLANE_EVENTs.
``RADIO_ERROR``
    The radio's internal-error event (0x0104).
:class:`EventsService`
    ``report(definition, **args)`` (log and send at once), ``report_error(text)``,
    ``status_text(severity, text)``; ``poll(now_us)`` drains the log and runs the
    repetition; ``periodic``: the repetition's entry in the telemetry plan.

The flight software's :class:`~flight_sw.events.EventLog` is drained at every poll, and at
once when the radio reports one of its own: each occurrence goes down as ``SAILPLANE_EVENT``
(dialect 42503: time_boot_ms = HIL stamp / 1000, event id, the log's sequence number,
MAV_SEVERITY, the arguments as at most 40 bytes of JSON, :func:`protocols.events.encode_args`)
followed by the STATUSTEXT rendered from the event's format. Both are sent at once, like
replies, never through a stream schedule: on a slow deep-space link they wait in the link's
queue instead of being skipped. Besides, one of the ``RAD_EVT_N`` most recent SAILPLANE_EVENTs
is sent again every 1/``RAD_EVT_HZ`` s of sim time (as the plan grants it), in turn, so that
one the link lost arrives later (the ground keeps the first copy). Counted in ``stats``:
``events_sent``, ``event_repeats``, ``events_unsent`` (the link had no peer),
``events_overflowed`` (the log's backlog bound), ``statustexts``, ``handler_errors``.

Internal errors (a handler, a poll hook or a telemetry builder raised) are all counted and
reported as ``RADIO_ERROR`` at most once per :data:`ERROR_TEXT_INTERVAL_US` of sim time.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

from flight_sw.events import Event, EventDef, EventLog, Severity
from flight_sw.params import Param
from flight_sw.radio.interface import Periodic, RadioPort, Service
from flight_sw.rate_groups import RoundRobin
from flight_sw.tlm_plan import REPEAT_EVENT
from protocols.events import encode_args
from protocols.mavlink import dialect

__all__ = ["ERROR_TEXT_INTERVAL_US", "PARAMS", "RADIO_ERROR", "EventsService", "event_message"]

PARAMS = (
    Param("RAD_EVT_N", 8, "", 0, 64,
          "SAILPLANE_EVENTs repeated: the most recent this many are sent again in turn (0: none), so that "
          "one lost on the link arrives later; the ground keeps the first copy of each.", integer=True),
    Param("RAD_EVT_HZ", 0.2, "Hz", 0.0, 10.0, "Rate of the SAILPLANE_EVENT repetition, in sim time (0: off)."),
)

RADIO_ERROR = EventDef(0x0104, "RADIO_ERROR", Severity.ERROR, "{text}",
                       "An internal error in the radio (a handler or a telemetry builder raised): text. All are "
                       "counted; reported at most once per ERROR_TEXT_INTERVAL_US of sim time.")

#: Internal errors are reported in STATUSTEXT at most this often (sim µs); all are counted.
ERROR_TEXT_INTERVAL_US = 1_000_000

_d = dialect()
_STATUSTEXT_LEN = 50


def event_message(event: Event) -> Any:
    """SAILPLANE_EVENT of one occurrence: time_boot_ms = HIL stamp / 1000, the log's sequence (16 bits)."""
    return _d.MAVLink_sailplane_event_message((event.time_us // 1000) & 0xFFFFFFFF, event.definition.id,
                                              event.seq & 0xFFFF, int(event.definition.severity),
                                              encode_args(event.args))


class EventsService(Service):
    """The event reporter of the radio (see the module docstring)."""

    def __init__(self, port: RadioPort, log: EventLog) -> None:
        self._port = port
        self.log = log
        self._statustext_id = 0
        self._last_error_text_us: int | None = None
        self._sent: deque[Event] = deque(maxlen=64)  # the repetition cycle's material
        self._repeats = RoundRobin()  # the RAD_EVT_N most recent events, in turn
        #: the repetitions hold while this is true (the streams' RAD_DL_PAUSE rule; set by RadioLink)
        self.paused: Callable[[], bool] = lambda: False
        self.periodic = (Periodic(REPEAT_EVENT, _d.MAVLINK_MSG_ID_SAILPLANE_EVENT, self._requested_repeat_us),)

    def report(self, definition: EventDef, **args: Any) -> None:
        """Log an occurrence of the radio's own (or the mission protocol's) event and send it at once."""
        self.log.emit(definition, self._port.now_us, **args)
        self.send_pending()

    def report_error(self, text: str) -> None:
        """Count an internal error; tell the ground at most once per ERROR_TEXT_INTERVAL_US of sim time."""
        port = self._port
        port.stats.handler_errors += 1
        if self._last_error_text_us is not None and port.now_us - self._last_error_text_us < ERROR_TEXT_INTERVAL_US:
            return
        self._last_error_text_us = port.now_us
        try:
            self.report(RADIO_ERROR, text=text)
        except Exception:
            pass

    def status_text(self, severity: int, text: str) -> None:
        """Send STATUSTEXT (MAV_SEVERITY); texts over 50 characters go in numbered chunks."""
        send = self._port.send
        raw = text.encode("ascii", errors="replace")
        if len(raw) <= _STATUSTEXT_LEN:
            send(_d.MAVLink_statustext_message(severity, raw, 0, 0))
            self._port.stats.statustexts += 1
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i:i + _STATUSTEXT_LEN] for i in range(0, len(raw), _STATUSTEXT_LEN)]
        for n, chunk in enumerate(chunks[:256]):
            send(_d.MAVLink_statustext_message(severity, chunk, self._statustext_id, n))
        if len(chunks[-1]) == _STATUSTEXT_LEN and len(chunks) < 256:  # spec: a full last chunk needs a terminator
            send(_d.MAVLink_statustext_message(severity, b"", self._statustext_id, len(chunks)))
        self._port.stats.statustexts += 1

    def poll(self, now_us: int) -> None:
        self.send_pending()
        self._repeat(now_us)

    def send_pending(self) -> None:
        """Each occurrence in the log as SAILPLANE_EVENT then the STATUSTEXT of its format.

        Both go out at once like every reply, never through a stream schedule, so a slow
        deep-space link queues them (the link emulator's queue) instead of the radio skipping
        them; what the link drops is counted (``events_unsent`` here, sequence gaps on the ground).
        """
        log, stats = self.log, self._port.stats
        if log.overflowed != stats.events_overflowed:
            stats.events_overflowed = log.overflowed
        if not log.pending:
            return
        for event in log.drain():
            self._send_event(event)

    def _send_event(self, event: Event) -> None:
        port = self._port
        dropped = getattr(port.link_stats, "tx_dropped", 0)
        msg = event_message(event)
        port.send(msg)
        port.record(msg, event.time_us)  # an on-board record (its repetitions are not)
        self.status_text(int(event.definition.severity), event.text)
        port.stats.events_sent += 1
        self._sent.append(event)
        if getattr(port.link_stats, "tx_dropped", 0) != dropped:
            port.stats.events_unsent += 1

    def _requested_repeat_us(self) -> int:
        params = self._port.params
        rate_hz = params["RAD_EVT_HZ"] if "RAD_EVT_HZ" in params else 0.0
        n = params["RAD_EVT_N"] if "RAD_EVT_N" in params else 0.0
        return int(round(1e6 / rate_hz)) if n > 0 and rate_hz > 0 else -1

    def _repeat(self, now_us: int) -> None:
        """One of the ``RAD_EVT_N`` most recent events again every 1/``RAD_EVT_HZ`` s, in turn."""
        params = self._port.params
        n = int(params["RAD_EVT_N"]) if "RAD_EVT_N" in params else 0
        interval = self._port.plan_interval_us(REPEAT_EVENT)  # RAD_EVT_HZ, unless the budget cuts it
        if interval <= 0 or n <= 0 or not self._sent or self.paused():
            self._repeats.stop()
            return
        event = self._repeats.take(now_us, interval, list(self._sent)[-n:])
        if event is not None:
            self._port.send(event_message(event))
            self._port.stats.event_repeats += 1
