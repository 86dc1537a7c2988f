"""Dynamic-soaring cycle planner: direct collocation of the point-mass model, IPOPT.

Consumes a :class:`~flight_sw.soaring.pointmass.PointMass`, a wind gradient ``beta`` [1/s]
and :class:`PlanOptions` (built from the ``PL_*`` parameters below); produces a
:class:`Cycle`: the optimal periodic cycle as arrays over the collocation points, its
figures (energy gain, period, altitude and airspeed range, load factor) and references
sampled at any time (:meth:`Cycle.reference`).

Transcription: Hermite–Simpson, separated form (states and controls at the ``N`` interval
ends and the ``N`` midpoints; controls piecewise quadratic, states piecewise cubic
Hermite), solved by IPOPT through CasADi (exact Hessian). The cycle has two phases of free
duration, each with ``N/2`` intervals: the **climb** (``gamma >= 0``) from the cycle's
lowest point (``h = h_min``, the ground-clearance floor) to its single top, and the
**descent** (``gamma <= 0``) back to ``h_min``. That structure is what "one cycle"
means: without it the optimiser is free to fly two or three sub-cycles in one period
(more gain per "cycle"), and from a naive start it does so or stops at shorter, losing
ones. With it, every start we tried (level flight, tiny or random cycles) reaches the same
optimum when a gaining cycle exists; the default start still runs a coarse multi-start then
refines (see :func:`plan_cycle`). Below ``beta_min`` every cycle loses and the per-cycle
objective is degenerate (the shortest non-manoeuvre loses least); the default start then
usually returns the soaring-shaped local optimum, ``objective="rate"`` is not degenerate.

The linear shear makes the air-relative dynamics independent of altitude (only ``beta``
enters, eq. 12), so a cycle can be flown at any height: ``h_min`` only places it. ``x`` and
``y`` do not feed back either; they are integrated after the solve with the same
Simpson quadrature (identical to collocating them) using ``Wx = beta (h - h_ref) + W0``.

Problems:

- :func:`plan_cycle` (eq. 9): maximise the energy gain ``E(T) - E(0)`` of one cycle,
  ``gamma`` and ``psi`` periodic, equal start and end altitude, ``Va`` free at the end
  (``objective="rate"`` maximises the mean gain ``(E(T) - E(0)) / T`` instead);
- :func:`plan_min_gradient`: the smallest ``beta`` admitting an energy-neutral, fully
  periodic cycle (``[h, Va, gamma, psi]`` periodic), ``beta`` a decision variable.

Constraints at every collocation point: ``CLmin <= CL <= CLmax`` (eq. 7), ``|L| / (m g) <= n``
(eq. 8, both signs), ``|phi| <= phi_max`` (eq. 10), ``psi_min <= psi <= psi_max`` (eq. 11),
``h >= h_min``, airspeed and flight-path bounds, optional rate limits on ``CL`` and ``phi``,
controls periodic (the next cycle starts where this one ends), period in ``[T_min, T_max]``.
Imaging option: during a window of ``PL_IMG_FRAC`` of the period around the top, ``|phi|``
and the body rates ``p, q, r`` (from the point-mass rates) are bounded.

A tiny smoothing term ``1e-4 sum (du)^2`` (per collocation step, scaled controls) guards
the bang-bang bank arcs against midpoint ringing; it moves the energy gain by ~1e-6
(measured).
"""

from __future__ import annotations

import bisect
import functools
import json
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from flight_sw.model import param_value
from flight_sw.params import Param
from flight_sw.soaring.pointmass import PointMass, _equations, body_rates, load_factor, total_energy_j

__all__ = [
    "PARAMS",
    "PlanOptions",
    "Cycle",
    "CycleReference",
    "plan_cycle",
    "plan_min_gradient",
    "initial_guess",
]

_D = math.radians

PARAMS: tuple[Param, ...] = (
    Param("PL_NODES", 100, "", 10, 400, "collocation intervals per cycle (Hermite-Simpson, even)", integer=True),
    Param("PL_PHI_MAX", _D(60.0), "rad", 0.05, 1.55, "bank limit |phi| of the planned cycle (paper eq. 10)"),
    Param("PL_PSI_MIN", -math.pi, "rad", -2.0 * math.pi, 0.0, "heading lower bound (eq. 11; 0 = downwind)"),
    Param("PL_PSI_MAX", 0.0, "rad", -math.pi, 2.0 * math.pi, "heading upper bound (eq. 11)"),
    Param("PL_H_MIN", 1.0, "m", -1.0e4, 1.0e5, "ground-clearance floor: the cycle's lowest altitude"),
    Param("PL_H_MAX", 1.0e5, "m", -1.0e4, 1.0e6, "ceiling: the cycle's highest altitude (1e5: none in practice)"),
    Param("PL_VA_MIN", 20.0, "m/s", 1.0, 300.0, "lowest airspeed of the cycle"),
    Param("PL_VA_MAX", 150.0, "m/s", 5.0, 400.0, "highest airspeed of the cycle"),
    Param("PL_GAMMA_MAX", _D(75.0), "rad", 0.1, 1.5, "flight-path angle bound |gamma|"),
    Param("PL_T_MIN", 10.0, "s", 1.0, 3600.0, "shortest cycle period"),
    Param("PL_T_MAX", 400.0, "s", 2.0, 7200.0, "longest cycle period"),
    Param("PL_CL_RATE", 0.0, "1/s", 0.0, 100.0, "CL rate limit (0 = none)"),
    Param("PL_PHI_RATE", 0.0, "rad/s", 0.0, 100.0, "bank rate limit (0 = none)"),
    Param("PL_IMG_FRAC", 0.2, "", 0.02, 0.9, "imaging window: fraction of the period around the top"),
    Param("PL_IMG_PHI", _D(15.0), "rad", 0.0, 1.55, "imaging window: bank limit |phi|"),
    Param("PL_IMG_RATE", 0.05, "rad/s", 0.001, 10.0, "imaging window: body-rate limit |p|, |q|, |r|"),
    Param("PL_MAX_ITER", 500, "", 10, 10000, "IPOPT iteration limit per solve", integer=True),
)

_COARSE_NODES = 20  # intervals of the multi-start pass of a cold plan
_SMOOTHING = 1e-4   # weight of sum (du)^2 over consecutive collocation points (scaled controls)
_BETA_SCALE = 0.01  # 1/s, scaling of beta as a decision variable
_CONSTRAINT_TOL = 1e-6  # feasibility tolerance of "converged" (scaled units)


