"""6-DOF plant physics against analytic results: polar L/D, work-energy, stall, kinematics."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from sitl.dynamics import euler_from_quat, outputs, quat_from_euler
from sitl.plant import ControlInput, Plant
from sitl.scenario import load_scenario


def trimmed_plant(scenario: str, cl: float) -> Plant:
    """A plant released exactly in the steady glide at lift coefficient ``cl``."""
    sc = load_scenario(scenario)
    af = sc.airframe
    de = af.trim_elevator_rad(cl)
    alpha = af.trim_alpha_rad(cl)
    gamma = -math.atan(af.cd_min / cl + af.k_induced * cl)
    rho, g = sc.atmosphere.density_kg_m3, sc.planet.g_m_s2
    va = math.sqrt(2 * af.mass_kg * g * math.cos(gamma) / (rho * af.wing_area_m2 * cl))
    plant = Plant(sc)
    q = quat_from_euler(0.0, gamma + alpha, 0.0)
    wn, we, wd = plant.wind.wind_ned(0.0, 1500.0)
    plant.state = (0.0, 0.0, -1500.0, va * math.cos(gamma) + wn, we, -va * math.sin(gamma) + wd,
                   *q, 0.0, 0.0, 0.0)
    plant.surfaces = (0.0, de, 0.0)
    plant.set_controls(ControlInput(pitch=-de / af.elevator.limit_rad))
    return plant


def energy_height_m(plant: Plant) -> float:
    out = plant.current_outputs()
    return -plant.state[2] + out.airspeed_m_s ** 2 / (2 * plant.scenario.planet.g_m_s2)


@pytest.mark.parametrize("cl", [0.5, 0.8683, 1.0])
def test_trimmed_glide_from_exact_trim_holds_polar_lift_to_drag(cl):
    plant = trimmed_plant("glide", cl)
    af = plant.af
    for _ in range(250 * 60):
        plant.step()
    out = plant.current_outputs()
    vn, ve, vd = plant.state[3:6]
    assert_allclose(out.cl, cl, rtol=2e-3)
    assert_allclose(math.hypot(vn, ve) / vd, af.lift_to_drag(cl), rtol=2e-3)


def test_perturbed_glide_settles_to_polar_lift_to_drag_within_2_percent():
    """Released off trim (glide scenario: 42 m/s, 6 deg alpha); elevator set for best L/D.

    The phugoid of a L/D 29 glider is barely damped, so the glide ratio is measured with
    the energy height h + Va^2/2g (which the phugoid only exchanges, not dissipates).
    """
    sc = load_scenario("glide")
    af = sc.airframe
    plant = Plant(sc)
    plant.set_controls(ControlInput(pitch=-af.trim_elevator_rad(af.cl_best_glide) / af.elevator.limit_rad))
    for _ in range(250 * 60):
        plant.step()
    x0, he0 = plant.state[0], energy_height_m(plant)
    cls = []
    for _ in range(250 * 150):
        plant.step()
        cls.append(plant.current_outputs().cl)
    ratio = (plant.state[0] - x0) / (he0 - energy_height_m(plant))
    assert_allclose(ratio, af.max_lift_to_drag, rtol=0.02)
    assert_allclose(np.mean(cls), af.cl_best_glide, rtol=0.02)


def _manoeuvre(t_s: float) -> ControlInput:
    return ControlInput(roll=0.3 * math.sin(0.7 * t_s), pitch=0.2 * math.sin(0.31 * t_s) + 0.15,
                        yaw=0.1 * math.cos(0.5 * t_s))


def _energy_residuals(plant: Plant, steps: int, gradient_per_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(dE per step, predicted dE per step by trapezoid of the work-energy rate).

    Both ends of a step are evaluated with the surfaces held over that step.
    """
    m, dt = plant.af.mass_kg, plant.dt_s

    def rate(x) -> tuple[float, float]:
        out = outputs(x, plant.surfaces, plant.af, plant.env, plant.aero_scale())
        van = x[3] - out.wind_ned_m_s[0]
        h_dot = -x[5]
        # dE_air/dt = -D Va - m Va . dW/dt, with dW_n/dt = beta dh/dt (eq. 5 with eq. 12)
        return out.air_energy_j, -out.drag_n * out.airspeed_m_s - m * van * gradient_per_s * h_dot

    d_e, predicted = [], []
    for _ in range(steps):
        plant.set_controls(_manoeuvre(plant.time_us * 1e-6))
        x0 = plant.state
        plant.step()
        assert plant.ended is None
        e0, r0 = rate(x0)
        e1, r1 = rate(plant.state)
        d_e.append(e1 - e0)
        predicted.append(0.5 * dt * (r0 + r1))
    return np.array(d_e), np.array(predicted)


