"""Sensor-health monitor: finds failed devices from the data alone and reports them.

The flight software is never told that a device failed. Per device (gyro, accelerometer,
barometer, pitot airspeed, navigation fix) four kinds of check run on sim time only (HIL
stamps), each with its own evidence accumulator:

``range``
    A sample outside the physical range of the device, non-finite, or a sample-to-sample
    jump no airframe can produce (``HM_*_JUMP``). Every such sample is rejected at once
    (the estimator holds the last good one); the device is declared faulty when bad
    samples accumulate ``HM_RANGE_S`` of evidence (a leaky sum: bad samples add their
    step, good ones take ``HM_LEAK`` times their step away, so a few stray samples never
    add up, while 50 % garbage does). The nav fix: ``HM_NAV_BAD_N`` unreadable or
    out-of-range fixes in a row.
``stale``
    No new sample (HIL_SENSOR ``fields_updated`` bits cleared, contract C2; for the nav
    fix: no usable HIL_GPS) for ``HM_STALE_S`` (nav: ``HM_NAV_STALE_S``), or new samples
    on fewer than ``HM_RATE_MIN`` of the steps (an average over ``HM_RATE_TAU``): off,
    slow and heavily intermittent devices.
``stuck``
    Bit-identical samples for ``HM_STUCK_S`` (nav: ``HM_NAV_BAD_N`` identical fixes in a
    row). Live sensors are noisy: with the noise of every shipped grade an exact repeat of
    all axes does not happen (an ``ideal`` noise-free IMU in perfectly steady flight
    could repeat; do not fly one with this monitor and a large ``HM_STUCK_S`` is the cure).
``innovation``
    The measurement disagrees with what the estimator predicts from the other devices:
    barometric altitude vs the nav-aided altitude (both low-passed over ``HM_BARO_TAU``, the
    slowly varying offset between the pressure-altitude model and the nav datum tracked
    over ``HM_BARO_OFS_TAU``), pitot airspeed vs ``|v - wind|``, the nav fix vs the
    dead-reckoned position (``HM_NAV_GATE_N`` fixes in a row outside the estimator's gate),
    and for the IMU the estimated gyro / accelerometer bias beyond what the device can
    have (``HM_GYR_BMAX``, ``HM_ACC_BMAX``) or a steady attitude / velocity correction by
    the measurements (``HM_GYR_CORR``, ``HM_ACC_CORR``, averaged over ``HM_CORR_TAU``): a
    wrong IMU needs the nav fixes to pull the estimate back all the time. Counted only
    while nav fixes are fused and not for ``HM_SETTLE_S`` after a re-acquisition or IMU
    coasting. Disagreement for ``HM_INNOV_S`` declares the fault.

A faulty device recovers when every check has passed for ``HM_RECOVER_S`` (hysteresis),
except a gyro or accelerometer found wrong by its innovation: once it is no longer used
nothing can show it right again, so that fault holds for the flight.
Each transition emits an event (block 0x03, contract C3) into the :class:`EventLog`
given to the constructor; :attr:`SensorHealth.faults` is the set of unhealthy devices,
which the estimator copies into :attr:`flight_sw.types.Estimate.sensor_faults`.

Cost: a few microseconds per HIL step (``tests/flight_sw/test_health.py``,
``test_monitor_cost_per_step``): the checks are float comparisons, and a device whose
checks all pass with no evidence pending is not judged at all.
"""

from __future__ import annotations

from typing import cast

from flight_sw.events import EventDef, EventLog, Severity
from flight_sw.params import Param, ParamStore
from flight_sw.types import (UPDATED_ACCEL, UPDATED_BARO, UPDATED_DIFF_PRESSURE, UPDATED_GYRO,
                             SensorFault)

Vec3 = tuple[float, float, float]

__all__ = ["EVENTS", "KINDS", "PARAMS", "SensorHealth"]

#: what check fired (the ``kind`` argument of the fault events)
KINDS = ("range", "stale", "stuck", "innovation")
_RANGE, _STALE, _STUCK, _INNOV = 0, 1, 2, 3
_IMU = int(SensorFault.GYRO | SensorFault.ACCEL)