@dataclass(frozen=True)
class PlanOptions:
    """How to plan a cycle; defaults equal the ``PL_*`` parameters.

    Units (SI, radians): ``phi_max``, ``psi_min``, ``psi_max``, ``gamma_max``,
    ``imaging_phi_max`` [rad]; ``h_min``, ``h_ref`` [m]; ``va_min``, ``va_max``, ``w0`` [m/s];
    ``t_min``, ``t_max`` [s] (the period); ``cl_rate_max`` [1/s], ``phi_rate_max`` and
    ``imaging_rate_max`` [rad/s] (rate limits: 0 = none).

    ``nodes`` is the number of collocation intervals (even: half per phase). ``h_min`` is the
    ground-clearance floor and the altitude of the cycle's start and end (its lowest point);
    ``h_max`` [m] the ceiling no point of the cycle may exceed.
    ``h_ref`` and ``w0`` (wind at ``h_ref``) only move ``x`` (drift); the air-relative
    cycle depends on ``beta`` alone. ``imaging`` switches the imaging-window constraint on:
    during ``imaging_fraction`` of the period around the top, ``|phi| <= imaging_phi_max``
    and ``|p|, |q|, |r| <= imaging_rate_max``. ``objective`` is ``"gain"`` (energy gain per
    cycle, the paper's eq. 9) or ``"rate"`` (mean gain per second).
    """

    nodes: int = 100
    phi_max: float = _D(60.0)
    psi_min: float = -math.pi
    psi_max: float = 0.0
    h_min: float = 1.0
    h_max: float = 1.0e5
    va_min: float = 20.0
    va_max: float = 150.0
    gamma_max: float = _D(75.0)
    t_min: float = 10.0
    t_max: float = 400.0
    cl_rate_max: float = 0.0
    phi_rate_max: float = 0.0
    imaging: bool = False
    imaging_fraction: float = 0.2
    imaging_phi_max: float = _D(15.0)
    imaging_rate_max: float = 0.05
    max_iter: int = 500
    objective: str = "gain"
    h_ref: float = 1.0
    w0: float = 0.0

    def __post_init__(self) -> None:
        if self.nodes < 4 or self.nodes % 2:
            raise ValueError(f"nodes must be an even number >= 4, got {self.nodes}")
        if not (0.0 < self.phi_max < math.pi / 2):
            raise ValueError(f"phi_max must be in (0, pi/2) rad, got {self.phi_max}")
        if not (self.psi_min < self.psi_max):
            raise ValueError(f"psi_min ({self.psi_min}) must be < psi_max ({self.psi_max})")
        if not (self.h_min < self.h_max):
            raise ValueError(f"need h_min < h_max, got {self.h_min}, {self.h_max}")
        if not (0.0 < self.va_min < self.va_max):
            raise ValueError(f"need 0 < va_min < va_max, got {self.va_min}, {self.va_max}")
        if not (0.0 < self.gamma_max < math.pi / 2):
            raise ValueError(f"gamma_max must be in (0, pi/2) rad, got {self.gamma_max}")
        if not (0.0 < self.t_min < self.t_max):
            raise ValueError(f"need 0 < t_min < t_max, got {self.t_min}, {self.t_max}")
        if not (0.0 < self.imaging_fraction < 1.0):
            raise ValueError(f"imaging_fraction must be in (0, 1), got {self.imaging_fraction}")
        if self.objective not in ("gain", "rate"):
            raise ValueError(f"objective must be 'gain' or 'rate', got {self.objective!r}")
        if self.cl_rate_max < 0 or self.phi_rate_max < 0 or self.imaging_rate_max <= 0 or self.max_iter < 1:
            raise ValueError("rate limits must be >= 0 (0 = none), imaging_rate_max > 0, max_iter >= 1")

    @classmethod
    def from_params(cls, params: Mapping[str, float] | object | None = None, **overrides) -> PlanOptions:
        """From the ``PL_*`` parameters (missing names take their defaults); keywords override."""
        v = lambda name: _param(params, name)  # noqa: E731
        nodes = int(v("PL_NODES"))
        values: dict[str, Any] = dict(
            nodes=nodes + (nodes % 2), phi_max=v("PL_PHI_MAX"), psi_min=v("PL_PSI_MIN"),
            psi_max=v("PL_PSI_MAX"), h_min=v("PL_H_MIN"), h_max=v("PL_H_MAX"), va_min=v("PL_VA_MIN"),
            va_max=v("PL_VA_MAX"), gamma_max=v("PL_GAMMA_MAX"), t_min=v("PL_T_MIN"),
            t_max=v("PL_T_MAX"), cl_rate_max=v("PL_CL_RATE"), phi_rate_max=v("PL_PHI_RATE"),
            imaging_fraction=v("PL_IMG_FRAC"), imaging_phi_max=v("PL_IMG_PHI"),
            imaging_rate_max=v("PL_IMG_RATE"), max_iter=int(v("PL_MAX_ITER")),
        )
        values.update(overrides)
        return cls(**values)


_PARAM_DEFAULTS = {p.name: p.default for p in PARAMS}


def _param(params, name: str) -> float:
    return param_value(params, name, _PARAM_DEFAULTS[name])


@dataclass(frozen=True)
class CycleReference:
    """The cycle's references at one time (interpolated as the collocation defines them)."""

    t_s: float        # time asked for
    phase_s: float    # t mod period
    cycle_index: int  # whole periods elapsed
    cl: float
    phi_rad: float
    gamma_rad: float
    psi_rad: float
    va_m_s: float
    h_m: float