def test_energy_rate_is_minus_drag_power_in_still_air():
    plant = trimmed_plant("glide", 0.8)
    d_e, predicted = _energy_residuals(plant, 250 * 40, 0.0)
    assert np.all(d_e < 0)  # no wind: a glider only loses energy
    scale = np.abs(predicted).mean()
    # trapezoid vs RK4 over 4 ms steps: measured 1.6e-5 and 1e-8
    assert np.abs(d_e - predicted).max() < 2e-4 * scale
    assert_allclose(d_e.sum(), predicted.sum(), rtol=1e-6)


def test_energy_rate_follows_work_energy_relation_with_gradient_term_in_linear_shear():
    sc = load_scenario("paper_shear")
    beta = sc.wind.gradient_per_s
    plant = trimmed_plant("paper_shear", 0.8)
    d_e, predicted = _energy_residuals(plant, 250 * 40, beta)
    # the gradient term matters here: without it the prediction is far off
    scale = np.abs(predicted).mean()
    assert np.abs(d_e - predicted).max() < 2e-4 * scale  # measured 2.1e-5
    assert_allclose(d_e.sum(), predicted.sum(), rtol=1e-6)  # measured 2.4e-8
    _, no_gradient = _energy_residuals(trimmed_plant("paper_shear", 0.8), 250 * 40, 0.0)
    assert abs(no_gradient.sum() - d_e.sum()) > 0.3 * abs(d_e.sum())  # measured 0.72


def test_climbing_into_shear_gains_air_energy_that_still_air_does_not():
    """Upwind (heading 180 deg against a +x wind) climb through the paper's shear."""
    gains = {}
    gamma = math.radians(14.0)
    for scenario in ("paper_shear", "glide"):
        plant = Plant(load_scenario(scenario))
        wn = plant.wind.wind_ned(0.0, 30.0)[0]
        plant.state = (0.0, 0.0, -30.0, -60.0 * math.cos(gamma) + wn, 0.0, -60.0 * math.sin(gamma),
                       *quat_from_euler(0.0, gamma, math.pi), 0.0, 0.0, 0.0)
        e0 = plant.current_outputs().air_energy_j
        for _ in range(250 * 3):
            plant.step()
        gains[scenario] = plant.current_outputs().air_energy_j - e0
    assert gains["glide"] < 0
    assert gains["paper_shear"] > gains["glide"] + 50.0


def test_lift_never_exceeds_cl_max_beyond_stall():
    sc = load_scenario("glide")
    plant = Plant(sc)
    af = sc.airframe
    env, scale = plant.env, plant.aero_scale()
    cls = []
    for alpha_deg in np.linspace(-40, 40, 161):
        q = quat_from_euler(0.0, math.radians(alpha_deg), 0.0)
        x = (0.0, 0.0, -1000.0, 50.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0)
        for de in (-af.elevator.limit_rad, 0.0, af.elevator.limit_rad):
            out = outputs(x, (0.0, de, 0.0), af, env, scale)
            cls.append(out.cl)
            assert af.cl_min - 1e-12 <= out.cl <= af.cl_max + 1e-12
            if abs(math.radians(alpha_deg)) > af.alpha_stall_pos_rad + 0.05 and alpha_deg > 0:
                assert out.stalled
    assert max(cls) == pytest.approx(af.cl_max)
    # past stall the lift falls: at 30 deg it is well below CLmax at zero elevator
    q = quat_from_euler(0.0, math.radians(30.0), 0.0)
    out = outputs((0.0, 0.0, -1000.0, 50.0, 0.0, 0.0, *q, 0, 0, 0), (0, 0, 0), af, env, scale)
    assert out.cl < 0.9 * af.cl_max


