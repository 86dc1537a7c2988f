"""Wind field: paper's linear profile (eq. 12), log law, turbulence statistics, gusts."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sitl.config import ConfigError, Section
from sitl.wind import GustParams, TurbulenceParams, WindField, WindParams

DT_S = 1.0 / 250.0


def _field(params, seed=1, dt_s=DT_S):
    return WindField(params, seed=seed, dt_s=dt_s)


def _section(data):
    return Section(data, source="w.toml", prefix="wind")


@pytest.mark.parametrize("beta", [0.015, 0.019, 0.023])
def test_linear_profile_paper_values(beta):
    # Paper: Wx = beta (h - h_i), h_i = 1 m, Wx0 = 0; "0.019 = 19 m/s at h_i + 1000 m".
    wind = _field(WindParams(profile="linear", gradient_per_s=beta))
    for h in (1.0, 10.0, 250.0, 1001.0):
        wn, we, wd = wind.steady_ned(h)
        assert_allclose(wn, beta * (h - 1.0), rtol=1e-12, atol=1e-15)
        assert we == 0.0 and wd == 0.0
        assert wind.steady_gradient_per_s(h) == beta
    assert_allclose(wind.steady_ned(1001.0)[0], 1000.0 * beta, rtol=1e-12)
    # Finite-difference gradient agrees with the oracle.
    h, dh = 300.0, 1e-3
    fd = (wind.steady_ned(h + dh)[0] - wind.steady_ned(h - dh)[0]) / (2 * dh)
    assert_allclose(fd, wind.steady_gradient_per_s(h), rtol=1e-6)


def test_linear_profile_clamp_below_reference():
    clamped = _field(WindParams(profile="linear", gradient_per_s=0.02,
                                reference_height_m=10.0, speed_at_reference_m_s=0.1))
    assert_allclose(clamped.steady_ned(7.0)[0], 0.1 - 0.06, rtol=1e-12)
    assert clamped.steady_ned(0.0) == (0.0, 0.0, 0.0)
    assert clamped.steady_gradient_per_s(0.0) == 0.0
    free = _field(WindParams(profile="linear", gradient_per_s=0.02,
                             reference_height_m=10.0, speed_at_reference_m_s=0.1,
                             clamp_below_reference=False))
    assert_allclose(free.steady_ned(0.0)[0], 0.1 - 0.2, rtol=1e-12)
    assert free.steady_gradient_per_s(0.0) == 0.02


@pytest.mark.parametrize("direction_deg", [0.0, 45.0, 90.0, 180.0, 250.0, -90.0])
def test_direction_is_azimuth_blown_toward(direction_deg):
    params = WindParams(profile="linear", gradient_per_s=0.02,
                        direction_to_rad=math.radians(direction_deg))
    wn, we, wd = _field(params).steady_ned(501.0)
    a = math.radians(direction_deg)
    assert_allclose((wn, we, wd), (10.0 * math.cos(a), 10.0 * math.sin(a), 0.0),
                    atol=1e-12)
    assert_allclose(math.hypot(wn, we), 10.0, rtol=1e-12)


def test_direction_read_in_degrees():
    params = WindParams.from_section(_section({"profile": "linear",
                                               "direction_to_deg": 90.0}))
    assert_allclose(params.direction_to_rad, math.pi / 2, rtol=1e-15)
    wn, we, _ = _field(params).steady_ned(101.0)
    assert abs(wn) < 1e-12 and we > 0.0


def test_log_law_values_and_gradient():
    params = WindParams(profile="log", friction_velocity_m_s=1.0, roughness_length_m=0.03)
    wind = _field(params)
    for h in (0.1, 1.0, 10.0, 500.0):
        assert_allclose(wind.steady_ned(h)[0], (1.0 / 0.4) * math.log(h / 0.03), rtol=1e-12)
        assert_allclose(wind.steady_gradient_per_s(h), 1.0 / (0.4 * h), rtol=1e-12)
    assert_allclose(wind.steady_ned(10.0)[0], 14.5, atol=0.05)    # 2.5 ln(333.3)
    for h in (0.03, 0.01, 0.0, -5.0):
        assert wind.steady_ned(h) == (0.0, 0.0, 0.0)
        assert wind.steady_gradient_per_s(h) == 0.0


def test_none_profile_is_calm():
    wind = _field(WindParams())
    assert wind.wind_ned(3.0, 100.0) == (0.0, 0.0, 0.0)
    wind.advance(DT_S, 40.0)
    assert wind.turbulence_ned == (0.0, 0.0, 0.0)


def _turbulence_run(sigma, length_m, airspeed, dt_s, steps, seed=7):
    params = WindParams(turbulence=TurbulenceParams(intensity_m_s=sigma,
                                                    length_scale_m=length_m))
    wind = _field(params, seed=seed, dt_s=dt_s)
    out = np.empty((steps, 3))
    for k in range(steps):
        wind.advance((k + 1) * dt_s, airspeed)
        out[k] = wind.turbulence_ned
    return out


@pytest.mark.parametrize("dt_s, length_m, airspeed", [
    (DT_S, 2.0, 40.0),     # tau = 0.05 s = 12.5 steps
    (0.1, 20.0, 20.0),     # tau = 1 s = 10 steps
    (0.5, 20.0, 40.0),     # tau = 0.5 s = 1 step: exact discretisation still holds
])
def test_turbulence_stationary_sigma_and_correlation_time(dt_s, length_m, airspeed):
    sigma, steps = 1.5, 60_000
    tau_s = length_m / airspeed
    x = _turbulence_run(sigma, length_m, airspeed, dt_s, steps)
    # Stationary sigma per axis within 10 % (run is >= 5000 correlation times).
    assert_allclose(x.std(axis=0), sigma, rtol=0.10)
    assert_allclose(x.mean(axis=0), 0.0, atol=0.1 * sigma)
    # Autocorrelation at one lag step equals exp(-dt/tau) (first-order Gauss-Markov).
    lag = 1
    rho = np.mean([np.corrcoef(x[:-lag, i], x[lag:, i])[0, 1] for i in range(3)])
    assert_allclose(rho, math.exp(-lag * dt_s / tau_s), atol=0.03)
    # ... and falls to ~1/e after one correlation time where the grid allows.
    lag = round(tau_s / dt_s)
    rho = np.mean([np.corrcoef(x[:-lag, i], x[lag:, i])[0, 1] for i in range(3)])
    assert_allclose(rho, math.exp(-lag * dt_s / tau_s), atol=0.05)


def test_turbulence_deterministic_per_seed():
    a = _turbulence_run(1.0, 200.0, 40.0, DT_S, 500, seed=3)
    b = _turbulence_run(1.0, 200.0, 40.0, DT_S, 500, seed=3)
    c = _turbulence_run(1.0, 200.0, 40.0, DT_S, 500, seed=4)
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)


def test_wind_is_steady_plus_held_turbulence_plus_gusts():
    params = WindParams(profile="linear", gradient_per_s=0.02,
                        turbulence=TurbulenceParams(intensity_m_s=1.0),
                        gusts=(GustParams(start_s=1.0, duration_s=2.0, amplitude_m_s=4.0,
                                          direction_to_rad=math.pi / 2,
                                          vertical_m_s=1.0),))
    wind = _field(params)
    wind.advance(DT_S, 40.0)
    turb = wind.turbulence_ned
    for t, h in ((0.5, 100.0), (2.0, 300.0)):
        steady, gust = wind.steady_ned(h), wind.gust_ned(t)
        expected = tuple(s + u + g for s, u, g in zip(steady, turb, gust))
        assert_allclose(wind.wind_ned(t, h), expected, rtol=1e-12, atol=1e-12)
    assert wind.turbulence_ned == turb     # evaluating does not advance the state


def test_gust_one_minus_cosine_shape():
    gust = GustParams(start_s=10.0, duration_s=4.0, amplitude_m_s=6.0,
                      direction_to_rad=math.radians(30.0), vertical_m_s=2.0)
    wind = _field(WindParams(gusts=(gust,)))
    a = math.radians(30.0)
    peak = wind.gust_ned(12.0)
    assert_allclose(peak, (6.0 * math.cos(a), 6.0 * math.sin(a), -2.0), rtol=1e-12)
    for t in (0.0, 9.999, 10.0, 14.0, 14.001, 100.0):
        assert_allclose(wind.gust_ned(t), (0.0, 0.0, 0.0), atol=1e-12)
    # Quarter points are half the peak; magnitude is maximal at mid-duration.
    assert_allclose(wind.gust_ned(11.0), tuple(0.5 * p for p in peak), rtol=1e-12)
    ts = np.linspace(10.0, 14.0, 401)
    speeds = [math.hypot(*wind.gust_ned(t)[:2]) for t in ts]
    assert ts[int(np.argmax(speeds))] == pytest.approx(12.0)


def test_from_section_reads_turbulence_and_gusts():
    params = WindParams.from_section(_section({
        "profile": "log", "friction_velocity_m_s": 0.8, "roughness_length_m": 0.05,
        "turbulence": {"intensity_m_s": 0.7, "length_scale_m": 150.0},
        "gusts": [{"start_s": 5.0, "duration_s": 3.0, "amplitude_m_s": 8.0,
                   "direction_to_deg": 180.0},
                  {"start_s": 20.0, "duration_s": 1.0, "amplitude_m_s": 0.0,
                   "vertical_m_s": -3.0}],
    }))
    assert params.profile == "log" and params.friction_velocity_m_s == 0.8
    assert params.turbulence == TurbulenceParams(0.7, 150.0)
    assert len(params.gusts) == 2
    assert_allclose(params.gusts[0].direction_to_rad, math.pi, rtol=1e-15)
    assert params.gusts[1].vertical_m_s == -3.0


def test_empty_section_gives_defaults():
    assert WindParams.from_section(_section({})) == WindParams()
    assert WindParams().profile == "none"
    assert WindParams().roughness_length_m == 0.03


@pytest.mark.parametrize("data, field", [
    ({"profile": "cubic"}, "wind.profile"),
    ({"gradient_per_s": -0.01}, "wind.gradient_per_s"),
    ({"direction_to_deg": 400.0}, "wind.direction_to_deg"),
    ({"roughness_length_m": 0.0}, "wind.roughness_length_m"),
    ({"clamp_below_reference": 1}, "wind.clamp_below_reference"),
    ({"beta": 0.02}, "wind.beta"),
    ({"turbulence": {"intensity_m_s": -1.0}}, "wind.turbulence.intensity_m_s"),
    ({"turbulence": {"length_scale_m": 0.0}}, "wind.turbulence.length_scale_m"),
    ({"turbulence": {"sigma": 1.0}}, "wind.turbulence.sigma"),
    ({"gusts": {"start_s": 1.0}}, "wind.gusts"),
    ({"gusts": [{"duration_s": 1.0, "amplitude_m_s": 1.0}]}, r"wind.gusts\[0\].start_s"),
    ({"gusts": [{"start_s": 0.0, "duration_s": 1.0, "amplitude_m_s": 1.0},
                {"start_s": 0.0, "duration_s": 0.0, "amplitude_m_s": 1.0}]},
     r"wind.gusts\[1\].duration_s"),
    ({"gusts": [{"start_s": 0.0, "duration_s": 1.0, "amplitude_m_s": 1.0,
                 "peak": 3.0}]}, r"wind.gusts\[0\].peak"),
])
def test_bad_section_names_field(data, field):
    with pytest.raises(ConfigError, match=rf"^w\.toml: {field}: "):
        WindParams.from_section(_section(data))
