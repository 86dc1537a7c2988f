"""Attitude conversions shared by the plant, the flight software and the ground station.

One implementation of the body->NED quaternion (scalar first, Hamilton) to and from 3-2-1
(yaw, pitch, roll) Euler angles in radians, the convention of MAVLink's
``HIL_STATE_QUATERNION.attitude_quaternion`` and ``ATTITUDE``. It lives in ``protocols``
because it is part of what the wire carries and all three packages may import it.
"""

from __future__ import annotations

import math

__all__ = ["euler_from_quat", "quat_from_euler"]


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Body->NED quaternion ``(q0, q1, q2, q3)`` (scalar first) from 3-2-1 Euler angles."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_from_quat(q0: float, q1: float, q2: float, q3: float) -> tuple[float, float, float]:
    """3-2-1 Euler angles ``(roll, pitch, yaw)`` in radians of a body->NED quaternion.

    Pitch is clamped to +-pi/2 (the asin argument to [-1, 1]) so that a quaternion a
    rounding error off unit length still converts.
    """
    roll = math.atan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1 * q1 + q2 * q2))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (q0 * q2 - q3 * q1))))
    yaw = math.atan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))
    return roll, pitch, yaw