@dataclass(frozen=True, eq=False)
class Cycle:
    """A planned cycle: arrays over the ``2 N + 1`` collocation points (interval ends and
    midpoints, ``t`` from 0 to ``period_s``), its figures and how the solve went.

    ``x, y`` are NED metres from the cycle's start (``x`` along the wind), ``h`` altitude,
    ``gamma``/``psi``/``phi`` radians. ``climb_s`` is the duration of the climb phase (the
    top is at ``t = climb_s``). ``imaging_window_s`` is ``(start, end)`` or ``None``.
    ``energy_gain_J`` is ``E(T) - E(0)`` of the collocated solution.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    va: np.ndarray
    gamma: np.ndarray
    psi: np.ndarray
    cl: np.ndarray
    phi: np.ndarray
    beta: float
    period_s: float
    climb_s: float
    energy_gain_J: float
    converged: bool
    status: str
    solve_s: float
    iterations: int
    start: str               # "cold", "guess" (warm start), "guess->cold" (warm failed) or "unsolved"
    objective: str           # "gain", "rate" or "min_gradient"
    model: PointMass
    options: PlanOptions
    rates: np.ndarray = field(repr=False)  # (4, 2N+1) d[h, Va, gamma, psi]/dt
    imaging_window_s: tuple[float, float] | None = None
    _warm: dict | None = field(default=None, repr=False)  # primal/dual point for IPOPT warm start

    # -- figures ---------------------------------------------------------------------------
    @property
    def nodes(self) -> int:
        return (len(self.t) - 1) // 2

    @property
    def energy_j(self) -> np.ndarray:
        """Air-relative total energy at each point [J]."""
        return total_energy_j(self.model, self.h, self.va)

    @property
    def h_max_m(self) -> float:
        return float(np.max(self.h))

    @property
    def va_min_m_s(self) -> float:
        return float(np.min(self.va))

    @property
    def va_max_m_s(self) -> float:
        return float(np.max(self.va))

    @property
    def load_factors(self) -> np.ndarray:
        return load_factor(self.model, self.va, self.cl)

    @property
    def load_factor_max(self) -> float:
        return float(np.max(np.abs(self.load_factors)))

    @property
    def phi_max_abs_rad(self) -> float:
        return float(np.max(np.abs(self.phi)))

    @property
    def mean_power_w(self) -> float:
        return self.energy_gain_J / self.period_s

    def body_rates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p, q, r)`` [rad/s] at each point; ``dphi/dt`` from the quadratic control pieces."""
        return body_rates(self.gamma, self.phi, self.rates[2], self.rates[3], _control_rate(self.t, self.phi))

    # -- references ------------------------------------------------------------------------
    def _locate(self, t_s):
        phase = np.mod(np.asarray(t_s, float), self.period_s)
        k = np.clip(np.searchsorted(self.t[0::2], phase, side="right") - 1, 0, self.nodes - 1)
        a, b = self.t[2 * k], self.t[2 * k + 2]
        return phase, k, (phase - a) / (b - a), b - a

    def controls_at(self, t_s):
        """``(cl, phi)`` at time(s) ``t_s`` (mod period): the quadratic through the interval's
        end and midpoint values, as Hermite–Simpson defines the control."""
        _, k, s, _ = self._locate(t_s)
        return tuple(_quadratic(u[2 * k], u[2 * k + 1], u[2 * k + 2], s) for u in (self.cl, self.phi))

    def states_at(self, t_s):
        """``(h, va, gamma, psi)`` at time(s) ``t_s`` (mod period): cubic Hermite pieces."""
        _, k, s, dt = self._locate(t_s)
        out = []
        for i, arr in enumerate((self.h, self.va, self.gamma, self.psi)):
            f = self.rates[i]
            out.append(_hermite(arr[2 * k], f[2 * k] * dt, arr[2 * k + 2], f[2 * k + 2] * dt, s))
        return tuple(out)

    @functools.cached_property
    def _scalar_tables(self) -> tuple[list[float], tuple[list[float], ...], list[list[float]]]:
        """Node times, point values and state rates as Python lists, for :meth:`reference`."""
        values = tuple(a.tolist() for a in (self.cl, self.phi, self.h, self.va, self.gamma, self.psi))
        return self.t[0::2].tolist(), values, self.rates.tolist()

    def reference(self, t_s: float) -> CycleReference:
        """Every reference at ``t_s`` seconds after the cycle's start (repeating every period).

        The same pieces as :meth:`controls_at` and :meth:`states_at`, in scalar arithmetic:
        the flight software asks once a control step, where numpy's per-call cost on arrays
        of one would be most of the work (``tests/test_soaring.py`` holds the two equal).
        """
        t_nodes, (cl, phi, h, va, gamma, psi), rates = self._scalar_tables
        t = float(t_s)
        phase = t % self.period_s
        k = min(max(bisect.bisect_right(t_nodes, phase) - 1, 0), len(t_nodes) - 2)
        a, b = t_nodes[k], t_nodes[k + 1]
        dt = b - a
        s = (phase - a) / dt
        i, m, j = 2 * k, 2 * k + 1, 2 * k + 2
        s2, s3 = s * s, s * s * s
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2

        def cubic(x: list[float], f: list[float]) -> float:  # _hermite with its basis computed once
            return h00 * x[i] + h10 * (f[i] * dt) + h01 * x[j] + h11 * (f[j] * dt)

        return CycleReference(t_s=t, phase_s=phase, cycle_index=int(max(t, 0.0) // self.period_s),
                              cl=_quadratic(cl[i], cl[m], cl[j], s), phi_rad=_quadratic(phi[i], phi[m], phi[j], s),
                              gamma_rad=cubic(gamma, rates[2]), psi_rad=cubic(psi, rates[3]),
                              va_m_s=cubic(va, rates[1]), h_m=cubic(h, rates[0]))

    def initial_state(self) -> np.ndarray:
        """``[x, y, z, Va, gamma, psi]`` at the cycle's start (NED, ``z = -h``)."""
        return np.array([self.x[0], self.y[0], -self.h[0], self.va[0], self.gamma[0], self.psi[0]])

    # -- output ----------------------------------------------------------------------------
    def summary(self) -> dict:
        """The cycle's figures as a JSON-ready dict (SI units, degrees only in ``_deg`` names)."""
        return {
            "gradient_per_s": self.beta,
            "objective": self.objective,
            "converged": self.converged,
            "status": self.status,
            "start": self.start,
            "nodes": self.nodes,
            "energy_gain_J": self.energy_gain_J,
            "mean_power_W": self.mean_power_w,
            "period_s": self.period_s,
            "climb_s": self.climb_s,
            "h_min_m": float(np.min(self.h)),
            "h_max_m": self.h_max_m,
            "va_min_m_s": self.va_min_m_s,
            "va_max_m_s": self.va_max_m_s,
            "va_start_m_s": float(self.va[0]),
            "va_end_m_s": float(self.va[-1]),
            "load_factor_max": self.load_factor_max,
            "phi_max_abs_deg": math.degrees(self.phi_max_abs_rad),
            "drift_x_m": float(self.x[-1] - self.x[0]),
            "drift_y_m": float(self.y[-1] - self.y[0]),
            "imaging_window_s": list(self.imaging_window_s) if self.imaging_window_s else None,
            "solve_s": self.solve_s,
            "iterations": self.iterations,
        }

    def to_json(self, arrays: bool = False) -> str:
        """One JSON object: :meth:`summary`, plus the point arrays when ``arrays``."""
        out = self.summary()
        if arrays:
            for name in ("t", "x", "y", "h", "va", "gamma", "psi", "cl", "phi"):
                out[name] = [float(v) for v in getattr(self, name)]
        return json.dumps(out)


def _quadratic(ua, um, ub, s):
    """Quadratic through (0, ua), (1/2, um), (1, ub) at s in [0, 1]."""
    return ua * (1 - s) * (1 - 2 * s) + 4 * um * s * (1 - s) + ub * s * (2 * s - 1)


def _hermite(xa, da, xb, db, s):
    """Cubic Hermite on [0, 1] with end values and end slopes (slopes per unit s)."""
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * xa + (s3 - 2 * s2 + s) * da + (-2 * s3 + 3 * s2) * xb + (s3 - s2) * db


def _control_rate(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """d u / dt at every point of piecewise quadratics (ends: one-sided, inner nodes: mean)."""
    n = (len(t) - 1) // 2
    out = np.zeros_like(u)
    count = np.zeros_like(u)
    for k in range(n):
        a, m, b = 2 * k, 2 * k + 1, 2 * k + 2
        dt = t[b] - t[a]
        # derivative of the quadratic at s = 0, 1/2, 1 (per unit s), divided by dt
        out[a] += (-3 * u[a] + 4 * u[m] - u[b]) / dt
        out[m] += (u[b] - u[a]) / dt
        out[b] += (u[a] - 4 * u[m] + 3 * u[b]) / dt
        count[a] += 1
        count[m] += 1
        count[b] += 1
    return out / count


# =========================================================================================
# NLP construction (cached per structure)
# =========================================================================================


@dataclass(frozen=True)
class _Scales:
    """Characteristic figures of the model: speed V* = sqrt(2 m g / (rho S)), t* = V*/g."""

    v: float
    t: float
    length: float

    @classmethod
    def of(cls, model: PointMass) -> _Scales:
        v = math.sqrt(2.0 * model.weight_n / (model.rho_kg_m3 * model.wing_area_m2))
        t = v / model.g_m_s2
        return cls(v=v, t=t, length=v * t)

    @classmethod
    def rounded(cls, model: PointMass) -> _Scales:
        """V* and t* rounded to powers of 2^(1/4): the NLP's scaling, shared by nearby models
        (a new density estimate each cycle reuses the same solver and its warm start)."""
        exact = cls.of(model)
        v = 2.0 ** (round(4.0 * math.log2(exact.v)) / 4.0)
        t = 2.0 ** (round(4.0 * math.log2(exact.t)) / 4.0)
        return cls(v=v, t=t, length=v * t)


class _SymbolicModel:
    """The model constants as NLP parameters (attribute names of :class:`PointMass`)."""

    def __init__(self, p) -> None:
        self.mass_kg, self.wing_area_m2, self.rho_kg_m3, self.g_m_s2, self.cd0, self.k = (p[i] for i in range(6))
        self.weight_n = self.mass_kg * self.g_m_s2

    @staticmethod
    def values(model: PointMass) -> list[float]:
        return [model.mass_kg, model.wing_area_m2, model.rho_kg_m3, model.g_m_s2, model.cd0, model.k]


@dataclass(frozen=True)
class _Key:
    scales: _Scales      # rounded (see _Scales.rounded); the model's constants are parameters
    nodes: int
    kind: str            # "gain", "rate" or "min_gradient"
    cl_rate: bool
    phi_rate: bool
    imaging_intervals: int  # intervals of each phase inside the imaging window (0 = off)
    max_iter: int
    warm: bool


class _Problem:
    """One collocation NLP and its IPOPT solver.

    Decision vector ``w = [vec(S), vec(U), T1, T2, (beta)]`` scaled: ``S`` is (4, M) of
    ``[h/L*, Va/V*, gamma, psi]``, ``U`` (2, M) of ``[CL, phi]``, ``T1, T2`` phase durations
    over t*, ``beta`` over 0.01 1/s; ``M = 2 N + 1`` points, the top at point ``N``.
    Parameters ``p = [beta, m, S, rho, g, CD0, k]``; the CL, load-factor and every other
    bound are set per solve.
    """

    def __init__(self, key: _Key) -> None:
        import casadi as ca  # on first use: a vehicle that never plans does not load CasADi

        self.key = key
        n = key.nodes
        sc = key.scales
        self.scales = sc
        m_pts = 2 * n + 1
        half = n // 2
        self.m_pts, self.half = m_pts, half
        self.s_scale = np.array([sc.length, sc.v, 1.0, 1.0])
        s_var = ca.SX.sym("S", 4, m_pts)
        u_var = ca.SX.sym("U", 2, m_pts)
        t_var = ca.SX.sym("T", 2)
        min_gradient = key.kind == "min_gradient"
        b_var = ca.SX.sym("beta_s", 1 if min_gradient else 0)
        p_all = ca.SX.sym("p", 7)
        p_beta = p_all[0]
        model = _SymbolicModel(p_all[1:])
        beta = b_var[0] * _BETA_SCALE if min_gradient else p_beta

        s_phys = ca.mtimes(ca.diag(ca.DM(self.s_scale)), s_var)
        t1, t2 = t_var[0] * sc.t, t_var[1] * sc.t
        sym_s, sym_u, sym_b, sym_m = ca.SX.sym("s", 4), ca.SX.sym("u", 2), ca.SX.sym("b"), ca.SX.sym("m", 6)
        rates = _equations(ca.sin, ca.cos, _SymbolicModel(sym_m), sym_b, 0.0, 0.0,
                           ca.vertcat(0, 0, -sym_s[0], sym_s[1], sym_s[2], sym_s[3]), sym_u)
        f = ca.Function("f", [sym_s, sym_u, sym_b, sym_m], [ca.vertcat(-rates[2], rates[3], rates[4], rates[5])])
        f_all = f.map(m_pts)(s_phys, u_var, ca.repmat(beta, 1, m_pts), ca.repmat(p_all[1:], 1, m_pts))
        self.rates_fn = ca.Function("rates", [s_var, u_var, p_all, b_var], [f_all])

        # name, expr, lb, ub (scalars or arrays; None: set per solve in bounds())
        groups: list[tuple[str, ca.SX, float | None, float | None]] = []
        defects = []
        inv = ca.DM(1.0 / self.s_scale)
        for k in range(n):
            h_k = t1 / half if k < half else t2 / (n - half)
            a, mid, b = 2 * k, 2 * k + 1, 2 * k + 2
            fa, fm, fb = f_all[:, a], f_all[:, mid], f_all[:, b]
            defects.append((s_phys[:, mid] - 0.5 * (s_phys[:, a] + s_phys[:, b]) - h_k / 8 * (fa - fb)) * inv)
            defects.append((s_phys[:, b] - s_phys[:, a] - h_k / 6 * (fa + 4 * fm + fb)) * inv)
        groups.append(("collocation", ca.vertcat(*defects), 0.0, 0.0))
        qs = 0.5 * model.rho_kg_m3 * model.wing_area_m2
        n_load = u_var[0, :] * s_phys[1, :] ** 2 * qs / model.weight_n
        groups.append(("load_factor", n_load.T, None, None))  # +-n_max, set per solve
        periodic = [s_var[2, -1] - s_var[2, 0], s_var[3, -1] - s_var[3, 0],
                    u_var[0, -1] - u_var[0, 0], u_var[1, -1] - u_var[1, 0]]
        if min_gradient:
            periodic.append(s_var[1, -1] - s_var[1, 0])
        groups.append(("periodic", ca.vertcat(*periodic), 0.0, 0.0))
        groups.append(("period", (t1 + t2), None, None))  # bounds [T_min, T_max] set per call
        dt_pt = ca.vertcat(*[(t1 if j < n else t2) / (2 * half) for j in range(m_pts - 1)])
        du = (u_var[:, 1:] - u_var[:, :-1]).T / ca.repmat(dt_pt, 1, 2)  # (M-1, 2) per second
        if key.cl_rate:
            groups.append(("cl_rate", du[:, 0], None, None))
        if key.phi_rate:
            groups.append(("phi_rate", du[:, 1], None, None))
        self.imaging_idx = np.array([], int)
        if key.imaging_intervals:
            w_int = key.imaging_intervals
            self.imaging_idx = np.arange(2 * (half - w_int), 2 * (half + w_int) + 1)
            inside = set(self.imaging_idx.tolist())
            rows = []
            # every one-sided dphi/dt of the quadratic control pieces that touch a window
            # point (both sides at the window's end nodes), so the averaged rate
            # (Cycle.body_rates) is bounded at each window point as well
            for k in range(max(0, half - w_int - 1), min(n, half + w_int + 1)):
                h_k = t1 / half if k < half else t2 / (n - half)
                a, mid, b = 2 * k, 2 * k + 1, 2 * k + 2
                ua, um, ub = u_var[1, a], u_var[1, mid], u_var[1, b]
                for pt, dphi_ds in ((a, -3 * ua + 4 * um - ub), (mid, ub - ua), (b, ua - 4 * um + 3 * ub)):
                    if pt in inside:
                        rows.append(ca.vertcat(*body_rates(s_var[2, pt], u_var[1, pt], f_all[2, pt], f_all[3, pt],
                                                           dphi_ds / h_k)))
            groups.append(("imaging_rates", ca.vertcat(*rows), None, None))

        e_start = total_energy_j(model, s_phys[0, 0], s_phys[1, 0])
        e_end = total_energy_j(model, s_phys[0, -1], s_phys[1, -1])
        gain_scaled = (e_end - e_start) / (model.weight_n * sc.length)
        smooth = _SMOOTHING * ca.sumsqr(u_var[:, 1:] - u_var[:, :-1])
        objective: ca.SX
        if min_gradient:
            objective = b_var[0]
        elif key.kind == "rate":
            objective = -gain_scaled / (t_var[0] + t_var[1])
        else:
            objective = -gain_scaled
        w = ca.vertcat(ca.vec(s_var), ca.vec(u_var), t_var, b_var)
        g = ca.vertcat(*[e for _, e, _, _ in groups])
        self.groups: list[tuple[str, slice, float | None, float | None]] = []
        start = 0
        for name, expr, lo, hi in groups:
            self.groups.append((name, slice(start, start + expr.shape[0]), lo, hi))
            start += expr.shape[0]
        self.n_w, self.n_g = w.shape[0], g.shape[0]
        opts: dict[str, Any] = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": key.max_iter, "ipopt.tol": 1e-8, "ipopt.acceptable_tol": 1e-6,
                "ipopt.constr_viol_tol": _CONSTRAINT_TOL, "ipopt.linear_solver": "mumps"}
        if key.warm:
            opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                         "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_bound_frac": 1e-9,
                         "ipopt.warm_start_slack_bound_push": 1e-9, "ipopt.warm_start_slack_bound_frac": 1e-9,
                         "ipopt.warm_start_mult_bound_push": 1e-9})
        t0 = time.perf_counter()
        self.solver = ca.nlpsol("dscycle", "ipopt", {"x": w, "f": objective + smooth, "g": g, "p": p_all}, opts)
        self.build_s = time.perf_counter() - t0
        self.g_fn = ca.Function("g", [w, p_all], [g])

    # -- bounds ----------------------------------------------------------------------------
    def bounds(self, model: PointMass, opts: PlanOptions) -> tuple[np.ndarray, ...]:
        sc, m_pts, n = self.scales, self.m_pts, self.key.nodes
        lb_s = np.empty((4, m_pts))
        ub_s = np.empty((4, m_pts))
        lb_s[0], ub_s[0] = opts.h_min, opts.h_max
        lb_s[1], ub_s[1] = opts.va_min, opts.va_max
        lb_s[2], ub_s[2] = -opts.gamma_max, opts.gamma_max
        lb_s[2, : n + 1] = 0.0   # climb phase: gamma >= 0 (single top at point n)
        ub_s[2, n:] = 0.0        # descent phase: gamma <= 0
        lb_s[3], ub_s[3] = opts.psi_min, opts.psi_max
        ub_s[0, 0] = ub_s[0, -1] = opts.h_min  # the cycle starts and ends at its lowest point
        lb_s /= self.s_scale[:, None]
        ub_s /= self.s_scale[:, None]
        lb_u = np.empty((2, m_pts))
        ub_u = np.empty((2, m_pts))
        lb_u[0], ub_u[0] = model.cl_min, model.cl_max
        lb_u[1], ub_u[1] = -opts.phi_max, opts.phi_max
        if len(self.imaging_idx):
            lim = min(opts.imaging_phi_max, opts.phi_max)
            lb_u[1, self.imaging_idx], ub_u[1, self.imaging_idx] = -lim, lim
        t_lo, t_hi = 0.02 * opts.t_min / sc.t, opts.t_max / sc.t
        lbw = [lb_s.T.ravel(), lb_u.T.ravel(), np.array([t_lo, t_lo])]
        ubw = [ub_s.T.ravel(), ub_u.T.ravel(), np.array([t_hi, t_hi])]
        if self.key.kind == "min_gradient":
            lbw.append(np.array([0.0]))
            ubw.append(np.array([1.0 / _BETA_SCALE]))  # beta <= 1 1/s
        lbg = np.zeros(self.n_g)
        ubg = np.zeros(self.n_g)
        for name, sl, lb, ub in self.groups:
            if name == "load_factor":
                lb, ub = -model.n_max, model.n_max
            elif name == "period":
                lb, ub = opts.t_min, opts.t_max
            elif name == "cl_rate":
                lb, ub = -opts.cl_rate_max, opts.cl_rate_max
            elif name == "phi_rate":
                lb, ub = -opts.phi_rate_max, opts.phi_rate_max
            elif name == "imaging_rates":
                lb, ub = -opts.imaging_rate_max, opts.imaging_rate_max
            lbg[sl], ubg[sl] = lb, ub
        return np.concatenate(lbw), np.concatenate(ubw), lbg, ubg

    # -- packing ---------------------------------------------------------------------------
    def pack(self, cyc: Cycle) -> np.ndarray:
        """Decision vector from a cycle with this problem's point count."""
        s = np.vstack([cyc.h, cyc.va, cyc.gamma, cyc.psi]) / self.s_scale[:, None]
        u = np.vstack([cyc.cl, cyc.phi])
        parts = [s.T.ravel(), u.T.ravel(), [cyc.climb_s / self.scales.t, (cyc.period_s - cyc.climb_s) / self.scales.t]]
        if self.key.kind == "min_gradient":
            parts.append([cyc.beta / _BETA_SCALE])
        return np.concatenate(parts)

    def solve(self, w0: np.ndarray, beta: float, model: PointMass, opts: PlanOptions, lam_x0=None,
              lam_g0=None) -> dict:
        lbw, ubw, lbg, ubg = self.bounds(model, opts)
        w0 = np.clip(w0, lbw, ubw)
        p = np.array([beta, *_SymbolicModel.values(model)])
        args = dict(x0=w0, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, p=p)
        if lam_x0 is not None:
            args.update(lam_x0=lam_x0, lam_g0=lam_g0)
        t0 = time.perf_counter()
        out = self.solver(**args)
        elapsed = time.perf_counter() - t0
        stats = self.solver.stats()
        w = np.array(out["x"]).ravel()
        g = np.array(self.g_fn(w, p)).ravel()
        viol = max(float(np.max(np.maximum(lbg - g, 0.0), initial=0.0)),
                   float(np.max(np.maximum(g - ubg, 0.0), initial=0.0)),
                   float(np.max(np.maximum(lbw - w, 0.0), initial=0.0)),
                   float(np.max(np.maximum(w - ubw, 0.0), initial=0.0)))
        status = stats.get("return_status", "unknown")
        ok = bool(stats.get("success", False)) and viol <= 10 * _CONSTRAINT_TOL
        return {"w": w, "lam_x": np.array(out["lam_x"]).ravel(), "lam_g": np.array(out["lam_g"]).ravel(),
                "status": status, "converged": ok, "iterations": int(stats.get("iter_count", 0)),
                "solve_s": elapsed, "objective": float(out["f"]), "violation": viol, "p": p}

    def unpack(self, res: dict, beta: float, model: PointMass, opts: PlanOptions, start: str) -> Cycle:
        sc, m_pts, n = self.scales, self.m_pts, self.key.nodes
        w = res["w"]
        s = w[: 4 * m_pts].reshape(m_pts, 4).T
        u = w[4 * m_pts: 6 * m_pts].reshape(m_pts, 2).T
        t1, t2 = w[6 * m_pts] * sc.t, w[6 * m_pts + 1] * sc.t
        if self.key.kind == "min_gradient":
            beta = float(w[6 * m_pts + 2] * _BETA_SCALE)
        b_arg = [w[6 * m_pts + 2]] if self.key.kind == "min_gradient" else []
        rates = np.array(self.rates_fn(s, u, res["p"], np.array(b_arg, float))).reshape(4, m_pts)
        s = s * self.s_scale[:, None]
        t = np.concatenate([np.linspace(0.0, t1, n + 1)[:-1], np.linspace(t1, t1 + t2, n + 1)])
        x, y = _drift(t, s, beta, opts)
        window = None
        if len(self.imaging_idx):
            window = (float(t[self.imaging_idx[0]]), float(t[self.imaging_idx[-1]]))
        e = total_energy_j(model, s[0], s[1])
        return Cycle(t=t, x=x, y=y, h=s[0].copy(), va=s[1].copy(), gamma=s[2].copy(), psi=s[3].copy(),
                     cl=u[0].copy(), phi=u[1].copy(), beta=float(beta), period_s=float(t1 + t2),
                     climb_s=float(t1), energy_gain_J=float(e[-1] - e[0]), converged=res["converged"],
                     status=res["status"], solve_s=res["solve_s"], iterations=res["iterations"], start=start,
                     objective=self.key.kind, model=model, options=opts, imaging_window_s=window, rates=rates,
                     _warm={"key": replace(self.key, warm=False), "w": w, "lam_x": res["lam_x"],
                            "lam_g": res["lam_g"]})


