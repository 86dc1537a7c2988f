"""Sensors: IMU noise and bias statistics, baro, pitot, nav-fix grid, determinism."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sitl.config import ConfigError, Section
from sitl.sensors import (BaroParams, ImuParams, NavFix, NavFixParams, PitotParams,
                          SensorParams, SensorSuite)

DT_S = 1.0 / 250.0
ZERO3 = (0.0, 0.0, 0.0)


def _imu_only(**fields):
    """Params with a custom IMU (unlisted fields zero); other sensors default."""
    values = dict(grade="custom", gyro_noise_rad_s_rt_hz=0.0, gyro_bias_walk_rad_s2_rt_hz=0.0,
                  gyro_bias_tau_s=0.0, gyro_bias_initial_sigma_rad_s=0.0,
                  accel_noise_m_s2_rt_hz=0.0, accel_bias_walk_m_s3_rt_hz=0.0,
                  accel_bias_tau_s=0.0, accel_bias_initial_sigma_m_s2=0.0)
    values.update(fields)
    return SensorParams(imu=ImuParams(**values))


def _imu_run(params, steps, seed=11, dt_s=DT_S, force=(0.0, 0.0, -3.72),
             omega=(0.1, -0.2, 0.3)):
    suite = SensorSuite(params, seed=seed, dt_s=dt_s)
    accel, gyro = np.empty((steps, 3)), np.empty((steps, 3))
    for k in range(steps):
        accel[k], gyro[k] = suite.imu(force, omega)
    return suite, accel - force, gyro - omega


def test_white_noise_sigma_is_density_over_root_dt():
    params = _imu_only(gyro_noise_rad_s_rt_hz=3.4e-4, accel_noise_m_s2_rt_hz=4.0e-3)
    _, accel_err, gyro_err = _imu_run(params, 20_000)
    assert_allclose(gyro_err.std(axis=0), 3.4e-4 / math.sqrt(DT_S), rtol=0.10)
    assert_allclose(accel_err.std(axis=0), 4.0e-3 / math.sqrt(DT_S), rtol=0.10)
    # White: no correlation between successive samples.
    r = np.corrcoef(gyro_err[:-1, 0], gyro_err[1:, 0])[0, 1]
    assert abs(r) < 0.05


def test_pure_random_walk_bias_growth():
    # tau = 0: b(t) = q W(t), so across many seeds Var b(T) = q^2 T.
    q, steps, dt_s, runs = 6.0e-3, 400, 0.05, 300
    params = _imu_only(accel_bias_walk_m_s3_rt_hz=q)
    finals = np.array([SensorSuite(params, seed=s, dt_s=dt_s) for s in range(runs)])
    for suite in finals:
        for _ in range(steps):
            suite.imu(ZERO3, ZERO3)
    biases = np.array([suite.accel_bias_m_s2 for suite in finals])
    assert_allclose(biases.std(), q * math.sqrt(steps * dt_s), rtol=0.10)


def test_gauss_markov_bias_stationary_sigma_and_correlation():
    # Low-cost MEMS gyro bias: q 3.9e-5 rad/s^2/rtHz, tau 360 s -> sigma q sqrt(tau/2).
    q, tau_s, dt_s = 3.9e-5, 360.0, 36.0       # coarse step: the discretisation is exact
    params = _imu_only(gyro_bias_walk_rad_s2_rt_hz=q, gyro_bias_tau_s=tau_s,
                       gyro_bias_initial_sigma_rad_s=q * math.sqrt(tau_s / 2))
    suite = SensorSuite(params, seed=5, dt_s=dt_s)
    bias = np.empty((20_000, 3))
    for k in range(len(bias)):
        suite.imu(ZERO3, ZERO3)
        bias[k] = suite.gyro_bias_rad_s
    assert_allclose(bias.std(axis=0), q * math.sqrt(tau_s / 2), rtol=0.10)
    lag = round(tau_s / dt_s)
    rho = np.mean([np.corrcoef(bias[:-lag, i], bias[lag:, i])[0, 1] for i in range(3)])
    assert_allclose(rho, math.exp(-1.0), atol=0.06)


def test_initial_bias_spread_matches_sigma():
    params = _imu_only(gyro_bias_initial_sigma_rad_s=1e-3, accel_bias_initial_sigma_m_s2=0.05)
    suites = [SensorSuite(params, seed=s, dt_s=DT_S) for s in range(2000)]
    assert_allclose(np.std([s.gyro_bias_rad_s for s in suites]), 1e-3, rtol=0.10)
    assert_allclose(np.std([s.accel_bias_m_s2 for s in suites]), 0.05, rtol=0.10)


def test_ideal_grade_is_noise_free():
    suite = SensorSuite(SensorParams(imu=ImuParams.preset("ideal"),
                                     baro=BaroParams(0.0, 0.0, 0.0),
                                     pitot=PitotParams(0.0, 0.0),
                                     nav=NavFixParams(5.0, 0.0, 0.0, 0.0)),
                        seed=1, dt_s=DT_S)
    force, omega = (0.3, -0.1, -3.72), (0.01, 0.02, -0.03)
    for _ in range(100):
        assert suite.imu(force, omega) == (force, omega)
    assert suite.baro(650.0, 240.0) == (650.0, 240.0)
    assert suite.pitot(9.5) == 9.5
    fix = suite.nav_fix(0.0, (1.0, 2.0, -500.0), (40.0, 0.0, 1.0))
    assert fix == NavFix(0.0, (1.0, 2.0, -500.0), (40.0, 0.0, 1.0))


def test_grade_presets():
    low = ImuParams.preset("low_cost_mems")
    assert low == ImuParams()
    assert (low.gyro_noise_rad_s_rt_hz, low.gyro_bias_walk_rad_s2_rt_hz,
            low.gyro_bias_tau_s, low.accel_noise_m_s2_rt_hz,
            low.accel_bias_walk_m_s3_rt_hz) == (3.4e-4, 3.9e-5, 360.0, 4.0e-3, 6.0e-3)
    tac = ImuParams.preset("tactical")
    assert_allclose(tac.gyro_noise_rad_s_rt_hz, math.radians(0.09) / 60.0, rtol=1e-12)
    assert_allclose(tac.gyro_bias_initial_sigma_rad_s, math.radians(0.8) / 3600.0, rtol=1e-12)
    assert_allclose(tac.accel_bias_initial_sigma_m_s2, 3.2e-6 * 9.80665, rtol=1e-12)
    assert tac.gyro_noise_rad_s_rt_hz < low.gyro_noise_rad_s_rt_hz


def test_baro_and_pitot_noise():
    params = SensorParams(baro=BaroParams(noise_pa=0.5, bias_pa=2.0, temperature_noise_k=0.1),
                          pitot=PitotParams(noise_pa=0.1, bias_pa=-0.05))
    suite = SensorSuite(params, seed=2, dt_s=DT_S)
    baro = np.array([suite.baro(700.0, 242.0) for _ in range(20_000)])
    assert_allclose(baro[:, 0].mean(), 702.0, atol=0.02)
    assert_allclose(baro[:, 0].std(), 0.5, rtol=0.10)
    assert_allclose(baro[:, 1].std(), 0.1, rtol=0.10)
    pitot = np.array([suite.pitot(0.0) for _ in range(20_000)])
    assert_allclose(pitot.mean(), -0.05, atol=0.005)
    assert_allclose(pitot.std(), 0.1, rtol=0.10)
    assert (pitot < 0.0).any()      # differential pressure may read negative at rest


def test_nav_fix_rate_exact_on_sim_time_grid_and_sigma():
    nav = NavFixParams(rate_hz=5.0, position_sigma_m=4.0, altitude_sigma_m=2.0,
                       velocity_sigma_m_s=0.3)
    suite = SensorSuite(SensorParams(nav=nav), seed=9, dt_s=DT_S)
    steps = 250 * 2000                                      # 2000 s of sim time
    pos, vel = (100.0, -50.0, -500.0), (40.0, 5.0, 1.0)
    fixes = []
    for k in range(steps):
        fix = suite.nav_fix(k * DT_S, pos, vel)
        if fix is not None:
            fixes.append(fix)
    assert len(fixes) == 5 * 2000
    times = np.array([f.time_s for f in fixes])
    assert_allclose(times, np.arange(len(fixes)) * 0.2, atol=1e-9)
    err_p = np.array([f.pos_ned_m for f in fixes]) - pos
    err_v = np.array([f.vel_ned_m_s for f in fixes]) - vel
    assert_allclose(err_p.std(axis=0), (4.0, 4.0, 2.0), rtol=0.10)
    assert_allclose(err_v.std(axis=0), 0.3, rtol=0.10)


def test_nav_fix_rate_not_dividing_step_rate():
    # 3 Hz on a 250 Hz step: one fix per grid period, at the first step past each point.
    suite = SensorSuite(SensorParams(nav=NavFixParams(rate_hz=3.0)), seed=1, dt_s=DT_S)
    times = [k * DT_S for k in range(2500)
             if suite.nav_fix(k * DT_S, ZERO3, ZERO3) is not None]
    assert len(times) == 30
    grid = np.arange(30) / 3.0
    assert np.all(np.asarray(times) >= grid - 1e-9)
    assert np.all(np.asarray(times) - grid < DT_S)


def _streams(seed, with_other_sensors=True):
    suite = SensorSuite(SensorParams(), seed=seed, dt_s=DT_S)
    imu, other = [], []
    for k in range(500):
        imu.append(suite.imu((0.0, 0.0, -3.72), ZERO3))
        if with_other_sensors:
            other.append(suite.baro(700.0, 242.0))
            other.append((suite.pitot(9.0), 0.0))
            suite.nav_fix(k * DT_S, ZERO3, ZERO3)
    return np.array(imu).tobytes(), np.array(other).tobytes()


def test_determinism_and_independent_streams():
    assert _streams(42) == _streams(42)
    assert _streams(42)[0] != _streams(43)[0]
    assert _streams(42)[1] != _streams(43)[1]
    # Drawing from the other sensors never shifts the IMU's stream.
    assert _streams(42, with_other_sensors=False)[0] == _streams(42)[0]


def test_empty_section_gives_defaults():
    params = SensorParams.from_section(Section({}, source="s.toml", prefix="sensors"))
    assert params == SensorParams()
    assert params.imu.grade == "low_cost_mems"
    assert params.nav.rate_hz == 5.0


def test_from_section_preset_overrides_and_custom():
    params = SensorParams.from_section(Section({
        "imu": {"grade": "tactical", "gyro_bias_tau_s": 500.0},
        "baro": {"noise_pa": 0.2}, "pitot": {"bias_pa": 0.1}, "nav": {"rate_hz": 1.0},
    }, source="s.toml", prefix="sensors"))
    tac = ImuParams.preset("tactical")
    assert params.imu.gyro_bias_tau_s == 500.0
    assert params.imu.gyro_noise_rad_s_rt_hz == tac.gyro_noise_rad_s_rt_hz
    # Initial sigma follows the resolved (overridden) process.
    assert_allclose(params.imu.gyro_bias_initial_sigma_rad_s,
                    tac.gyro_bias_walk_rad_s2_rt_hz * math.sqrt(250.0), rtol=1e-12)
    assert params.baro.noise_pa == 0.2 and params.pitot.bias_pa == 0.1
    assert params.nav.rate_hz == 1.0
    custom = {"grade": "custom", "gyro_noise_rad_s_rt_hz": 1e-4,
              "gyro_bias_walk_rad_s2_rt_hz": 1e-5, "gyro_bias_tau_s": 100.0,
              "accel_noise_m_s2_rt_hz": 1e-3, "accel_bias_walk_m_s3_rt_hz": 1e-4,
              "accel_bias_tau_s": 0.0, "accel_bias_initial_sigma_m_s2": 0.01}
    imu = ImuParams.from_section(Section(custom, source="s.toml", prefix="sensors.imu"))
    assert imu.gyro_bias_initial_sigma_rad_s == pytest.approx(1e-5 * math.sqrt(50.0))
    assert imu.accel_bias_initial_sigma_m_s2 == 0.01


@pytest.mark.parametrize("data, field", [
    ({"imu": {"grade": "navigation"}}, "sensors.imu.grade"),
    ({"imu": {"grade": "custom"}}, "sensors.imu.gyro_noise_rad_s_rt_hz"),
    ({"imu": {"gyro_noise_rad_s_rt_hz": -1e-4}}, "sensors.imu.gyro_noise_rad_s_rt_hz"),
    ({"imu": {"accel_bias_tau_s": "long"}}, "sensors.imu.accel_bias_tau_s"),
    ({"imu": {"magnetometer": True}}, "sensors.imu.magnetometer"),
    ({"baro": {"noise_pa": -0.5}}, "sensors.baro.noise_pa"),
    ({"pitot": {"noise_pa": float("nan")}}, "sensors.pitot.noise_pa"),
    ({"nav": {"rate_hz": 0.0}}, "sensors.nav.rate_hz"),
    ({"nav": {"altitude_sigma_m": -1.0}}, "sensors.nav.altitude_sigma_m"),
    ({"gps": {}}, "sensors.gps"),
])
def test_bad_section_names_field(data, field):
    with pytest.raises(ConfigError, match=rf"^s\.toml: {field}: "):
        SensorParams.from_section(Section(data, source="s.toml", prefix="sensors"))
