"""The mission protocol on the radio: :class:`flight_sw.mission.MissionProtocol` plugged in as a service.

Public surface
--------------
:class:`MissionService`
    Handles MISSION_COUNT, MISSION_ITEM_INT, MISSION_ITEM, MISSION_REQUEST_LIST,
    MISSION_REQUEST_INT, MISSION_REQUEST, MISSION_ACK, MISSION_CLEAR_ALL,
    MISSION_SET_CURRENT (at the poll's sim time); ``local_commands``:
    MAV_CMD_DO_SET_MISSION_CURRENT (224); ``item_reached(seq)`` (MISSION_ITEM_REACHED);
    ``poll(now_us)`` runs the protocol's timers (item re-requests); ``protocol`` (the
    :class:`~flight_sw.mission.MissionProtocol`, its counters are ``stats.mission``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flight_sw.mission import MissionProtocol, MissionStore
from flight_sw.radio.interface import Handler, LocalCommand, RadioPort, Service
from flight_sw.radio.standard_modes import as_int
from protocols.mavlink import dialect

__all__ = ["MissionService"]

_d = dialect()


class MissionService(Service):
    """Mission upload, download, current item and MISSION_ITEM_REACHED."""

    def __init__(self, port: RadioPort, store: MissionStore) -> None:
        self._port = port
        self._store = store
        self.protocol = MissionProtocol(store, port.params, port.send, port.report)
        p = self.protocol
        self.handlers = {
            "MISSION_COUNT": self._at_now(p.handle_mission_count),
            "MISSION_ITEM_INT": self._at_now(p.handle_mission_item_int),
            "MISSION_ITEM": self._at_now(p.handle_mission_item),
            "MISSION_REQUEST_LIST": self._at_now(p.handle_mission_request_list),
            "MISSION_REQUEST_INT": self._at_now(p.handle_mission_request_int),
            "MISSION_REQUEST": self._at_now(p.handle_mission_request),
            "MISSION_ACK": self._at_now(p.handle_mission_ack),
            "MISSION_CLEAR_ALL": self._at_now(p.handle_mission_clear_all),
            "MISSION_SET_CURRENT": self._at_now(p.handle_mission_set_current),
        }
        self.local_commands = {_d.MAV_CMD_DO_SET_MISSION_CURRENT: LocalCommand(self._cmd_do_set_mission_current)}

    def poll(self, now_us: int) -> None:
        self.protocol.update(now_us)

    def item_reached(self, seq: int) -> None:
        """Broadcast MISSION_ITEM_REACHED (guidance calls this when it passes an item)."""
        self._store.reached_seq = seq
        self._port.send(_d.MAVLink_mission_item_reached_message(seq))

    def _at_now(self, fn: Callable[[Any, int], None]) -> Handler:
        return lambda msg: fn(msg, self._port.now_us)

    def _cmd_do_set_mission_current(self, p: tuple[float, ...]) -> tuple[int, str]:
        seq = as_int(p[0])
        if seq is None or not self.protocol.set_current(seq):
            return _d.MAV_RESULT_DENIED, ""  # set_current already explained why
        return _d.MAV_RESULT_ACCEPTED, ""
