"""Names of the device failures the plant can inject: MAVLink ``FAILURE_UNIT`` and ``FAILURE_TYPE``.

The test-harness channel (``fault/set``, :mod:`protocols.zenoh_net`), sequences and fault
matrices name a failing device and the way it fails with the short names below or the full
MAVLink enum entry names of ``common.xml`` (``FAILURE_UNIT_SENSOR_GYRO``, ``FAILURE_TYPE_OFF``),
in any case. What each failure does to the emulated device is the plant's
(:mod:`sitl.faults`).
"""

from __future__ import annotations

from typing import Any

__all__ = ["FAULT_TYPES", "FAULT_UNITS", "HIL_SENSOR_BITS", "fault_type", "fault_unit"]

#: Failing units: short name -> MAVLink FAILURE_UNIT entry. The navigation fix stands in for
#: GPS on Mars, so ``nav`` is FAILURE_UNIT_SENSOR_GPS.
FAULT_UNITS: dict[str, str] = {
    "gyro": "FAILURE_UNIT_SENSOR_GYRO",
    "accel": "FAILURE_UNIT_SENSOR_ACCEL",
    "baro": "FAILURE_UNIT_SENSOR_BARO",
    "airspeed": "FAILURE_UNIT_SENSOR_AIRSPEED",
    "nav": "FAILURE_UNIT_SENSOR_GPS",
}
#: Failure types: short name -> MAVLink FAILURE_TYPE entry; ``ok`` clears a failure.
FAULT_TYPES: dict[str, str] = {
    "ok": "FAILURE_TYPE_OK",
    "off": "FAILURE_TYPE_OFF",
    "stuck": "FAILURE_TYPE_STUCK",
    "garbage": "FAILURE_TYPE_GARBAGE",
    "wrong": "FAILURE_TYPE_WRONG",
    "slow": "FAILURE_TYPE_SLOW",
    "delayed": "FAILURE_TYPE_DELAYED",
    "intermittent": "FAILURE_TYPE_INTERMITTENT",
}
#: HIL_SENSOR ``fields_updated`` bits of each unit that sends them (HIL_SENSOR_UPDATED_FLAGS):
#: accel xacc|yacc|zacc, gyro xgyro|ygyro|zgyro, baro abs_pressure|pressure_alt|temperature,
#: airspeed diff_pressure. The nav fix is its own message (HIL_GPS).
HIL_SENSOR_BITS: dict[str, int] = {"accel": 0x7, "gyro": 0x38, "baro": 0x1A00, "airspeed": 0x400}


def _short_name(value: Any, table: dict[str, str]) -> str:
    if isinstance(value, str):
        key = value.strip().lower()
        if key in table:
            return key
        for short, full in table.items():
            if key == full.lower():
                return short
    prefix = next(iter(table.values())).rsplit("_", 1)[0]
    raise ValueError(f"must be one of {', '.join(table)} (or {prefix}_*), got {value!r}")


def fault_unit(name: Any) -> str:
    """The short unit name (``gyro``) of a short or full MAVLink name (``FAILURE_UNIT_SENSOR_GYRO``),
    any case; ValueError otherwise."""
    return _short_name(name, FAULT_UNITS)


def fault_type(name: Any) -> str:
    """The short failure type (``off``) of a short or full MAVLink name (``FAILURE_TYPE_OFF``),
    any case; ValueError otherwise."""
    return _short_name(name, FAULT_TYPES)
