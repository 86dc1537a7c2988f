"""Wind field: steady boundary-layer profile, Gauss-Markov turbulence and 1-cosine gusts.

Frames and conventions: NED (x north, y east, z down), altitude ``h = -z_down`` above the
flat ground at h = 0. The steady wind is horizontal and blows *toward* the azimuth
``direction_to_rad`` (0 = north = +x, pi/2 = east), so the paper's ``Wx`` is the north
component with ``direction_to_deg = 0``.

Steady profiles (pure functions of altitude, cheap enough for every RK4 stage; because
the plant evaluates the wind at the current position, they produce the paper's wind-rate
terms of eqs. 4-5 and, for the linear profile, eq. 12 ``dWx/dt = dWx/dz zdot``):

* ``none``: no steady wind.
* ``linear`` (paper, Section "Dynamic soaring" / eq. 12): ``W = W0 + beta (h - h_i)``
  with beta in {0.015, 0.019, 0.023} 1/s, ``h_i = 1 m``, ``W0 = 0``. The paper does not
  bound it; below ``h_i`` it would reverse direction, which is unphysical, so with
  ``clamp_below_reference = true`` (default) the speed is held at 0 wherever the line
  goes negative (and the gradient there is 0).
* ``log`` (mars-facts.md, Pathfinder windsocks): ``u = (u*/kappa) ln(h/z0)``,
  kappa = 0.4, z0 ~ 0.03 m, u* up to ~1 m/s; zero at and below ``z0``.

Turbulence (``[wind.turbulence]``): a first-order Gauss-Markov process per NED axis,
the first-order (exponential-correlation) simplification of the Dryden form, with
correlation time ``tau = L / V`` (L the length scale, V the airspeed, floored at
1 m/s) and one isotropic intensity sigma for all three axes. It is discretised exactly,
``x[k+1] = phi x[k] + sigma sqrt(1 - phi^2) n[k]`` with ``phi = exp(-dt/tau)``, so the
stationary standard deviation is sigma for any step, and starts from a stationary draw.
It is advanced once per step (outside RK4) and held over the step.

Gusts (``[[wind.gusts]]``): deterministic 1-cosine gusts,
``v(t) = A/2 (1 - cos(2 pi (t - t0)/T))`` for ``t0 <= t <= t0 + T``, peak A at mid
duration, horizontal along their own ``direction_to`` and optionally vertical
(``vertical_m_s`` positive *up*, i.e. an updraft gives negative ``wd``).

Randomness: a numpy Generator from ``SeedSequence(seed, spawn_key=(WIND_STREAM_KEY,))``,
so a scenario seed shared with the sensors gives independent streams (drawn in blocks,
:class:`sitl.rng.NormalStream`, the same sequence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Self

import numpy as np

from sitl.config import Section
from sitl.rng import NormalStream

__all__ = [
    "GustParams",
    "PROFILES",
    "TurbulenceParams",
    "VON_KARMAN",
    "WIND_STREAM_KEY",
    "WindField",
    "WindParams",
]

PROFILES = ("none", "linear", "log")
VON_KARMAN = 0.4                  # kappa of the log law (mars-facts.md)
WIND_STREAM_KEY = 0x57494E44      # "WIND": spawn key of the turbulence stream
_MIN_AIRSPEED_M_S = 1.0           # floor on V in tau = L/V (V -> 0 would freeze tau)
_MAX_DIRECTION_DEG = 360.0


@dataclass(frozen=True)
class TurbulenceParams:
    """First-order Gauss-Markov turbulence, ``[wind.turbulence]``.

    Parameters
    ----------
    intensity_m_s : float
        Stationary standard deviation per NED axis [m/s]; 0 switches turbulence off.
    length_scale_m : float
        Length scale L [m]; correlation time is ``L / airspeed``.
    """

    intensity_m_s: float = 0.0
    length_scale_m: float = 200.0

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        params = cls(
            intensity_m_s=sec.number("intensity_m_s", 0.0, min=0.0, max=50.0),
            length_scale_m=sec.number("length_scale_m", 200.0, min=0.0, max=1.0e5,
                                      min_exclusive=True),
        )
        sec.finish()
        return params


@dataclass(frozen=True)
class GustParams:
    """One 1-cosine discrete gust, an element of ``[[wind.gusts]]``.

    Parameters
    ----------
    start_s : float
        Simulation time the gust starts [s].
    duration_s : float
        Gust length T [s]; the peak is at ``start_s + duration_s / 2``.
    amplitude_m_s : float
        Peak horizontal speed A [m/s] along `direction_to_rad`.
    direction_to_rad : float
        Azimuth the gust blows toward [rad] (``direction_to_deg`` in the file).
    vertical_m_s : float
        Peak vertical speed [m/s], positive up (updraft); default 0.
    """

    start_s: float
    duration_s: float
    amplitude_m_s: float
    direction_to_rad: float = 0.0
    vertical_m_s: float = 0.0

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        params = cls(
            start_s=sec.number("start_s", min=0.0),
            duration_s=sec.number("duration_s", min=0.0, max=3600.0, min_exclusive=True),
            amplitude_m_s=sec.number("amplitude_m_s", min=0.0, max=100.0),
            direction_to_rad=math.radians(sec.number(
                "direction_to_deg", 0.0, min=-_MAX_DIRECTION_DEG, max=_MAX_DIRECTION_DEG)),
            vertical_m_s=sec.number("vertical_m_s", 0.0, min=-50.0, max=50.0),
        )
        sec.finish()
        return params


@dataclass(frozen=True)
class WindParams:
    """Wind model parameters, the ``[wind]`` table of a scenario.

    Parameters
    ----------
    profile : {"none", "linear", "log"}
        Steady profile (see module docstring). Default ``"none"``.
    direction_to_rad : float
        Azimuth the steady wind blows toward [rad], 0 = north = +x (paper's Wx).
        ``direction_to_deg`` in the file.
    gradient_per_s : float
        Linear profile gradient beta = dW/dh [1/s]; paper 0.015, 0.019, 0.023. Default
        0.019.
    reference_height_m : float
        Linear profile reference height h_i [m]; paper 1 m.
    speed_at_reference_m_s : float
        Linear profile speed W0 at h_i [m/s]; paper 0.
    clamp_below_reference : bool
        Hold the linear-profile speed at 0 where ``W0 + beta (h - h_i)`` is negative
        (default true; the paper has no clamp).
    friction_velocity_m_s : float
        Log law u* [m/s]; Pathfinder up to ~1 m/s. Default 0.5.
    roughness_length_m : float
        Log law z0 [m]; Pathfinder ~0.03 m.
    turbulence : TurbulenceParams
    gusts : tuple of GustParams
    """

    profile: str = "none"
    direction_to_rad: float = 0.0
    gradient_per_s: float = 0.019
    reference_height_m: float = 1.0
    speed_at_reference_m_s: float = 0.0
    clamp_below_reference: bool = True
    friction_velocity_m_s: float = 0.5
    roughness_length_m: float = 0.03
    turbulence: TurbulenceParams = field(default_factory=TurbulenceParams)
    gusts: tuple[GustParams, ...] = ()

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"profile must be one of {PROFILES}, got {self.profile!r}")

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        """Read a ``[wind]`` table (with optional ``turbulence`` and ``gusts``).

        An empty table gives the defaults (no wind). Ranges: ``direction_to_deg`` in
        [-360, 360], ``gradient_per_s`` in [0, 1], ``reference_height_m`` in [0, 1000],
        ``speed_at_reference_m_s`` in [0, 100], ``friction_velocity_m_s`` in [0, 5],
        ``roughness_length_m`` in (0, 10].
        """
        params = cls(
            profile=sec.string("profile", "none", choices=PROFILES),
            direction_to_rad=math.radians(sec.number(
                "direction_to_deg", 0.0, min=-_MAX_DIRECTION_DEG, max=_MAX_DIRECTION_DEG)),
            gradient_per_s=sec.number("gradient_per_s", 0.019, min=0.0, max=1.0),
            reference_height_m=sec.number("reference_height_m", 1.0, min=0.0, max=1000.0),
            speed_at_reference_m_s=sec.number("speed_at_reference_m_s", 0.0,
                                              min=0.0, max=100.0),
            clamp_below_reference=sec.boolean("clamp_below_reference", True),
            friction_velocity_m_s=sec.number("friction_velocity_m_s", 0.5, min=0.0, max=5.0),
            roughness_length_m=sec.number("roughness_length_m", 0.03, min=0.0, max=10.0,
                                          min_exclusive=True),
            turbulence=TurbulenceParams.from_section(
                sec.section("turbulence", optional=True)),
            gusts=tuple(GustParams.from_section(g) for g in sec.tables("gusts")),
        )
        sec.finish()
        return params


class WindField:
    """The wind the plant flies through.

    Parameters
    ----------
    params : WindParams
    seed : int
        Scenario seed; the turbulence stream is
        ``SeedSequence(seed, spawn_key=(WIND_STREAM_KEY,))``.
    dt_s : float
        Plant step [s]; :meth:`advance` moves the turbulence by exactly this much.

    Notes
    -----
    Per step the plant calls :meth:`advance` once, then evaluates :meth:`wind_ned`
    (or :meth:`steady_ned` plus the held :attr:`turbulence_ned` and :meth:`gust_ned`) at
    each RK4 stage. All returns are plain-float tuples ``(wn, we, wd)`` [m/s].
    """

    def __init__(self, params: WindParams, seed: int, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.params = params
        self.dt_s = float(dt_s)
        self._profile = params.profile
        self._cos_dir = math.cos(params.direction_to_rad)
        self._sin_dir = math.sin(params.direction_to_rad)
        self._beta = params.gradient_per_s
        self._h_ref = params.reference_height_m
        self._w0 = params.speed_at_reference_m_s
        self._clamp = params.clamp_below_reference
        self._log_scale = params.friction_velocity_m_s / VON_KARMAN
        self._z0 = params.roughness_length_m
        self._gusts = tuple(
            (g.start_s, g.start_s + g.duration_s, 2.0 * math.pi / g.duration_s,
             0.5 * g.amplitude_m_s * math.cos(g.direction_to_rad),
             0.5 * g.amplitude_m_s * math.sin(g.direction_to_rad),
             -0.5 * g.vertical_m_s)
            for g in params.gusts)
        self._sigma = params.turbulence.intensity_m_s
        self._length_m = params.turbulence.length_scale_m
        self._rng = NormalStream(np.random.Generator(np.random.PCG64(
            np.random.SeedSequence(seed, spawn_key=(WIND_STREAM_KEY,)))))
        if self._sigma > 0.0:
            n, e, d = self._rng.take(3)
            self._turb = (self._sigma * n, self._sigma * e, self._sigma * d)
        else:
            self._turb = (0.0, 0.0, 0.0)
        self.time_s = 0.0

    # -- steady profile (hot path) -------------------------------------------------
    def steady_speed_m_s(self, altitude_m: float) -> float:
        """Steady horizontal speed along ``direction_to`` at `altitude_m` [m/s]."""
        profile = self._profile
        if profile == "linear":
            w = self._w0 + self._beta * (altitude_m - self._h_ref)
            if self._clamp and w < 0.0:
                return 0.0
            return w
        if profile == "log":
            if altitude_m <= self._z0:
                return 0.0
            return self._log_scale * math.log(altitude_m / self._z0)
        return 0.0

    def steady_ned(self, altitude_m: float) -> tuple[float, float, float]:
        """Steady wind (wn, we, wd) [m/s] at `altitude_m`; horizontal, wd = 0."""
        w = self.steady_speed_m_s(altitude_m)
        return (w * self._cos_dir, w * self._sin_dir, 0.0)

    def steady_gradient_per_s(self, altitude_m: float) -> float:
        """dW/dh of the steady speed along ``direction_to`` [1/s] (test oracle).

        Linear: beta (0 where clamped); log: ``u* / (kappa h)`` above z0, else 0.
        """
        profile = self._profile
        if profile == "linear":
            if self._clamp and self._w0 + self._beta * (altitude_m - self._h_ref) < 0.0:
                return 0.0
            return self._beta
        if profile == "log":
            if altitude_m <= self._z0:
                return 0.0
            return self._log_scale / altitude_m
        return 0.0

    # -- turbulence (once per step) ------------------------------------------------
    @property
    def turbulence_ned(self) -> tuple[float, float, float]:
        """Turbulence (wn, we, wd) [m/s] held over the current step."""
        return self._turb

    def correlation_time_s(self, airspeed_m_s: float) -> float:
        """Turbulence correlation time ``L / max(V, 1 m/s)`` [s]."""
        return self._length_m / max(airspeed_m_s, _MIN_AIRSPEED_M_S)

    def advance(self, t_s: float, airspeed_m_s: float) -> None:
        """Advance the turbulence state by one step ``dt_s`` (call once per step).

        Parameters
        ----------
        t_s : float
            Simulation time at the end of the step [s]; recorded in :attr:`time_s`.
        airspeed_m_s : float
            Current airspeed V [m/s], sets tau = L/V.
        """
        self.time_s = t_s
        sigma = self._sigma
        if sigma <= 0.0:
            return
        x = -self.dt_s / self.correlation_time_s(airspeed_m_s)
        phi = math.exp(x)
        drive = sigma * math.sqrt(-math.expm1(2.0 * x))   # sigma sqrt(1 - phi^2)
        n, e, d = self._rng.take(3)
        tn, te, td = self._turb
        self._turb = (phi * tn + drive * n, phi * te + drive * e, phi * td + drive * d)

    # -- gusts (deterministic) -----------------------------------------------------
    def gust_ned(self, t_s: float) -> tuple[float, float, float]:
        """Sum of the 1-cosine gusts active at `t_s`, (wn, we, wd) [m/s]."""
        gn = ge = gd = 0.0
        for t0, t1, omega, half_n, half_e, half_d in self._gusts:
            if t0 <= t_s <= t1:
                shape = 1.0 - math.cos(omega * (t_s - t0))   # 0..2, half-amplitudes stored
                gn += shape * half_n
                ge += shape * half_e
                gd += shape * half_d
        return (gn, ge, gd)

    # -- total ---------------------------------------------------------------------
    def wind_ned(self, t_s: float, altitude_m: float) -> tuple[float, float, float]:
        """Total wind (wn, we, wd) [m/s]: steady(h) + held turbulence + gusts(t)."""
        w = self.steady_speed_m_s(altitude_m)
        tn, te, td = self._turb
        if self._gusts:
            gn, ge, gd = self.gust_ned(t_s)
        else:
            gn = ge = gd = 0.0
        return (w * self._cos_dir + tn + gn, w * self._sin_dir + te + ge, td + gd)
