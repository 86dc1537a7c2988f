"""Lateral guidance: heading hold, circle (loiter) and waypoint (L1) following.

Each law turns the estimate and a target into a bank-angle command for the attitude
controller. Coordinated turns: bank = atan(V * turn_rate / g) and, for a lateral
acceleration a, bank = atan(a / g). All geometry is in the local NED tangent plane of the
estimator (flat Mars over the mission area). Pure functions of their inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight_sw.params import Param, ParamStore
from flight_sw.types import Estimate

__all__ = [
    "PARAMS",
    "Circle",
    "bank_for_circle",
    "bank_for_heading",
    "bank_for_waypoint",
    "wrap_pi",
]

PARAMS = (
    Param("GD_HDG_TAU", 8.0, "s", 1.0, 60.0,
          "heading-hold time constant: commanded turn rate = heading error / GD_HDG_TAU"),
    # Mars gravity makes turns wide: at 43 m/s and 35 deg bank the radius is ~710 m, and
    # L1 guidance only commands what the bank limit allows when L1 >~ the turn radius.
    Param("GD_L1_PERIOD", 60.0, "s", 5.0, 200.0,
          "L1 guidance period (PX4 ECL L1 convention); L1 distance = period * damping * V / pi"),
    Param("GD_L1_DAMP", 0.75, "", 0.4, 1.0, "L1 guidance damping ratio"),
    Param("GD_BANK_MAX", math.radians(35.0), "rad", math.radians(5.0), math.radians(60.0),
          "bank limit of the guidance laws (the paper's soaring bound is 60 deg)"),
    # 400 m would need a 51 deg bank at the best-glide speed in still air (past GD_BANK_MAX);
    # 1500 m is flown at 20-35 deg of bank with the ~13 m/s wind at 1.8 km.
    Param("GD_LOIT_RAD", 1500.0, "m", 100.0, 5000.0, "default loiter radius"),
    Param("GD_CIRC_GAIN", 2.0, "", 0.2, 10.0,
          "circle vector field gain: approach angle = atan(gain * radial error / radius)"),
)


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _course(est: Estimate) -> float:
    vn, ve, _ = est.vel_ned_m_s
    if math.hypot(vn, ve) < 1.0:
        return est.euler_rad[2]
    return math.atan2(ve, vn)


def _ground_speed(est: Estimate) -> float:
    return max(1.0, math.hypot(est.vel_ned_m_s[0], est.vel_ned_m_s[1]))


def _g(params: ParamStore) -> float:
    return params["ENV_G"] if "ENV_G" in params else 3.72


def _limit_bank(params: ParamStore, bank_rad: float) -> float:
    limit = params["GD_BANK_MAX"]
    return max(-limit, min(limit, bank_rad))


def bank_for_heading(params: ParamStore, est: Estimate, course_rad: float) -> float:
    """Bank that turns the ground course onto ``course_rad`` (first-order in heading)."""
    error = wrap_pi(course_rad - _course(est))
    turn_rate = error / params["GD_HDG_TAU"]
    return _limit_bank(params, math.atan(_ground_speed(est) * turn_rate / _g(params)))


@dataclass(frozen=True)
class Circle:
    center_ne_m: tuple[float, float]
    radius_m: float
    clockwise: bool = True


def bank_for_circle(params: ParamStore, est: Estimate, circle: Circle) -> float:
    """Vector-field circle following with the steady-turn bank as feed-forward."""
    cn, ce = circle.center_ne_m
    dn, de = est.pos_ned_m[0] - cn, est.pos_ned_m[1] - ce
    dist = math.hypot(dn, de)
    direction = 1.0 if circle.clockwise else -1.0
    bearing = math.atan2(de, dn)  # from the centre to the vehicle
    approach = math.atan(params["GD_CIRC_GAIN"] * (dist - circle.radius_m) / circle.radius_m)
    course_cmd = bearing + direction * (math.pi / 2.0 + approach)
    v = _ground_speed(est)
    feed_forward = direction * math.atan(v * v / (_g(params) * circle.radius_m))
    if dist > 2.0 * circle.radius_m:
        feed_forward = 0.0
    error = wrap_pi(course_cmd - _course(est))
    turn_rate = error / params["GD_HDG_TAU"]
    return _limit_bank(params, feed_forward + math.atan(v * turn_rate / _g(params)))


def bank_for_waypoint(params: ParamStore, est: Estimate, previous_ne_m: tuple[float, float],
                      target_ne_m: tuple[float, float]) -> float:
    """L1 guidance along the leg previous -> target (Park, Deyst, How 2004; PX4 ECL L1)."""
    v = _ground_speed(est)
    l1 = params["GD_L1_PERIOD"] * params["GD_L1_DAMP"] * v / math.pi
    pn, pe = est.pos_ned_m[0], est.pos_ned_m[1]
    an, ae = previous_ne_m
    bn, be = target_ne_m
    leg_n, leg_e = bn - an, be - ae
    leg_len = math.hypot(leg_n, leg_e)
    to_target = math.hypot(bn - pn, be - pe)
    if leg_len < 1.0 or to_target < l1:
        aim_n, aim_e = bn, be  # short leg or close in: aim straight at the target
    else:
        un, ue = leg_n / leg_len, leg_e / leg_len
        along = (pn - an) * un + (pe - ae) * ue
        cross = -(pn - an) * ue + (pe - ae) * un
        ahead = math.sqrt(max(l1 * l1 - cross * cross, 0.0))
        # never aim past the target: a vehicle that overshoots turns back to it
        along_aim = min(max(along, 0.0) + ahead, leg_len)
        aim_n, aim_e = an + un * along_aim, ae + ue * along_aim
    eta = wrap_pi(math.atan2(aim_e - pe, aim_n - pn) - _course(est))
    eta = max(-math.pi / 2, min(math.pi / 2, eta))
    lateral_accel = 2.0 * v * v / max(l1, 1.0) * math.sin(eta)
    return _limit_bank(params, math.atan(lateral_accel / _g(params)))
