"""6-DOF rigid-body dynamics of the sailplane in a moving atmosphere (NED, quaternions).

State vector (13 floats, a tuple)::

    x = (n_m, e_m, d_m,            position NED, d down (altitude h = -d)
         vn_m_s, ve_m_s, vd_m_s,   inertial velocity NED
         q0, q1, q2, q3,           attitude quaternion body->NED, scalar first
         p_rad_s, q_rad_s, r_rad_s) body angular rates

The translational equations are integrated for the *inertial* velocity, and the
aerodynamic forces use the air-relative velocity ``v - W(h)`` with the wind evaluated at
the current position inside every derivative call. Written in the air-relative variables
(Va, gamma, psi) this is exactly the paper's eq. 4, including the wind-rate terms of
eq. 5 (``dW/dt = dW/dh * dh/dt`` for the steady shear of eq. 12): they are not added by
hand, they follow from the change of variables. The energy test checks that relation.

Forces: lift along l = (sin a, 0, -cos a) (body), drag along -V/|V|, side force along
V x l; all three orthogonal so lift and side force do no work on the air-relative velocity
and d(E_air)/dt = -D Va - m Va . dW/dt exactly (E_air = m g h + m Va^2 / 2).

Everything here is a pure function of state, input and parameters; plain float math
keeps one RK4 step at 250 Hz cheap.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from sitl.airframe import Airframe

__all__ = [
    "AeroScale",
    "Environment",
    "Outputs",
    "derivative",
    "euler_from_quat",
    "outputs",
    "quat_from_euler",
    "rk4_step",
]

State = tuple[float, ...]
Surfaces = tuple[float, float, float]  # (aileron, elevator, rudder) rad, standard signs

_MIN_AIRSPEED_M_S = 0.1


@dataclass(frozen=True)
class AeroScale:
    """Deployment state: fraction of the wing inflated (0..1) scales lift and moments."""

    wing: float = 1.0


@dataclass(frozen=True)
class Environment:
    """What the dynamics need of the world, as fast callables of altitude."""

    g_m_s2: float
    density_kg_m3: Callable[[float], float]
    wind_ned_m_s: Callable[[float], tuple[float, float, float]]


@dataclass(frozen=True)
class Outputs:
    """Quantities derived from a state (for sensors, truth and test oracles)."""

    airspeed_m_s: float
    alpha_rad: float
    beta_rad: float
    v_air_body_m_s: tuple[float, float, float]
    specific_force_body_m_s2: tuple[float, float, float]  # what an accelerometer measures
    lift_n: float
    drag_n: float
    cl: float
    cd: float
    load_factor: float  # -Fz_aero_body / (m g)
    dynamic_pressure_pa: float
    density_kg_m3: float
    wind_ned_m_s: tuple[float, float, float]
    air_energy_j: float  # m g h + m Va^2 / 2
    stalled: bool


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Body->NED quaternion (scalar first) from 3-2-1 Euler angles."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_from_quat(q0: float, q1: float, q2: float, q3: float) -> tuple[float, float, float]:
    """3-2-1 Euler angles (roll, pitch, yaw) of a body->NED quaternion."""
    roll = math.atan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1 * q1 + q2 * q2))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (q0 * q2 - q3 * q1))))
    yaw = math.atan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))
    return roll, pitch, yaw


def _lift_curve(af: Airframe, alpha: float) -> tuple[float, float, bool]:
    """Static lift coefficient, extra post-stall drag and stall flag at ``alpha``.

    Linear (paper eq. 2) between the stall angles. Beyond them lift falls along
    ``post_stall_lift_slope_per_rad`` towards the flat-plate value 2 sin a cos a, and the
    flat-plate pressure drag 2 sin^2 a is blended in over the first 10 degrees of stall.
    """
    a_pos = af.alpha_stall_pos_rad
    a_neg = af.alpha_stall_neg_rad
    if a_neg <= alpha <= a_pos:
        return af.cl0 + af.cl_alpha_per_rad * alpha, 0.0, False
    plate = 2.0 * math.sin(alpha) * math.cos(alpha)
    if alpha > a_pos:
        excess = alpha - a_pos
        cl = max(af.cl_max + af.post_stall_lift_slope_per_rad * excess, min(plate, af.cl_max))
    else:
        excess = a_neg - alpha
        cl = min(af.cl_min - af.post_stall_lift_slope_per_rad * excess, max(plate, af.cl_min))
    blend = min(1.0, excess / 0.1745)
    s = math.sin(alpha)
    return cl, blend * 2.0 * s * s, True


def _aero(x: State, surfaces: Surfaces, af: Airframe, env: Environment, scale: AeroScale):
    """Body-frame aerodynamic force and moment plus the intermediate quantities."""
    _, _, d, vn, ve, vd, q0, q1, q2, q3, p, q, r = x
    h = -d
    wn, we, wd = env.wind_ned_m_s(h)
    rho = env.density_kg_m3(h)
    # Direction cosines body->NED.
    r00 = 1 - 2 * (q2 * q2 + q3 * q3)
    r01 = 2 * (q1 * q2 - q0 * q3)
    r02 = 2 * (q1 * q3 + q0 * q2)
    r10 = 2 * (q1 * q2 + q0 * q3)
    r11 = 1 - 2 * (q1 * q1 + q3 * q3)
    r12 = 2 * (q2 * q3 - q0 * q1)
    r20 = 2 * (q1 * q3 - q0 * q2)
    r21 = 2 * (q2 * q3 + q0 * q1)
    r22 = 1 - 2 * (q1 * q1 + q2 * q2)
    an, ae, ad = vn - wn, ve - we, vd - wd
    u = r00 * an + r10 * ae + r20 * ad
    v = r01 * an + r11 * ae + r21 * ad
    w = r02 * an + r12 * ae + r22 * ad
    va = math.sqrt(u * u + v * v + w * w)
    if va < _MIN_AIRSPEED_M_S:
        va = _MIN_AIRSPEED_M_S
    alpha = math.atan2(w, u)
    beta = math.asin(max(-1.0, min(1.0, v / va)))
    qbar = 0.5 * rho * va * va
    s, b, c = af.wing_area_m2, af.span_m, af.chord_m
    da, de, dr = surfaces
    f = scale.wing
    phat = p * b / (2 * va)
    qhat = q * c / (2 * va)
    rhat = r * b / (2 * va)

    cl_static, cd_stall, stalled = _lift_curve(af, alpha)
    cl_wing = cl_static + af.cl_q * qhat + af.cl_elevator_per_rad * de
    if cl_wing > af.cl_max:
        cl_wing = af.cl_max
    elif cl_wing < af.cl_min:
        cl_wing = af.cl_min
    cl = f * cl_wing
    cd = f * (af.cd_min + af.k_induced * cl_wing * cl_wing + cd_stall)
    if f < 1.0:
        cd += (1.0 - f) * af.stowed_drag_area_m2 / s
    cy = f * (af.cy_beta_per_rad * beta + af.cy_rudder_per_rad * dr)
    croll = f * (af.croll_beta_per_rad * beta + af.croll_p * phat + af.croll_r_per_cl * cl * rhat
                 + af.croll_aileron_per_rad * da + af.croll_rudder_per_rad * dr)
    cm = f * (af.cm0 + af.cm_alpha_per_rad * alpha + af.cm_q * qhat + af.cm_elevator_per_rad * de)
    cn = f * (af.cyaw_beta_per_rad * beta + af.cyaw_p_per_cl * cl * phat + af.cyaw_r * rhat
              + af.cyaw_aileron_per_rad * da + af.cyaw_rudder_per_rad * dr)
    lift = qbar * s * cl
    drag = qbar * s * cd
    side = qbar * s * cy
    # Unit vectors in body axes: vhat, lift l = (sin a, 0, -cos a), side = vhat x l.
    vx, vy, vz = u / va, v / va, w / va
    sa, ca = math.sin(alpha), math.cos(alpha)
    lx, ly, lz = sa, 0.0, -ca
    sx = vy * lz - vz * ly
    sy = vz * lx - vx * lz
    sz = vx * ly - vy * lx
    sn = math.sqrt(sx * sx + sy * sy + sz * sz) or 1.0
    sx, sy, sz = sx / sn, sy / sn, sz / sn
    fx = lift * lx - drag * vx + side * sx
    fy = lift * ly - drag * vy + side * sy
    fz = lift * lz - drag * vz + side * sz
    mx = qbar * s * b * croll
    my = qbar * s * c * cm
    mz = qbar * s * b * cn
    rot = (r00, r01, r02, r10, r11, r12, r20, r21, r22)
    return (fx, fy, fz), (mx, my, mz), rot, (u, v, w), va, alpha, beta, qbar, rho, (wn, we, wd), \
        lift, drag, cl, cd, stalled


def derivative(x: State, surfaces: Surfaces, af: Airframe, env: Environment,
               scale: AeroScale, inertia_inv: tuple[float, ...]) -> State:
    """dx/dt for the state, with surfaces held (zero-order hold over the step)."""
    (fx, fy, fz), (mx, my, mz), rot, *_ = _aero(x, surfaces, af, env, scale)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    _, _, _, vn, ve, vd, q0, q1, q2, q3, p, q, r = x
    m = af.mass_kg
    an = (r00 * fx + r01 * fy + r02 * fz) / m
    ae = (r10 * fx + r11 * fy + r12 * fz) / m
    ad = (r20 * fx + r21 * fy + r22 * fz) / m + env.g_m_s2
    dq0 = 0.5 * (-q1 * p - q2 * q - q3 * r)
    dq1 = 0.5 * (q0 * p + q2 * r - q3 * q)
    dq2 = 0.5 * (q0 * q - q1 * r + q3 * p)
    dq3 = 0.5 * (q0 * r + q1 * q - q2 * p)
    ixx, iyy, izz = af.inertia_kg_m2
    ixz = af.ixz_kg_m2
    # H = I w with I = [[ixx,0,-ixz],[0,iyy,0],[-ixz,0,izz]]; wdot = I^-1 (M - w x H)
    hx = ixx * p - ixz * r
    hy = iyy * q
    hz = izz * r - ixz * p
    tx = mx - (q * hz - r * hy)
    ty = my - (r * hx - p * hz)
    tz = mz - (p * hy - q * hx)
    i00, i02, i11, i22 = inertia_inv
    return (vn, ve, vd, an, ae, ad, dq0, dq1, dq2, dq3,
            i00 * tx + i02 * tz, i11 * ty, i02 * tx + i22 * tz)


def inertia_inverse(af: Airframe) -> tuple[float, float, float, float]:
    """Entries (00, 02, 11, 22) of the inverse inertia tensor (xz-symmetric airframe)."""
    ixx, iyy, izz = af.inertia_kg_m2
    ixz = af.ixz_kg_m2
    det = ixx * izz - ixz * ixz
    return izz / det, ixz / det, 1.0 / iyy, ixx / det


def rk4_step(x: State, dt_s: float, surfaces: Surfaces, af: Airframe, env: Environment,
             scale: AeroScale, inertia_inv: tuple[float, ...]) -> State:
    """One classical Runge-Kutta step; the quaternion is renormalised afterwards."""
    k1 = derivative(x, surfaces, af, env, scale, inertia_inv)
    h2 = 0.5 * dt_s
    x2 = tuple(a + h2 * b for a, b in zip(x, k1))
    k2 = derivative(x2, surfaces, af, env, scale, inertia_inv)
    x3 = tuple(a + h2 * b for a, b in zip(x, k2))
    k3 = derivative(x3, surfaces, af, env, scale, inertia_inv)
    x4 = tuple(a + dt_s * b for a, b in zip(x, k3))
    k4 = derivative(x4, surfaces, af, env, scale, inertia_inv)
    h6 = dt_s / 6.0
    y = [a + h6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
    qn = math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
    y[6] /= qn
    y[7] /= qn
    y[8] /= qn
    y[9] /= qn
    return tuple(y)


def outputs(x: State, surfaces: Surfaces, af: Airframe, env: Environment, scale: AeroScale) -> Outputs:
    """Derived quantities at a state (not on the integration path)."""
    force, _, _, v_air, va, alpha, beta, qbar, rho, wind, lift, drag, cl, cd, stalled = _aero(
        x, surfaces, af, env, scale)
    m = af.mass_kg
    h = -x[2]
    return Outputs(
        airspeed_m_s=va,
        alpha_rad=alpha,
        beta_rad=beta,
        v_air_body_m_s=v_air,
        specific_force_body_m_s2=(force[0] / m, force[1] / m, force[2] / m),
        lift_n=lift,
        drag_n=drag,
        cl=cl,
        cd=cd,
        load_factor=-force[2] / (m * env.g_m_s2),
        dynamic_pressure_pa=qbar,
        density_kg_m3=rho,
        wind_ned_m_s=wind,
        air_energy_j=m * env.g_m_s2 * h + 0.5 * m * va * va,
        stalled=stalled,
    )