_GYRO_MAX_RAD_S = 35.0       # 2000 deg/s full scale
_ACCEL_MAX_M_S2 = 160.0      # 16 g full scale
_P_MIN_PA, _P_MAX_PA = 1.0, 2.0e5
_T_MIN_K, _T_MAX_K = 50.0, 500.0
_DP_MAX_PA = 1.0e5

PARAMS = (
    Param("HM_RANGE_S", 0.05, "s", 0.004, 10.0,
          "out-of-range or jumping samples worth this much time (leaky sum) declare a range fault"),
    Param("HM_LEAK", 0.5, "1", 0.0, 10.0,
          "a good sample removes this fraction of its step from the range and innovation evidence"),
    Param("HM_STALE_S", 0.05, "s", 0.008, 10.0, "IMU/baro/pitot: no new sample for this long is stale"),
    Param("HM_RATE_TAU", 0.5, "s", 0.05, 60.0, "averaging time of the fraction of steps with a new sample"),
    Param("HM_RATE_MIN", 0.6, "1", 0.0, 1.0,
          "IMU/baro/pitot: new samples on fewer than this fraction of the steps is stale (slow, intermittent)"),
    Param("HM_NAV_STALE_S", 1.0, "s", 0.1, 60.0, "no usable nav fix for this long: nav lost (stale)"),
    Param("HM_STUCK_S", 0.2, "s", 0.01, 60.0, "bit-identical IMU/baro/pitot samples for this long: stuck"),
    Param("HM_NAV_BAD_N", 3, "1", 2, 100,
          "nav fixes in a row unreadable/out of range (range) or identical (stuck)", integer=True),
    Param("HM_GYR_JUMP", 1.0, "rad/s", 0.01, 70.0, "largest gyro change between two samples"),
    Param("HM_ACC_JUMP", 30.0, "m/s^2", 0.1, 320.0, "largest accelerometer change between two samples"),
    Param("HM_BARO_JUMP", 20.0, "Pa", 0.1, 2.0e5, "largest static-pressure change between two samples"),
    Param("HM_DP_JUMP", 20.0, "Pa", 0.1, 2.0e5, "largest pitot differential-pressure change between two samples"),
    Param("HM_GYR_BMAX", 0.03, "rad/s", 1e-4, 1.0,
          "estimated gyro bias beyond this (any axis): gyro innovation fault"),
    Param("HM_ACC_BMAX", 0.6, "m/s^2", 1e-3, 10.0,
          "estimated accelerometer bias beyond this (any axis): accel innovation fault"),
    Param("HM_CORR_TAU", 5.0, "s", 0.1, 600.0,
          "averaging time of the attitude and velocity corrections the measurements make"),
    Param("HM_SETTLE_S", 15.0, "s", 0.0, 600.0,
          "after a nav re-acquisition or IMU coasting, the corrections are no IMU evidence for this long"),
    Param("HM_GYR_CORR", 0.02, "rad/s", 1e-4, 10.0,
          "mean attitude correction rate beyond this: gyro innovation fault"),
    Param("HM_ACC_CORR", 0.25, "m/s^2", 1e-3, 100.0,
          "mean velocity correction rate beyond this: accel innovation fault"),
    Param("HM_BARO_TAU", 1.0, "s", 0.01, 60.0, "low-pass of barometric and estimated altitude for the baro check"),
    Param("HM_BARO_OFS_TAU", 30.0, "s", 1.0, 3600.0, "tracking time of the baro-minus-nav altitude offset"),
    Param("HM_BARO_GATE", 60.0, "m", 1.0, 5000.0, "baro altitude innovation beyond this: baro innovation"),
    Param("HM_TAS_GATE", 6.0, "m/s", 0.5, 100.0,
          "pitot airspeed minus |v - wind| beyond this (or 3 sigma if larger): airspeed innovation"),
    Param("HM_NAV_GATE_N", 3, "1", 1, 100, "nav fixes in a row outside the estimator's gate: nav innovation",
          integer=True),
    Param("HM_INNOV_S", 1.0, "s", 0.01, 60.0, "innovation beyond its gate for this long declares the fault"),
    Param("HM_RECOVER_S", 5.0, "s", 0.0, 600.0, "a faulty device passing every check this long is healthy again"),
)
_DEFAULTS = {p.name: p.default for p in PARAMS}


