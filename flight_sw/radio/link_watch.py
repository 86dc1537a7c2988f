"""Link watch: the ground station's HEARTBEAT, link loss and return, PING.

Public surface
--------------
``PARAMS``
    ``RAD_LOSS_S``: the ground-heartbeat timeout.
``LINK_LOST``, ``LINK_UP``
    Events 0x0105, 0x0106.
:class:`LinkWatch`
    Handles HEARTBEAT and PING; ``link_ok(now_us)``; ``poll(now_us)`` reports a loss or a
    return (``stats.link_losses``, ``stats.ground_heartbeats``).

The link is up while a HEARTBEAT of type ``MAV_TYPE_GCS`` arrived within ``RAD_LOSS_S`` of
simulation time. A PING without a target is answered (one with a target is a reply to
someone's request and is not for us).
"""

from __future__ import annotations

from typing import Any

from flight_sw.events import EventDef, Severity
from flight_sw.params import Param
from flight_sw.radio.interface import RadioPort, Service
from protocols.mavlink import dialect

__all__ = ["LINK_LOST", "LINK_UP", "PARAMS", "LinkWatch"]

PARAMS = (
    Param("RAD_LOSS_S", 5.0, "s", 0.5, 86400.0,
          "Link lost when no ground-station HEARTBEAT arrived for this much simulation time."),
)

LINK_LOST = EventDef(0x0105, "LINK_LOST", Severity.WARNING, "ground link lost: no heartbeat for {timeout_s:g} s",
                     "No ground-station HEARTBEAT within RAD_LOSS_S of sim time (told when the link returns).")
LINK_UP = EventDef(0x0106, "LINK_UP", Severity.INFO, "ground link up",
                   "A ground-station HEARTBEAT arrived: the first one, or the first after the link was lost.")

_d = dialect()


class LinkWatch(Service):
    """The ground link's state from the ground station's HEARTBEATs, on simulation time."""

    def __init__(self, port: RadioPort) -> None:
        self._port = port
        self._last_ground_hb_us: int | None = None
        self._was_ok = False
        self.handlers = {"HEARTBEAT": self._handle_heartbeat, "PING": self._handle_ping}

    def link_ok(self, now_us: int) -> bool:
        """True if a ground-station HEARTBEAT arrived within ``RAD_LOSS_S`` of simulation time."""
        last = self._last_ground_hb_us
        return last is not None and now_us - last <= self._port.params["RAD_LOSS_S"] * 1e6

    def link_lost(self, now_us: int) -> bool:
        """True if the link was up (a ground HEARTBEAT arrived) and is not now: an outage, not a
        ground that never spoke."""
        return self._last_ground_hb_us is not None and not self.link_ok(now_us)

    def poll(self, now_us: int) -> None:
        ok = self.link_ok(now_us)
        if self._was_ok and not ok:
            self._port.stats.link_losses += 1
            self._port.report(LINK_LOST, timeout_s=self._port.params["RAD_LOSS_S"])
        elif ok and not self._was_ok:
            self._port.report(LINK_UP)
        self._was_ok = ok

    def _handle_heartbeat(self, msg: Any) -> None:
        if msg.type == _d.MAV_TYPE_GCS:
            self._port.stats.ground_heartbeats += 1
            self._last_ground_hb_us = self._port.now_us

    def _handle_ping(self, msg: Any) -> None:
        self._port.send(_d.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))
