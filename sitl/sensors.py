"""Emulated sensors: IMU, barometer, pitot differential pressure and navigation fix.

Mars has no global magnetic field, so there is no magnetometer; and no GPS, so position
comes from a navigation fix (terrain-relative vision or relay ranging) at its own rate
(mars-facts.md, "IMU" section).

Noise models
------------
* White noise given as a continuous-time density N is sampled per step with
  ``sigma = N / sqrt(dt)`` (mars-facts.md IMU table note).
* IMU biases are first-order Gauss-Markov processes driven by a rate random walk of
  density q with correlation time tau, discretised exactly:
  ``b[k+1] = phi b[k] + q sqrt(tau/2 (1 - phi^2)) n[k]``, ``phi = exp(-dt/tau)``, whose
  stationary sigma is ``q sqrt(tau/2)``. ``tau = 0`` means a pure random walk
  ``b[k+1] = b[k] + q sqrt(dt) n[k]``. The initial bias is drawn with
  ``*_bias_initial_sigma_*``, by default the stationary sigma (0 for a pure walk).

IMU grades (mars-facts.md IMU table, plus stated assumptions):

=============  ==========================  ==========================================
grade          gyro                        accel
=============  ==========================  ==========================================
low_cost_mems  N 3.4e-4 rad/s/rtHz;        N 4.0e-3 m/s^2/rtHz;
               q 3.9e-5 rad/s^2/rtHz,      q 6.0e-3 m/s^3/rtHz, tau 360 s
               tau 360 s                   (tau: assumption, the table gives none;
                                           a pure walk would grow without bound)
tactical       ARW 0.09 deg/rth ->         N 1.333e-4 m/s^2/rtHz, *assumption*: VRW
(ADIS16495)    2.618e-5 rad/s/rtHz;        0.008 m/s/rth, the ADIS16495-class
               in-run 0.8 deg/h as the     datasheet velocity random walk figure;
               stationary sigma of a GM    in-run 3.2 ug (g0 = 9.80665) as the
               bias with tau 1000 s        stationary sigma of a GM bias, tau 1000 s
               (tau: assumption)           (tau: assumption)
ideal          all zero                    all zero
custom         every noise field given     every noise field given
=============  ==========================  ==========================================

Any field given explicitly in ``[sensors.imu]`` overrides the grade's value.

Barometer and pitot defaults are assumptions, stated on :class:`BaroParams` and
:class:`PitotParams`. Randomness: each sensor has its own numpy Generator from
``SeedSequence(seed, spawn_key=(SENSORS_STREAM_KEY, index))`` (imu 0, baro 1, pitot 2,
nav 3), so one sensor's draws never shift another's and a seed shared with the wind
model does not correlate them; draws are taken from it in blocks
(:class:`sitl.rng.NormalStream`, the same sequence). Sim time only; no wall clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Self

import numpy as np

from sitl.config import Section
from sitl.rng import NormalStream

__all__ = [
    "BaroParams",
    "IMU_GRADES",
    "ImuParams",
    "NavFix",
    "NavFixParams",
    "PitotParams",
    "SENSORS_STREAM_KEY",
    "SensorParams",
    "SensorSuite",
]

IMU_GRADES = ("low_cost_mems", "tactical", "ideal", "custom")
SENSORS_STREAM_KEY = 0x53454E53            # "SENS"
_STREAM_IMU, _STREAM_BARO, _STREAM_PITOT, _STREAM_NAV = 0, 1, 2, 3

_G0_M_S2 = 9.80665                          # for micro-g figures
_DEG_PER_RT_H = math.radians(1.0) / 60.0    # 1 deg/sqrt(h) in rad/s/sqrt(Hz)
_DEG_PER_H = math.radians(1.0) / 3600.0     # 1 deg/h in rad/s
_TACTICAL_TAU_S = 1000.0                     # assumption (see module docstring)
_NAV_GRID_TOL = 1e-6                         # fraction of a fix period


def _walk_for_stationary(sigma: float, tau_s: float) -> float:
    """Random-walk density q giving stationary sigma ``q sqrt(tau/2)``."""
    return sigma * math.sqrt(2.0 / tau_s)


def _stationary_sigma(walk: float, tau_s: float) -> float:
    """Stationary sigma ``q sqrt(tau/2)`` of a GM bias; 0 for a pure walk (tau = 0)."""
    return walk * math.sqrt(tau_s / 2.0) if tau_s > 0.0 else 0.0


# grade -> field values; initial bias sigmas are derived (stationary sigma).
_IMU_PRESETS: dict[str, dict[str, float]] = {
    "low_cost_mems": {
        "gyro_noise_rad_s_rt_hz": 3.4e-4,
        "gyro_bias_walk_rad_s2_rt_hz": 3.9e-5,
        "gyro_bias_tau_s": 360.0,
        "accel_noise_m_s2_rt_hz": 4.0e-3,
        "accel_bias_walk_m_s3_rt_hz": 6.0e-3,
        "accel_bias_tau_s": 360.0,
    },
    "tactical": {
        "gyro_noise_rad_s_rt_hz": 0.09 * _DEG_PER_RT_H,
        "gyro_bias_walk_rad_s2_rt_hz": _walk_for_stationary(0.8 * _DEG_PER_H,
                                                            _TACTICAL_TAU_S),
        "gyro_bias_tau_s": _TACTICAL_TAU_S,
        "accel_noise_m_s2_rt_hz": 0.008 / 60.0,
        "accel_bias_walk_m_s3_rt_hz": _walk_for_stationary(3.2e-6 * _G0_M_S2,
                                                           _TACTICAL_TAU_S),
        "accel_bias_tau_s": _TACTICAL_TAU_S,
    },
    "ideal": {
        "gyro_noise_rad_s_rt_hz": 0.0,
        "gyro_bias_walk_rad_s2_rt_hz": 0.0,
        "gyro_bias_tau_s": 0.0,
        "accel_noise_m_s2_rt_hz": 0.0,
        "accel_bias_walk_m_s3_rt_hz": 0.0,
        "accel_bias_tau_s": 0.0,
    },
}
_IMU_DENSITY_MAX = 1.0
_IMU_TAU_MAX_S = 1.0e6
_IMU_INITIAL_SIGMA_MAX = 10.0


@dataclass(frozen=True)
class ImuParams:
    """IMU error model (see the module table for the grades and their sources).

    Parameters
    ----------
    grade : {"low_cost_mems", "tactical", "ideal", "custom"}
    gyro_noise_rad_s_rt_hz : float
        Angular random walk, white-noise density [rad/s/sqrt(Hz)].
    gyro_bias_walk_rad_s2_rt_hz : float
        Rate random walk driving the gyro bias [rad/s^2/sqrt(Hz)].
    gyro_bias_tau_s : float
        Gauss-Markov correlation time of the gyro bias [s]; 0 = pure random walk.
    gyro_bias_initial_sigma_rad_s : float
        Standard deviation of the turn-on gyro bias [rad/s].
    accel_noise_m_s2_rt_hz : float
        Velocity random walk, white-noise density [m/s^2/sqrt(Hz)].
    accel_bias_walk_m_s3_rt_hz : float
        Random walk driving the accelerometer bias [m/s^3/sqrt(Hz)].
    accel_bias_tau_s : float
        Gauss-Markov correlation time of the accelerometer bias [s]; 0 = pure walk.
    accel_bias_initial_sigma_m_s2 : float
        Standard deviation of the turn-on accelerometer bias [m/s^2].
    """

    grade: str = "low_cost_mems"
    gyro_noise_rad_s_rt_hz: float = 3.4e-4
    gyro_bias_walk_rad_s2_rt_hz: float = 3.9e-5
    gyro_bias_tau_s: float = 360.0
    gyro_bias_initial_sigma_rad_s: float = _stationary_sigma(3.9e-5, 360.0)
    accel_noise_m_s2_rt_hz: float = 4.0e-3
    accel_bias_walk_m_s3_rt_hz: float = 6.0e-3
    accel_bias_tau_s: float = 360.0
    accel_bias_initial_sigma_m_s2: float = _stationary_sigma(6.0e-3, 360.0)

    @classmethod
    def preset(cls, grade: str) -> Self:
        """The parameters of a named grade (not ``custom``), initial sigmas stationary."""
        values = _IMU_PRESETS[grade]
        return cls(
            grade=grade,
            gyro_bias_initial_sigma_rad_s=_stationary_sigma(
                values["gyro_bias_walk_rad_s2_rt_hz"], values["gyro_bias_tau_s"]),
            accel_bias_initial_sigma_m_s2=_stationary_sigma(
                values["accel_bias_walk_m_s3_rt_hz"], values["accel_bias_tau_s"]),
            **values)

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        """Read ``[sensors.imu]``: ``grade`` (default ``low_cost_mems``) and overrides.

        For ``custom`` the six noise/walk/tau fields are required. The two
        ``*_bias_initial_sigma_*`` fields default to the stationary sigma of the
        (resolved) bias process. Densities in [0, 1], taus in [0, 1e6] s, initial sigmas
        in [0, 10].
        """
        grade = sec.string("grade", "low_cost_mems", choices=IMU_GRADES)
        preset = _IMU_PRESETS.get(grade)
        values: dict[str, float] = {}
        for key in _IMU_PRESETS["ideal"]:
            limit = _IMU_TAU_MAX_S if key.endswith("_tau_s") else _IMU_DENSITY_MAX
            if preset is None:
                values[key] = sec.number(key, min=0.0, max=limit)
            else:
                values[key] = sec.number(key, preset[key], min=0.0, max=limit)
        values["gyro_bias_initial_sigma_rad_s"] = sec.number(
            "gyro_bias_initial_sigma_rad_s",
            _stationary_sigma(values["gyro_bias_walk_rad_s2_rt_hz"],
                              values["gyro_bias_tau_s"]),
            min=0.0, max=_IMU_INITIAL_SIGMA_MAX)
        values["accel_bias_initial_sigma_m_s2"] = sec.number(
            "accel_bias_initial_sigma_m_s2",
            _stationary_sigma(values["accel_bias_walk_m_s3_rt_hz"],
                              values["accel_bias_tau_s"]),
            min=0.0, max=_IMU_INITIAL_SIGMA_MAX)
        sec.finish()
        return cls(grade=grade, **values)


@dataclass(frozen=True)
class BaroParams:
    """Static-pressure sensor.

    Defaults are assumptions: 0.5 Pa rms per sample, of the order of the resolution of
    the Mars-surface pressure sensors (Vaisala Barocap on MSL REMS / Mars 2020 MEDA,
    ~0.1-0.5 Pa) and below a terrestrial MEMS barometer's ~1 Pa rms, which do not range
    down to Mars' ~700 Pa. Near the surface dp/dh = rho g ~ 0.056 Pa/m, so 0.5 Pa is
    ~9 m of altitude: a barometer on Mars is a poor altimeter.

    Parameters
    ----------
    noise_pa : float
        White noise per sample [Pa] (default 0.5).
    bias_pa : float
        Constant bias [Pa] (default 0).
    temperature_noise_k : float
        White noise on the reported temperature [K] (default 0.1, assumption).
    """

    noise_pa: float = 0.5
    bias_pa: float = 0.0
    temperature_noise_k: float = 0.1

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        params = cls(
            noise_pa=sec.number("noise_pa", 0.5, min=0.0, max=100.0),
            bias_pa=sec.number("bias_pa", 0.0, min=-100.0, max=100.0),
            temperature_noise_k=sec.number("temperature_noise_k", 0.1, min=0.0, max=10.0),
        )
        sec.finish()
        return params


@dataclass(frozen=True)
class PitotParams:
    """Pitot-static differential (dynamic) pressure sensor.

    Defaults are assumptions: 0.1 Pa rms per sample, a low-range differential sensor
    of the Sensirion SDP3x class (sub-Pa noise, 0.2 Pa zero-point accuracy). At
    Mars dynamic pressures (q ~ 9 Pa at 35 m/s, 72 Pa at 100 m/s, rho 0.0144) that is
    ~0.2 m/s of airspeed noise near stall.

    Parameters
    ----------
    noise_pa : float
        White noise per sample [Pa] (default 0.1).
    bias_pa : float
        Constant zero offset [Pa] (default 0).
    """

    noise_pa: float = 0.1
    bias_pa: float = 0.0

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        params = cls(
            noise_pa=sec.number("noise_pa", 0.1, min=0.0, max=100.0),
            bias_pa=sec.number("bias_pa", 0.0, min=-100.0, max=100.0),
        )
        sec.finish()
        return params


@dataclass(frozen=True)
class NavFixParams:
    """Navigation fix (vision / relay ranging stand-in for GPS), white errors per fix.

    Defaults are assumptions: 5 Hz; 5 m horizontal and 5 m vertical 1-sigma (tens of
    pixels of 0.1 m GSD at 500 m, mars-facts.md camera); 0.3 m/s per velocity axis.

    Parameters
    ----------
    rate_hz : float
        Fix rate on the sim-time grid ``k / rate_hz`` [Hz].
    position_sigma_m : float
        Per horizontal axis (north, east) [m].
    altitude_sigma_m : float
        Vertical (down) axis [m].
    velocity_sigma_m_s : float
        Per NED velocity axis [m/s].
    """

    rate_hz: float = 5.0
    position_sigma_m: float = 5.0
    altitude_sigma_m: float = 5.0
    velocity_sigma_m_s: float = 0.3

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        params = cls(
            rate_hz=sec.number("rate_hz", 5.0, min=0.0, max=1000.0, min_exclusive=True),
            position_sigma_m=sec.number("position_sigma_m", 5.0, min=0.0, max=1.0e4),
            altitude_sigma_m=sec.number("altitude_sigma_m", 5.0, min=0.0, max=1.0e4),
            velocity_sigma_m_s=sec.number("velocity_sigma_m_s", 0.3, min=0.0, max=100.0),
        )
        sec.finish()
        return params


@dataclass(frozen=True)
class SensorParams:
    """All sensors, the ``[sensors]`` table with sub-tables imu, baro, pitot, nav."""

    imu: ImuParams = field(default_factory=ImuParams)
    baro: BaroParams = field(default_factory=BaroParams)
    pitot: PitotParams = field(default_factory=PitotParams)
    nav: NavFixParams = field(default_factory=NavFixParams)

    @classmethod
    def from_section(cls, sec: Section) -> Self:
        """Read ``[sensors]``; absent sub-tables give their defaults."""
        params = cls(
            imu=ImuParams.from_section(sec.section("imu", optional=True)),
            baro=BaroParams.from_section(sec.section("baro", optional=True)),
            pitot=PitotParams.from_section(sec.section("pitot", optional=True)),
            nav=NavFixParams.from_section(sec.section("nav", optional=True)),
        )
        sec.finish()
        return params


@dataclass(frozen=True)
class NavFix:
    """One navigation fix: measured NED position [m] and velocity [m/s] at sim time."""

    time_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]


def _bias_step(walk: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """(phi, drive sigma) of one exact Gauss-Markov (or random-walk) bias step."""
    if tau_s > 0.0:
        x = -dt_s / tau_s
        return math.exp(x), walk * math.sqrt(0.5 * tau_s * -math.expm1(2.0 * x))
    return 1.0, walk * math.sqrt(dt_s)


def _generator(seed: int, index: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(
        np.random.SeedSequence(seed, spawn_key=(SENSORS_STREAM_KEY, index))))


class SensorSuite:
    """The plant's sensors, sampled once per step on simulation time.

    Parameters
    ----------
    params : SensorParams
    seed : int
        Scenario seed; per-sensor streams as in the module docstring.
    dt_s : float
        Plant step [s] = IMU sample interval.
    """

    def __init__(self, params: SensorParams, seed: int, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.params = params
        self.dt_s = float(dt_s)
        self._rng_imu = NormalStream(_generator(seed, _STREAM_IMU))
        self._rng_baro = NormalStream(_generator(seed, _STREAM_BARO))
        self._rng_pitot = NormalStream(_generator(seed, _STREAM_PITOT))
        self._rng_nav = NormalStream(_generator(seed, _STREAM_NAV), block=96)

        imu = params.imu
        rt_dt = math.sqrt(self.dt_s)
        self._gyro_white = imu.gyro_noise_rad_s_rt_hz / rt_dt
        self._accel_white = imu.accel_noise_m_s2_rt_hz / rt_dt
        self._gyro_phi, self._gyro_drive = _bias_step(
            imu.gyro_bias_walk_rad_s2_rt_hz, imu.gyro_bias_tau_s, self.dt_s)
        self._accel_phi, self._accel_drive = _bias_step(
            imu.accel_bias_walk_m_s3_rt_hz, imu.accel_bias_tau_s, self.dt_s)
        g0, g1, g2, a0, a1, a2 = self._rng_imu.take(6)
        sg, sa = imu.gyro_bias_initial_sigma_rad_s, imu.accel_bias_initial_sigma_m_s2
        self._gyro_bias = (sg * g0, sg * g1, sg * g2)
        self._accel_bias = (sa * a0, sa * a1, sa * a2)

        self._nav_next_index = 0

    # -- truth for oracles (sim/truth), never for the flight software ------------
    @property
    def gyro_bias_rad_s(self) -> tuple[float, float, float]:
        """Current true gyro bias [rad/s] (ground truth)."""
        return self._gyro_bias

    @property
    def accel_bias_m_s2(self) -> tuple[float, float, float]:
        """Current true accelerometer bias [m/s^2] (ground truth)."""
        return self._accel_bias

    # -- devices ------------------------------------------------------------------
    def imu(self, specific_force_body_m_s2: tuple[float, float, float],
            omega_body_rad_s: tuple[float, float, float],
            ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """One IMU sample; call exactly once per step (it advances the biases).

        Parameters
        ----------
        specific_force_body_m_s2 : tuple of 3 float
            True specific force (non-gravitational acceleration) in body axes [m/s^2].
        omega_body_rad_s : tuple of 3 float
            True body angular rate [rad/s].

        Returns
        -------
        accel_m_s2, gyro_rad_s : tuple of 3 float each
            ``truth + bias + white``, with the bias advanced by one step first.
        """
        (wg0, wg1, wg2, bg0, bg1, bg2,
         wa0, wa1, wa2, ba0, ba1, ba2) = self._rng_imu.take(12)
        phi, drive = self._gyro_phi, self._gyro_drive
        b0, b1, b2 = self._gyro_bias
        gb = (phi * b0 + drive * bg0, phi * b1 + drive * bg1, phi * b2 + drive * bg2)
        phi, drive = self._accel_phi, self._accel_drive
        b0, b1, b2 = self._accel_bias
        ab = (phi * b0 + drive * ba0, phi * b1 + drive * ba1, phi * b2 + drive * ba2)
        self._gyro_bias, self._accel_bias = gb, ab
        sg, sa = self._gyro_white, self._accel_white
        w0, w1, w2 = omega_body_rad_s
        f0, f1, f2 = specific_force_body_m_s2
        gyro = (w0 + gb[0] + sg * wg0, w1 + gb[1] + sg * wg1, w2 + gb[2] + sg * wg2)
        accel = (f0 + ab[0] + sa * wa0, f1 + ab[1] + sa * wa1, f2 + ab[2] + sa * wa2)
        return accel, gyro

    def baro(self, pressure_pa: float, temperature_k: float) -> tuple[float, float]:
        """Measured (static pressure [Pa], temperature [K])."""
        n_p, n_t = self._rng_baro.take(2)
        p = self.params.baro
        return (pressure_pa + p.bias_pa + p.noise_pa * n_p,
                temperature_k + p.temperature_noise_k * n_t)

    def pitot(self, dynamic_pressure_pa: float) -> float:
        """Measured differential pressure [Pa]; may be slightly negative near zero."""
        p = self.params.pitot
        return dynamic_pressure_pa + p.bias_pa + p.noise_pa * self._rng_pitot.one()

    def nav_fix(self, t_s: float, pos_ned_m: tuple[float, float, float],
                vel_ned_m_s: tuple[float, float, float]) -> NavFix | None:
        """A fix when one is due on the grid ``k / rate_hz`` (sim time), else None.

        Call every step with the true state. A fix is returned at the first call with
        ``t_s`` at or past the next grid point (to 1e-6 of a period, so float step
        times land on it); if the rate does not divide the step rate, fixes come at
        the first step after each grid point. ``time_s`` is the sample's `t_s`.
        """
        rate = self.params.nav.rate_hz
        periods = t_s * rate + _NAV_GRID_TOL
        if periods < self._nav_next_index:
            return None
        self._nav_next_index = math.floor(periods) + 1
        nav = self.params.nav
        e = self._rng_nav.take(6)
        sh, sv, su = nav.position_sigma_m, nav.altitude_sigma_m, nav.velocity_sigma_m_s
        return NavFix(
            time_s=t_s,
            pos_ned_m=(pos_ned_m[0] + sh * e[0], pos_ned_m[1] + sh * e[1],
                       pos_ned_m[2] + sv * e[2]),
            vel_ned_m_s=(vel_ned_m_s[0] + su * e[3], vel_ned_m_s[1] + su * e[4],
                         vel_ned_m_s[2] + su * e[5]),
        )