def _drift(t: np.ndarray, s: np.ndarray, beta: float, opts: PlanOptions) -> tuple[np.ndarray, np.ndarray]:
    """x, y by the Hermite–Simpson quadrature (exactly what collocating them would give)."""
    h, va, gamma, psi = s
    xd = va * np.cos(gamma) * np.cos(psi) + beta * (h - opts.h_ref) + opts.w0
    yd = va * np.cos(gamma) * np.sin(psi)
    out = []
    for rate in (xd, yd):
        pos = np.zeros_like(rate)
        for k in range((len(t) - 1) // 2):
            a, mid, b = 2 * k, 2 * k + 1, 2 * k + 2
            dt = t[b] - t[a]
            pos[b] = pos[a] + dt / 6 * (rate[a] + 4 * rate[mid] + rate[b])
            pos[mid] = 0.5 * (pos[a] + pos[b]) + dt / 8 * (rate[a] - rate[b])
        out.append(pos)
    return out[0], out[1]


def _imaging_intervals(opts: PlanOptions) -> int:
    """Intervals each side of the top in the imaging window: ``f N/2`` of each phase's
    ``N/2`` intervals, so the window lasts ``f (T1 + T2) = f T``."""
    if not opts.imaging:
        return 0
    half = opts.nodes // 2
    return max(1, min(half, int(round(opts.imaging_fraction * half))))


@functools.lru_cache(maxsize=32)
def _problem(key: _Key) -> _Problem:
    return _Problem(key)


def _key(model: PointMass, opts: PlanOptions, kind: str, nodes: int | None = None, warm: bool = False) -> _Key:
    n = opts.nodes if nodes is None else nodes
    return _Key(scales=_Scales.rounded(model), nodes=n, kind=kind, cl_rate=opts.cl_rate_max > 0,
                phi_rate=opts.phi_rate_max > 0,
                imaging_intervals=_imaging_intervals(replace(opts, nodes=n)), max_iter=opts.max_iter, warm=warm)


# =========================================================================================
# Initial guesses and resampling
# =========================================================================================


def initial_guess(model: PointMass, beta: float, options: PlanOptions | None = None, *,
                  height_m: float | None = None, period_s: float | None = None,
                  va_bottom_m_s: float | None = None, rng: np.random.Generator | None = None,
                  noise: float = 0.0) -> Cycle:
    """An analytic (unsolved) cycle to start from: a sinusoidal climb into the wind, a turn
    at the top, a descent downwind and a turn at the bottom.

    Altitude ``h_min + H (1 - cos(2 pi t/T)) / 2``, heading ``-pi/2 - (pi/2) 0.95 sin(2 pi t/T)``
    (mapped into the heading bounds), airspeed from energy conservation, and ``CL, phi``
    from inverting the ``gamma``/``psi`` equations. Defaults scale with the model's
    characteristic speed ``V* = sqrt(2 m g / (rho S))``. ``noise`` > 0 adds Gaussian noise of
    that relative size (states and controls) from ``rng``, for robustness tests.
    """
    opts = options or PlanOptions()
    sc = _Scales.of(model)
    height = min(3.0 * sc.length if height_m is None else height_m, 0.95 * (opts.h_max - opts.h_min))
    period = 12.0 * sc.t if period_s is None else period_s
    period = float(np.clip(period, opts.t_min, opts.t_max))
    vb = 2.2 * sc.v if va_bottom_m_s is None else va_bottom_m_s
    n = opts.nodes
    m_pts = 2 * n + 1
    tau = np.linspace(0.0, 1.0, m_pts)
    t = tau * period
    g = model.g_m_s2
    h = opts.h_min + height * 0.5 * (1 - np.cos(2 * np.pi * tau))
    hdot = height * np.pi / period * np.sin(2 * np.pi * tau)
    va_floor = max(opts.va_min, 0.6 * sc.v)
    va = np.sqrt(np.maximum(vb ** 2 - 2 * g * (h - opts.h_min), va_floor ** 2))
    gamma = np.arcsin(np.clip(hdot / va, -0.9, 0.9))
    mid_psi = 0.5 * (opts.psi_min + opts.psi_max)
    half_span = 0.5 * (opts.psi_max - opts.psi_min)
    psi = mid_psi - 0.95 * half_span * np.sin(2 * np.pi * tau)
    if rng is not None and noise > 0:
        h = h + noise * height * rng.standard_normal(m_pts)
        va = va * (1 + noise * rng.standard_normal(m_pts))
        gamma = gamma + noise * rng.standard_normal(m_pts)
        psi = psi + noise * half_span * rng.standard_normal(m_pts)
    gamma = np.clip(gamma, -opts.gamma_max, opts.gamma_max)
    psi = np.clip(psi, opts.psi_min, opts.psi_max)
    va = np.clip(va, opts.va_min, opts.va_max)
    h = np.maximum(h, opts.h_min)
    gdot, pdot = np.gradient(gamma, t), np.gradient(psi, t)
    wdot = beta * va * np.sin(gamma)
    lift_v = model.mass_kg * (va * gdot + g * np.cos(gamma) - wdot * np.sin(gamma) * np.cos(psi))
    lift_h = model.mass_kg * (va * np.cos(gamma) * pdot - wdot * np.sin(psi))
    phi = np.clip(np.arctan2(lift_h, lift_v), -opts.phi_max, opts.phi_max)
    qs = 0.5 * model.rho_kg_m3 * model.wing_area_m2 * va ** 2
    cl = np.hypot(lift_h, lift_v) / qs
    if rng is not None and noise > 0:
        cl = cl + noise * rng.standard_normal(m_pts)
        phi = phi + noise * rng.standard_normal(m_pts)
    cl = np.clip(cl, 0.95 * model.cl_min, 0.95 * model.cl_max)
    phi = np.clip(phi, -opts.phi_max, opts.phi_max)
    climb = 0.5 * period
    x, y = _drift(t, np.vstack([h, va, gamma, psi]), beta, opts)
    rates = np.vstack([np.gradient(v, t) for v in (h, va, gamma, psi)])
    e = total_energy_j(model, h, va)
    return Cycle(t=t, x=x, y=y, h=h, va=va, gamma=gamma, psi=psi, cl=cl, phi=phi, beta=float(beta),
                 period_s=period, climb_s=climb, energy_gain_J=float(e[-1] - e[0]), converged=False,
                 status="initial guess", solve_s=0.0, iterations=0, start="unsolved", objective="guess",
                 model=model, options=opts, rates=rates)


def _resample(cyc: Cycle, nodes: int) -> Cycle:
    """The cycle on ``nodes`` intervals, each phase resampled at uniform fractions."""
    if cyc.nodes == nodes:
        return cyc
    t1, t2 = cyc.climb_s, cyc.period_s - cyc.climb_s
    t = np.concatenate([np.linspace(0.0, t1, nodes + 1)[:-1], np.linspace(t1, t1 + t2, nodes + 1)])
    h, va, gamma, psi = cyc.states_at(np.minimum(t, cyc.period_s * (1 - 1e-12)))
    h[-1], va[-1], gamma[-1], psi[-1] = cyc.h[-1], cyc.va[-1], cyc.gamma[-1], cyc.psi[-1]
    cl, phi = cyc.controls_at(np.minimum(t, cyc.period_s * (1 - 1e-12)))
    cl[-1], phi[-1] = cyc.cl[-1], cyc.phi[-1]
    rates = np.vstack([np.gradient(v, t) for v in (h, va, gamma, psi)])
    return replace(cyc, t=t, x=np.interp(t, cyc.t, cyc.x), y=np.interp(t, cyc.t, cyc.y), h=h, va=va,
                   gamma=gamma, psi=psi, cl=cl, phi=phi, rates=rates, _warm=None)


# =========================================================================================
# Public planners
# =========================================================================================


def _solve_from(problem: _Problem, start_cycle: Cycle, beta: float, model: PointMass, opts: PlanOptions,
                start: str) -> Cycle:
    warm = start_cycle._warm
    if warm is not None and warm["key"] == replace(problem.key, warm=False):
        warm_problem = _problem(replace(problem.key, warm=True))
        res = warm_problem.solve(warm["w"], beta, model, opts, warm["lam_x"], warm["lam_g"])
        return problem.unpack(res, beta, model, opts, start)
    res = problem.solve(problem.pack(_resample(start_cycle, problem.key.nodes)), beta, model, opts)
    return problem.unpack(res, beta, model, opts, start)


def _score(c: Cycle) -> tuple[bool, float]:
    """Ranking of candidate cycles: converged first, then the objective (higher is better)."""
    if c.objective == "min_gradient":
        value = -c.beta
    elif c.objective == "rate":
        value = c.mean_power_w
    else:
        value = c.energy_gain_J
    return (c.converged, value)


def _default_starts(model: PointMass, beta: float, opts: PlanOptions) -> list[Cycle]:
    """The multi-start family of a cold plan (sizes in units of the model's L*, t*, V*)."""
    sc = _Scales.of(model)
    shapes = ((1.5, 8.0, 1.6), (3.0, 12.0, 2.2), (5.0, 16.0, 3.0))
    return [initial_guess(model, beta, opts, height_m=a * sc.length, period_s=p * sc.t, va_bottom_m_s=v * sc.v)
            for a, p, v in shapes]


def _plan_cold(model: PointMass, beta: float, opts: PlanOptions, kind: str) -> Cycle:
    """Coarse multi-start (``_COARSE_NODES`` intervals), then the best refined at full N."""
    t0 = time.perf_counter()
    iterations = 0
    coarse_n = min(_COARSE_NODES, opts.nodes)
    coarse_opts = replace(opts, nodes=coarse_n)
    coarse = _problem(_key(model, coarse_opts, kind))
    candidates = []
    for guess in _default_starts(model, beta, coarse_opts):
        cyc = _solve_from(coarse, guess, beta, model, coarse_opts, "cold")
        iterations += cyc.iterations
        candidates.append(cyc)
    ranked = sorted(candidates, key=_score, reverse=True)
    fine = _problem(_key(model, opts, kind))
    best: Cycle | None = None
    for cand in ranked:
        if coarse_n == opts.nodes:
            cyc = cand
        else:
            cyc = _solve_from(fine, replace(cand, _warm=None), beta, model, opts, "cold")
            iterations += cyc.iterations
        if best is None or _score(cyc) > _score(best):
            best = cyc
        if best.converged:
            break
    assert best is not None  # _default_starts gives three
    return replace(best, solve_s=time.perf_counter() - t0, iterations=iterations, start="cold")


def plan_cycle(model: PointMass, beta: float, options: PlanOptions | None = None,
               guess: Cycle | None = None) -> Cycle:
    """The cycle of maximum energy gain in a linear shear ``beta`` [1/s] (paper eq. 9).

    Parameters
    ----------
    model : PointMass
    beta : float
        Wind gradient ``dWx/dh`` [1/s], wind toward ``+x``.
    options : PlanOptions, optional
        Defaults to ``PlanOptions()`` (the ``PL_*`` parameter defaults).
    guess : Cycle, optional
        A previous solution to warm-start from (any ``beta``, any node count; IPOPT is
        warm-started with its multipliers when the problem is the same). ``None``: the cold
        procedure, a multi-start on a coarse grid, the best refined at full resolution.
        If a warm start fails to converge, the cold procedure runs (``start`` says so).

    Returns
    -------
    Cycle
        ``converged`` is False if IPOPT did not succeed or a constraint is violated.
    """
    opts = options or PlanOptions()
    if not (math.isfinite(beta) and beta >= 0.0):
        raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
    kind = opts.objective
    if guess is None:
        return _plan_cold(model, beta, opts, kind)
    t0 = time.perf_counter()
    cyc = _solve_from(_problem(_key(model, opts, kind)), guess, beta, model, opts, "guess")
    if cyc.converged:
        return cyc
    cold = _plan_cold(model, beta, opts, kind)
    return replace(cold, solve_s=time.perf_counter() - t0, iterations=cold.iterations + cyc.iterations,
                   start="guess->cold")


def plan_min_gradient(model: PointMass, options: PlanOptions | None = None, guess: Cycle | None = None,
                      beta_start: float | None = None) -> Cycle:
    """The energy-neutral periodic cycle (``[h, Va, gamma, psi]`` periodic) at the smallest
    wind gradient: ``beta`` is a decision variable, minimised; ``Cycle.beta`` is beta_min.

    Without ``guess`` (cold): the maximum-gain cycle at ``beta_start`` on the coarse grid
    (default ``0.18 / t*``, 0.0176 1/s for the paper's sailplane; raised by 25 % steps
    until that cycle gains), the minimum-gradient problem on that grid from it, then refined
    at full N (solved at full N directly it can stop at a slightly higher beta, with a kink
    of negative lift). With ``guess`` (any cycle,
    any beta): one solve from it, the cold procedure if that fails. ``solve_s`` and
    ``iterations`` include every stage.
    """
    opts = replace(options or PlanOptions(), objective="gain")
    t0 = time.perf_counter()
    problem = _problem(_key(model, opts, "min_gradient"))
    if guess is not None:
        cyc = _solve_from(problem, guess, guess.beta, model, opts, "guess")
        if cyc.converged:
            return cyc
        cold = plan_min_gradient(model, options, None, beta_start)
        return replace(cold, solve_s=time.perf_counter() - t0, iterations=cold.iterations + cyc.iterations,
                       start="guess->cold")
    b0 = 0.18 / _Scales.of(model).t if beta_start is None else beta_start
    coarse_opts = replace(opts, nodes=min(_COARSE_NODES, opts.nodes))
    first = _plan_cold(model, b0, coarse_opts, "gain")
    iterations = first.iterations
    for _ in range(8):  # start from a gaining cycle: below beta_min the best one can be degenerate
        if first.energy_gain_J > 0.0 or b0 <= 0.0:
            break
        b0 *= 1.25
        first = _plan_cold(model, b0, coarse_opts, "gain")
        iterations += first.iterations
    coarse = _solve_from(_problem(_key(model, coarse_opts, "min_gradient")), first, b0, model, coarse_opts, "cold")
    iterations += coarse.iterations
    cyc = coarse
    if coarse_opts.nodes != opts.nodes:
        cyc = _solve_from(problem, replace(coarse, _warm=None), coarse.beta, model, opts, "cold")
        iterations += cyc.iterations
        if not cyc.converged:  # the direct route from the maximum-gain cycle at full N
            direct = _solve_from(problem, _plan_cold(model, b0, opts, "gain"), b0, model, opts, "cold")
            iterations += direct.iterations
            cyc = direct if _score(direct) > _score(cyc) else cyc
    return replace(cyc, solve_s=time.perf_counter() - t0, iterations=iterations, start="cold")