def _ev(low: int, name: str, severity: Severity, fmt: str, description: str) -> EventDef:
    return EventDef(0x0300 | low, name, severity, fmt, description)


EVENTS = (
    _ev(0x01, "EST_GYRO_FAULT", Severity.CRITICAL, "gyro fault ({kind}): attitude coasting",
        "the gyro failed a check; attitude is propagated without it (not survivable for long)"),
    _ev(0x02, "EST_ACCEL_FAULT", Severity.CRITICAL, "accelerometer fault ({kind}): steady-flight model",
        "the accelerometer failed a check; the steady-flight specific force replaces it"),
    _ev(0x03, "EST_BARO_FAULT", Severity.WARNING, "barometer fault ({kind}): rejected",
        "the barometer failed a check; density from the atmosphere model, altitude from nav/dead reckoning"),
    _ev(0x04, "EST_AIRSPEED_FAULT", Severity.WARNING, "airspeed fault ({kind}): synthetic airspeed",
        "the pitot failed a check; airspeed is |ground velocity - wind estimate|"),
    _ev(0x05, "EST_NAV_LOST", Severity.WARNING, "nav fix lost ({kind}): dead reckoning",
        "no usable nav fix; position from IMU, airspeed, wind estimate and baro, uncertainty growing"),
    _ev(0x11, "EST_GYRO_OK", Severity.NOTICE, "gyro healthy again", "the gyro passed every check for HM_RECOVER_S"),
    _ev(0x12, "EST_ACCEL_OK", Severity.NOTICE, "accelerometer healthy again",
        "the accelerometer passed every check for HM_RECOVER_S"),
    _ev(0x13, "EST_BARO_OK", Severity.NOTICE, "barometer healthy again",
        "the barometer passed every check for HM_RECOVER_S"),
    _ev(0x14, "EST_AIRSPEED_OK", Severity.NOTICE, "airspeed healthy again",
        "the pitot passed every check for HM_RECOVER_S"),
    _ev(0x15, "EST_NAV_OK", Severity.NOTICE, "nav fix re-acquired",
        "nav fixes passed every check for HM_RECOVER_S"),
)
_BY_NAME = {e.name: e for e in EVENTS}


class _Device:
    """One device's evidence per check kind, its state, and its two events."""

    __slots__ = ("flag", "fault_def", "ok_def", "evidence", "thresholds", "faulted", "kind",
                 "last_bad_us", "active", "last_new_us", "rate", "same_since_us", "last_value",
                 "range_bad", "stale_bad", "stuck_bad", "latch_innovation")

    def __init__(self, flag: SensorFault, fault: str, ok: str) -> None:
        self.flag = flag
        self.fault_def = _BY_NAME[fault]
        self.ok_def = _BY_NAME[ok]
        self.thresholds = (0.0, 0.0, 0.0, 0.0)
        # an IMU found wrong by its innovation is not used again, so nothing can show it
        # healthy: its innovation fault holds for the flight
        self.latch_innovation = flag in (SensorFault.GYRO, SensorFault.ACCEL)
        self.reset()

    def reset(self) -> None:
        self.evidence = [0.0, 0.0, 0.0, 0.0]
        self.faulted = False
        self.kind = ""
        self.last_bad_us = 0
        self.active = False
        self.last_new_us: int | None = None
        self.rate = 1.0
        self.same_since_us: int | None = None
        self.last_value: object = None
        # this step's verdicts of the per-sample checks, judged with the innovation at step end
        self.range_bad = self.stale_bad = self.stuck_bad = False


