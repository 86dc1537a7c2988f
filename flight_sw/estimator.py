"""State estimator: 17-state error-state INS/EKF, air data, wind, wind gradient, energy.

Consumes one :class:`~flight_sw.types.SensorSample` per HIL step (250 Hz; time from the
sample stamps only); produces an :class:`~flight_sw.types.Estimate`.

Filter (multiplicative / error-state EKF)
-----------------------------------------
Nominal state: body->NED quaternion ``q``, NED velocity ``v`` and position ``p``, gyro
bias ``bg``, accelerometer bias ``ba``, horizontal wind ``w = (wN, wE)`` (vertical wind
taken as 0). Error state (17): ``dtheta`` (small rotation in NED, ``R_true = (I +
[dtheta]x) R``), ``dv``, ``dp``, ``dbg``, ``dba``, ``dw``.

* Propagation, every step, pure float arithmetic: trapezoid of the previous and the
  current IMU sample, quaternion by the exact rotation of ``omega dt``, specific force
  rotated to NED at mid-step plus gravity ``(0, 0, ENV_G)``, position by the trapezoid of
  velocity, the wind along the estimated shear (``dw = beta dh`` along the gradient
  estimator's mean wind direction, once its sigma is below ``EST_GRAD_FF_SD``). Flat,
  non-rotating Mars (the plant is: no Coriolis, no transport rate).
* Covariance: propagated at ``EST_COV_RATE`` (50 Hz) with the increments accumulated
  since the last covariance step (``int R dt``, ``int R f dt``), first-order transition
  ``F = I + A T`` with ``A`` the usual INS error dynamics (``dv' = -[R f]x dtheta - R dba``,
  ``dtheta' = -R dbg``, ``dp' = dv``), biases and wind as random walks. The covariance is
  always brought up to the current time before a measurement is fused.
* Measurements: the nav fix (NED position and velocity, 6 at once, per-axis innovation
  gate ``EST_NAV_GATE`` sigma); at the covariance rate the true airspeed
  ``h = |v - w|`` and a zero-sideslip pseudo-measurement ``h = (R^T (v - w))_y = 0``
  (sigma ``EST_BETA_SD * Va``), as PX4 EKF2 estimates wind. Angle of attack is not
  assumed zero.

Observability (assumptions). No magnetometer, no GPS: heading and tilt come from the
nav-fix velocity through the accelerometer-driven velocity propagation, observable when
the specific force changes direction or magnitude in NED (deployment deceleration,
phugoid, turns), and from the airspeed/sideslip pair, which ties heading to wind: when
the airspeed changes at constant heading the ground velocity changes along the body
axis. In long, unaccelerated, straight flight heading and wind drift together within
their covariance; ``attitude_sigma_rad`` says so.

Initialisation (first valid nav fix): position and velocity from the fix; heading =
course, pitch = flight-path angle, roll = 0 (released stowed, the vehicle tumbles), or
roll and pitch from the accelerometer when its magnitude is within 10 % of ``ENV_G``
(a quasi-steady glide); large attitude covariance ``EST_ATT_SD0``, wind 0 with
``EST_WIND_SD0``. ``aligned`` is set when the tilt sigma is below ``EST_ALIGN_SD`` and
the heading sigma below ``EST_ALIGN_YAW``, and cleared when either exceeds twice that.

Navigation frame: horizontal origin at the first fix (``origin()``), flat-Mars tangent
plane ``n = (lat - lat0) R``, ``e = (lon - lon0) R cos(lat0)``, ``R = ENV_R_PLANET``;
``pos_ned_m[2] = -alt_m`` (down from the altitude datum, so ``h = -z`` as in the paper).

Air data: ``rho = p / (R_CO2 T)``, ``q = max(dp, 0)``, ``Va = sqrt(2 q / rho)`` from the
current sample. Altitude comes from the nav-fix-aided INS (a Mars barometer is ~9 m/Pa);
while dead reckoning (no nav fix) the barometric altitude, offset to the nav datum by the
health monitor, is fused on the vertical position (``EST_BARO_SD``).

Sensor health (:mod:`flight_sw.health`, :attr:`Estimator.health`): every sample passes the
monitor first (HIL_SENSOR ``fields_updated``: a cleared group is no new sample, the last
good value is held). Degraded modes, per failed device: gyro - attitude coasts (no measured
rotation, attitude process noise ``EST_COAST_GYR``), corrected only by the nav fix and
sideslip (not survivable for long); accelerometer - the steady-flight specific force at
the estimated attitude (``EST_COAST_ACC``); barometer - density from the Glenn model scaled
by the ratio tracked while healthy (``EST_RHO_TAU``), no baro altitude; pitot - not fused,
``airspeed_m_s`` / ``dynamic_pressure_pa`` from ``|v - wind|`` (``airspeed_synthetic``);
nav fix - dead reckoning on IMU, airspeed, wind estimate and baro, the position covariance
growing (plus ``EST_DR_ACC_PSD`` for the drift the filter cannot see), re-acquired when
fixes return (a consistent jump resets the position to the fix).

Wind gradient: :class:`flight_sw.est_gradient.WindGradientEstimator` fed at
``EST_GRAD_RATE`` with the EKF altitude and wind.

Energy: ``E = m g h + m Va^2 / 2`` (``AF_MASS`` if declared, else 5.5 kg); its rate is
the derivative state of a critically damped second-order filter (``EST_ERATE_TAU``) of E.

Bad input: non-finite or out-of-range IMU values are replaced by the last good sample,
bad air data are held, bad fixes ignored, stamps that do not advance return the previous
estimate; every case is counted in :attr:`Estimator.counters`. Never raises on data.

Cost (2-vCPU VM, ``test_cost_per_update``): ~24-28 us per update on average, estimator
alone; 33-48 us when interleaved with the plant in one process (cache). The health monitor
adds ~5.5 us of its own per step (``test_monitor_cost_per_step``); the estimator with it
measured 45 us against 32 us before it on the same recorded samples (2026-12-18, a loaded
machine, load average ~2.5). Every step: nominal
propagation and the Estimate; every 5th: covariance (two 17x17 products) and the 2-row
air-data update; every 50th: the 6-row nav update.

Tuning notes: ``EST_BETA_SD`` is 0.3 rad (as PX4 EKF2's sideslip noise) although real
sideslip is a few degrees: its error is correlated over a roll-in (adverse yaw), and at
50 Hz a tighter sigma lets the pseudo-measurement drag attitude and accelerometer bias.
Tilt accuracy in straight flight is bounded by ``accel bias / g`` (~1.2 deg for the
low-cost grade on Mars); turns separate tilt from bias.
"""

