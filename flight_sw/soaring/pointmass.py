"""The paper's 3-DOF point-mass sailplane in a steady linear wind shear (the planning model).

Model: paper eqs. 1–5 with the wind profile of eq. 12, the gravity terms of eq. 4 corrected
(see below). One set of equations (:func:`_equations`) is evaluated either on numpy floats
(:func:`derivative`, for scipy integration) or on CasADi symbols (:func:`casadi_rhs`, for
the collocation NLP), so the two cannot drift apart.

Sign conventions (all SI, radians):

- inertial frame NED as the paper's eq. 3 and shared/DESIGN.md: ``x`` along the wind
  (the wind blows toward ``+x``), ``y`` to the right of ``x`` seen from above, ``z`` down;
  altitude ``h = -z``;
- state ``[x, y, z, Va, gamma, psi]``: ``Va`` airspeed (air-relative), ``gamma`` the
  air-relative flight-path angle, **positive climbing** (``dz/dt = -Va sin(gamma)``, eq. 3),
  ``psi`` the air-relative heading measured from ``+x`` toward ``+y`` (clockwise seen from
  above): ``psi = 0`` is downwind, ``psi = +-pi`` into the wind;
- controls ``[CL, phi]``: lift ``L = CL q S`` (eq. 1) perpendicular to the airspeed, along
  the aircraft's "up" for ``CL > 0``; bank ``phi`` about the airspeed vector, **positive
  right wing down**, which tilts the lift toward ``+psi`` so ``phi > 0`` turns right
  (``dpsi/dt > 0``);
- wind ``W = (Wx(h), 0, 0)`` with ``Wx = beta (h - h_ref) + W0`` (eq. 12 written with the
  altitude; ``beta = dWx/dh > 0`` means the wind grows with height), steady, so
  ``dWx/dt = beta dh/dt = beta Va sin(gamma)`` (eq. 5);
- drag polar ``CD = CD0 + k CL^2`` (eq. 2), ``k = 1 / (pi e AR)``.

Equations of motion (Newton's law projected on the air-relative velocity direction
``e_V = (cg cp, cg sp, -sg)``, on ``e_gamma = de_V/dgamma`` and on ``e_psi``)::

    dx/dt  = Va cos(gamma) cos(psi) + Wx
    dy/dt  = Va cos(gamma) sin(psi)
    dz/dt  = -Va sin(gamma)
    m dVa/dt             = -D - m g sin(gamma) - m dWx/dt cos(gamma) cos(psi)
    m Va dgamma/dt       =  L cos(phi) - m g cos(gamma) + m dWx/dt sin(gamma) cos(psi)
    m Va cos(gamma) dpsi/dt = L sin(phi) + m dWx/dt sin(psi)

What we found about the paper's eq. 4: its left-hand sides (the wind-rate terms) are the
projections above, but its gravity terms read ``+m g sin(gamma)`` and ``+m g cos(gamma)``.
With its own kinematics (eq. 3, ``dz/dt = -Va sin(gamma)``, ``gamma > 0`` climbing, ``z``
down) gravity ``(0, 0, +m g)`` projects to ``-m g sin(gamma)`` on ``e_V`` and
``-m g cos(gamma)`` on ``e_gamma``: a climbing glider must slow down and level flight needs
``L = m g``. The paper's signs describe gravity pointing up. The standard literature
(Zhao 2004, "Optimal patterns of glider dynamic soaring", eqs. 1–6; Sachs 2005) has the
corrected form above (Zhao measures the heading from the other horizontal axis, which
swaps his ``sin(psi)``/``cos(psi)`` against ours). The paper's third line omits no gravity
term and agrees with ours; in its second line ``-dWz/dt`` should read
``-dWz/dt cos(gamma)`` (immaterial here, ``Wz = 0``).

Energy: the air-relative total energy ``E = m g h + m Va^2 / 2`` changes at
``dE/dt = -D Va - m Va dWx/dt cos(gamma) cos(psi)
= -D Va - m beta Va^2 sin(gamma) cos(gamma) cos(psi)``: a climb into the wind
(``sin(gamma) > 0``, ``cos(psi) < 0``) or a descent downwind gains energy from the shear.

Body rates (for the imaging constraint) assume the body axes coincide with the wind axes
(angle of attack and sideslip small), Euler angles ``(psi, gamma, phi)`` in the 3-2-1
sequence: ``p = dphi/dt - dpsi/dt sin(gamma)``,
``q = dgamma/dt cos(phi) + dpsi/dt cos(gamma) sin(phi)``,
``r = dpsi/dt cos(gamma) cos(phi) - dgamma/dt sin(phi)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from flight_sw.model import param_value

__all__ = [
    "PointMass",
    "LinearShear",
    "STATE_NAMES",
    "CONTROL_NAMES",
    "derivative",
    "casadi_rhs",
    "total_energy_j",
    "energy_rate_w",
    "load_factor",
    "body_rates",
]

STATE_NAMES = ("x_m", "y_m", "z_m", "va_m_s", "gamma_rad", "psi_rad")
CONTROL_NAMES = ("cl", "phi_rad")


class ModelConstants(Protocol):
    """The constants the equations read: a :class:`PointMass` (floats) or the planner's NLP
    parameters (CasADi symbols), so one set of equations serves both."""

    @property
    def mass_kg(self) -> Any: ...
    @property
    def wing_area_m2(self) -> Any: ...
    @property
    def cd0(self) -> Any: ...
    @property
    def k(self) -> Any: ...
    @property
    def rho_kg_m3(self) -> Any: ...
    @property
    def g_m_s2(self) -> Any: ...


@dataclass(frozen=True)
class PointMass:
    """Constants of the point-mass model (paper Table 4 and the planet).

    ``cl_min`` is negative (the paper's ``|CLmin| = CLmax``); ``n_max`` bounds ``|L| / (m g)``
    (eq. 8, applied to both signs of lift).
    """

    mass_kg: float = 5.5
    wing_area_m2: float = 2.07
    cd0: float = 0.015
    k: float = 1.0 / (math.pi * 16.0)
    cl_max: float = 1.2
    cl_min: float = -1.2
    n_max: float = 2.0
    rho_kg_m3: float = 0.0137
    g_m_s2: float = 3.72

    def __post_init__(self) -> None:
        for name in ("mass_kg", "wing_area_m2", "rho_kg_m3", "g_m_s2", "n_max", "cl_max"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"PointMass.{name} must be > 0, got {getattr(self, name)!r}")
        if not (self.cl_min < self.cl_max) or self.cd0 < 0.0 or self.k < 0.0:
            raise ValueError("PointMass: needs cl_min < cl_max, cd0 >= 0 and k >= 0")

    @classmethod
    def from_params(cls, params: Mapping[str, float] | object | None, rho_kg_m3: float,
                    g_m_s2: float) -> PointMass:
        """From the flight software's ``AF_*`` parameters (missing names take their defaults).

        ``k = 1 / (pi AF_OSWALD AF_AR)``; density and gravity are the flight condition.
        """
        v = lambda name: param_value(params, name)  # noqa: E731
        return cls(mass_kg=v("AF_MASS"), wing_area_m2=v("AF_S"), cd0=v("AF_CD0"),
                   k=1.0 / (math.pi * v("AF_OSWALD") * v("AF_AR")), cl_max=v("AF_CLMAX"),
                   cl_min=v("AF_CLMIN"), n_max=v("AF_NLIM"), rho_kg_m3=float(rho_kg_m3),
                   g_m_s2=float(g_m_s2))

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.g_m_s2

    @property
    def max_lift_to_drag(self) -> float:
        """(L/D)max = 1 / (2 sqrt(CD0 k))."""
        return 1.0 / (2.0 * math.sqrt(self.cd0 * self.k))

    def stall_speed_m_s(self, load_factor: float = 1.0) -> float:
        """Airspeed at which CLmax carries ``load_factor`` times the weight."""
        return math.sqrt(2.0 * load_factor * self.weight_n / (self.rho_kg_m3 * self.wing_area_m2 * self.cl_max))

    def cl_limit(self, va_m_s: float) -> float:
        """Largest CL allowed at ``va_m_s``: stall (eq. 7) and load factor (eq. 8)."""
        return min(self.cl_max, self.n_max * self.weight_n / (0.5 * self.rho_kg_m3 * va_m_s ** 2 * self.wing_area_m2))


@dataclass(frozen=True)
class LinearShear:
    """Steady linear wind profile ``Wx = beta (h - h_ref) + W0`` blowing toward ``+x`` (eq. 12)."""

    beta_per_s: float
    h_ref_m: float = 1.0
    w0_m_s: float = 0.0

    def wind_m_s(self, h_m):
        return self.beta_per_s * (h_m - self.h_ref_m) + self.w0_m_s


def _equations(sin, cos, model: ModelConstants, beta, h_ref, w0, state, control):
    """The six state rates as a tuple; ``sin``/``cos`` from numpy or CasADi."""
    _, _, z, va, gamma, psi = (state[i] for i in range(6))
    cl, phi = control[0], control[1]
    m, g = model.mass_kg, model.g_m_s2
    qs = 0.5 * model.rho_kg_m3 * model.wing_area_m2 * va * va
    lift = cl * qs
    drag = (model.cd0 + model.k * cl * cl) * qs
    sg, cg, sp, cp = sin(gamma), cos(gamma), sin(psi), cos(psi)
    h = -z
    wx = beta * (h - h_ref) + w0
    wx_dot = beta * va * sg  # eq. 12: dWx/dt = beta dh/dt
    return (
        va * cg * cp + wx,
        va * cg * sp,
        -va * sg,
        -drag / m - g * sg - wx_dot * cg * cp,
        (lift * cos(phi) / m - g * cg + wx_dot * sg * cp) / va,
        (lift * sin(phi) / m + wx_dot * sp) / (va * cg),
    )


def derivative(state, control, model: PointMass, wind: LinearShear) -> np.ndarray:
    """``d[x, y, z, Va, gamma, psi]/dt`` for one state (numpy floats).

    Parameters
    ----------
    state : array_like, shape (6,)
        ``[x_m, y_m, z_m, va_m_s, gamma_rad, psi_rad]`` (NED, z down).
    control : array_like, shape (2,)
        ``[cl, phi_rad]``.
    model : PointMass
    wind : LinearShear
    """
    return np.array(_equations(np.sin, np.cos, model, wind.beta_per_s, wind.h_ref_m, wind.w0_m_s,
                               np.asarray(state, float), np.asarray(control, float)))


def _trig(x):
    """``(sin, cos)`` of CasADi for symbolic ``x``, else of numpy (CasADi imported only then)."""
    if type(x).__module__.startswith("casadi"):
        import casadi as ca

        return ca.sin, ca.cos
    return np.sin, np.cos


def casadi_rhs(model: PointMass, h_ref_m: float = 1.0, w0_m_s: float = 0.0):
    """CasADi function ``f(state[6], control[2], beta) -> dstate[6]`` (same equations)."""
    import casadi as ca

    state = ca.SX.sym("state", 6)
    control = ca.SX.sym("control", 2)
    beta = ca.SX.sym("beta")
    rates = _equations(ca.sin, ca.cos, model, beta, h_ref_m, w0_m_s, state, control)
    return ca.Function("pointmass_rhs", [state, control, beta], [ca.vertcat(*rates)],
                       ["state", "control", "beta"], ["dstate"])


def total_energy_j(model: ModelConstants, h_m, va_m_s):
    """Air-relative total energy ``E = m g h + m Va^2 / 2`` [J]."""
    return model.mass_kg * (model.g_m_s2 * h_m + 0.5 * va_m_s * va_m_s)


def energy_rate_w(model: PointMass, beta_per_s, va_m_s, gamma_rad, psi_rad, cl):
    """``dE/dt = -D Va - m beta Va^2 sin(gamma) cos(gamma) cos(psi)`` [W] (numpy or CasADi)."""
    sin, cos = _trig(va_m_s)
    drag = (model.cd0 + model.k * cl * cl) * 0.5 * model.rho_kg_m3 * model.wing_area_m2 * va_m_s * va_m_s
    return -drag * va_m_s - model.mass_kg * beta_per_s * va_m_s ** 2 * sin(gamma_rad) * cos(gamma_rad) * cos(psi_rad)


def load_factor(model: PointMass, va_m_s, cl):
    """``n = L / (m g)`` (signed: negative for negative lift)."""
    return cl * 0.5 * model.rho_kg_m3 * model.wing_area_m2 * va_m_s * va_m_s / model.weight_n


def body_rates(gamma_rad, phi_rad, gamma_dot, psi_dot, phi_dot):
    """Body rates ``(p, q, r)`` [rad/s] from the Euler-angle rates (body = wind axes)."""
    sin, cos = _trig(gamma_rad)
    p = phi_dot - psi_dot * sin(gamma_rad)
    q = gamma_dot * cos(phi_rad) + psi_dot * cos(gamma_rad) * sin(phi_rad)
    r = psi_dot * cos(gamma_rad) * cos(phi_rad) - gamma_dot * sin(phi_rad)
    return p, q, r
