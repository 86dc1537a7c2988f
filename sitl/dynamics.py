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
keeps one RK4 step at 250 Hz cheap. :class:`Dynamics` binds one airframe and atmosphere
(the plant's hot path); ``derivative``, ``rk4_step`` and ``outputs`` are the same
equations as functions of ``(x, surfaces, af, env, scale)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from protocols.attitude import euler_from_quat, quat_from_euler
from sitl.airframe import Airframe

__all__ = [
    "AeroScale",
    "Dynamics",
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
InertiaInverse = tuple[float, float, float, float]  # entries 00, 02, 11, 22 of I^-1 [1/(kg m^2)]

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


def _lift_curve(af: Airframe, alpha: float) -> tuple[float, float, bool]:
    """Static lift coefficient, extra post-stall drag and stall flag at ``alpha``.

    Linear (paper eq. 2) between the stall angles. Beyond them lift falls along
    ``post_stall_lift_slope_per_rad`` towards the flat-plate value 2 sin a cos a, and the
    flat-plate pressure drag 2 sin^2 a is blended in over the first 10 degrees of stall.
    (:class:`Dynamics` inlines the linear branch and calls this beyond it.)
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


class Dynamics:
    """The equations of motion of one airframe in one atmosphere, ready to integrate.

    Built once per plant: the airframe's coefficients are read into locals of the
    closures below, so that the four RK4 stages of a 250 Hz step pay for arithmetic,
    not for attribute look-ups. The wind is an argument of each call (it is held per
    step, see :mod:`sitl.wind`); density, gravity and the airframe are fixed.

    Parameters
    ----------
    af : Airframe
    g_m_s2 : float
        Gravity [m/s^2].
    density_kg_m3 : callable
        Density [kg/m^3] of altitude [m].
    inertia_inv : tuple of 4 float, optional
        :func:`inertia_inverse` of ``af`` (computed when omitted).
    """

    def __init__(self, af: Airframe, g_m_s2: float, density_kg_m3: Callable[[float], float],
                 inertia_inv: InertiaInverse | None = None) -> None:
        self.af = af
        self.g_m_s2 = g_m_s2
        self.density_kg_m3 = density_kg_m3
        if inertia_inv is None:
            inertia_inv = inertia_inverse(af)
        i00, i02, i11, i22 = inertia_inv  # any sequence of four (a list, an array row)
        self.inertia_inv: InertiaInverse = (i00, i02, i11, i22)
        self._equations = _equations_function(af, g_m_s2, density_kg_m3, self.inertia_inv)

    def derivative(self, x: State, surfaces: Surfaces, wing: float,
                   wind_ned_m_s: Callable[[float], tuple[float, float, float]]) -> State:
        """dx/dt with the surfaces held; ``wing`` is :attr:`AeroScale.wing`."""
        _, _, _, vn, ve, vd, q0, q1, q2, q3, p, q, r = x
        da, de, dr = surfaces
        return (vn, ve, vd) + self._equations(x[2], vn, ve, vd, q0, q1, q2, q3, p, q, r,
                                              da, de, dr, wing, wind_ned_m_s, False)

    def rk4_step(self, x: State, dt_s: float, surfaces: Surfaces, wing: float,
                 wind_ned_m_s: Callable[[float], tuple[float, float, float]]) -> State:
        """One classical Runge-Kutta step; the quaternion is renormalised afterwards.

        The stages are written out: the position rates are the stage velocities.
        """
        f = self._equations
        da, de, dr = surfaces
        n, e, d, vn, ve, vd, q0, q1, q2, q3, p, q, r = x
        h2 = 0.5 * dt_s
        a1n, a1e, a1d, g10, g11, g12, g13, w1p, w1q, w1r = f(
            d, vn, ve, vd, q0, q1, q2, q3, p, q, r, da, de, dr, wing, wind_ned_m_s, False)
        v2n, v2e, v2d = vn + h2 * a1n, ve + h2 * a1e, vd + h2 * a1d
        a2n, a2e, a2d, g20, g21, g22, g23, w2p, w2q, w2r = f(
            d + h2 * vd, v2n, v2e, v2d, q0 + h2 * g10, q1 + h2 * g11, q2 + h2 * g12, q3 + h2 * g13,
            p + h2 * w1p, q + h2 * w1q, r + h2 * w1r, da, de, dr, wing, wind_ned_m_s, False)
        v3n, v3e, v3d = vn + h2 * a2n, ve + h2 * a2e, vd + h2 * a2d
        a3n, a3e, a3d, g30, g31, g32, g33, w3p, w3q, w3r = f(
            d + h2 * v2d, v3n, v3e, v3d, q0 + h2 * g20, q1 + h2 * g21, q2 + h2 * g22, q3 + h2 * g23,
            p + h2 * w2p, q + h2 * w2q, r + h2 * w2r, da, de, dr, wing, wind_ned_m_s, False)
        v4n, v4e, v4d = vn + dt_s * a3n, ve + dt_s * a3e, vd + dt_s * a3d
        a4n, a4e, a4d, g40, g41, g42, g43, w4p, w4q, w4r = f(
            d + dt_s * v3d, v4n, v4e, v4d, q0 + dt_s * g30, q1 + dt_s * g31, q2 + dt_s * g32,
            q3 + dt_s * g33, p + dt_s * w3p, q + dt_s * w3q, r + dt_s * w3r, da, de, dr, wing,
            wind_ned_m_s, False)
        h6 = dt_s / 6.0
        y6 = q0 + h6 * (g10 + 2 * g20 + 2 * g30 + g40)
        y7 = q1 + h6 * (g11 + 2 * g21 + 2 * g31 + g41)
        y8 = q2 + h6 * (g12 + 2 * g22 + 2 * g32 + g42)
        y9 = q3 + h6 * (g13 + 2 * g23 + 2 * g33 + g43)
        qn = math.sqrt(y6 * y6 + y7 * y7 + y8 * y8 + y9 * y9)
        return (n + h6 * (vn + 2 * v2n + 2 * v3n + v4n),
                e + h6 * (ve + 2 * v2e + 2 * v3e + v4e),
                d + h6 * (vd + 2 * v2d + 2 * v3d + v4d),
                vn + h6 * (a1n + 2 * a2n + 2 * a3n + a4n),
                ve + h6 * (a1e + 2 * a2e + 2 * a3e + a4e),
                vd + h6 * (a1d + 2 * a2d + 2 * a3d + a4d),
                y6 / qn, y7 / qn, y8 / qn, y9 / qn,
                p + h6 * (w1p + 2 * w2p + 2 * w3p + w4p),
                q + h6 * (w1q + 2 * w2q + 2 * w3q + w4q),
                r + h6 * (w1r + 2 * w2r + 2 * w3r + w4r))

    def outputs(self, x: State, surfaces: Surfaces, wing: float,
                wind_ned_m_s: Callable[[float], tuple[float, float, float]]) -> Outputs:
        """Derived quantities at a state (not on the integration path)."""
        _, _, d, vn, ve, vd, q0, q1, q2, q3, p, q, r = x
        da, de, dr = surfaces
        (fx, fy, fz, u, v, w, va, alpha, beta, qbar, rho, wind, lift, drag, cl, cd,
         stalled) = self._equations(d, vn, ve, vd, q0, q1, q2, q3, p, q, r, da, de, dr, wing,
                                    wind_ned_m_s, True)
        m = self.af.mass_kg
        g = self.g_m_s2
        h = -d
        return Outputs(
            airspeed_m_s=va,
            alpha_rad=alpha,
            beta_rad=beta,
            v_air_body_m_s=(u, v, w),
            specific_force_body_m_s2=(fx / m, fy / m, fz / m),
            lift_n=lift,
            drag_n=drag,
            cl=cl,
            cd=cd,
            load_factor=-fz / (m * g),
            dynamic_pressure_pa=qbar,
            density_kg_m3=rho,
            wind_ned_m_s=wind,
            air_energy_j=m * g * h + 0.5 * m * va * va,
            stalled=stalled,
        )


def _equations_function(af: Airframe, g_m_s2: float, density_kg_m3: Callable[[float], float],
                        inertia_inv: tuple[float, float, float, float]):
    """``eq(d, vn, ve, vd, q0..q3, p, q, r, da, de, dr, wing, wind, outputs)``.

    Aerodynamics in body axes, then either (``outputs`` false, the RK4 stages) the
    velocity, quaternion and body-rate derivatives as 10 floats (the position rates are
    the velocity), or (``outputs`` true) the aerodynamic force and the intermediate
    quantities of :class:`Outputs`. One function, so that a stage costs one call.
    """
    sqrt, atan2, asin, sin, cos = math.sqrt, math.atan2, math.asin, math.sin, math.cos
    s, b, c = af.wing_area_m2, af.span_m, af.chord_m
    a_pos, a_neg = af.alpha_stall_pos_rad, af.alpha_stall_neg_rad
    cl0, cl_alpha, cl_q, cl_de = af.cl0, af.cl_alpha_per_rad, af.cl_q, af.cl_elevator_per_rad
    cl_max, cl_min = af.cl_max, af.cl_min
    cd_min, k_induced, stowed = af.cd_min, af.k_induced, af.stowed_drag_area_m2
    cy_beta, cy_dr = af.cy_beta_per_rad, af.cy_rudder_per_rad
    croll_beta, croll_p, croll_r = af.croll_beta_per_rad, af.croll_p, af.croll_r_per_cl
    croll_da, croll_dr = af.croll_aileron_per_rad, af.croll_rudder_per_rad
    cm0, cm_alpha, cm_q, cm_de = af.cm0, af.cm_alpha_per_rad, af.cm_q, af.cm_elevator_per_rad
    cyaw_beta, cyaw_p, cyaw_r = af.cyaw_beta_per_rad, af.cyaw_p_per_cl, af.cyaw_r
    cyaw_da, cyaw_dr = af.cyaw_aileron_per_rad, af.cyaw_rudder_per_rad
    va_min = _MIN_AIRSPEED_M_S
    m = af.mass_kg
    ixx, iyy, izz = af.inertia_kg_m2
    ixz = af.ixz_kg_m2
    i00, i02, i11, i22 = inertia_inv

    def equations(d, vn, ve, vd, q0, q1, q2, q3, p, q, r, da, de, dr, f, wind_ned_m_s, outputs):
        h = -d
        wind = wind_ned_m_s(h)
        wn, we, wd = wind
        rho = density_kg_m3(h)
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
        va = sqrt(u * u + v * v + w * w)
        if va < va_min:
            va = va_min
        alpha = atan2(w, u)
        beta = v / va
        beta = beta if beta < 1.0 else 1.0      # max(-1, min(1, v / va)), written out
        beta = asin(beta if beta > -1.0 else -1.0)
        qbar = 0.5 * rho * va * va
        phat = p * b / (2 * va)
        qhat = q * c / (2 * va)
        rhat = r * b / (2 * va)

        if a_neg <= alpha <= a_pos:
            cl_static, cd_stall, stalled = cl0 + cl_alpha * alpha, 0.0, False
        else:
            cl_static, cd_stall, stalled = _lift_curve(af, alpha)
        cl_wing = cl_static + cl_q * qhat + cl_de * de
        if cl_wing > cl_max:
            cl_wing = cl_max
        elif cl_wing < cl_min:
            cl_wing = cl_min
        cl = f * cl_wing
        cd = f * (cd_min + k_induced * cl_wing * cl_wing + cd_stall)
        if f < 1.0:
            cd += (1.0 - f) * stowed / s
        cy = f * (cy_beta * beta + cy_dr * dr)
        croll = f * (croll_beta * beta + croll_p * phat + croll_r * cl * rhat
                     + croll_da * da + croll_dr * dr)
        cm = f * (cm0 + cm_alpha * alpha + cm_q * qhat + cm_de * de)
        cn = f * (cyaw_beta * beta + cyaw_p * cl * phat + cyaw_r * rhat
                  + cyaw_da * da + cyaw_dr * dr)
        qs = qbar * s
        lift = qs * cl
        drag = qs * cd
        side = qs * cy
        # Unit vectors in body axes: vhat, lift l = (sin a, 0, -cos a), side = vhat x l.
        vx, vy, vz = u / va, v / va, w / va
        lx, ly, lz = sin(alpha), 0.0, -cos(alpha)
        sx = vy * lz - vz * ly
        sy = vz * lx - vx * lz
        sz = vx * ly - vy * lx
        sn = sqrt(sx * sx + sy * sy + sz * sz) or 1.0
        sx, sy, sz = sx / sn, sy / sn, sz / sn
        fx = lift * lx - drag * vx + side * sx
        fy = lift * ly - drag * vy + side * sy
        fz = lift * lz - drag * vz + side * sz
        if outputs:
            return fx, fy, fz, u, v, w, va, alpha, beta, qbar, rho, wind, lift, drag, cl, cd, stalled
        mx = qs * b * croll
        my = qs * c * cm
        mz = qs * b * cn
        # H = I w with I = [[ixx,0,-ixz],[0,iyy,0],[-ixz,0,izz]]; wdot = I^-1 (M - w x H)
        hx = ixx * p - ixz * r
        hy = iyy * q
        hz = izz * r - ixz * p
        tx = mx - (q * hz - r * hy)
        ty = my - (r * hx - p * hz)
        tz = mz - (p * hy - q * hx)
        return ((r00 * fx + r01 * fy + r02 * fz) / m,
                (r10 * fx + r11 * fy + r12 * fz) / m,
                (r20 * fx + r21 * fy + r22 * fz) / m + g_m_s2,
                0.5 * (-q1 * p - q2 * q - q3 * r),
                0.5 * (q0 * p + q2 * r - q3 * q),
                0.5 * (q0 * q - q1 * r + q3 * p),
                0.5 * (q0 * r + q1 * q - q2 * p),
                i00 * tx + i02 * tz, i11 * ty, i02 * tx + i22 * tz)

    return equations


def inertia_inverse(af: Airframe) -> InertiaInverse:
    """Entries (00, 02, 11, 22) of the inverse inertia tensor (xz-symmetric airframe)."""
    ixx, iyy, izz = af.inertia_kg_m2
    ixz = af.ixz_kg_m2
    det = ixx * izz - ixz * ixz
    return izz / det, ixz / det, 1.0 / iyy, ixx / det


_dynamics_cache: dict[tuple, tuple[Airframe, Environment, Dynamics]] = {}


def _dynamics(af: Airframe, env: Environment, inertia_inv: InertiaInverse | None = None) -> Dynamics:
    """The :class:`Dynamics` of (af, env, inertia_inv) for the functional API below (kept)."""
    key = (id(af), id(env), None if inertia_inv is None else tuple(inertia_inv))
    hit = _dynamics_cache.get(key)
    if hit is not None and hit[0] is af and hit[1] is env:
        return hit[2]
    if len(_dynamics_cache) > 64:
        _dynamics_cache.clear()
    dyn = Dynamics(af, env.g_m_s2, env.density_kg_m3, inertia_inv)
    _dynamics_cache[key] = (af, env, dyn)
    return dyn


def derivative(x: State, surfaces: Surfaces, af: Airframe, env: Environment,
               scale: AeroScale, inertia_inv: InertiaInverse) -> State:
    """dx/dt for the state, with surfaces held (zero-order hold over the step)."""
    return _dynamics(af, env, inertia_inv).derivative(x, surfaces, scale.wing, env.wind_ned_m_s)


def rk4_step(x: State, dt_s: float, surfaces: Surfaces, af: Airframe, env: Environment,
             scale: AeroScale, inertia_inv: InertiaInverse) -> State:
    """One classical Runge-Kutta step; the quaternion is renormalised afterwards."""
    return _dynamics(af, env, inertia_inv).rk4_step(x, dt_s, surfaces, scale.wing, env.wind_ned_m_s)


def outputs(x: State, surfaces: Surfaces, af: Airframe, env: Environment, scale: AeroScale) -> Outputs:
    """Derived quantities at a state (not on the integration path)."""
    return _dynamics(af, env).outputs(x, surfaces, scale.wing, env.wind_ned_m_s)
