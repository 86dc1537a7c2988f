"""SAILPLANE_MODEs as MAVLink standard modes (https://mavlink.io/en/services/standard_modes.html).

Public surface
--------------
:class:`ModeInfo`, ``MODES``
    Every SAILPLANE_MODE with its name, custom mode and the MAV_STANDARD_MODE that fits
    (GLIDE = CRUISE, LOITER = ORBIT, MISSION = MISSION; none for DEPLOY, SOAR, SAFE), in
    enum order: AVAILABLE_MODES index i + 1 is ``MODES[i]``. DEPLOY and SOAR carry
    ``MAV_MODE_PROPERTY_NOT_USER_SELECTABLE``. The set never changes, so
    AVAILABLE_MODES_MONITOR is never sent (the spec: "only emitted after the first change").
``STANDARD_MODE_OF``, ``MODE_OF_STANDARD``
    Mode -> MAV_STANDARD_MODE (CURRENT_MODE) and back (MAV_CMD_DO_SET_STANDARD_MODE).
:func:`available_modes_index`, :func:`available_modes_message`
    REQUEST_MESSAGE(AVAILABLE_MODES, param2) and the message of one mode.

HEARTBEAT carries ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``; MAVLink has no capability bit for
standard modes (pymavlink 2.4.50): a ground station finds them by asking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from flight_sw.types import Mode
from protocols.mavlink import dialect

__all__ = ["MODES", "MODE_OF_STANDARD", "STANDARD_MODE_OF", "ModeInfo", "as_int", "available_modes_index",
           "available_modes_message"]

_d = dialect()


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
STANDARD_MODE_OF = {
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
             STANDARD_MODE_OF.get(Mode(value), _d.MAV_STANDARD_MODE_NON_STANDARD), Mode(value) not in _NOT_SELECTABLE)
    for value in sorted(_SAILPLANE_MODE_ENUM) if not _SAILPLANE_MODE_ENUM[value].name.endswith("_ENUM_END"))
MODE_OF_STANDARD = {info.standard_mode: info.mode for info in MODES if info.standard_mode}


def as_int(value: float) -> int | None:
    """``value`` as an int if it is finite and integral, else None."""
    if not math.isfinite(value) or value != int(value):
        return None
    return int(value)


def available_modes_index(value: float) -> int | None:
    """REQUEST_MESSAGE param2 for AVAILABLE_MODES: 0 (or NaN, unset) all, else 1..len(MODES)."""
    if math.isnan(value):
        return 0
    index = as_int(value)
    return index if index is not None and 0 <= index <= len(MODES) else None


def available_modes_message(index: int) -> Any:
    """AVAILABLE_MODES for ``MODES[index - 1]`` (the spec indexes modes from 1)."""
    info = MODES[index - 1]
    properties = 0 if info.selectable else _d.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    return _d.MAVLink_available_modes_message(len(MODES), index, info.standard_mode, int(info.mode), properties,
                                              info.name.encode("ascii"))
