"""The flight software's airframe model: parameters, trim and linearisation.

The plant's airframe file (``examples/airframes/mars_sailplane.toml``) is the *world*.
The ``AF_*`` parameters below are the flight software's *belief* about that world: their
defaults equal the nominal file (a test compares every one against the file, so they
cannot drift), they are ordinary MAVLink parameters, and a robustness test flies the
controller designed from them against a plant whose airframe is scaled by +-20 %.
Gravity is ``ENV_G`` (declared by the estimator; 3.72 m/s^2 if absent). Density is never
a parameter: it is part of the flight condition (estimated on line, or from
:func:`glenn_density_kg_m3` for design grids).

Model (same force and moment structure as the plant, written independently):

- still air, rigid body, body axes FRD; state ``x = (V, alpha, beta, p, q, r, phi, theta,
  psi)`` with ``V`` the airspeed, ``alpha = atan2(w, u)``, ``beta = asin(v / V)``,
  3-2-1 Euler angles (body->NED);
- lift along ``(sin a, 0, -cos a)``, drag along ``-V/|V|``, side force along ``V x l``
  (wind axes, as in the plant), dimensionless derivatives per radian, rates normalised
  ``p b/2V``, ``q c/2V``, ``r b/2V``; Clr and Cnp scale with CL;
- lift curve linear between CLmin and CLmax and clamped there (the controller keeps out of
  stall; post-stall is not modelled), drag polar ``CD = CD0 + k CL^2``,
  ``k = 1/(pi e AR)`` (paper eq. 2);
- surfaces ``(da, de, dr)`` in radians with the standard signs of the plant: ``+da``
  rolls right, ``+de`` (trailing edge down) pitches nose down, ``+dr`` (trailing edge left)
  yaws nose left. The normalised HIL commands are ``roll = da/AF_DA_MAX``,
  ``pitch = -de/AF_DE_MAX``, ``yaw = -dr/AF_DR_MAX`` (positive = right wing down, nose up,
  nose right); :meth:`AirframeModel.surfaces_to_command` does the mapping.

Linear models are central differences of :meth:`AirframeModel.derivative` at a trim:
longitudinal ``(V, alpha, q, theta)`` driven by ``de``, lateral ``(beta, p, r, phi)`` driven
by ``(da, dr)``; both exactly decoupled at a wings-level trim of the symmetric airframe.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from flight_sw.params import Param

__all__ = [
    "PARAMS",
    "AirframeModel",
    "LinearModel",
    "Trim",
    "glenn_density_kg_m3",
    "param_value",
    "servo_move",
]

DEFAULT_G_M_S2 = 3.72  # Mars surface gravity, used when ENV_G is not in the store

_D = math.radians

PARAMS: tuple[Param, ...] = (
    Param("AF_MASS", 5.5, "kg", 0.5, 50.0, "Vehicle mass"),
    Param("AF_IXX", 2.75, "kg m^2", 0.01, 100.0, "Roll moment of inertia"),
    Param("AF_IYY", 1.35, "kg m^2", 0.01, 100.0, "Pitch moment of inertia"),
    Param("AF_IZZ", 4.03, "kg m^2", 0.01, 100.0, "Yaw moment of inertia"),
    Param("AF_IXZ", 0.0, "kg m^2", -10.0, 10.0, "Product of inertia xz (FRD)"),
    Param("AF_S", 2.07, "m^2", 0.1, 20.0, "Wing reference area"),
    Param("AF_SPAN", 5.7, "m", 0.5, 20.0, "Wing span (lateral reference length)"),
    Param("AF_CHORD", 0.36, "m", 0.05, 3.0, "Mean chord (longitudinal reference length)"),
    Param("AF_AR", 16.0, "", 2.0, 40.0, "Aspect ratio used in k = 1/(pi e AR)"),
    Param("AF_OSWALD", 1.0, "", 0.3, 1.2, "Oswald span efficiency e"),
    # max 0.1: sailplanes fly 0.01-0.03; from ~0.155 (other AF_* at default) the lateral
    # LQR has no stabilising solution and the flight software could not boot
    Param("AF_CD0", 0.015, "", 0.001, 0.1, "Minimum (zero-lift) drag coefficient CDmin"),
    Param("AF_CLMAX", 1.2, "", 0.3, 3.0, "Maximum lift coefficient (stall)"),
    Param("AF_CLMIN", -1.2, "", -3.0, 0.0, "Minimum lift coefficient (negative stall)"),
    Param("AF_NLIM", 2.0, "g", 1.0, 10.0, "Structural load-factor limit n"),
    Param("AF_CL0", 0.2, "", -0.5, 1.0, "Lift coefficient at zero alpha"),
    Param("AF_CLA", 5.5, "1/rad", 1.0, 10.0, "Lift-curve slope dCL/dalpha"),
    Param("AF_CLQ", 4.4, "1/rad", -20.0, 40.0, "Lift due to pitch rate dCL/d(q c/2V)"),
    Param("AF_CLDE", 0.25, "1/rad", -2.0, 2.0, "Lift due to elevator (TE down positive)"),
    Param("AF_CM0", 0.0, "", -0.5, 0.5, "Pitching moment at zero alpha and elevator"),
    Param("AF_CMA", -0.69, "1/rad", -5.0, 0.0, "Static stability dCm/dalpha"),
    Param("AF_CMQ", -19.7, "1/rad", -100.0, 0.0, "Pitch damping dCm/d(q c/2V)"),
    Param("AF_CMDE", -1.1, "1/rad", -5.0, 0.0, "Elevator power dCm/dde (TE down positive)"),
    Param("AF_CYB", -0.2, "1/rad", -3.0, 1.0, "Side force due to sideslip"),
    Param("AF_CYDR", 0.08, "1/rad", -1.0, 1.0, "Side force due to rudder (TE left positive)"),
    Param("AF_CLB", -0.07, "1/rad", -1.0, 1.0, "Rolling moment due to sideslip (dihedral)"),
    Param("AF_CLP", -0.9, "1/rad", -5.0, 0.0, "Roll damping dCl/d(p b/2V)"),
    Param("AF_CLR_CL", 0.25, "1/rad", -2.0, 2.0, "Rolling moment due to yaw rate, per unit CL"),
    Param("AF_CLDA", 0.30, "1/rad", 0.01, 2.0, "Aileron power (positive rolls right)"),
    Param("AF_CLDR", 0.003, "1/rad", -0.5, 0.5, "Rolling moment due to rudder"),
    Param("AF_CNB", 0.045, "1/rad", -1.0, 1.0, "Weathercock stability dCn/dbeta"),
    Param("AF_CNP_CL", -0.125, "1/rad", -2.0, 2.0, "Yawing moment due to roll rate, per unit CL"),
    Param("AF_CNR", -0.04, "1/rad", -2.0, 0.0, "Yaw damping dCn/d(r b/2V)"),
    Param("AF_CNDA", -0.03, "1/rad", -1.0, 1.0, "Adverse yaw due to aileron"),
    Param("AF_CNDR", -0.022, "1/rad", -1.0, 0.0, "Rudder power (TE left positive yaws left)"),
    Param("AF_DA_MAX", _D(20.0), "rad", 0.01, 1.0, "Aileron travel at command +-1"),
    Param("AF_DE_MAX", _D(25.0), "rad", 0.01, 1.0, "Elevator travel at command +-1"),
    Param("AF_DR_MAX", _D(25.0), "rad", 0.01, 1.0, "Rudder travel at command +-1"),
    Param("AF_ACT_TAU", 0.05, "s", 0.0, 1.0, "Surface servo first-order time constant"),
    Param("AF_ACT_RATE", _D(120.0), "rad/s", 0.1, 20.0, "Surface servo slew-rate limit"),
)

_DEFAULTS = {p.name: p.default for p in PARAMS}


def param_value(params: Mapping[str, float] | object | None, name: str, default: float | None = None) -> float:
    """``params[name]`` when the store has it, else the declared (or given) default.

    Accepts a :class:`flight_sw.params.ParamStore`, a plain mapping or ``None``, so that a
    component can be built from a store holding only some modules' parameters.
    """
    if params is not None and name in params:  # type: ignore[operator]
        return float(params[name])  # type: ignore[index]
    if default is not None:
        return float(default)
    return float(_DEFAULTS[name])


def glenn_density_kg_m3(altitude_m: float) -> float:
    """NASA Glenn Mars atmosphere (h < 7000 m): density at ``altitude_m``.

    T = -31 - 0.000998 h [C]; p = 0.699 exp(-0.00009 h) [kPa]; rho = p / (0.1921 (T + 273.1)).
    """
    t_c = -31.0 - 0.000998 * altitude_m
    p_kpa = 0.699 * math.exp(-0.00009 * altitude_m)
    return p_kpa / (0.1921 * (t_c + 273.1))


@dataclass(frozen=True)
class Trim:
    """A steady gliding flight condition of the model (still air, coordinated, beta = 0).

    Angles in radians; rates are body rates in rad/s; surfaces are standard-sign radians.
    """

    airspeed_m_s: float
    density_kg_m3: float
    bank_rad: float
    cl: float
    cd: float
    load_factor: float  # lift / weight
    alpha_rad: float
    gamma_rad: float  # flight-path angle, negative descending
    theta_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    aileron_rad: float
    elevator_rad: float
    rudder_rad: float
    dynamic_pressure_pa: float

    @property
    def lift_to_drag(self) -> float:
        return self.cl / self.cd

    @property
    def sink_rate_m_s(self) -> float:
        return -self.airspeed_m_s * math.sin(self.gamma_rad)

    def state(self) -> np.ndarray:
        """The model state ``(V, alpha, beta, p, q, r, phi, theta, psi)`` of this trim."""
        return np.array([self.airspeed_m_s, self.alpha_rad, 0.0, self.p_rad_s, self.q_rad_s,
                         self.r_rad_s, self.bank_rad, self.theta_rad, 0.0])

    def surfaces(self) -> np.ndarray:
        return np.array([self.aileron_rad, self.elevator_rad, self.rudder_rad])


@dataclass(frozen=True)
class LinearModel:
    """``dx/dt = A x + B u`` about a trim: deviations, SI units, radians."""

    a: np.ndarray
    b: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    trim: Trim

    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.a)


_STATE_NAMES = ("V", "alpha", "beta", "p", "q", "r", "phi", "theta", "psi")
_LON = (0, 1, 4, 7)  # V, alpha, q, theta
_LAT = (2, 3, 5, 6)  # beta, p, r, phi
# Central-difference steps per state (m/s, rad, rad/s) and per surface (rad).
_STEP_X = np.array([1e-4, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
_STEP_U = 1e-6


@dataclass(frozen=True)
class AirframeModel:
    """The airframe as the flight software believes it to be (SI units, radians)."""

    mass_kg: float
    ixx_kg_m2: float
    iyy_kg_m2: float
    izz_kg_m2: float
    ixz_kg_m2: float
    wing_area_m2: float
    span_m: float
    chord_m: float
    aspect_ratio: float
    oswald: float
    cd0: float
    cl_max: float
    cl_min: float
    load_limit: float
    cl0: float
    cl_alpha: float
    cl_q: float
    cl_de: float
    cm0: float
    cm_alpha: float
    cm_q: float
    cm_de: float
    cy_beta: float
    cy_dr: float
    croll_beta: float
    croll_p: float
    croll_r_per_cl: float
    croll_da: float
    croll_dr: float
    cyaw_beta: float
    cyaw_p_per_cl: float
    cyaw_r: float
    cyaw_da: float
    cyaw_dr: float
    da_max_rad: float
    de_max_rad: float
    dr_max_rad: float
    actuator_tau_s: float
    actuator_rate_rad_s: float
    g_m_s2: float = DEFAULT_G_M_S2

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_params(cls, params: Mapping[str, float] | object | None = None) -> AirframeModel:
        """Build from a parameter store (``AF_*``, ``ENV_G``); missing names take defaults."""
        v = lambda name: param_value(params, name)  # noqa: E731
        return cls(
            mass_kg=v("AF_MASS"), ixx_kg_m2=v("AF_IXX"), iyy_kg_m2=v("AF_IYY"),
            izz_kg_m2=v("AF_IZZ"), ixz_kg_m2=v("AF_IXZ"),
            wing_area_m2=v("AF_S"), span_m=v("AF_SPAN"), chord_m=v("AF_CHORD"),
            aspect_ratio=v("AF_AR"), oswald=v("AF_OSWALD"), cd0=v("AF_CD0"),
            cl_max=v("AF_CLMAX"), cl_min=v("AF_CLMIN"), load_limit=v("AF_NLIM"),
            cl0=v("AF_CL0"), cl_alpha=v("AF_CLA"), cl_q=v("AF_CLQ"), cl_de=v("AF_CLDE"),
            cm0=v("AF_CM0"), cm_alpha=v("AF_CMA"), cm_q=v("AF_CMQ"), cm_de=v("AF_CMDE"),
            cy_beta=v("AF_CYB"), cy_dr=v("AF_CYDR"),
            croll_beta=v("AF_CLB"), croll_p=v("AF_CLP"), croll_r_per_cl=v("AF_CLR_CL"),
            croll_da=v("AF_CLDA"), croll_dr=v("AF_CLDR"),
            cyaw_beta=v("AF_CNB"), cyaw_p_per_cl=v("AF_CNP_CL"), cyaw_r=v("AF_CNR"),
            cyaw_da=v("AF_CNDA"), cyaw_dr=v("AF_CNDR"),
            da_max_rad=v("AF_DA_MAX"), de_max_rad=v("AF_DE_MAX"), dr_max_rad=v("AF_DR_MAX"),
            actuator_tau_s=v("AF_ACT_TAU"), actuator_rate_rad_s=v("AF_ACT_RATE"),
            g_m_s2=param_value(params, "ENV_G", DEFAULT_G_M_S2),
        )

    # -- polar ------------------------------------------------------------------------------
    # (cached: the controller reads these several times per 4 ms step)
    @cached_property
    def k_induced(self) -> float:
        """k of CD = CD0 + k CL^2 (paper eq. 2)."""
        return 1.0 / (math.pi * self.oswald * self.aspect_ratio)

    @cached_property
    def weight_n(self) -> float:
        return self.mass_kg * self.g_m_s2

    @cached_property
    def _roll_yaw_det(self) -> float:
        """Determinant of the (da, dr) -> (Cl, Cn) system of :meth:`lateral_trim_surfaces`."""
        return self.croll_da * self.cyaw_dr - self.croll_dr * self.cyaw_da

    @cached_property
    def _lift_pitch_det(self) -> float:
        """Determinant of the (alpha, de) -> (CL, Cm) system of :meth:`alpha_elevator_for`."""
        return self.cl_alpha * self.cm_de - self.cl_de * self.cm_alpha

    @property
    def cl_best_glide(self) -> float:
        """CL* = sqrt(CD0 / k), the lift coefficient of maximum L/D."""
        return math.sqrt(self.cd0 / self.k_induced)

    @property
    def max_lift_to_drag(self) -> float:
        """(L/D)max = 1 / (2 sqrt(CD0 k))."""
        return 1.0 / (2.0 * math.sqrt(self.cd0 * self.k_induced))

    def drag_coefficient(self, cl: float) -> float:
        return self.cd0 + self.k_induced * cl * cl

    def stall_speed_m_s(self, density_kg_m3: float, load_factor: float = 1.0) -> float:
        """Airspeed at which CLmax carries ``load_factor`` times the weight."""
        return math.sqrt(2.0 * load_factor * self.weight_n
                         / (density_kg_m3 * self.wing_area_m2 * self.cl_max))

    def cl_limit(self, airspeed_m_s: float, density_kg_m3: float, margin: float = 1.0) -> float:
        """Largest CL allowed: ``margin * CLmax`` and the load limit ``n <= AF_NLIM``."""
        qbar_s = 0.5 * density_kg_m3 * airspeed_m_s ** 2 * self.wing_area_m2
        return min(margin * self.cl_max, self.load_limit * self.weight_n / max(qbar_s, 1e-9))

    def best_glide(self, density_kg_m3: float) -> Trim:
        """Wings-level trim at CL* (maximum L/D): ``V = sqrt(2 W cos(gamma) / (rho S CL*))``."""
        cl = self.cl_best_glide
        gamma = -math.atan(self.drag_coefficient(cl) / cl)
        v = math.sqrt(2.0 * self.weight_n * math.cos(gamma) / (density_kg_m3 * self.wing_area_m2 * cl))
        return self.trim(v, density_kg_m3)

    # -- trim -------------------------------------------------------------------------------
    def alpha_elevator_for(self, cl: float, qhat: float) -> tuple[float, float]:
        """(alpha, de) giving lift coefficient ``cl`` with Cm = 0 at normalised pitch rate."""
        # CL = cl0 + a alpha + CLq qhat + CLde de ;  0 = cm0 + Cma alpha + Cmq qhat + Cmde de
        a11, a12, a21, a22 = self.cl_alpha, self.cl_de, self.cm_alpha, self.cm_de
        b1 = cl - self.cl0 - self.cl_q * qhat
        b2 = -self.cm0 - self.cm_q * qhat
        det = self._lift_pitch_det
        return (b1 * a22 - a12 * b2) / det, (a11 * b2 - a21 * b1) / det

    def alpha_from_cl(self, cl: float, qhat: float, de_rad: float) -> float:
        """Invert the linear lift curve at given pitch rate and elevator."""
        return (cl - self.cl0 - self.cl_q * qhat - self.cl_de * de_rad) / self.cl_alpha

    def trim(self, airspeed_m_s: float, density_kg_m3: float, bank_rad: float = 0.0) -> Trim:
        """Steady coordinated gliding turn (wings level for ``bank_rad = 0``) in still air.

        Along the path drag balances the weight component, ``sin(gamma) = -D/W``; normal to
        it ``L cos(phi) = W cos(gamma)``, so ``n = cos(gamma)/cos(phi)`` and the turn rate
        is ``psi_dot = g n sin(phi) / (V cos(gamma))``. Exact for wings level; in a turn
        the Euler bank is taken equal to the bank about the velocity (small-alpha).
        """
        v = airspeed_m_s
        qbar, qs, cl, cd, n, alpha, gamma, theta, p, q, r, de = self._trim_solution(v, density_kg_m3, bank_rad)
        da, dr = self.lateral_trim_surfaces(v, qs, cl, p, q, r)
        return Trim(v, density_kg_m3, bank_rad, cl, cd, n, alpha, gamma, theta, p, q, r,
                    da, de, dr, qbar)

    def trim_reference(self, airspeed_m_s: float, density_kg_m3: float,
                       bank_rad: float = 0.0) -> tuple[float, float, float]:
        """``(cl, q_rad_s, theta_rad)`` of :meth:`trim` (the pitch law's references), without
        the lateral trim surfaces and the :class:`Trim` record."""
        sol = self._trim_solution(airspeed_m_s, density_kg_m3, bank_rad)
        return sol[2], sol[9], sol[7]

    def _trim_solution(self, v: float, density_kg_m3: float, bank_rad: float) -> tuple[float, ...]:
        """(qbar, qbar S, CL, CD, n, alpha, gamma, theta, p, q, r, de) of :meth:`trim`."""
        cos, sin, asin = math.cos, math.sin, math.asin
        qbar = 0.5 * density_kg_m3 * v * v
        qs = qbar * self.wing_area_m2
        w = self.weight_n
        cd0, k = self.cd0, self.k_induced
        cphi = cos(bank_rad)
        gamma = 0.0
        for _ in range(50):
            n = cos(gamma) / cphi
            cl = n * w / qs
            cd = cd0 + k * cl * cl
            new = -cd * qs / w
            new = new if new < 1.0 else 1.0          # max(-1, min(1, new)), written out
            new = asin(new if new > -1.0 else -1.0)
            if abs(new - gamma) < 1e-15:
                break
            gamma = new
        n = cos(gamma) / cphi
        cl = n * w / qs
        cd = cd0 + k * cl * cl
        sphi = sin(bank_rad)
        psi_dot = self.g_m_s2 * n * sphi / (v * cos(gamma))
        # alpha and theta depend on each other only through q, r (tiny): two passes.
        # (alpha_elevator_for and _pitch_for_path written out, the same arithmetic)
        a11, a12, a21, a22 = self.cl_alpha, self.cl_de, self.cm_alpha, self.cm_de
        b1_0, cl_q, cm0, cm_q = cl - self.cl0, self.cl_q, self.cm0, self.cm_q
        det = self._lift_pitch_det
        sin_gamma = sin(gamma)
        psi_sphi, psi_cphi = psi_dot * sphi, psi_dot * cphi
        alpha, theta = 0.0, gamma
        for _ in range(3):
            sth, cth = sin(theta), cos(theta)
            p = -psi_dot * sth
            q = psi_sphi * cth
            r = psi_cphi * cth
            qhat = q * self.chord_m / (2.0 * v)
            b1 = b1_0 - cl_q * qhat
            b2 = -cm0 - cm_q * qhat
            alpha, de = (b1 * a22 - a12 * b2) / det, (a11 * b2 - a21 * b1) / det
            a_, b_ = cos(alpha), cphi * sin(alpha)
            rr = math.hypot(a_, b_)
            x = sin_gamma / rr
            x = x if x < 1.0 else 1.0                # max(-1, min(1, x)), written out
            theta = math.atan2(b_, a_) + asin(x if x > -1.0 else -1.0)
        return qbar, qs, cl, cd, n, alpha, gamma, theta, p, q, r, de

    def lateral_trim_surfaces(self, v: float, qbar_s: float, cl: float, p: float, q: float,
                              r: float) -> tuple[float, float]:
        """Aileron and rudder (rad) that null rolling and yawing moments at beta = 0.

        ``qbar_s`` is dynamic pressure times wing area (N), rates are body rates (rad/s).
        """
        qs = qbar_s
        b = self.span_m
        phat, rhat = p * b / (2 * v), r * b / (2 * v)
        # x and z of _gyroscopic(p, q, r), written out
        ixz = self.ixz_kg_m2
        hx = self.ixx_kg_m2 * p - ixz * r
        hy = self.iyy_kg_m2 * q
        hz = self.izz_kg_m2 * r - ixz * p
        gx, gz = -(q * hz - r * hy), -(p * hy - q * hx)
        cl_need = -gx / (qs * b) - (self.croll_p * phat + self.croll_r_per_cl * cl * rhat)
        cn_need = -gz / (qs * b) - (self.cyaw_p_per_cl * cl * phat + self.cyaw_r * rhat)
        det = self._roll_yaw_det
        da = (cl_need * self.cyaw_dr - self.croll_dr * cn_need) / det
        dr = (self.croll_da * cn_need - self.cyaw_da * cl_need) / det
        return da, dr

    def _gyroscopic(self, p, q, r) -> tuple[float, float, float]:
        """``-(w x I w)``: the inertial moment terms of Euler's equations."""
        hx = self.ixx_kg_m2 * p - self.ixz_kg_m2 * r
        hy = self.iyy_kg_m2 * q
        hz = self.izz_kg_m2 * r - self.ixz_kg_m2 * p
        return -(q * hz - r * hy), -(r * hx - p * hz), -(p * hy - q * hx)

    # -- 6-DOF equations --------------------------------------------------------------------
    def aero_coefficients(self, v, alpha, beta, p, q, r, da, de, dr):
        """(CL, CD, CY, Cl, Cm, Cn) at an air-relative state (plant force structure)."""
        b, c = self.span_m, self.chord_m
        phat, qhat, rhat = p * b / (2 * v), q * c / (2 * v), r * b / (2 * v)
        cl = self.cl0 + self.cl_alpha * alpha + self.cl_q * qhat + self.cl_de * de
        cl = min(self.cl_max, max(self.cl_min, cl))
        cd = self.drag_coefficient(cl)
        cy = self.cy_beta * beta + self.cy_dr * dr
        croll = (self.croll_beta * beta + self.croll_p * phat + self.croll_r_per_cl * cl * rhat
                 + self.croll_da * da + self.croll_dr * dr)
        cm = self.cm0 + self.cm_alpha * alpha + self.cm_q * qhat + self.cm_de * de
        cn = (self.cyaw_beta * beta + self.cyaw_p_per_cl * cl * phat + self.cyaw_r * rhat
              + self.cyaw_da * da + self.cyaw_dr * dr)
        return cl, cd, cy, croll, cm, cn

    def derivative(self, x, surfaces, density_kg_m3: float) -> np.ndarray:
        """dx/dt of ``x = (V, alpha, beta, p, q, r, phi, theta, psi)`` in still air.

        Body-axis Newton-Euler equations with 3-2-1 Euler kinematics, converted to the
        air-data variables: ``V' = (u u' + v v' + w w')/V``, ``alpha' = (u w' - w u')/(u^2+w^2)``,
        ``beta' = (V v' - v V')/(V sqrt(u^2 + w^2))``.
        """
        vv, alpha, beta, p, q, r, phi, theta, _ = (float(s) for s in x)
        da, de, dr = (float(s) for s in surfaces)
        m, g = self.mass_kg, self.g_m_s2
        ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
        u, v, w = vv * ca * cb, vv * sb, vv * sa * cb
        qs = 0.5 * density_kg_m3 * vv * vv * self.wing_area_m2
        cl, cd, cy, croll, cm, cn = self.aero_coefficients(vv, alpha, beta, p, q, r, da, de, dr)
        lift, drag, side = qs * cl, qs * cd, qs * cy
        vx, vy, vz = u / vv, v / vv, w / vv
        lx, ly, lz = sa, 0.0, -ca
        sx, sy, sz = vy * lz - vz * ly, vz * lx - vx * lz, vx * ly - vy * lx
        sn = math.sqrt(sx * sx + sy * sy + sz * sz) or 1.0
        fx = lift * lx - drag * vx + side * sx / sn
        fy = lift * ly - drag * vy + side * sy / sn
        fz = lift * lz - drag * vz + side * sz / sn
        sphi, cphi, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        du = r * v - q * w + fx / m - g * sth
        dv = p * w - r * u + fy / m + g * cth * sphi
        dw = q * u - p * v + fz / m + g * cth * cphi
        gx, gy, gz = self._gyroscopic(p, q, r)
        mx = qs * self.span_m * croll + gx
        my = qs * self.chord_m * cm + gy
        mz = qs * self.span_m * cn + gz
        ixx, izz, ixz = self.ixx_kg_m2, self.izz_kg_m2, self.ixz_kg_m2
        det = ixx * izz - ixz * ixz
        dp = (izz * mx + ixz * mz) / det
        dq = my / self.iyy_kg_m2
        dr_ = (ixz * mx + ixx * mz) / det
        dphi = p + (q * sphi + r * cphi) * math.tan(theta)
        dtheta = q * cphi - r * sphi
        dpsi = (q * sphi + r * cphi) / cth
        dvv = (u * du + v * dv + w * dw) / vv
        uw2 = u * u + w * w
        dalpha = (u * dw - w * du) / uw2
        dbeta = (vv * dv - v * dvv) / (vv * math.sqrt(uw2))
        return np.array([dvv, dalpha, dbeta, dp, dq, dr_, dphi, dtheta, dpsi])

    def jacobians(self, trim: Trim) -> tuple[np.ndarray, np.ndarray]:
        """Full 9-state A (9x9) and B (9x3, surfaces da, de, dr) by central differences."""
        x0, u0, rho = trim.state(), trim.surfaces(), trim.density_kg_m3
        a = np.zeros((9, 9))
        for j in range(9):
            h = _STEP_X[j]
            e = np.zeros(9)
            e[j] = h
            a[:, j] = (self.derivative(x0 + e, u0, rho) - self.derivative(x0 - e, u0, rho)) / (2 * h)
        b = np.zeros((9, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = _STEP_U
            b[:, j] = (self.derivative(x0, u0 + e, rho) - self.derivative(x0, u0 - e, rho)) / (2 * _STEP_U)
        return a, b

    def linearize(self, trim: Trim) -> tuple[LinearModel, LinearModel]:
        """(longitudinal, lateral) linear models at ``trim`` (see the module docstring)."""
        a, b = self.jacobians(trim)
        lon = LinearModel(a[np.ix_(_LON, _LON)], b[np.ix_(_LON, (1,))],
                          tuple(_STATE_NAMES[i] for i in _LON), ("elevator",), trim)
        lat = LinearModel(a[np.ix_(_LAT, _LAT)], b[np.ix_(_LAT, (0, 2))],
                          tuple(_STATE_NAMES[i] for i in _LAT), ("aileron", "rudder"), trim)
        return lon, lat

    def servo_step(self, position_rad: float, command_rad: float, limit_rad: float, dt_s: float) -> float:
        """One step of the servo model: first-order lag, slew limit, travel limit."""
        lag, max_step = self.servo_coefficients(dt_s)
        return servo_move(position_rad, command_rad, limit_rad, lag, max_step)

    def servo_coefficients(self, dt_s: float) -> tuple[float | None, float]:
        """(lag factor ``1 - exp(-dt/tau)``, None without lag; slew per step) for :func:`servo_move`."""
        tau = self.actuator_tau_s
        return (1.0 - math.exp(-dt_s / tau) if tau > 0.0 else None), self.actuator_rate_rad_s * dt_s

    # -- command mapping --------------------------------------------------------------------
    def surfaces_to_command(self, da: float, de: float, dr: float) -> tuple[float, float, float]:
        """Standard-sign surfaces (rad) -> normalised (roll, pitch, yaw) in [-1, 1]."""
        return (_clip_unit(da / self.da_max_rad), _clip_unit(-de / self.de_max_rad),
                _clip_unit(-dr / self.dr_max_rad))


def servo_move(position_rad: float, command_rad: float, limit_rad: float, lag: float | None,
               max_step_rad: float) -> float:
    """The servo step of :meth:`AirframeModel.servo_step` with its coefficients for one dt."""
    step = command_rad - position_rad
    if lag is not None:
        step *= lag
    # max(lo, min(hi, x)) written out (the same result, NaN and signed zeros included)
    step = step if step < max_step_rad else max_step_rad
    step = step if step > -max_step_rad else -max_step_rad
    x = position_rad + step
    x = x if x < limit_rad else limit_rad
    return x if x > -limit_rad else -limit_rad


def _clip_unit(x: float) -> float:
    """max(-1, min(1, x)), written out."""
    x = x if x < 1.0 else 1.0
    return x if x > -1.0 else -1.0


def _pitch_for_path(gamma: float, alpha: float, bank: float) -> float:
    """Pitch angle giving flight path ``gamma`` at ``alpha``, beta = 0 and bank ``bank``.

    sin(gamma) = cos(alpha) sin(theta) - cos(phi) sin(alpha) cos(theta).
    """
    a_, b_ = math.cos(alpha), math.cos(bank) * math.sin(alpha)
    rr = math.hypot(a_, b_)
    return math.atan2(b_, a_) + math.asin(max(-1.0, min(1.0, math.sin(gamma) / rr)))