from __future__ import annotations

import math

import numpy as np

from flight_sw.est_gradient import WindGradientEstimator
from flight_sw.events import EventLog
from flight_sw.health import SensorHealth
from flight_sw.model import glenn_density_kg_m3
from flight_sw.params import Param, ParamStore
from flight_sw.types import (UPDATED_ACCEL, UPDATED_BARO, UPDATED_DIFF_PRESSURE, UPDATED_GYRO, Estimate,
                             SensorFault, SensorSample)
from protocols.attitude import euler_from_quat, quat_from_euler

__all__ = ["PARAMS", "Estimator", "R_CO2_J_KG_K", "N_STATES"]

R_CO2_J_KG_K = 191.8          # specific gas constant of the Mars atmosphere (mars-facts.md)
N_STATES = 17
_TH, _V, _P, _BG, _BA, _W = 0, 3, 6, 9, 12, 15
_DEFAULT_MASS_KG = 5.5
_GYRO_MAX_RAD_S = 35.0        # 2000 deg/s: beyond, the sample is garbage
_ACCEL_MAX_M_S2 = 160.0
_DT_MAX_S = 0.1               # longer stamp gaps are propagated as this (and counted)
#: roll, pitch, yaw [rad], position [m], velocity [m/s], wind [m/s] 1-sigma
_Sigmas = tuple[float, float, float, float, float, float]
_F_GYRO, _F_ACCEL, _F_BARO, _F_AIRSPEED = (int(SensorFault.GYRO), int(SensorFault.ACCEL), int(SensorFault.BARO),
                                           int(SensorFault.AIRSPEED))
_DEAD_RECKONING = 1 << 8    # beside the fault bits in the process-noise cache key
_NAV_FORCE_ACCEPT = 5         # consecutive gated fixes after which the next is accepted
# (rows, cols) of the air-data Jacobian's non-zero entries, in _fuse_air's order
_H_AIR_NONZERO = (np.array((0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1)),
                  np.array((3, 4, 5, 15, 16, 0, 1, 2, 3, 4, 5, 15, 16)))
# (rows, cols) of F's non-identity 3x3 blocks, row-major, in _propagate_covariance's order
_F_BLOCKS = tuple(np.array(ix) for ix in zip(*(
    (r0 + i, c0 + j) for r0, c0 in ((0, 9), (3, 0), (3, 12), (6, 3), (6, 0), (6, 12))
    for i in range(3) for j in range(3))))

PARAMS = (
    Param("EST_GYR_NSD", 3.4e-4, "rad/s/rtHz", 1e-6, 0.1,
          "gyro white-noise density (low_cost_mems grade: 3.4e-4)"),
    Param("EST_GYR_BWALK", 3.9e-5, "rad/s^2/rtHz", 0.0, 0.01,
          "gyro bias random-walk density (random walk, no decay)"),
    Param("EST_GYR_B0", 1e-3, "rad/s", 0.0, 0.5, "initial gyro bias 1-sigma"),
    Param("EST_ACC_NSD", 4.0e-3, "m/s^2/rtHz", 1e-5, 1.0,
          "accelerometer white-noise density (low_cost_mems: 4.0e-3)"),
    Param("EST_ACC_BWALK", 6.0e-3, "m/s^3/rtHz", 0.0, 1.0,
          "accelerometer bias random-walk density"),
    Param("EST_ACC_B0", 0.1, "m/s^2", 0.0, 2.0, "initial accelerometer bias 1-sigma"),
    Param("EST_NAV_POS_SD", 5.0, "m", 0.01, 1000.0, "nav-fix position 1-sigma per axis"),
    Param("EST_NAV_VEL_SD", 0.3, "m/s", 0.01, 50.0, "nav-fix velocity 1-sigma per axis"),
    Param("EST_NAV_TMO", 1.0, "s", 0.1, 60.0, "nav_valid while the last fix is younger"),
    Param("EST_NAV_GATE", 8.0, "sigma", 1.0, 100.0, "nav-fix innovation gate per axis"),
    Param("EST_TAS_SD", 0.5, "m/s", 0.01, 20.0, "airspeed measurement 1-sigma (with model error)"),
    Param("EST_BETA_SD", 0.3, "rad", 0.001, 1.0, "zero-sideslip pseudo-measurement 1-sigma"),
    Param("EST_TAS_MIN", 10.0, "m/s", 0.0, 100.0, "airspeed below which air data are not fused"),
    Param("EST_WIND_PSD", 0.05, "m^2/s^3", 0.0, 100.0, "horizontal wind random-walk density"),
    Param("EST_WIND_SD0", 15.0, "m/s", 0.1, 100.0, "initial wind 1-sigma per axis"),
    Param("EST_ATT_SD0", 0.35, "rad", 0.01, 3.0, "initial attitude 1-sigma per axis"),
    Param("EST_ALIGN_SD", math.radians(2.0), "rad", 1e-4, 1.0, "aligned below this tilt sigma"),
    Param("EST_ALIGN_YAW", math.radians(5.0), "rad", 1e-4, 3.0, "aligned below this heading sigma"),
    Param("EST_COV_RATE", 50.0, "Hz", 5.0, 1000.0, "covariance propagation and air-data fusion rate"),
    Param("EST_GRAD_RATE", 1.0, "Hz", 0.05, 50.0, "wind-gradient regression sample rate"),
    Param("EST_GRAD_TAU", 120.0, "s", 5.0, 3600.0, "wind-gradient memory (forgetting time constant)"),
    Param("EST_GRAD_CORR", 5.0, "s", 0.0, 600.0, "correlation time of wind-estimate errors"),
    Param("EST_GRAD_SD0", 0.05, "1/s", 1e-4, 1.0, "initial and largest wind-gradient 1-sigma"),
    Param("EST_GRAD_FF_SD", 0.004, "1/s", 0.0, 1.0,
          "the wind follows the estimated gradient with altitude once its 1-sigma is below this (0: never)"),
    Param("EST_ERATE_TAU", 1.0, "s", 0.05, 30.0, "energy-rate filter time constant"),
    Param("EST_BARO_SD", 10.0, "m", 0.1, 1000.0,
          "barometric altitude 1-sigma, fused only while dead reckoning (no nav fix)"),
    Param("EST_COAST_GYR", 0.05, "rad/s/rtHz", 1e-4, 10.0,
          "attitude process noise density while the gyro is failed (attitude coasting)"),
    Param("EST_COAST_ACC", 0.5, "m/s^2/rtHz", 1e-3, 100.0,
          "velocity process noise density while the accelerometer is failed (steady-flight model)"),
    Param("EST_DR_ACC_PSD", 0.1, "m^2/s^3", 0.0, 100.0,
          "extra velocity process noise while dead reckoning (no nav fix): wind and heading drift the "
          "filter cannot see, so that the position sigma stays honest"),
    Param("EST_RHO_TAU", 60.0, "s", 1.0, 3600.0,
          "tracking time of measured / model density, used for the density while the baro is failed"),
    Param("ENV_G", 3.72, "m/s^2", 0.1, 30.0, "planet gravity (flight software's belief)"),
    Param("ENV_R_PLANET", 3_389_500.0, "m", 1.0e5, 1.0e8, "planet radius for the nav frame"),
)


