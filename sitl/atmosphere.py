"""Mars atmosphere: pressure, temperature, density, speed of sound and CO2 viscosity.

The model is the NASA Glenn Research Center Mars atmosphere curve fit (the "Mars
Atmosphere Model - Metric Units" page), as recorded in ``notes/mars-facts.md``:

* ``h < 7000 m``:  ``T = -31 - 0.000998 h`` [deg C]
* ``h >= 7000 m``: ``T = -23.4 - 0.00222 h`` [deg C]
* both:            ``p = 0.699 exp(-0.00009 h)`` [kPa]
* ``rho = p / (0.1921 (T + 273.1))`` [kg/m^3] (p in kPa, 0.1921 kJ/(kg K))

Checkpoints (mars-facts.md): rho(0) = 0.0150, rho(500) = 0.0144, rho(1000) = 0.0138
kg/m^3; speed of sound ``sqrt(gamma R T)`` ~ 245 m/s near the surface.

The two temperature branches do not meet: at 7000 m the lower fit gives -37.99 deg C and
the upper one -38.94 deg C, so T drops by 0.95 K and rho rises by 0.4 % there. This module
reproduces the published fit as is; the jump is far above the sailplane's operating
band (the paper flies below ~1 km).

Viscosity of CO2 follows Sutherland's law with mu0 = 1.48e-5 Pa s at T0 = 293.15 K and
C = 240 K (mars-facts.md), giving ~1.23e-5 Pa s at the surface temperature (242 K).

Altitude is height above the flat ground at h = 0 (NED: ``h = -z_down``). Physics are
pure functions; :func:`density_kg_m3` is the plain-float fast path for the RK4 loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Self

from sitl.config import Section

__all__ = [
    "AtmosphereParams",
    "AtmosphereState",
    "MODELS",
    "air_temperature_k",
    "atmosphere",
    "pressure_altitude_m",
    "density_function",
    "density_kg_m3",
    "pressure_pa",
    "temperature_k",
    "viscosity_pa_s",
]

MODELS = ("mars_glenn", "constant")

# NASA Glenn Mars fit (mars-facts.md). Kept literally, including the 273.1 offset and the
# 0.1921 kJ/(kg K) gas constant of the density formula, so the checkpoints reproduce.
_BRANCH_ALTITUDE_M = 7000.0
_T_LOW_C0, _T_LOW_SLOPE = -31.0, 0.000998      # deg C, deg C / m   (h < 7000 m)
_T_HIGH_C0, _T_HIGH_SLOPE = -23.4, 0.00222     # deg C, deg C / m   (h >= 7000 m)
_P0_KPA, _P_DECAY_PER_M = 0.699, 0.00009       # kPa, 1/m
_GLENN_R_KJ_KG_K = 0.1921
_C_TO_K = 273.1                                 # Glenn fit's offset (not 273.15)

_MIN_CONSTANT_DENSITY_KG_M3 = 1.0e-3          # see AtmosphereParams.from_section

# Sutherland's law for CO2 (mars-facts.md).
_MU0_PA_S = 1.48e-5
_MU_T0_K = 293.15
_SUTHERLAND_C_K = 240.0


@dataclass(frozen=True)
class AtmosphereParams:
    """Which atmosphere the plant flies in.

    Parameters
    ----------
    model : {"mars_glenn", "constant"}
        ``mars_glenn``: the NASA Glenn fit for everything. ``constant``: density fixed at
        `density_kg_m3` (the paper's soaring study, rho = 0.0137 kg/m^3, Table 1) while
        pressure still follows the Glenn fit so that the barometer keeps working; the
        temperature is then the one the gas law gives, ``T = p / (rho R)`` (about 230 K at
        the surface, falling ~20 K/km with the pressure), so that a flight computer that
        derives density from ``p`` and ``T`` finds ``rho`` and its pitot airspeed is right
        at every altitude (with Glenn's temperature it was 2.5 % off and the error varied
        with height, which reads as a false wind gradient). It exists to compare with the
        paper's results.
    density_kg_m3 : float
        Density of the ``constant`` model [kg/m^3]; ignored by ``mars_glenn``.
    gas_constant_j_kg_k : float
        Specific gas constant of the Mars atmosphere, 191.8 J/(kg K) (mars-facts.md);
        used for the speed of sound.
    gamma : float
        Ratio of specific heats, 1.29 (mars-facts.md).
    """

    model: str = "mars_glenn"
    density_kg_m3: float = 0.0137
    gas_constant_j_kg_k: float = 191.8
    gamma: float = 1.29

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        """Read an ``[atmosphere]`` table; an empty one gives the defaults.

        Fields: ``model`` (``"mars_glenn"`` | ``"constant"``), ``density_kg_m3`` (0.0137,
        range [0.001, 1]).
        """
        params = cls(
            model=sec.string("model", "mars_glenn", choices=MODELS),
            # Mars: ~0.015-0.02 at the datum, 1e-3 near 30 km. The constant model's
            # temperature is p / (rho R): 1e-300 made it overflow HIL_SENSOR's float32.
            density_kg_m3=sec.number("density_kg_m3", 0.0137, min=_MIN_CONSTANT_DENSITY_KG_M3,
                                     max=1.0),
        )
        sec.finish()
        return params


@dataclass(frozen=True)
class AtmosphereState:
    """Atmosphere at one altitude (all SI)."""

    pressure_pa: float
    temperature_k: float
    density_kg_m3: float
    speed_of_sound_m_s: float
    viscosity_pa_s: float


def temperature_k(altitude_m: float) -> float:
    """Glenn-fit temperature [K] at `altitude_m`; jumps ~0.95 K at 7000 m (see module)."""
    if altitude_m < _BRANCH_ALTITUDE_M:
        t_c = _T_LOW_C0 - _T_LOW_SLOPE * altitude_m
    else:
        t_c = _T_HIGH_C0 - _T_HIGH_SLOPE * altitude_m
    return t_c + _C_TO_K


def air_temperature_k(params: AtmosphereParams, altitude_m: float) -> float:
    """Temperature [K] the plant's sensors see: Glenn's, or in the ``constant`` model the gas
    law's ``p / (rho R)`` (consistent with the fixed density)."""
    if params.model == "constant":
        return pressure_pa(altitude_m) / (params.density_kg_m3 * params.gas_constant_j_kg_k)
    return temperature_k(altitude_m)


def pressure_pa(altitude_m: float) -> float:
    """Glenn-fit pressure [Pa]: ``699 exp(-0.00009 h)``, both branches."""
    return 1000.0 * _P0_KPA * math.exp(-_P_DECAY_PER_M * altitude_m)


def pressure_altitude_m(pressure_pa: float) -> float:
    """Altitude [m] from pressure [Pa] by inverting the Glenn model's p = 0.699 exp(-0.00009 h) kPa."""
    return math.log(1000.0 * _P0_KPA / max(pressure_pa, 1e-6)) / _P_DECAY_PER_M


def viscosity_pa_s(temp_k: float) -> float:
    """Dynamic viscosity of CO2 [Pa s] by Sutherland's law (mars-facts.md constants)."""
    return (_MU0_PA_S * (temp_k / _MU_T0_K) ** 1.5
            * (_MU_T0_K + _SUTHERLAND_C_K) / (temp_k + _SUTHERLAND_C_K))


def density_kg_m3(params: AtmosphereParams, altitude_m: float) -> float:
    """Air density [kg/m^3] at `altitude_m`: the hot-loop fast path (plain floats).

    ``constant`` returns ``params.density_kg_m3`` exactly; ``mars_glenn`` returns
    ``p[kPa] / (0.1921 (T[C] + 273.1))``.
    """
    if params.model == "constant":
        return params.density_kg_m3
    if altitude_m < _BRANCH_ALTITUDE_M:
        t_k = _T_LOW_C0 - _T_LOW_SLOPE * altitude_m + _C_TO_K
    else:
        t_k = _T_HIGH_C0 - _T_HIGH_SLOPE * altitude_m + _C_TO_K
    p_kpa = _P0_KPA * math.exp(-_P_DECAY_PER_M * altitude_m)
    return p_kpa / (_GLENN_R_KJ_KG_K * t_k)


def density_function(params: AtmosphereParams) -> Callable[[float], float]:
    """``h -> density_kg_m3(params, h)`` for one model, for the dynamics' every RK4 stage.

    The same arithmetic as :func:`density_kg_m3`, with the model chosen once and the
    constants bound (``test_density_function_is_density``).
    """
    if params.model == "constant":
        rho = params.density_kg_m3
        return lambda altitude_m: rho
    exp = math.exp
    branch, t_low, s_low, t_high, s_high = (_BRANCH_ALTITUDE_M, _T_LOW_C0, _T_LOW_SLOPE,
                                            _T_HIGH_C0, _T_HIGH_SLOPE)
    c_to_k, p0, decay, r_glenn = _C_TO_K, _P0_KPA, _P_DECAY_PER_M, _GLENN_R_KJ_KG_K

    def glenn(altitude_m: float) -> float:
        if altitude_m < branch:
            t_k = t_low - s_low * altitude_m + c_to_k
        else:
            t_k = t_high - s_high * altitude_m + c_to_k
        p_kpa = p0 * exp(-decay * altitude_m)
        return p_kpa / (r_glenn * t_k)

    return glenn


def atmosphere(params: AtmosphereParams, altitude_m: float) -> AtmosphereState:
    """Full atmosphere state at `altitude_m` (height above ground, m).

    Parameters
    ----------
    params : AtmosphereParams
    altitude_m : float
        Height above the h = 0 datum [m]. The fit is used as is outside its range.

    Returns
    -------
    AtmosphereState
        Pressure from the Glenn fit (both models), temperature from
        :func:`air_temperature_k`, density from the model, speed of sound ``sqrt(gamma R T)`` and Sutherland viscosity at T.
    """
    t_k = air_temperature_k(params, altitude_m)
    return AtmosphereState(
        pressure_pa=pressure_pa(altitude_m),
        temperature_k=t_k,
        density_kg_m3=density_kg_m3(params, altitude_m),
        speed_of_sound_m_s=math.sqrt(params.gamma * params.gas_constant_j_kg_k * t_k),
        viscosity_pa_s=viscosity_pa_s(t_k),
    )
