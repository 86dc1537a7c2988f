"""Mission storage and the vehicle side of the MAVLink mission protocol.

Public surface
--------------
``PARAMS``
    ``MIS_ACC_RAD`` (default waypoint acceptance radius), ``MIS_ITEM_TMO_S`` and
    ``MIS_RETRIES`` (vehicle-side re-request of mission items during an upload).
:class:`MissionItem`
    One stored item, exactly what ``MISSION_ITEM_INT`` carries (integer lat/lon in
    degE7 for global frames), with ``lat_rad``/``lon_rad``/``alt_m`` helpers and
    ``alt_amsl_m(home_alt_m)`` (above the areoid, whatever the frame).
:class:`MissionStore`
    The accepted mission: ``items``, ``current_seq``, ``version``; ``set_items``,
    ``clear``, ``set_current``, ``acceptance_radius_m``. Guidance reads it and moves
    ``current_seq``; the radio broadcasts the change.
:class:`MissionProtocol`
    Upload, download, clear and set-current state machines (MAVLink mission protocol,
    https://mavlink.io/en/services/mission.html), driven by :class:`flight_sw.radio.RadioLink`.
    Handlers are named after the message they handle; :meth:`MissionProtocol.update`
    runs the item re-request timer on **simulation** time.

Protocol choices
----------------
- Only ``MAV_MISSION_TYPE_MISSION`` is stored. Uploads of fence or rally points are
  refused with ``MAV_MISSION_UNSUPPORTED``; their download answers ``MISSION_COUNT`` 0
  (there are none), so ground stations that ask for them on connect are satisfied.
- An upload replaces the mission only when its last item was accepted; any error or
  exhausted retries leaves the stored mission exactly as it was (spec: "Mission update
  must be robust").
- The vehicle asks for items with ``MISSION_REQUEST_INT`` (the spec); once a ground
  station answered with the deprecated ``MISSION_ITEM`` it is asked with
  ``MISSION_REQUEST`` for the rest of that transfer. Legacy items are converted to the
  ``_INT`` form on arrival (global frames to their ``_INT`` variants, degE7).
- Download answers ``MISSION_REQUEST_INT`` with ``MISSION_ITEM_INT`` and the legacy
  ``MISSION_REQUEST`` with ``MISSION_ITEM``, since a tool that asks the legacy way
  (pymavlink's ``mavwp``-based tools) expects the legacy answer.
- Global frames: ``MAV_FRAME_GLOBAL`` (0) and ``MAV_FRAME_GLOBAL_RELATIVE_ALT`` (3), the
  frames the mission protocol specifies, and their superseded synonyms
  ``MAV_FRAME_GLOBAL_INT`` (5) and ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT`` (6) are accepted
  in MISSION_ITEM_INT and MISSION_ITEM. An item is stored with the frame it was sent in and
  a download returns it unchanged (MAVProxy and QGroundControl send 0 and 3, MAVSDK sends 6
  and refuses anything else on download). In MISSION_ITEM_INT ``x``/``y`` are degE7 in
  every frame; a legacy MISSION_ITEM's float degrees are stored as degE7, and a legacy
  download of a 5/6 item says 0/3 (a float message has no business with an ``_INT`` frame).
  The terrain frames (10, 11) are refused with ``MAV_MISSION_UNSUPPORTED_FRAME``: there is
  no terrain model onboard.
- Altitudes: frame 0/5 is above the areoid (Mars' "MSL"); frame 3/6 is above home, and
  home is the navigation origin, the estimator's first GPS fix (the release point, the
  HOME_POSITION the radio sends). The glider cannot hold an altitude, so an item's
  altitude is reported (HIGH_LATENCY2 ``target_altitude``, above the areoid), not flown.
- Seq 0 is a mission item like any other (PX4 convention), not a home position: the home
  item 0 of a QGC WPL file (MAVProxy) is flown as a waypoint at the release point.
- Timeouts: the spec recommends 250 ms between item requests and 5 retries. The
  vehicle's timer runs on simulation time, and in lockstep simulation time runs up to
  ~30x faster than the wall clock of a ground partner, so the default item timeout
  is the spec's general 1500 ms rather than 250 ms (``MIS_ITEM_TMO_S``).
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import Any

from flight_sw.events import EventDef, Severity
from flight_sw.params import Param, ParamStore
from protocols.mavlink import dialect

__all__ = [
    "EVENTS",
    "MISSION_COMPLETE",
    "MISSION_ITEM_REACHED",
    "MISSION_REFUSED",
    "MISSION_SET_CURRENT_REFUSED",
    "PARAMS",
    "MAX_ITEMS",
    "SUPPORTED_COMMANDS",
    "MissionItem",
    "MissionProtocol",
    "MissionStats",
    "MissionStore",
    "item_from_message",
    "validate_item",
]

PARAMS = (
    Param("MIS_ACC_RAD", 200.0, "m", 1.0, 5000.0,
          "Waypoint acceptance radius when a NAV_WAYPOINT item gives none (param2 = 0). "
          "A 40 m/s sailplane turns on a ~430 m radius at 45 deg bank in Mars gravity."),
    Param("MIS_ITEM_TMO_S", 1.5, "s", 0.05, 600.0,
          "Upload: simulation time the vehicle waits for a requested mission item before re-requesting it."),
    Param("MIS_RETRIES", 5, "", 0, 20,
          "Upload: re-requests of one item before the transfer is cancelled (mission unchanged).",
          integer=True),
)

MISSION_ITEM_REACHED = EventDef(0x0401, "MISSION_ITEM_REACHED", Severity.INFO, "mission item {seq} reached",
                                "The vehicle passed a mission item within its acceptance radius: seq.")
MISSION_COMPLETE = EventDef(0x0402, "MISSION_COMPLETE", Severity.INFO, "mission complete: {count} items",
                            "The last position item was reached (or none was left): the vehicle loiters.")
MISSION_REFUSED = EventDef(0x0403, "MISSION_REFUSED", Severity.WARNING, "{reason}",
                           "A mission upload or transfer was refused or failed (MISSION_ACK other than "
                           "ACCEPTED): result (MAV_MISSION_RESULT), reason.")
MISSION_SET_CURRENT_REFUSED = EventDef(0x0404, "MISSION_SET_CURRENT_REFUSED", Severity.WARNING,
                                       "set current mission item {seq} refused: mission has {count} items",
                                       "MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT named no item: seq, count.")
EVENTS = (MISSION_ITEM_REACHED, MISSION_COMPLETE, MISSION_REFUSED, MISSION_SET_CURRENT_REFUSED)

#: Storage limit (items); an upload with more is refused with MAV_MISSION_NO_SPACE.
MAX_ITEMS = 1000

_d = dialect()
_MISSION_RESULT_NAMES = {v: e.name.removeprefix("MAV_MISSION_") for v, e in _d.enums["MAV_MISSION_RESULT"].items()}

#: Item commands the flight software accepts in a mission; others get MAV_MISSION_UNSUPPORTED.
SUPPORTED_COMMANDS = frozenset({
    _d.MAV_CMD_NAV_WAYPOINT,
    _d.MAV_CMD_NAV_LOITER_UNLIM,
    _d.MAV_CMD_NAV_LOITER_TURNS,
    _d.MAV_CMD_NAV_LOITER_TIME,
    _d.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    _d.MAV_CMD_NAV_LOITER_TO_ALT,
    _d.MAV_CMD_NAV_DELAY,
    _d.MAV_CMD_DO_JUMP,
    _d.MAV_CMD_DO_CHANGE_SPEED,
    _d.MAV_CMD_IMAGE_START_CAPTURE,
    _d.MAV_CMD_IMAGE_STOP_CAPTURE,
    _d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING,
    _d.MAV_CMD_SAILPLANE_SET_MODE,
})

#: Altitude above home (relative) rather than above the areoid.
_RELATIVE_FRAMES = frozenset({_d.MAV_FRAME_GLOBAL_RELATIVE_ALT, _d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_GLOBAL_FRAMES = frozenset({_d.MAV_FRAME_GLOBAL, _d.MAV_FRAME_GLOBAL_INT}) | _RELATIVE_FRAMES
#: Frames stored: global (absolute or relative to home altitude) and "no position".
_SUPPORTED_FRAMES = _GLOBAL_FRAMES | {_d.MAV_FRAME_MISSION}
_TERRAIN_FRAMES = frozenset({_d.MAV_FRAME_GLOBAL_TERRAIN_ALT, _d.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
#: The superseded _INT synonyms, as a legacy MISSION_ITEM names them.
_INT_TO_FLOAT_FRAME = {
    _d.MAV_FRAME_GLOBAL_INT: _d.MAV_FRAME_GLOBAL,
    _d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: _d.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    _d.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: _d.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
_LOCAL_FRAMES = frozenset({_d.MAV_FRAME_LOCAL_NED, _d.MAV_FRAME_LOCAL_OFFSET_NED, _d.MAV_FRAME_LOCAL_ENU,
                           _d.MAV_FRAME_LOCAL_FRD, _d.MAV_FRAME_LOCAL_FLU, _d.MAV_FRAME_BODY_NED,
                           _d.MAV_FRAME_BODY_OFFSET_NED, _d.MAV_FRAME_BODY_FRD})
_INT32_MAX = 2**31 - 1
_MISSION = _d.MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it.

    For global frames ``x``/``y`` are latitude/longitude in degE7 and ``z`` the altitude
    in m (above the areoid, or above home for the relative frames 3 and 6); for
    ``MAV_FRAME_MISSION`` they are the command's param5..7 as sent.
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # degE7 latitude (global frames)
    y: int = 0  # degE7 longitude (global frames)
    z: float = 0.0  # m
    mission_type: int = _MISSION

    @property
    def is_global(self) -> bool:
        return self.frame in _GLOBAL_FRAMES

    @property
    def relative_alt(self) -> bool:
        """True if ``alt_m`` is above home rather than above the areoid."""
        return self.frame in _RELATIVE_FRAMES

    def alt_amsl_m(self, home_alt_m: float | None) -> float | None:
        """Altitude above the areoid (m); None for a relative item while home is unknown."""
        if not self.relative_alt:
            return float(self.z)
        return None if home_alt_m is None else home_alt_m + float(self.z)

    @property
    def lat_rad(self) -> float:
        return math.radians(self.x * 1e-7)

    @property
    def lon_rad(self) -> float:
        return math.radians(self.y * 1e-7)

    @property
    def alt_m(self) -> float:
        return float(self.z)

    def to_int_message(self, target_system: int, target_component: int, current: int | None = None) -> Any:
        """The MISSION_ITEM_INT carrying this item."""
        return _d.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command,
            self.current if current is None else current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type)

    def to_float_message(self, target_system: int, target_component: int, current: int | None = None) -> Any:
        """The deprecated MISSION_ITEM (float degrees for global frames)."""
        if self.frame in _GLOBAL_FRAMES or self.frame in _TERRAIN_FRAMES:
            frame, x, y = _INT_TO_FLOAT_FRAME.get(self.frame, self.frame), self.x * 1e-7, self.y * 1e-7
        else:
            frame, x, y = self.frame, float(self.x), float(self.y)
        return _d.MAVLink_mission_item_message(
            target_system, target_component, self.seq, frame, self.command,
            self.current if current is None else current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, x, y, self.z, self.mission_type)


def item_from_message(msg: Any) -> MissionItem:
    """A :class:`MissionItem` from a MISSION_ITEM_INT or a legacy MISSION_ITEM.

    The frame is kept as sent; x/y of MISSION_ITEM_INT are degE7 in every global frame,
    legacy float degrees are scaled to degE7. A non-finite or out-of-int32 legacy
    coordinate is stored as ``INT32_MAX`` so that :func:`validate_item` refuses it with
    the right parameter error.
    """
    mission_type = getattr(msg, "mission_type", _MISSION)
    if msg.get_type() == "MISSION_ITEM_INT":
        frame, x, y = msg.frame, int(msg.x), int(msg.y)
    else:
        frame = msg.frame
        if frame in _GLOBAL_FRAMES or frame in _TERRAIN_FRAMES:
            x, y = _to_int(msg.x, 1e7), _to_int(msg.y, 1e7)
        elif frame in _LOCAL_FRAMES:
            x, y = _to_int(msg.x, 1e4), _to_int(msg.y, 1e4)  # spec: local metres x 1E4 in int fields
        else:
            x, y = _to_int(msg.x, 1.0), _to_int(msg.y, 1.0)
    return MissionItem(seq=msg.seq, frame=frame, command=msg.command, current=msg.current,
                       autocontinue=msg.autocontinue, param1=msg.param1, param2=msg.param2,
                       param3=msg.param3, param4=msg.param4, x=x, y=y, z=float(msg.z),
                       mission_type=mission_type)


def _to_int(value: float, scale: float) -> int:
    if not math.isfinite(value) or abs(value * scale) > _INT32_MAX:
        return _INT32_MAX
    return int(round(value * scale))


def validate_item(item: MissionItem) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason): ``MAV_MISSION_ACCEPTED`` and "" if the item can be stored."""
    if item.command not in SUPPORTED_COMMANDS:
        return _d.MAV_MISSION_UNSUPPORTED, f"mission item {item.seq}: command {item.command} not supported"
    if item.frame in _TERRAIN_FRAMES:
        return (_d.MAV_MISSION_UNSUPPORTED_FRAME,
                f"mission item {item.seq}: frame {item.frame} (terrain altitude) not supported: no terrain model")
    if item.frame not in _SUPPORTED_FRAMES:
        return _d.MAV_MISSION_UNSUPPORTED_FRAME, f"mission item {item.seq}: frame {item.frame} not supported"
    for i, (value, code) in enumerate(((item.param1, _d.MAV_MISSION_INVALID_PARAM1),
                                       (item.param2, _d.MAV_MISSION_INVALID_PARAM2),
                                       (item.param3, _d.MAV_MISSION_INVALID_PARAM3),
                                       (item.param4, _d.MAV_MISSION_INVALID_PARAM4)), start=1):
        if math.isinf(value):  # NaN is MAVLink's "use the default" and allowed
            return code, f"mission item {item.seq}: param{i} is infinite"
    if item.is_global:
        if not -900_000_000 <= item.x <= 900_000_000:
            return _d.MAV_MISSION_INVALID_PARAM5_X, f"mission item {item.seq}: latitude {item.x * 1e-7:g} outside +-90 deg"
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return _d.MAV_MISSION_INVALID_PARAM6_Y, f"mission item {item.seq}: longitude {item.y * 1e-7:g} outside +-180 deg"
        if not math.isfinite(item.z):
            return _d.MAV_MISSION_INVALID_PARAM7, f"mission item {item.seq}: altitude not finite"
    if item.command == _d.MAV_CMD_NAV_WAYPOINT and not (math.isnan(item.param2) or item.param2 >= 0.0):
        return _d.MAV_MISSION_INVALID_PARAM2, f"mission item {item.seq}: negative acceptance radius"
    return _d.MAV_MISSION_ACCEPTED, ""