def test_full_up_elevator_in_flight_stalls_without_exceeding_cl_max():
    plant = trimmed_plant("glide", 0.8)
    plant.set_controls(ControlInput(pitch=1.0))
    peak, stalled = 0.0, False
    for _ in range(250 * 20):
        plant.step()
        out = plant.current_outputs()
        peak = max(peak, out.cl)
        stalled |= out.stalled
    assert stalled
    assert peak <= plant.af.cl_max + 1e-9


def test_stall_speed_matches_analytic():
    af = load_scenario("glide").airframe
    # sqrt(2 m g / (rho S CLmax)) = 34.7 m/s at the paper's constants
    assert_allclose(af.stall_speed_m_s(0.0137, 3.72), 34.676, rtol=1e-4)
    assert_allclose(af.max_lift_to_drag, 28.944, rtol=1e-4)


@pytest.mark.parametrize("angles", [(0.3, -0.2, 1.0), (-1.2, 0.5, -2.5), (0.0, 1.4, 3.0)])
def test_quaternion_euler_round_trip(angles):
    assert_allclose(euler_from_quat(*quat_from_euler(*angles)), angles, atol=1e-12)


def test_initial_roll_response_matches_roll_damping_and_aileron_power():
    """Over the first 0.3 s of an aileron step the roll rate follows the one-axis model
    dp/dt = Lp p + Lda da(t), Lp = Clp qSb (b/2V)/Ixx, Lda = Clda qSb/Ixx, driven by the
    plant's own (lagged, rate-limited) aileron history; later, adverse yaw and dihedral
    couple in (a high-aspect-ratio glider's strong adverse yaw)."""
    plant = trimmed_plant("glide", 0.6)
    af = plant.af
    out = plant.current_outputs()
    qsb = out.dynamic_pressure_pa * af.wing_area_m2 * af.span_m
    lp = af.croll_p * qsb * af.span_m / (2 * out.airspeed_m_s) / af.inertia_kg_m2[0]
    lda = af.croll_aileron_per_rad * qsb / af.inertia_kg_m2[0]
    plant.set_controls(ControlInput(roll=0.25, pitch=plant.command.pitch))
    p_model = 0.0
    for _ in range(75):
        plant.step()
        da = plant.surfaces[0]
        decay = math.exp(lp * plant.dt_s)
        p_model = p_model * decay + (decay - 1.0) / lp * lda * da
    assert plant.state[10] > 0.0  # positive aileron rolls right
    assert_allclose(plant.state[10], p_model, rtol=0.05)


def test_ground_contact_ends_the_flight_and_says_so():
    plant = trimmed_plant("glide", 0.8)
    plant.state = plant.state[:2] + (-5.0,) + plant.state[3:]
    plant.set_controls(ControlInput(pitch=-1.0))
    for _ in range(250 * 10):
        plant.step()
        if plant.ended:
            break
    assert plant.ended and plant.ended.startswith("ground contact")
    t = plant.time_us
    plant.step()
    assert plant.time_us == t  # the flight stays ended


def test_actuators_honour_rate_and_travel_limits():
    plant = trimmed_plant("glide", 0.8)
    af = plant.af
    plant.surfaces = (0.0, 0.0, 0.0)
    plant.set_controls(ControlInput(roll=5.0, pitch=-5.0, yaw=float("nan")))
    history = []
    for _ in range(250):
        plant.step()
        history.append(plant.surfaces)
    h = np.array(history)
    assert np.abs(np.diff(h[:, 0])).max() <= af.aileron.rate_rad_s * plant.dt_s + 1e-12
    assert_allclose(h[-1, 0], af.aileron.limit_rad)
    assert_allclose(h[-1, 1], af.elevator.limit_rad)  # nose-down command, TE down
    assert h[-1, 2] == 0.0  # a non-finite command is treated as neutral


def test_surfaces_stay_neutral_until_controls_are_active_during_deployment():
    plant = Plant(load_scenario("deploy"))
    plant.set_controls(ControlInput(roll=1.0, pitch=1.0, yaw=1.0))
    af = plant.af
    while plant.time_us * 1e-6 < af.controls_active_s - 0.01:
        plant.step()
        assert plant.surfaces == (0.0, 0.0, 0.0)
    for _ in range(50):
        plant.step()
    assert plant.surfaces[0] > 0.0