# -- small rotation helpers (pure floats) -------------------------------------------------
def _quat_mul(a, b):
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


def _quat_from_rotvec(x, y, z):
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-9:
        return (1.0, 0.5 * x, 0.5 * y, 0.5 * z)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), x * s, y * s, z * s)


def _quat_normalise(q):
    n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] * n, q[1] * n, q[2] * n, q[3] * n)


def _rot(q):
    """Body->NED rotation matrix of q as a row-major 9-tuple."""
    q0, q1, q2, q3 = q
    return (1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2),
            2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1),
            2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2))


class Estimator:
    """The flight software's state estimator (one instance per vehicle).

    Parameters
    ----------
    params : ParamStore
        Must hold :data:`PARAMS`; ``AF_MASS`` is used when present, the health monitor's
        ``HM_*`` (:data:`flight_sw.health.PARAMS`) when declared. Changes are picked up at
        once (``on_change``).
    events : EventLog, optional
        Where the sensor-health monitor reports faults and recoveries.
    """

    def __init__(self, params: ParamStore, events: EventLog | None = None) -> None:
        self.params = params
        self.counters = {"bad_imu": 0, "bad_air": 0, "bad_nav": 0, "nav_rejected": 0,
                         "stale_stamp": 0, "time_gap": 0, "nav_fused": 0, "air_fused": 0,
                         "baro_fused": 0}
        #: the sensor-health monitor (read its ``faults``/``history``; the estimate carries the faults)
        self.health = SensorHealth(params, events)
        self._grad = WindGradientEstimator(1.0, 120.0, 5.0, 0.05)
        self._load_params()
        params.on_change(lambda _name, _value: self._load_params())
        self.reset()

    # -- parameters -----------------------------------------------------------------------
    def _load_params(self) -> None:
        p = self.params
        self._q_diag_T: float | None = None  # the process-noise diagonal is for this T
        self._g = p["ENV_G"]
        self._radius = p["ENV_R_PLANET"]
        self._mass = p["AF_MASS"] if "AF_MASS" in p else _DEFAULT_MASS_KG
        self._cov_period = 1.0 / p["EST_COV_RATE"]
        self._grad_period = 1.0 / p["EST_GRAD_RATE"]
        self._grad.configure(self._grad_period, p["EST_GRAD_TAU"], p["EST_GRAD_CORR"],
                             p["EST_GRAD_SD0"])
        self._q_gyro = p["EST_GYR_NSD"] ** 2
        self._q_acc = p["EST_ACC_NSD"] ** 2
        self._q_bg = p["EST_GYR_BWALK"] ** 2
        self._q_ba = p["EST_ACC_BWALK"] ** 2
        self._q_wind = p["EST_WIND_PSD"]
        self._grad_ff_sigma = p["EST_GRAD_FF_SD"]
        self._r_pos = p["EST_NAV_POS_SD"] ** 2
        self._r_vel = p["EST_NAV_VEL_SD"] ** 2
        self._r_tas = p["EST_TAS_SD"] ** 2
        self._beta_var = p["EST_BETA_SD"] ** 2
        self._tas_min = p["EST_TAS_MIN"]
        self._nav_gate = p["EST_NAV_GATE"]
        self._nav_tmo_us = p["EST_NAV_TMO"] * 1e6
        self._align_tilt = p["EST_ALIGN_SD"]
        self._align_yaw = p["EST_ALIGN_YAW"]
        self._erate_w = 1.0 / p["EST_ERATE_TAU"]
        self._r_baro = p["EST_BARO_SD"] ** 2
        self._q_gyro_coast = p["EST_COAST_GYR"] ** 2
        self._q_acc_coast = p["EST_COAST_ACC"] ** 2
        self._rho_tau = p["EST_RHO_TAU"]
        self._q_dr = p["EST_DR_ACC_PSD"]

    def reset(self) -> None:
        """Forget everything (a new flight)."""
        self._initialised = False
        self._origin: tuple[float, float, float] | None = None
        self._cos_lat0 = 1.0
        self._last_t_us: int | None = None
        self._last_nav_us: int | None = None
        self._last_est: Estimate | None = None
        self._q = (1.0, 0.0, 0.0, 0.0)
        self._R = _rot(self._q)
        self._v = [0.0, 0.0, 0.0]
        self._p = [0.0, 0.0, 0.0]
        self._bg = [0.0, 0.0, 0.0]
        self._ba = [0.0, 0.0, 0.0]
        self._w = [0.0, 0.0]
        self._P = np.zeros((N_STATES, N_STATES))
        self._F = np.eye(N_STATES)
        self._H_air = np.zeros((2, N_STATES))
        self._gyro = (0.0, 0.0, 0.0)
        self._acc = (0.0, 0.0, 0.0)
        self._imu_good = False
        self._rho = 0.0
        self._dp = 0.0
        self._p_static = 0.0
        self._pressure_alt = 0.0
        self._air_good = False
        self._acc_nq = 0
        self._rho_ratio: float | None = None  # measured / Glenn-model density
        self._tas_bad = False
        self._nav_rejects = 0
        self._nav_reject_y: tuple[float, float, float] | None = None
        # attitude [rad] and velocity [m/s] corrections injected by the measurements this step
        self._corr = [0.0] * 6
        self._faults = 0        # SensorFault bits as judged at the end of the last step
        self._q_faults = 0      # the IMU faults the process-noise diagonal is for
        self.health.reset()
        self._aligned = False
        self._sig: _Sigmas | None = None  # cached until P changes
        self._reset_accumulators()
        self._grad.reset()
        self._grad_t = 0.0
        self._e_f: float | None = None
        self._e_rate = 0.0

    def _reset_accumulators(self) -> None:
        self._acc_T = 0.0
        self._acc_R = [0.0] * 9
        self._acc_dv = [0.0, 0.0, 0.0]
        self._acc_q = 0.0
        self._acc_rho = 0.0
        self._acc_n = 0
        self._acc_nq = 0

    def origin(self) -> tuple[float, float, float] | None:
        """Navigation origin (lat [rad], lon [rad], alt [m]) of the first fix, or None."""
        return self._origin

    @property
    def gyro_bias_rad_s(self) -> tuple[float, float, float]:
        b = self._bg
        return (b[0], b[1], b[2])

    @property
    def accel_bias_m_s2(self) -> tuple[float, float, float]:
        b = self._ba
        return (b[0], b[1], b[2])

    @property
    def covariance(self) -> np.ndarray:
        """Copy of the 17x17 error-state covariance (order: dtheta, dv, dp, dbg, dba, dw)."""
        return self._P.copy()

    # -- the one entry point --------------------------------------------------------------
    def update(self, sample: SensorSample) -> Estimate:
        """Fuse one HIL step's sensors; returns the estimate at the sample's stamp."""
        t_us = int(sample.imu.time_us)
        if self._last_t_us is not None and t_us <= self._last_t_us:
            self.counters["stale_stamp"] += 1
            if self._last_est is not None:
                return self._last_est
        dt = 0.0 if self._last_t_us is None else (t_us - self._last_t_us) * 1e-6
        if dt > _DT_MAX_S:
            self.counters["time_gap"] += 1
            dt = _DT_MAX_S
        self._last_t_us = t_us

        imu = sample.imu
        health = self.health
        faults = self._faults  # as judged at the end of the previous step
        updated = sample.fields_updated
        gyro_ok, acc_ok = health.imu(t_us, dt, updated, imu.gyro_body_rad_s, imu.accel_body_m_s2)
        gyro_in = acc_in = None
        if gyro_ok:
            g = imu.gyro_body_rad_s
            gyro_in = (float(g[0]), float(g[1]), float(g[2]))
        if acc_ok:
            a = imu.accel_body_m_s2
            acc_in = (float(a[0]), float(a[1]), float(a[2]))
        if (not gyro_ok and updated & UPDATED_GYRO) or (not acc_ok and updated & UPDATED_ACCEL):
            self.counters["bad_imu"] += 1
        if gyro_in is not None and acc_in is not None and not self._imu_good:
            self._gyro, self._acc, self._imu_good = gyro_in, acc_in, True
        # a missing or rejected sample: the last good one (no new sample, contract C2)
        gyro = gyro_in if gyro_in is not None else self._gyro
        acc = acc_in if acc_in is not None else self._acc
        if faults & _F_GYRO:
            gyro = self.gyro_bias_rad_s           # coast: no measured rotation
        if faults & _F_ACCEL:
            acc = self._steady_specific_force()
        self._read_air(sample, t_us, dt, faults)

        if self._initialised and dt > 0.0:
            self._propagate(dt, gyro, acc)
        self._gyro, self._acc = gyro, acc

        nav = sample.nav
        fix = None
        if nav is not None:
            fix = self._read_nav(nav)
            if not health.nav_fix(t_us, fix):
                fix = None
        if self._initialised:
            if fix is not None or self._acc_T >= self._cov_period - 1e-9:
                air = self._acc_n > 0 and self._acc_T >= self._cov_period - 1e-9
                self._propagate_covariance()
                if fix is not None:
                    health.nav_gated(self._fuse_nav(fix, t_us))
                if air:
                    if not faults & _F_BARO:
                        self._track_density()
                    self._fuse_air(faults)
                    baro_alt = health.baro_altitude_m
                    if baro_alt is not None and not faults & _F_BARO and not self._nav_valid(t_us):
                        self._fuse_baro(baro_alt)
                self._reset_accumulators()
            self._grad_t += dt
            if self._grad_t >= self._grad_period - 1e-9:
                self._grad_t -= self._grad_period
                if self._aligned:
                    self._feed_gradient()
        elif fix is not None and self._imu_good:
            self._initialise(fix, t_us)

        corr = self._corr
        self._faults = health.end_step(
            t_us, dt, self._bg, self._ba, corr if self._aligned else None,
            -self._p[2] if self._initialised else None, self._nav_valid(t_us), self._tas_bad)
        corr[0] = corr[1] = corr[2] = corr[3] = corr[4] = corr[5] = 0.0
        est = self._estimate(t_us, dt)
        self._last_est = est
        return est

    def _track_density(self) -> None:
        """Measured / Glenn-model density at the estimated altitude, low-passed over
        ``EST_RHO_TAU`` (at the covariance rate): the density while the baro is failed."""
        ratio = (self._acc_rho / self._acc_n) / glenn_density_kg_m3(-self._p[2])
        r0 = self._rho_ratio
        k = min(self._acc_T / self._rho_tau, 1.0)
        self._rho_ratio = ratio if r0 is None else r0 + k * (ratio - r0)

    def _nav_valid(self, t_us: int) -> bool:
        return self._last_nav_us is not None and t_us - self._last_nav_us <= self._nav_tmo_us

    def _steady_specific_force(self) -> tuple[float, float, float]:
        """Specific force of steady flight at the estimated attitude (accelerometer failed).

        The air force balances gravity along the body x axis (``g sin(theta)``) and holds
        the flight path in a coordinated turn (``-g cos(theta) / cos(phi)``, no side force).
        """
        R = self._R
        g = self._g
        sin_theta = -R[6]
        cos_theta_cos_phi = R[8]
        cos_phi = cos_theta_cos_phi / max(math.sqrt(max(1.0 - sin_theta * sin_theta, 0.0)), 1e-3)
        cos_phi = max(cos_phi, 0.3)   # at most ~3.3 g
        return (g * sin_theta + self._ba[0], self._ba[1],
                -g * math.sqrt(max(1.0 - sin_theta * sin_theta, 0.0)) / cos_phi + self._ba[2])

    # -- input checks ---------------------------------------------------------------------
    def _read_air(self, sample: SensorSample, t_us: int, dt: float, faults: int) -> None:
        """Density, pressure altitude and dynamic pressure from the samples the monitor passes.

        A failed barometer is replaced by the Glenn model density at the estimated altitude
        scaled by the measured/model ratio tracked while it was healthy (``EST_RHO_TAU``);
        a missing or rejected pitot sample leaves the dynamic pressure held and unfused.
        """
        air = sample.air
        baro_ok, pitot_ok = self.health.air(t_us, dt, sample.fields_updated, air.abs_pressure_pa,
                                            air.diff_pressure_pa, air.temperature_k, air.pressure_alt_m)
        updated = sample.fields_updated
        bad = ((not baro_ok and updated & UPDATED_BARO == UPDATED_BARO)
               + (not pitot_ok and updated & UPDATED_DIFF_PRESSURE == UPDATED_DIFF_PRESSURE))
        if bad:
            self.counters["bad_air"] += bad
        baro_failed = bool(faults & _F_BARO)
        if baro_ok and not baro_failed:
            p, t_k = float(air.abs_pressure_pa), float(air.temperature_k)
            self._p_static = p
            self._rho = p / (R_CO2_J_KG_K * t_k)
            self._pressure_alt = float(air.pressure_alt_m)
            self._air_good = True
        elif baro_failed and self._initialised:
            self._rho = glenn_density_kg_m3(-self._p[2]) * (self._rho_ratio or 1.0)
        if pitot_ok and not faults & _F_AIRSPEED:
            dp = float(air.diff_pressure_pa)
            self._dp = dp if dp > 0.0 else 0.0
            self._air_good = True
            self._acc_q += self._dp
            self._acc_nq += 1
        elif pitot_ok:
            # a failed pitot's samples are still compared (its innovation decides recovery)
            dp = float(air.diff_pressure_pa)
            self._acc_q += dp if dp > 0.0 else 0.0
            self._acc_nq += 1
        if self._air_good:
            self._acc_rho += self._rho
            self._acc_n += 1

    def _read_nav(self, nav):
        try:
            lat, lon, alt = float(nav.lat_rad), float(nav.lon_rad), float(nav.alt_m)
            vn, ve, vd = (float(x) for x in nav.vel_ned_m_s)
        except (TypeError, ValueError):
            self.counters["bad_nav"] += 1
            return None
        if not all(math.isfinite(x) for x in (lat, lon, alt, vn, ve, vd)) or \
                abs(lat) > 1.6 or abs(lon) > 7.0 or abs(alt) > 1e6 or \
                max(abs(vn), abs(ve), abs(vd)) > 2000.0:
            self.counters["bad_nav"] += 1
            return None
        if self._origin is None:
            self._origin = (lat, lon, alt)
            self._cos_lat0 = math.cos(lat)
        lat0, lon0, _ = self._origin
        n = (lat - lat0) * self._radius
        e = (lon - lon0) * self._radius * self._cos_lat0
        return (n, e, -alt, vn, ve, vd)

    # -- initialisation -------------------------------------------------------------------
    def _initialise(self, fix, t_us: int) -> None:
        n, e, d, vn, ve, vd = fix
        vh = math.hypot(vn, ve)
        yaw = math.atan2(ve, vn) if vh > 1.0 else 0.0
        fx, fy, fz = self._acc
        fmag = math.sqrt(fx * fx + fy * fy + fz * fz)
        if abs(fmag - self._g) < 0.1 * self._g:
            roll = math.atan2(-fy, -fz)
            pitch = math.atan2(fx, math.hypot(fy, fz))
        else:
            roll = 0.0
            pitch = math.atan2(-vd, vh) if vh + abs(vd) > 1.0 else 0.0
        self._q = quat_from_euler(roll, pitch, yaw)
        self._R = _rot(self._q)
        self._p = [n, e, d]
        self._v = [vn, ve, vd]
        self._bg = [0.0, 0.0, 0.0]
        self._ba = [0.0, 0.0, 0.0]
        self._w = [0.0, 0.0]
        p = self.params
        diag = ([p["EST_ATT_SD0"] ** 2] * 3 + [self._r_vel] * 3 + [self._r_pos] * 3
                + [p["EST_GYR_B0"] ** 2] * 3 + [p["EST_ACC_B0"] ** 2] * 3
                + [p["EST_WIND_SD0"] ** 2] * 2)
        self._P = np.diag(np.array(diag, dtype=float))
        self._sig = None
        self._reset_accumulators()
        self._last_nav_us = t_us
        self._initialised = True

    # -- propagation ----------------------------------------------------------------------
    def _propagate(self, dt: float, gyro, acc) -> None:
        bg, ba = self._bg, self._ba
        g0, g1, g2 = self._gyro
        a0, a1, a2 = self._acc
        wx = (0.5 * (g0 + gyro[0]) - bg[0]) * dt
        wy = (0.5 * (g1 + gyro[1]) - bg[1]) * dt
        wz = (0.5 * (g2 + gyro[2]) - bg[2]) * dt
        fx = 0.5 * (a0 + acc[0]) - ba[0]
        fy = 0.5 * (a1 + acc[1]) - ba[1]
        fz = 0.5 * (a2 + acc[2]) - ba[2]
        # specific force at mid-step: f + 0.5 (omega dt) x f in the start-of-step body frame
        mx = fx + 0.5 * (wy * fz - wz * fy)
        my = fy + 0.5 * (wz * fx - wx * fz)
        mz = fz + 0.5 * (wx * fy - wy * fx)
        R = self._R
        fn = R[0] * mx + R[1] * my + R[2] * mz
        fe = R[3] * mx + R[4] * my + R[5] * mz
        fd = R[6] * mx + R[7] * my + R[8] * mz
        # q <- normalise(q * exp(omega dt)): _quat_from_rotvec, _quat_mul, _quat_normalise
        # and _rot written out (the same arithmetic; this runs at 250 Hz)
        angle = math.sqrt(wx * wx + wy * wy + wz * wz)
        if angle < 1e-9:
            b0, b1, b2, b3 = 1.0, 0.5 * wx, 0.5 * wy, 0.5 * wz
        else:
            sa = math.sin(0.5 * angle) / angle
            b0, b1, b2, b3 = math.cos(0.5 * angle), wx * sa, wy * sa, wz * sa
        c0, c1, c2, c3 = self._q
        q0 = c0 * b0 - c1 * b1 - c2 * b2 - c3 * b3
        q1 = c0 * b1 + c1 * b0 + c2 * b3 - c3 * b2
        q2 = c0 * b2 - c1 * b3 + c2 * b0 + c3 * b1
        q3 = c0 * b3 + c1 * b2 - c2 * b1 + c3 * b0
        n = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        q0, q1, q2, q3 = q0 * n, q1 * n, q2 * n, q3 * n
        self._q = (q0, q1, q2, q3)
        R_new = (1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2),
                 2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1),
                 2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2))
        self._R = R_new
        v = self._v
        vn0, ve0, vd0 = v
        v[0] = vn0 + fn * dt
        v[1] = ve0 + fe * dt
        v[2] = vd0 + (fd + self._g) * dt
        p = self._p
        p[0] += 0.5 * (vn0 + v[0]) * dt
        p[1] += 0.5 * (ve0 + v[1]) * dt
        p[2] += 0.5 * (vd0 + v[2]) * dt
        # the wind follows the estimated shear as the altitude changes (dW = beta dh along the
        # mean wind) once the gradient is well known (EST_GRAD_FF_SD): in a soaring
        # dive of 15 m/s of sink the wind changes ~0.35 m/s every second, far faster than its
        # random walk lets the filter follow, and a lagging wind reads as a weaker gradient
        grad = self._grad
        if grad.sigma_per_s < self._grad_ff_sigma:
            un, ue = grad.direction
            dw = grad.beta_per_s * -0.5 * (vd0 + v[2]) * dt
            w = self._w
            w[0] += dw * un
            w[1] += dw * ue
        self._acc_R = [x + r * dt for x, r in zip(self._acc_R, R_new)]
        dv = self._acc_dv
        dv[0] += fn * dt
        dv[1] += fe * dt
        dv[2] += fd * dt
        self._acc_T += dt

    def _propagate_covariance(self) -> None:
        T = self._acc_T
        if T <= 0.0:
            return
        F = self._F
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = self._acc_R
        dvn, dve, dvd = self._acc_dv
        c = -0.5 * T
        # the blocks of F = I + A T, written into their slots (_F_BLOCKS) in one assignment:
        # [0:3, 9:12] = -R, [3:6, 0:3] = -[dv]x, [3:6, 12:15] = -R, [6:9, 3:6] = I T,
        # [6:9, 0:3] = -T/2 [dv]x, [6:9, 12:15] = -T/2 R  (R = int R dt, dv = int R f dt)
        F[_F_BLOCKS] = (
            -r0, -r1, -r2, -r3, -r4, -r5, -r6, -r7, -r8,
            -0.0, dvd, -dve, -dvd, -0.0, dvn, dve, -dvn, -0.0,
            -r0, -r1, -r2, -r3, -r4, -r5, -r6, -r7, -r8,
            T, 0.0, 0.0, 0.0, T, 0.0, 0.0, 0.0, T,
            c * 0.0, c * -dvd, c * dve, c * dvd, c * 0.0, c * -dvn, c * -dve, c * dvn, c * 0.0,
            c * r0, c * r1, c * r2, c * r3, c * r4, c * r5, c * r6, c * r7, c * r8)
        P = F @ self._P @ F.T
        faults = self._faults & (_F_GYRO | _F_ACCEL)
        if self._last_t_us is not None and not self._nav_valid(self._last_t_us):
            faults |= _DEAD_RECKONING
        if T != self._q_diag_T or faults != self._q_faults:
            self._q_faults = faults
            qg = (self._q_gyro_coast if faults & _F_GYRO else self._q_gyro) * T
            qa = (self._q_acc_coast if faults & _F_ACCEL else self._q_acc) * T
            if faults & _DEAD_RECKONING:
                qa += self._q_dr * T
            qp, qbg, qba, qw = qa * T * T / 3.0, self._q_bg * T, self._q_ba * T, self._q_wind * T
            self._q_diag_T = T
            self._q_diag = np.array((qg, qg, qg, qa, qa, qa, qp, qp, qp, qbg, qbg, qbg, qba, qba, qba, qw, qw))
        P.flat[::N_STATES + 1] += self._q_diag   # process noise on the diagonal
        self._P = 0.5 * (P + P.T)
        self._sig = None

    # -- measurement updates --------------------------------------------------------------
    def _inject(self, dx) -> None:
        c = self._corr
        c[0] += dx[0]
        c[1] += dx[1]
        c[2] += dx[2]
        c[3] += dx[3]
        c[4] += dx[4]
        c[5] += dx[5]
        dq = _quat_from_rotvec(dx[0], dx[1], dx[2])
        self._q = _quat_normalise(_quat_mul(dq, self._q))
        self._R = _rot(self._q)
        v, p, bg, ba, w = self._v, self._p, self._bg, self._ba, self._w
        for i in range(3):
            v[i] += dx[3 + i]
            p[i] += dx[6 + i]
            bg[i] += dx[9 + i]
            ba[i] += dx[12 + i]
        w[0] += dx[15]
        w[1] += dx[16]

    def _fuse_nav(self, fix, t_us: int, force: bool = False) -> bool:
        """Fuse one fix; returns True when it fell outside the gate.

        After ``_NAV_FORCE_ACCEPT`` gated fixes in a row whose position innovations agree
        with each other (a jump of the fix or of the dead-reckoned position, not scattered
        garbage) the next one resets the position to the fix: the estimate re-acquires it.
        """
        n, e, d, vn, ve, vd = fix
        p, v = self._p, self._v
        y = np.array((n - p[0], e - p[1], d - p[2], vn - v[0], ve - v[1], vd - v[2]))
        P = self._P
        PHt = P[:, 3:9]             # columns dv (3:6) then dp (6:9); reorder to p, v
        PHt = np.concatenate((PHt[:, 3:6], PHt[:, 0:3]), axis=1)
        S = np.concatenate((PHt[6:9], PHt[3:6]), axis=0)
        S[0, 0] += self._r_pos
        S[1, 1] += self._r_pos
        S[2, 2] += self._r_pos
        S[3, 3] += self._r_vel
        S[4, 4] += self._r_vel
        S[5, 5] += self._r_vel
        gate = self._nav_gate
        sd = np.sqrt(np.diag(S))
        gated = bool(np.any(np.abs(y) > gate * sd))
        if gated and not force:
            self.counters["nav_rejected"] += 1
            y_pos = (float(y[0]), float(y[1]), float(y[2]))
            last = self._nav_reject_y
            # consistent with the previous gated fix: within 4 sigma of two fix errors per axis
            tol = 4.0 * math.sqrt(2.0 * self._r_pos)
            if last is not None and all(abs(a - b) < tol for a, b in zip(y_pos, last)):
                self._nav_rejects += 1
            else:
                self._nav_rejects = 1
            self._nav_reject_y = y_pos
            if self._nav_rejects < _NAV_FORCE_ACCEPT:
                return True
            # re-acquire: the position is reset to the fix (its covariance to the fix's,
            # uncorrelated), then the fix is fused as usual. A jump of the position alone
            # (velocity within its gate) is no evidence about the IMU; a velocity that
            # disagreed too says the prediction diverged, and its corrections stay evidence
            if not bool(np.any(np.abs(y[3:6]) > gate * sd[3:6])):
                self.health.settle(t_us)
            self._p = [n, e, d]
            P = P.copy()
            P[6:9, :] = 0.0
            P[:, 6:9] = 0.0
            P[6, 6] = P[7, 7] = P[8, 8] = self._r_pos
            self._P = P
            self._sig = None
            self._nav_rejects = 0
            self._nav_reject_y = None
            self._last_nav_us = t_us
            self._fuse_nav(fix, t_us, force=True)
            return True
        elif not self._nav_valid(t_us):
            self.health.settle(t_us)   # the first fix after dead reckoning
        self._nav_rejects = 0
        self._nav_reject_y = None
        K = np.linalg.solve(S, PHt.T).T
        dx = K @ y
        P = P - K @ PHt.T
        self._P = 0.5 * (P + P.T)
        self._sig = None
        self._inject(dx.tolist())
        self._last_nav_us = t_us
        self.counters["nav_fused"] += 1
        return gated

    def _fuse_baro(self, alt_m: float) -> None:
        """Barometric altitude (nav datum, :attr:`SensorHealth.baro_altitude_m`) on ``dp_z``.

        Used only while dead reckoning; 5-sigma gate."""
        P = self._P
        y = -alt_m - self._p[2]
        s = float(P[8, 8]) + self._r_baro
        if y * y > 25.0 * s:
            return
        k = P[:, 8] / s
        P = P - np.outer(k, P[8, :])
        self._P = 0.5 * (P + P.T)
        self._sig = None
        self._inject((k * y).tolist())
        self.counters["baro_fused"] += 1

    def _fuse_air(self, faults: int) -> None:
        """Airspeed ``|v - w|`` and zero sideslip ``(R^T (v - w))_y`` as one 2-row update.

        Each row has its own 6-sigma gate; a gated row is dropped from the update. The
        pitot airspeed is compared with ``|v - w|`` for the health monitor whenever samples
        came (``HM_TAS_GATE`` or 3 sigma); a failed pitot's row is not fused, and the
        sideslip row then scales with ``|v - w|``.
        """
        rho = self._acc_rho / self._acc_n
        if rho <= 0.0:
            return
        v, w, R = self._v, self._w, self._R
        an, ae, ad = v[0] - w[0], v[1] - w[1], v[2]
        va = math.sqrt(an * an + ae * ae + ad * ad)
        P = self._P
        nq = self._acc_nq
        va_meas = math.sqrt(2.0 * (self._acc_q / nq) / rho) if nq else None
        pitot = va_meas is not None and not faults & _F_AIRSPEED
        H = self._H_air
        r0, r1, r2 = R[1], R[4], R[7]          # body y axis in NED
        if va >= 1.0:
            # row 0: d|v - w| / d(dv, dw); row 1: d(R^T (v - w))_y / d(dtheta, dv, dw)
            H[_H_AIR_NONZERO] = (an / va, ae / va, ad / va, -an / va, -ae / va,
                                 r1 * ad - r2 * ae, r2 * an - r0 * ad, r0 * ae - r1 * an, r0, r1, r2, -r0, -r1)
            PHt = P @ H.T
            S00, S01, _, S11 = (H @ PHt).ravel().tolist()
            s00 = S00 + self._r_tas
        if va_meas is not None:
            if va >= 1.0 and va > self._tas_min and self._aligned:
                y0 = va_meas - va
                gate = self.health.tas_gate_m_s
                self._tas_bad = y0 * y0 > max(gate * gate, 9.0 * s00)
            else:
                self._tas_bad = False
        va_ref = va_meas if pitot else va
        if va_ref is None or va_ref < self._tas_min or va < 1.0:
            return
        y0 = va_meas - va if pitot else 0.0   # type: ignore[operator]
        y1 = -(r0 * an + r1 * ae + r2 * ad)
        s11 = S11 + self._beta_var * va_ref * va_ref
        use0 = pitot and y0 * y0 < 36.0 * s00
        use1 = y1 * y1 < 36.0 * s11
        if use0 and use1:
            s01 = S01
            det = s00 * s11 - s01 * s01
            Sinv = np.array(((s11, -s01), (-s01, s00))) / det
            K = PHt @ Sinv
            dx = K @ np.array((y0, y1))
            P = P - K @ PHt.T
        elif use0 or use1:
            i, s_i, y_i = (0, s00, y0) if use0 else (1, s11, y1)
            k = PHt[:, i] / s_i
            dx = k * y_i
            P = P - np.outer(k, PHt[:, i])
        else:
            return
        self._P = 0.5 * (P + P.T)
        self._sig = None
        self._inject(dx.tolist())
        self.counters["air_fused"] += 1

    def _feed_gradient(self) -> None:
        """One regression sample: altitude, wind, and the wind variance along the wind.

        The wind sample is the filter's wind corrected along the air-velocity direction by
        the current airspeed: ``w + (|v - w| - Va_pitot) (v - w) / |v - w|``. The filter's
        wind lags a fast climb or dive through the shear (its random walk cannot follow a
        ramp without error); the lag is mostly along the flight direction, where the pitot
        measures it at once. Without the correction the regression reads the lagged slope
        (8 % low in soaring cycles of a 0.023 1/s shear)."""
        wn, we = self._w
        rho = self._rho
        if rho > 0.0 and self._dp > 0.0 and not self._faults & _F_AIRSPEED:
            va_meas = math.sqrt(2.0 * self._dp / rho)
            v = self._v
            an, ae, ad = v[0] - wn, v[1] - we, v[2]
            va = math.sqrt(an * an + ae * ae + ad * ad)
            if va > self._tas_min and va_meas > self._tas_min:
                k = (va - va_meas) / va
                wn, we = wn + k * an, we + k * ae
        norm = math.hypot(wn, we)
        P = self._P
        if norm > 0.5:
            un, ue = wn / norm, we / norm
            var = un * un * P[15, 15] + 2.0 * un * ue * P[15, 16] + ue * ue * P[16, 16]
        else:
            var = max(P[15, 15], P[16, 16])
        self._grad.update(-self._p[2], wn, we, math.sqrt(max(float(var), 0.0)))

    # -- output ---------------------------------------------------------------------------
    def _estimate(self, t_us: int, dt: float) -> Estimate:
        g = self._g
        bg, ba = self._bg, self._ba
        gyro, acc = self._gyro, self._acc
        rho = self._rho
        dp = self._dp
        faults = self.health.faults
        synthetic = bool(self._faults & _F_AIRSPEED) and self._initialised
        if synthetic:
            # the pitot failed: airspeed from the ground velocity and the wind estimate
            v, w = self._v, self._w
            an, ae, ad = v[0] - w[0], v[1] - w[1], v[2]
            va = math.sqrt(an * an + ae * ae + ad * ad)
            dp = 0.5 * rho * va * va
        else:
            va = math.sqrt(2.0 * dp / rho) if rho > 0.0 else 0.0
        load = -(acc[2] - ba[2]) / g
        m = self._mass
        if self._initialised:
            alt = -self._p[2]
        else:
            alt = self._pressure_alt
        energy = m * (g * alt + 0.5 * va * va)
        self._filter_energy(energy, dt)
        if not self._initialised:
            return Estimate(
                time_us=t_us, quat=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0),
                rates_body_rad_s=gyro, pos_ned_m=(0.0, 0.0, -alt), vel_ned_m_s=(0.0, 0.0, 0.0),
                lat_rad=0.0, lon_rad=0.0, alt_m=alt, airspeed_m_s=va, density_kg_m3=rho,
                dynamic_pressure_pa=dp, wind_ned_m_s=(0.0, 0.0, 0.0),
                wind_gradient_per_s=0.0,
                wind_gradient_sigma_per_s=self.params["EST_GRAD_SD0"], load_factor=load,
                attitude_sigma_rad=(math.pi, math.pi, math.pi), position_sigma_m=1e6,
                velocity_sigma_m_s=1e3, wind_sigma_m_s=100.0, total_energy_j=energy,
                energy_rate_w=self._e_rate, aligned=False, nav_valid=False, sensor_faults=faults)
        q = self._q
        eul = euler_from_quat(*q)
        if self._sig is None:
            self._sig = self._sigmas(eul[2])
        s_roll, s_pitch, s_yaw, s_pos, s_vel, s_wind = self._sig
        assert self._origin is not None  # the first fix sets it before it initialises the filter
        lat0, lon0, _ = self._origin
        p, v, w = self._p, self._v, self._w
        nav_valid = self._nav_valid(t_us)
        return Estimate(
            time_us=t_us, quat=q, euler_rad=eul,
            rates_body_rad_s=(gyro[0] - bg[0], gyro[1] - bg[1], gyro[2] - bg[2]),
            pos_ned_m=(p[0], p[1], p[2]), vel_ned_m_s=(v[0], v[1], v[2]),
            lat_rad=lat0 + p[0] / self._radius,
            lon_rad=lon0 + p[1] / (self._radius * self._cos_lat0),
            alt_m=-p[2], airspeed_m_s=va, density_kg_m3=rho, dynamic_pressure_pa=dp,
            wind_ned_m_s=(w[0], w[1], 0.0),
            wind_gradient_per_s=self._grad.beta_per_s,
            wind_gradient_sigma_per_s=self._grad.sigma_per_s,
            load_factor=load,
            attitude_sigma_rad=(s_roll, s_pitch, s_yaw),
            position_sigma_m=s_pos, velocity_sigma_m_s=s_vel, wind_sigma_m_s=s_wind,
            total_energy_j=energy, energy_rate_w=self._e_rate,
            aligned=self._aligned, nav_valid=nav_valid, sensor_faults=faults,
            airspeed_synthetic=synthetic)

    def _sigmas(self, yaw: float) -> _Sigmas:
        """Roll/pitch/yaw, position, velocity and wind 1-sigma from P (when P changed).

        The NED tilt covariance is resolved along the heading (roll) and across it
        (pitch): exact for level flight, a fair summary for modest pitch and bank. Tilt
        and heading decide ``aligned`` (with a factor-2 hysteresis).
        """
        d = self._P.diagonal().tolist()
        pxy = float(self._P[0, 1])
        cy, sy = math.cos(yaw), math.sin(yaw)
        s_roll = math.sqrt(max(cy * cy * d[0] + 2 * cy * sy * pxy + sy * sy * d[1], 0.0))
        s_pitch = math.sqrt(max(sy * sy * d[0] - 2 * cy * sy * pxy + cy * cy * d[1], 0.0))
        s_yaw = math.sqrt(max(d[2], 0.0))
        tilt = max(s_roll, s_pitch)
        if self._aligned:
            if tilt > 2.0 * self._align_tilt or s_yaw > 2.0 * self._align_yaw:
                self._aligned = False
        elif tilt < self._align_tilt and s_yaw < self._align_yaw:
            self._aligned = True
        return (s_roll, s_pitch, s_yaw, math.sqrt(max(d[6], d[7], d[8])),
                math.sqrt(max(d[3], d[4], d[5])), math.sqrt(max(d[15], d[16])))

    def _filter_energy(self, energy: float, dt: float) -> None:
        """Critically damped 2nd-order filter of E; its derivative state is the rate."""
        if self._e_f is None or not math.isfinite(self._e_f):
            self._e_f, self._e_rate = energy, 0.0
            return
        if dt <= 0.0:
            return
        wn = self._erate_w
        h = min(dt, 0.2 / wn)
        self._e_rate += h * (wn * wn * (energy - self._e_f) - 2.0 * wn * self._e_rate)
        self._e_f += h * self._e_rate