class MissionStore:
    """The accepted mission (``MAV_MISSION_TYPE_MISSION``) and the current item.

    Attributes
    ----------
    items : tuple of MissionItem
        ``items[i].seq == i``.
    current_seq : int
        Item being flown (0 for an empty mission).
    version : int
        Incremented on every change of ``items`` (uploads, clears).
    reached_seq : int
        Last item reported reached (-1: none since the mission was set).
    """

    def __init__(self, params: ParamStore | None = None, items: Iterable[MissionItem] = ()) -> None:
        self._params = params
        self.items: tuple[MissionItem, ...] = ()
        self.current_seq = 0
        self.version = 0
        self.reached_seq = -1
        items = tuple(items)
        if items:
            self.set_items(items)

    def __len__(self) -> int:
        return len(self.items)

    def set_items(self, items: Iterable[MissionItem]) -> None:
        """Replace the mission; the current item becomes the first flagged ``current`` (else 0).

        Raises ValueError (store unchanged) if the items are not numbered 0..n-1.
        """
        items = tuple(items)
        for i, item in enumerate(items):
            if item.seq != i:
                raise ValueError(f"mission item at index {i} has seq {item.seq}")
        if len(items) > MAX_ITEMS:
            raise ValueError(f"{len(items)} mission items, at most {MAX_ITEMS}")
        self.items = tuple(replace(it, current=0) for it in items)
        self.current_seq = next((it.seq for it in items if it.current), 0)
        self.reached_seq = -1
        self.version += 1

    def clear(self) -> None:
        self.items = ()
        self.current_seq = 0
        self.reached_seq = -1
        self.version += 1

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item; False (unchanged) if there is no such item."""
        if not isinstance(seq, int) or not 0 <= seq < len(self.items):
            return False
        self.current_seq = seq
        return True

    def current_item(self) -> MissionItem | None:
        return self.items[self.current_seq] if self.current_seq < len(self.items) else None

    def acceptance_radius_m(self, item: MissionItem) -> float:
        """NAV_WAYPOINT param2 if > 0, else ``MIS_ACC_RAD`` (200 m without a parameter store)."""
        if item.command == _d.MAV_CMD_NAV_WAYPOINT and item.param2 > 0.0:
            return float(item.param2)
        if self._params is not None and "MIS_ACC_RAD" in self._params:
            return self._params["MIS_ACC_RAD"]
        return PARAMS[0].default

    def opaque_id(self) -> int:
        """CRC-32 of the stored items (0 for an empty mission): changes when the plan does."""
        if not self.items:
            return 0
        crc = 0
        for it in self.items:
            crc = zlib.crc32(struct.pack("<HBHBBffffiifB", it.seq, it.frame, it.command, it.current,
                                         it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                         it.x, it.y, it.z, it.mission_type), crc)
        return crc or 1


@dataclass(slots=True)
class MissionStats:
    """Counters of the mission protocol."""

    uploads_ok: int = 0
    uploads_failed: int = 0  # refused, cancelled by the ground, or retries exhausted
    uploads_timed_out: int = 0  # the subset of uploads_failed that ran out of retries
    downloads_started: int = 0
    downloads_ok: int = 0  # ground acknowledged MAV_MISSION_ACCEPTED
    items_received: int = 0
    items_sent: int = 0
    item_rerequests: int = 0  # on timeout or out-of-sequence
    items_duplicate: int = 0
    items_rejected: int = 0
    clears: int = 0
    set_current_ok: int = 0
    set_current_refused: int = 0
    refused: int = 0  # messages answered with an error MISSION_ACK
    acks_received: dict[int, int] = field(default_factory=dict)


@dataclass
class _Upload:
    partner: tuple[int, int]
    count: int
    mission_type: int
    items: list[MissionItem]
    deadline_us: int
    retries: int = 0
    legacy: bool = False  # the ground answers MISSION_ITEM: ask with MISSION_REQUEST


class MissionProtocol:
    """Vehicle side of the mission protocol, on simulation time.

    Parameters
    ----------
    store : MissionStore
        Where accepted missions go.
    params : ParamStore
        Holds ``MIS_ITEM_TMO_S`` and ``MIS_RETRIES`` (this module's ``PARAMS``).
    send : callable
        ``send(msg)`` puts a dialect message on the radio link.
    report : callable
        ``report(event_def, **args)`` tells the ground why (an :data:`EVENTS` occurrence).
    """

    def __init__(self, store: MissionStore, params: ParamStore, send: Callable[[Any], None],
                 report: Callable[..., None]) -> None:
        self.store = store
        self.stats = MissionStats()
        self._params = params
        self._send = send
        self._report = report
        self._upload: _Upload | None = None
        #: (partner, count) of the last accepted upload: a repeated last item re-sends the ACK.
        self._last_upload: tuple[tuple[int, int], int] | None = None

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    # -- handlers -----------------------------------------------------------------

    def handle_mission_count(self, msg: Any, now_us: int) -> None:
        partner = _partner(msg)
        mission_type = getattr(msg, "mission_type", _MISSION)
        up = self._upload
        if up is not None and up.partner != partner:
            self._ack(partner, _d.MAV_MISSION_DENIED, mission_type, "mission upload from another station in progress")
            return
        if mission_type != _MISSION:
            self._ack(partner, _d.MAV_MISSION_UNSUPPORTED, mission_type, f"mission type {mission_type} not supported")
            return
        if msg.count > MAX_ITEMS:
            self._ack(partner, _d.MAV_MISSION_NO_SPACE, mission_type, f"{msg.count} mission items, at most {MAX_ITEMS}")
            return
        if up is not None and up.count == msg.count and not up.items:
            self._request(up, now_us)  # the ground repeated its count: our request was lost
            return
        self._upload = None
        self._last_upload = None
        if msg.count == 0:  # spec: an empty upload clears the mission
            self.store.clear()
            self.stats.uploads_ok += 1
            self._ack(partner, _d.MAV_MISSION_ACCEPTED, mission_type)
            return
        self._upload = _Upload(partner, msg.count, mission_type, [], now_us)
        self._request(self._upload, now_us)

    def handle_mission_item_int(self, msg: Any, now_us: int) -> None:
        self._on_item(msg, now_us, legacy=False)

    def handle_mission_item(self, msg: Any, now_us: int) -> None:
        self._on_item(msg, now_us, legacy=True)

    def handle_mission_request_list(self, msg: Any, now_us: int) -> None:
        partner = _partner(msg)
        mission_type = getattr(msg, "mission_type", _MISSION)
        count = len(self.store.items) if mission_type == _MISSION else 0
        self.stats.downloads_started += 1
        self._send(_d.MAVLink_mission_count_message(partner[0], partner[1], count, mission_type))

    def handle_mission_request_int(self, msg: Any, now_us: int) -> None:
        self._serve(msg, legacy=False)

    def handle_mission_request(self, msg: Any, now_us: int) -> None:
        self._serve(msg, legacy=True)

    def handle_mission_ack(self, msg: Any, now_us: int) -> None:
        self.stats.acks_received[msg.type] = self.stats.acks_received.get(msg.type, 0) + 1
        up = self._upload
        if up is not None and up.partner == _partner(msg) and msg.type != _d.MAV_MISSION_ACCEPTED:
            # The ground cancelled (or failed) the upload: back to idle, mission unchanged.
            self._upload = None
            self.stats.uploads_failed += 1
            return
        if msg.type == _d.MAV_MISSION_ACCEPTED and up is None:
            self.stats.downloads_ok += 1

    def handle_mission_clear_all(self, msg: Any, now_us: int) -> None:
        partner = _partner(msg)
        mission_type = getattr(msg, "mission_type", _MISSION)
        if self._upload is not None and self._upload.partner != partner:
            self._ack(partner, _d.MAV_MISSION_DENIED, mission_type, "mission upload from another station in progress")
            return
        if mission_type not in (_MISSION, _d.MAV_MISSION_TYPE_ALL, _d.MAV_MISSION_TYPE_FENCE, _d.MAV_MISSION_TYPE_RALLY):
            self._ack(partner, _d.MAV_MISSION_UNSUPPORTED, mission_type, f"mission type {mission_type} not supported")
            return
        self._upload = None
        if mission_type in (_MISSION, _d.MAV_MISSION_TYPE_ALL):
            self.store.clear()
            self.stats.clears += 1
        self._ack(partner, _d.MAV_MISSION_ACCEPTED, mission_type)

    def handle_mission_set_current(self, msg: Any, now_us: int) -> None:
        self.set_current(msg.seq)

    def set_current(self, seq: int) -> bool:
        """Set the current item (MISSION_SET_CURRENT, MAV_CMD_DO_SET_MISSION_CURRENT).

        On failure MISSION_SET_CURRENT_REFUSED says why (the spec's answer); on success the radio
        broadcasts MISSION_CURRENT when it sees the store change.
        """
        if self.store.set_current(seq):
            self.stats.set_current_ok += 1
            return True
        self.stats.set_current_refused += 1
        self._report(MISSION_SET_CURRENT_REFUSED, seq=seq, count=len(self.store.items))
        return False

    def update(self, now_us: int) -> None:
        """Re-request the awaited item on timeout; cancel when the retries are spent."""
        up = self._upload
        if up is None or now_us < up.deadline_us:
            return
        if up.retries >= int(self._params["MIS_RETRIES"]):
            self._upload = None
            self.stats.uploads_failed += 1
            self.stats.uploads_timed_out += 1
            self._ack(up.partner, _d.MAV_MISSION_OPERATION_CANCELLED, up.mission_type,
                      f"mission upload timed out waiting for item {len(up.items)}; mission unchanged")
            return
        up.retries += 1
        self.stats.item_rerequests += 1
        self._request(up, now_us)

    # -- internals ----------------------------------------------------------------

    def _on_item(self, msg: Any, now_us: int, legacy: bool) -> None:
        partner = _partner(msg)
        up = self._upload
        if up is None or up.partner != partner:
            last = self._last_upload
            if up is None and last is not None and last == (partner, msg.seq + 1):
                self._ack(partner, _d.MAV_MISSION_ACCEPTED, getattr(msg, "mission_type", _MISSION))
                return  # our final ACK was lost and the ground repeated the last item
            self._ack(partner, _d.MAV_MISSION_ERROR if up is None else _d.MAV_MISSION_DENIED,
                      getattr(msg, "mission_type", _MISSION), f"unexpected mission item {msg.seq}")
            return
        expected = len(up.items)
        if getattr(msg, "mission_type", _MISSION) != up.mission_type:
            self._fail(up, _d.MAV_MISSION_INVALID, f"mission item {msg.seq} of another mission type")
            return
        if msg.seq < expected:
            self.stats.items_duplicate += 1
            return
        if msg.seq > expected:
            self.stats.item_rerequests += 1
            self._request(up, now_us)  # spec: re-request the expected one, drop this
            return
        item = item_from_message(msg)
        result, reason = validate_item(item)
        if result != _d.MAV_MISSION_ACCEPTED:
            self.stats.items_rejected += 1
            self._fail(up, result, reason)
            return
        self.stats.items_received += 1
        up.legacy = legacy
        up.retries = 0
        up.items.append(item)
        if len(up.items) < up.count:
            self._request(up, now_us)
            return
        self._upload = None
        self.store.set_items(up.items)
        self._last_upload = (partner, up.count)
        self.stats.uploads_ok += 1
        self._ack(partner, _d.MAV_MISSION_ACCEPTED, up.mission_type)

    def _serve(self, msg: Any, legacy: bool) -> None:
        partner = _partner(msg)
        mission_type = getattr(msg, "mission_type", _MISSION)
        items = self.store.items if mission_type == _MISSION else ()
        if not 0 <= msg.seq < len(items):
            self._ack(partner, _d.MAV_MISSION_INVALID_SEQUENCE, mission_type,
                      f"mission item {msg.seq} requested, mission has {len(items)}")
            return
        item = items[msg.seq]
        current = int(item.seq == self.store.current_seq)
        build = item.to_float_message if legacy else item.to_int_message
        self.stats.items_sent += 1
        self._send(build(partner[0], partner[1], current))

    def _request(self, up: _Upload, now_us: int) -> None:
        seq = len(up.items)
        cls = _d.MAVLink_mission_request_message if up.legacy else _d.MAVLink_mission_request_int_message
        self._send(cls(up.partner[0], up.partner[1], seq, up.mission_type))
        up.deadline_us = now_us + int(round(self._params["MIS_ITEM_TMO_S"] * 1e6))

    def _fail(self, up: _Upload, result: int, reason: str) -> None:
        self._upload = None
        self.stats.uploads_failed += 1
        self._ack(up.partner, result, up.mission_type, reason + "; mission unchanged")

    def _ack(self, partner: tuple[int, int], result: int, mission_type: int, reason: str = "") -> None:
        if result != _d.MAV_MISSION_ACCEPTED:
            self.stats.refused += 1
            if reason:
                self._report(MISSION_REFUSED, result=_MISSION_RESULT_NAMES.get(result, result), reason=reason)
        self._send(_d.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type))


def _partner(msg: Any) -> tuple[int, int]:
    return msg.get_srcSystem(), msg.get_srcComponent()