class SensorHealth:
    """Per-device health from range, staleness, stuck-value and innovation checks.

    Parameters
    ----------
    params : ParamStore
        ``HM_*`` values are read from it when declared there (:data:`PARAMS`), else the
        declared defaults; changes are picked up at once.
    events : EventLog, optional
        Where fault and recovery events go (none: only :attr:`faults` and :attr:`history`).
    """

    def __init__(self, params: ParamStore, events: EventLog | None = None) -> None:
        self.params = params
        self.events = events
        self.gyro = _Device(SensorFault.GYRO, "EST_GYRO_FAULT", "EST_GYRO_OK")
        self.accel = _Device(SensorFault.ACCEL, "EST_ACCEL_FAULT", "EST_ACCEL_OK")
        self.baro = _Device(SensorFault.BARO, "EST_BARO_FAULT", "EST_BARO_OK")
        self.airspeed = _Device(SensorFault.AIRSPEED, "EST_AIRSPEED_FAULT", "EST_AIRSPEED_OK")
        self.nav = _Device(SensorFault.NAV, "EST_NAV_LOST", "EST_NAV_OK")
        self._devices = (self.gyro, self.accel, self.baro, self.airspeed, self.nav)
        #: (time_us, event name, kind) of every transition, oldest first
        self.history: list[tuple[int, str, str]] = []
        self._load_params()
        params.on_change(lambda _name, _value: self._load_params())
        self.reset()

    def _value(self, name: str) -> float:
        return self.params[name] if name in self.params else _DEFAULTS[name]

    def _load_params(self) -> None:
        v = self._value
        self._leak = v("HM_LEAK")
        self._stale_us = v("HM_STALE_S") * 1e6
        self._nav_stale_us = v("HM_NAV_STALE_S") * 1e6
        self._rate_tau = v("HM_RATE_TAU")
        self._rate_min = v("HM_RATE_MIN")
        self._stuck_us = v("HM_STUCK_S") * 1e6
        self._nav_bad_n = int(v("HM_NAV_BAD_N"))
        self._gyr_jump = v("HM_GYR_JUMP")
        self._acc_jump = v("HM_ACC_JUMP")
        self._baro_jump = v("HM_BARO_JUMP")
        self._dp_jump = v("HM_DP_JUMP")
        self._gyr_bmax = v("HM_GYR_BMAX")
        self._acc_bmax = v("HM_ACC_BMAX")
        self._baro_tau = v("HM_BARO_TAU")
        self._baro_ofs_tau = v("HM_BARO_OFS_TAU")
        self.baro_gate_m = v("HM_BARO_GATE")
        self.tas_gate_m_s = v("HM_TAS_GATE")
        self.nav_gate_n = int(v("HM_NAV_GATE_N"))
        self._recover_us = v("HM_RECOVER_S") * 1e6
        self._corr_tau = v("HM_CORR_TAU")
        self._settle_us = v("HM_SETTLE_S") * 1e6
        self._gyr_corr2 = v("HM_GYR_CORR") ** 2
        self._acc_corr2 = v("HM_ACC_CORR") ** 2
        rng, innov = v("HM_RANGE_S"), v("HM_INNOV_S")
        for dev in self._devices:
            # stale and stuck are judged on their own durations, the nav fix on counts
            dev.thresholds = (0.0, 0.0, 0.0, 0.0) if dev is self.nav else (rng, 0.0, 0.0, innov)

    def reset(self) -> None:
        """Forget everything (a new flight)."""
        for dev in self._devices:
            dev.reset()
        self.faults = SensorFault.NONE
        #: :attr:`faults` as a plain int (IntFlag arithmetic is slow on the per-step path)
        self.fault_bits = 0
        self._nav_same = 0
        self._nav_bad = 0
        self._nav_gated = 0
        self._baro_lp: float | None = None
        self._alt_lp: float | None = None
        self._baro_ofs: float | None = None
        self._corr_rate = [0.0] * 6
        self._corr_T = 0.0
        self._gyr_corr_bad = self._acc_corr_bad = False
        self._settle_until_us = 0
        #: low-passed baro altitude minus the tracked offset [m] (nav datum), None until known
        self.baro_altitude_m: float | None = None

    # -- per-sample checks (each returns whether the sample may be used) ---------------------
    def _freshness(self, dev: _Device, t_us: int, k: float, new: bool) -> bool:
        """Stale check with ``k = dt / HM_RATE_TAU``; updates the new-sample rate. True: stale."""
        if new:
            dev.last_new_us = t_us
            rate = dev.rate
            if rate < 1.0:
                rate += k * (1.0 - rate)
                dev.rate = rate
                return rate < self._rate_min
            return False
        if dev.last_new_us is None:
            dev.last_new_us = t_us
        dev.rate -= k * dev.rate
        return t_us - dev.last_new_us > self._stale_us or dev.rate < self._rate_min

    def _vector(self, dev: _Device, t_us: int, value, full_scale: float, jump: float) -> bool:
        """Range, jump and stuck checks of a new 3-axis sample; True when it may be used.

        Sets ``dev.range_bad`` / ``dev.stuck_bad``; the sample becomes the reference of the
        next jump and stuck checks (None after an unreadable one).
        """
        last = dev.last_value
        try:
            x, y, z = value
            # chained bounds also reject NaN
            in_range = ok = (-full_scale < x < full_scale and -full_scale < y < full_scale
                             and -full_scale < z < full_scale)
            if ok and last is not None:
                px, py, pz = cast(Vec3, last)
                ok = -jump < x - px < jump and -jump < y - py < jump and -jump < z - pz < jump
        except (TypeError, ValueError):
            dev.last_value = None
            dev.range_bad, dev.stuck_bad = True, False
            return False
        if value == last:   # bit-identical to the previous sample
            since = dev.same_since_us
            stuck = since is not None and t_us - since >= self._stuck_us
        else:
            # the next jump is measured from this sample when it was in range
            dev.last_value = value if in_range else None
            dev.same_since_us = t_us
            stuck = False
        dev.range_bad, dev.stuck_bad = not ok, stuck
        return ok and not stuck

    def _scalar(self, dev: _Device, t_us: int, value, lo: float, hi: float, jump: float) -> bool:
        """:meth:`_vector` for one value in ``(lo, hi)``."""
        last = dev.last_value
        try:
            in_range = ok = lo < value < hi
            if ok and last is not None:
                ok = -jump < value - last < jump
        except TypeError:
            dev.last_value = None
            dev.range_bad, dev.stuck_bad = True, False
            return False
        if value == last:
            since = dev.same_since_us
            stuck = since is not None and t_us - since >= self._stuck_us
        else:
            # the next jump is measured from this sample when it was in range
            dev.last_value = value if in_range else None
            dev.same_since_us = t_us
            stuck = False
        dev.range_bad, dev.stuck_bad = not ok, stuck
        return ok and not stuck

    def imu(self, t_us: int, dt: float, updated: int, gyro, accel) -> tuple[bool, bool]:
        """Check one IMU sample; returns whether (gyro, accel) may be used this step.

        False: no new sample (its ``fields_updated`` bits cleared), or one rejected (out of
        range, a jump, stuck).
        """
        k = dt / self._rate_tau
        k = k if k < 1.0 else 1.0
        g_dev, a_dev = self.gyro, self.accel
        g_new = updated & UPDATED_GYRO == UPDATED_GYRO
        a_new = updated & UPDATED_ACCEL == UPDATED_ACCEL
        g_ok = g_new and self._vector(g_dev, t_us, gyro, _GYRO_MAX_RAD_S, self._gyr_jump)
        a_ok = a_new and self._vector(a_dev, t_us, accel, _ACCEL_MAX_M_S2, self._acc_jump)
        if not g_new:
            g_dev.range_bad = g_dev.stuck_bad = False
        if not a_new:
            a_dev.range_bad = a_dev.stuck_bad = False
        g_dev.stale_bad = self._freshness(g_dev, t_us, k, g_new)
        a_dev.stale_bad = self._freshness(a_dev, t_us, k, a_new)
        return g_ok, a_ok

    def air(self, t_us: int, dt: float, updated: int, p_pa, dp_pa, t_k, alt_m) -> tuple[bool, bool]:
        """Check one air-data sample; returns whether (baro, pitot) may be used this step.

        Baro = static pressure, temperature and pressure altitude (one bit group); the
        pressure is range/jump/stuck checked, temperature and altitude range checked.
        """
        k = dt / self._rate_tau
        k = k if k < 1.0 else 1.0
        baro, pitot = self.baro, self.airspeed
        b_new = updated & UPDATED_BARO == UPDATED_BARO
        d_new = updated & UPDATED_DIFF_PRESSURE == UPDATED_DIFF_PRESSURE
        b_ok = False
        if b_new:
            b_ok = self._scalar(baro, t_us, p_pa, _P_MIN_PA, _P_MAX_PA, self._baro_jump)
            try:
                others = _T_MIN_K < t_k < _T_MAX_K and -1.0e5 < alt_m < 1.0e6
            except TypeError:
                others = False
            if not others:
                b_ok, baro.range_bad = False, True
            elif b_ok:
                lp = self._baro_lp
                kb = dt / self._baro_tau
                self._baro_lp = alt_m if lp is None else lp + (kb if kb < 1.0 else 1.0) * (alt_m - lp)
        else:
            baro.range_bad = baro.stuck_bad = False
        d_ok = d_new and self._scalar(pitot, t_us, dp_pa, -_DP_MAX_PA, _DP_MAX_PA, self._dp_jump)
        if not d_new:
            pitot.range_bad = pitot.stuck_bad = False
        baro.stale_bad = self._freshness(baro, t_us, k, b_new)
        pitot.stale_bad = self._freshness(pitot, t_us, k, d_new)
        return b_ok, d_ok

    def nav_fix(self, t_us: int, fix) -> bool:
        """A received nav fix (decoded NED tuple, or None when it was unreadable/out of range).

        Returns whether it may be fused (not unreadable, not a repeat of the last one).
        """
        dev = self.nav
        if fix is None:
            self._nav_bad += 1
            return False
        self._nav_bad = 0
        value = (fix[0], fix[1], fix[2])
        if value == dev.last_value:
            self._nav_same += 1
        else:
            self._nav_same = 1
            dev.last_value = value
        if self._nav_same >= self._nav_bad_n:
            return False
        dev.last_new_us = t_us
        return True

    def nav_gated(self, gated: bool) -> None:
        """The estimator's verdict on a fused fix: outside its innovation gate or not."""
        self._nav_gated = self._nav_gated + 1 if gated else 0

    def settle(self, t_us: int) -> None:
        """The estimate was reset to a fix (re-acquired after dead reckoning, or a jump
        accepted) or coasted on a failed IMU: its corrections say nothing about the IMU
        for ``HM_SETTLE_S``."""
        self._settle_until_us = t_us + int(self._settle_us)
        self._corr_rate = [0.0] * 6
        self._corr_T = 0.0
        self._gyr_corr_bad = self._acc_corr_bad = False

    # -- checks against the estimator, once per step after the fusion ----------------------
    def end_step(self, t_us: int, dt: float, gyro_bias, accel_bias, corrections,
                 alt_est_m: float | None, nav_valid: bool, tas_bad: bool) -> int:
        """Innovation checks, then every device's verdict; returns :attr:`fault_bits`.

        Call once per step after :meth:`imu`, :meth:`air` (and :meth:`nav_fix` when a fix
        came) and the estimator's fusion. ``alt_est_m`` is the estimator's altitude (None
        before it initialised); ``tas_bad`` whether the last pitot airspeed disagreed with
        ``|v - wind|``; ``corrections`` the attitude [rad] and velocity [m/s] corrections
        the measurements injected this step (6 floats; None while not aligned).
        """
        b = self._gyr_bmax
        g_innov = not (-b < gyro_bias[0] < b and -b < gyro_bias[1] < b and -b < gyro_bias[2] < b)
        b = self._acc_bmax
        a_innov = not (-b < accel_bias[0] < b and -b < accel_bias[1] < b and -b < accel_bias[2] < b)
        if self.fault_bits & _IMU or not nav_valid:
            # coasting on a failed IMU, or dead reckoning (no fix to measure the IMU against):
            # the corrections are no IMU evidence
            self.settle(t_us)
        elif corrections is not None and t_us >= self._settle_until_us:
            # low-passed correction rates (a wrong gyro/accel needs steady corrections),
            # updated when a measurement was fused, over the time since the last one
            T = self._corr_T + dt
            self._corr_T = T
            if (corrections[0] != 0.0 or corrections[3] != 0.0) and T > 0.0:
                k = T / self._corr_tau
                k = k if k < 1.0 else 1.0
                r = self._corr_rate
                inv = 1.0 / T
                for i in range(6):
                    r[i] += k * (corrections[i] * inv - r[i])
                self._corr_T = 0.0
                self._gyr_corr_bad = r[0] * r[0] + r[1] * r[1] + r[2] * r[2] > self._gyr_corr2
                self._acc_corr_bad = r[3] * r[3] + r[4] * r[4] + r[5] * r[5] > self._acc_corr2
            g_innov = g_innov or self._gyr_corr_bad
            a_innov = a_innov or self._acc_corr_bad
        judge = self._judge
        dev = self.gyro
        if g_innov or dev.active or dev.range_bad or dev.stale_bad or dev.stuck_bad:
            judge(dev, t_us, dt, g_innov)
        dev = self.accel
        if a_innov or dev.active or dev.range_bad or dev.stale_bad or dev.stuck_bad:
            judge(dev, t_us, dt, a_innov)
        dev = self.airspeed
        if tas_bad or dev.active or dev.range_bad or dev.stale_bad or dev.stuck_bad:
            judge(dev, t_us, dt, tas_bad)
        baro_innov = False
        lp = self._baro_lp
        if alt_est_m is not None and lp is not None:
            k = dt / self._baro_tau
            k = k if k < 1.0 else 1.0
            alt_lp = self._alt_lp
            alt_lp = alt_est_m if alt_lp is None else alt_lp + k * (alt_est_m - alt_lp)
            self._alt_lp = alt_lp
            ofs = self._baro_ofs
            if ofs is None:
                if nav_valid:
                    self._baro_ofs = ofs = lp - alt_lp
            elif nav_valid:
                d_alt = lp - alt_lp - ofs
                baro_innov = not (-self.baro_gate_m < d_alt < self.baro_gate_m)
                if not (baro_innov or self.baro.faulted):
                    self._baro_ofs = ofs = ofs + dt / self._baro_ofs_tau * d_alt
            self.baro_altitude_m = None if ofs is None or self.baro.faulted else lp - ofs
        dev = self.baro
        if baro_innov or dev.active or dev.range_bad or dev.stale_bad or dev.stuck_bad:
            judge(dev, t_us, dt, baro_innov)
        nav = self.nav
        if nav.last_new_us is None:
            nav.last_new_us = t_us
        nav.range_bad = self._nav_bad >= self._nav_bad_n
        nav.stale_bad = t_us - nav.last_new_us > self._nav_stale_us
        nav.stuck_bad = self._nav_same >= self._nav_bad_n
        innov = self._nav_gated >= self.nav_gate_n
        if innov or nav.active or nav.range_bad or nav.stale_bad or nav.stuck_bad:
            judge(nav, t_us, dt, innov)
        return self.fault_bits

    # -- the verdict ----------------------------------------------------------------------
    def _judge(self, dev: _Device, t_us: int, dt: float, innov_bad: bool) -> None:
        """Accumulate evidence; declare a fault or a recovery (one event each)."""
        range_bad, stale_bad, stuck_bad = dev.range_bad, dev.stale_bad, dev.stuck_bad
        ev = dev.evidence
        leak = self._leak * dt
        fired = -1
        active = dev.faulted
        for i, bad in enumerate((range_bad, stale_bad, stuck_bad, innov_bad)):
            if bad:
                ev[i] += dt
                if fired < 0 and ev[i] >= dev.thresholds[i]:
                    fired = i
            elif ev[i] > 0.0:
                e = ev[i] - leak
                ev[i] = e if e > 0.0 else 0.0
            if ev[i] > 0.0:
                active = True
        if range_bad or stale_bad or stuck_bad or innov_bad:
            dev.last_bad_us = t_us
        if not dev.faulted:
            if fired >= 0:
                dev.faulted, dev.kind, active = True, KINDS[fired], True
                self.faults |= dev.flag
                self.fault_bits = int(self.faults)
                self._report(dev.fault_def, t_us, dev.kind)
        elif t_us - dev.last_bad_us >= self._recover_us and not (
                dev.latch_innovation and dev.kind == "innovation"):
            dev.faulted, dev.kind = False, ""
            self.faults &= ~dev.flag
            self.fault_bits = int(self.faults)
            self._report(dev.ok_def, t_us, "")
            active = any(e > 0.0 for e in ev)
        dev.active = active

    def _report(self, definition: EventDef, t_us: int, kind: str) -> None:
        self.history.append((t_us, definition.name, kind))
        if self.events is not None:
            if kind:
                self.events.emit(definition, t_us, kind=kind)
            else:
                self.events.emit(definition, t_us)

