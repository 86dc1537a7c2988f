"""State estimator against the plant: realistic sensors in, ground truth as the oracle.

Three flights are flown once per module (sim time, ~400 s in all):

* ``deploy``: the paper's release (stowed at 100 m/s, inflation, big phugoid), open loop,
  log wind profile with turbulence, Glenn atmosphere;
* ``shear``: ``paper_shear`` (linear shear 0.023 1/s) started at 700 m, in the Glenn
  atmosphere (the shipped file holds rho at 0.0137 while its pressure and temperature
  follow Glenn, so a pitot/baro TAS is 2.5 % off there by construction), S-turns of
  +-20 deg bank held by a test-side loop on truth, slight nose-up trim;
* ``calm``: the ``glide`` scenario (no wind) in the Glenn atmosphere, same S-turns.

Samples reach the estimator exactly as the HIL wire carries them (float32 SI fields,
pressures in hPa, nav fix as lat/lon degE7 on the scenario sphere, altitude mm, velocity
cm/s).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flight_sw.est_gradient import WindGradientEstimator
from flight_sw.estimator import PARAMS, Estimator
from flight_sw.params import ParamStore
from flight_sw.types import AirData, ImuSample, NavFix, SensorSample
from sitl.plant import ControlInput, Plant
from sitl.scenario import SCENARIO_DIR, load_scenario
from sitl.sensors import ImuParams, NavFixParams

#: one xdist worker runs this file: its module fixtures (recorded flights, stacks) are built once
pytestmark = pytest.mark.xdist_group(__name__)

AIRFRAME = SCENARIO_DIR.parent / "airframes" / "mars_sailplane.toml"


# -- harness ----------------------------------------------------------------------------
def _f32(x: float) -> float:
    return float(np.float32(x))


def wire_sample(plant: Plant, frame) -> SensorSample:
    """A plant SensorFrame as the flight software decodes it from HIL_SENSOR/HIL_GPS."""
    t = frame.time_us
    imu = ImuSample(t, tuple(_f32(a) for a in frame.accel_body_m_s2),
                    tuple(_f32(g) for g in frame.gyro_body_rad_s))
    air = AirData(t, _f32(frame.abs_pressure_pa / 100.0) * 100.0,
                  _f32(frame.diff_pressure_pa / 100.0) * 100.0,
                  _f32(frame.temperature_k - 273.15) + 273.15, _f32(frame.pressure_alt_m))
    nav = None
    if frame.nav is not None:
        n, e, d = frame.nav.pos_ned_m
        lat, lon = plant.lat_lon_rad(n, e)
        nav = NavFix(t, math.radians(round(math.degrees(lat) * 1e7) / 1e7),
                     math.radians(round(math.degrees(lon) * 1e7) / 1e7),
                     round(-d * 1000.0) / 1000.0,
                     tuple(round(v * 100.0) / 100.0 for v in frame.nav.vel_ned_m_s))
    return SensorSample(imu, air, nav)


def variant(tmp_path: Path, name: str, **edits: str) -> Path:
    """A shipped scenario with line edits (old -> new), airframe path made absolute."""
    text = (SCENARIO_DIR / f"{name}.toml").read_text()
    text = text.replace('airframe = "../airframes/mars_sailplane.toml"', f'airframe = "{AIRFRAME}"')
    for old, new in edits.values():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / f"{name}_variant.toml"
    path.write_text(text)
    return path


def s_turns(t_s: float, truth) -> ControlInput:
    """Test-side bank hold on truth: +-20 deg alternating every 20 s."""
    target = 0.35 if int(t_s // 20) % 2 else -0.35
    roll = 2.0 * (target - truth.euler_rad[0]) - 0.5 * truth.rates_body_rad_s[0]
    return ControlInput(roll=max(-1.0, min(1.0, roll)), pitch=0.12)


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Flight:
    """Per-step estimate and truth arrays of one flight."""

    def __init__(self, scenario, duration_s: float, control=None) -> None:
        plant = Plant(scenario)
        est = Estimator(ParamStore(PARAMS))
        self.samples: list[SensorSample] = []
        rows, self.estimates = [], []
        elapsed = 0.0
        for k in range(int(duration_s * 250)):
            tr = plant.truth()
            s = wire_sample(plant, plant.sample_sensors())
            self.samples.append(s)
            t0 = time.perf_counter()
            e = est.update(s)
            elapsed += time.perf_counter() - t0
            self.estimates.append(e)
            out = tr.out
            rows.append((k / 250.0, e.aligned,
                         *(wrap(a - b) for a, b in zip(e.euler_rad, tr.euler_rad)),
                         *e.attitude_sigma_rad,
                         math.dist(e.vel_ned_m_s, tr.vel_ned_m_s),
                         math.dist(e.pos_ned_m, tr.pos_ned_m),
                         e.airspeed_m_s - out.airspeed_m_s,
                         math.dist(e.wind_ned_m_s[:2], out.wind_ned_m_s[:2]),
                         e.wind_sigma_m_s, e.load_factor - out.load_factor,
                         e.total_energy_j, out.air_energy_j, e.energy_rate_w,
                         e.wind_gradient_per_s, e.wind_gradient_sigma_per_s,
                         e.alt_m + tr.pos_ned_m[2]))
            if control is not None:
                plant.set_controls(control(k / 250.0, tr))
            plant.step()
            assert plant.ended is None, plant.ended
        self.us_per_update = elapsed / len(rows) * 1e6
        a = np.array(rows, dtype=float)
        (self.t, self.aligned, self.droll, self.dpitch, self.dyaw, self.sroll, self.spitch,
         self.syaw, self.dvel, self.dpos, self.dtas, self.dwind, self.swind, self.dload,
         self.energy, self.energy_true, self.energy_rate, self.beta, self.sbeta,
         self.dalt) = a.T
        self.estimator = est

    def after(self, t_s: float) -> np.ndarray:
        return self.t >= t_s


@pytest.fixture(scope="module")
def deploy() -> Flight:
    return Flight(load_scenario("deploy"), 150.0)


@pytest.fixture(scope="module")
def shear(tmp_path_factory) -> Flight:
    path = variant(tmp_path_factory.mktemp("shear"), "paper_shear",
                   alt=("altitude_m = 200.0", "altitude_m = 700.0"),
                   atm=('model = "constant"\ndensity_kg_m3 = 0.0137', 'model = "mars_glenn"'))
    return Flight(load_scenario(path), 150.0, s_turns)


@pytest.fixture(scope="module")
def calm(tmp_path_factory) -> Flight:
    path = variant(tmp_path_factory.mktemp("calm"), "glide",
                   atm=('model = "constant"\ndensity_kg_m3 = 0.0137', 'model = "mars_glenn"'))
    return Flight(load_scenario(path), 100.0, s_turns)


def deg(x) -> float:
    return math.degrees(float(np.max(np.abs(x))))


# -- parameters -------------------------------------------------------------------------
def test_params_are_declared_once_with_units_and_match_the_sensor_grade():
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names))
    assert all(p.unit is not None and p.description for p in PARAMS)
    store = ParamStore(PARAMS)
    imu, nav = ImuParams.preset("low_cost_mems"), NavFixParams()
    assert store["EST_GYR_NSD"] == imu.gyro_noise_rad_s_rt_hz
    assert store["EST_GYR_BWALK"] == imu.gyro_bias_walk_rad_s2_rt_hz
    assert store["EST_ACC_NSD"] == imu.accel_noise_m_s2_rt_hz
    assert store["EST_ACC_BWALK"] == imu.accel_bias_walk_m_s3_rt_hz
    assert store["EST_GYR_B0"] >= imu.gyro_bias_initial_sigma_rad_s
    assert store["EST_ACC_B0"] >= imu.accel_bias_initial_sigma_m_s2
    assert store["EST_NAV_POS_SD"] == nav.position_sigma_m
    assert store["EST_NAV_VEL_SD"] == nav.velocity_sigma_m_s
    assert store["ENV_G"] == 3.72 and store["ENV_R_PLANET"] == 3_389_500.0


# -- accuracy in flight -----------------------------------------------------------------
def test_deploy_aligns_and_tracks_truth(deploy):
    f = deploy
    t_aligned = f.t[np.argmax(f.aligned > 0)]
    assert f.aligned.any() and t_aligned < 10.0, t_aligned
    w = f.after(20.0)
    assert np.all(f.aligned[w] > 0)
    # tilt floor: a horizontal accel bias b is indistinguishable from a tilt b/g in
    # straight flight (low_cost_mems stationary sigma 0.08 m/s^2 on Mars: 1.2 deg)
    assert deg(f.droll[w]) < 2.5 and deg(f.dpitch[w]) < 2.5
    assert deg(f.dyaw[w]) < 5.0
    assert np.max(f.dvel[w]) < 0.5
    assert np.max(f.dpos[w]) < 10.0
    assert np.max(np.abs(f.dalt[w])) < 6.0
    assert np.max(np.abs(f.dtas[f.after(1.0)])) < 1.0
    # load factor from the raw accelerometer: 0.017 per-sample noise (4e-3/sqrt(4 ms)/g)
    assert np.max(np.abs(f.dload[f.after(1.0)])) < 0.1
    assert np.sqrt(np.mean(f.dload[f.after(1.0)] ** 2)) < 0.025


def test_deploy_attitude_sigma_is_honest(deploy):
    f = deploy
    w = f.after(20.0)
    for err, sig in ((f.droll, f.sroll), (f.dpitch, f.spitch), (f.dyaw, f.syaw)):
        assert np.mean(np.abs(err[w]) < 3.0 * sig[w]) > 0.95


def test_deploy_wind_converges(deploy):
    """Crosswind accuracy is heading accuracy times airspeed (~1.6 m/s per deg at 90 m/s)."""
    f = deploy
    assert np.max(f.dwind[f.after(90.0)]) < 2.0
    assert np.sqrt(np.mean(f.dwind[f.after(90.0)] ** 2)) < 1.0
    assert np.mean(f.dwind[f.after(20.0)] < 3.0 * f.swind[f.after(20.0)]) > 0.95


def test_turning_flight_in_shear_tracks_truth(shear):
    f = shear
    w = f.after(30.0)       # the first bank reversal (20 s) completes tilt/bias separation
    assert np.all(f.aligned[w] > 0)
    assert deg(f.droll[w]) < 2.0 and deg(f.dpitch[w]) < 2.0 and deg(f.dyaw[w]) < 3.0
    assert np.max(f.dvel[w]) < 0.5 and np.max(f.dpos[w]) < 10.0
    assert np.max(np.abs(f.dtas[f.after(1.0)])) < 1.0
    wind = f.after(40.0)
    assert np.sqrt(np.mean(f.dwind[wind] ** 2)) < 1.0 and np.max(f.dwind[wind]) < 2.0


def test_wind_gradient_in_shear_within_two_sigma_and_useful(shear):
    beta, sigma = shear.beta[-1], shear.sbeta[-1]
    assert sigma < 0.005
    assert abs(beta - 0.023) < 2.0 * sigma, (beta, sigma)
    # after a minute of descending S-turns it is already within 2 sigma
    w = shear.after(60.0)
    assert np.all(np.abs(shear.beta[w] - 0.023) < 2.0 * shear.sbeta[w])


def test_wind_gradient_in_calm_air_is_consistent_with_zero(calm):
    beta, sigma = calm.beta[-1], calm.sbeta[-1]
    assert sigma < 0.01
    assert abs(beta) < 2.0 * sigma, (beta, sigma)
    assert np.sqrt(np.mean(calm.dwind[calm.after(30.0)] ** 2)) < 1.0


def test_energy_and_its_rate(shear):
    f = shear
    w = f.after(20.0)
    # m g h + m Va^2 / 2 with the estimator's h and Va vs the plant's air energy
    assert np.max(np.abs(f.energy[w] - f.energy_true[w])) < 0.02 * np.max(f.energy_true)
    # the filtered rate against the truth rate over 2 s (difference of the truth energy)
    idx = np.nonzero(w)[0][::500]
    true_rate = (f.energy_true[idx + 250] - f.energy_true[idx - 250]) / 2.0
    assert np.sqrt(np.mean((f.energy_rate[idx] - true_rate) ** 2)) < 25.0


# -- gradient estimator alone -----------------------------------------------------------
def test_gradient_sigma_stays_large_without_altitude_excitation():
    g = WindGradientEstimator(1.0, 120.0, 5.0, 0.05)
    rng = np.random.default_rng(0)
    for _ in range(600):
        g.update(500.0 + rng.normal(0.0, 0.5), 10.0 + rng.normal(0.0, 0.3), 0.0, 0.3)
    assert g.sigma_per_s > 0.02


def test_gradient_recovers_a_synthetic_shear():
    g = WindGradientEstimator(1.0, 120.0, 5.0, 0.05)
    rng = np.random.default_rng(1)
    for k in range(400):
        h = 500.0 + 40.0 * math.sin(2 * math.pi * k / 50.0)
        w = 0.02 * (h - 1.0) + rng.normal(0.0, 0.3)
        g.update(h, w * math.cos(0.5), w * math.sin(0.5), 0.3)
    assert abs(g.beta_per_s - 0.02) < 2.0 * g.sigma_per_s
    assert g.sigma_per_s < 0.005


# -- interface behaviour ----------------------------------------------------------------
def test_determinism(deploy):
    runs = []
    for _ in range(2):
        est = Estimator(ParamStore(PARAMS))
        runs.append([est.update(s) for s in deploy.samples[:5000]])
    assert runs[0] == runs[1]
    assert runs[0][-1] == deploy.estimates[4999]


def test_nav_frame_lat_lon_alt_consistent(deploy):
    est = deploy.estimator
    lat0, lon0, alt0 = est.origin()
    e = deploy.estimates[-1]
    r = 3_389_500.0
    assert e.lat_rad == pytest.approx(lat0 + e.pos_ned_m[0] / r, abs=1e-12)
    assert e.lon_rad == pytest.approx(lon0 + e.pos_ned_m[1] / (r * math.cos(lat0)), abs=1e-12)
    assert e.alt_m == -e.pos_ned_m[2]
    assert alt0 == pytest.approx(1800.0, abs=20.0)
    assert e.total_energy_j == pytest.approx(5.5 * (3.72 * e.alt_m + 0.5 * e.airspeed_m_s ** 2))


def test_nav_timeout(deploy):
    est = Estimator(ParamStore(PARAMS, {"EST_NAV_TMO": 1.0}))
    for s in deploy.samples[:2500]:
        est.update(s)
    valid = [est.update(replace(s, nav=None)).nav_valid for s in deploy.samples[2500:3500]]
    assert valid[0] and not valid[-1]
    assert sum(valid) == pytest.approx(250, abs=60)     # ~1 s of 4 s
    after = [est.update(s).nav_valid for s in deploy.samples[3500:3800]]
    assert after[-1]


def test_bad_samples_are_counted_and_do_not_crash(deploy):
    clean = deploy.estimates[7499]
    est = Estimator(ParamStore(PARAMS))
    bad = {1000: "imu", 2000: "pressure", 3000: "nav", 4000: "temp", 5000: "dp", 6000: "back"}
    nan = float("nan")
    for k, s in enumerate(deploy.samples[:7500]):
        kind = bad.get(k)
        if kind == "imu":
            s = replace(s, imu=replace(s.imu, gyro_body_rad_s=(nan, 0.0, 0.0)))
        elif kind == "pressure":
            s = replace(s, air=replace(s.air, abs_pressure_pa=0.0))
        elif kind == "temp":
            s = replace(s, air=replace(s.air, temperature_k=float("inf")))
        elif kind == "dp":
            s = replace(s, air=replace(s.air, diff_pressure_pa=nan))
        elif kind == "nav":
            s = replace(s, nav=NavFix(s.time_us, nan, 0.0, 0.0, (0.0, 0.0, 0.0)))
        e = est.update(s)
        if kind == "back":
            e = est.update(deploy.samples[k - 5])       # a stale stamp
        assert all(math.isfinite(x) for x in (*e.euler_rad, *e.pos_ned_m, e.airspeed_m_s,
                                              e.density_kg_m3, e.energy_rate_w))
    c = est.counters
    assert c["bad_imu"] == 1 and c["bad_air"] == 3 and c["bad_nav"] == 1
    assert c["stale_stamp"] == 1
    assert math.dist(e.pos_ned_m, clean.pos_ned_m) < 2.0
    assert abs(wrap(e.euler_rad[2] - clean.euler_rad[2])) < math.radians(1.0)
    # a pitot reading 60 Pa below the last (HM_DP_JUMP) is rejected: the airspeed is held
    s = deploy.samples[7500]
    e = est.update(replace(s, air=replace(s.air, diff_pressure_pa=-0.3)))
    assert e.airspeed_m_s == pytest.approx(clean.airspeed_m_s, abs=2.0) and c["bad_air"] == 4
    # a negative pitot reading is clamped, not rooted
    s = deploy.samples[0]
    e = Estimator(ParamStore(PARAMS)).update(replace(s, air=replace(s.air, diff_pressure_pa=-0.3)))
    assert e.airspeed_m_s == 0.0 and e.dynamic_pressure_pa == 0.0


def test_before_the_first_fix_nothing_is_claimed(deploy):
    est = Estimator(ParamStore(PARAMS))
    e = est.update(replace(deploy.samples[0], nav=None))
    assert not e.aligned and not e.nav_valid and est.origin() is None
    assert e.airspeed_m_s == pytest.approx(100.0, abs=1.0)
