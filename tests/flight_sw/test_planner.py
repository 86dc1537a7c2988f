"""Dynamic-soaring planner: the paper's claims, constraints, an independent integrator,
reliability from many starts, warm start, the imaging window and the sign conventions."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from flight_sw.app import all_params
from flight_sw.params import ParamStore
from flight_sw.soaring import planner as pl
from flight_sw.soaring.planner import PlanOptions, initial_guess, plan_cycle, plan_min_gradient
from flight_sw.soaring.pointmass import (LinearShear, PointMass, casadi_rhs, derivative, energy_rate_w,
                                         load_factor, total_energy_j)

MODEL = PointMass()  # the paper's Table 4, Mars density 0.0137 kg/m^3 and g 3.72 m/s^2
N = 50
OPTS = PlanOptions(nodes=N)


@pytest.fixture(scope="module")
def cycles():
    return {beta: plan_cycle(MODEL, beta, OPTS) for beta in (0.0, 0.015, 0.019, 0.023)}


@pytest.fixture(scope="module")
def min_cycle():
    return plan_min_gradient(MODEL, OPTS)


@pytest.fixture(scope="module")
def imaging_cycle():
    return plan_cycle(MODEL, 0.023, replace(OPTS, imaging=True))


# -- the paper's claims ------------------------------------------------------------------


def test_paper_gradients_0015_loses_energy_and_0023_gains(cycles):
    assert all(cycles[b].converged for b in (0.015, 0.019, 0.023))
    assert cycles[0.015].energy_gain_J < -500.0
    assert cycles[0.023].energy_gain_J > 3000.0
    # more shear, more gain and a higher, longer cycle (paper Fig. 9)
    gains = [cycles[b].energy_gain_J for b in (0.015, 0.019, 0.023)]
    tops = [cycles[b].h_max_m for b in (0.015, 0.019, 0.023)]
    assert gains == sorted(gains) and tops == sorted(tops)


def test_at_0015_soaring_still_halves_the_power_lost_by_the_best_steady_glide():
    """Mean gain objective: the best cycle at 0.015 1/s loses energy, but at half the rate of
    gliding at minimum sink (which, with CLmax below the minimum-sink CL, is at CLmax)."""
    c = plan_cycle(MODEL, 0.015, replace(OPTS, objective="rate"))
    cl = MODEL.cl_max
    va = math.sqrt(MODEL.weight_n / (0.5 * MODEL.rho_kg_m3 * MODEL.wing_area_m2 * cl))
    glide_power_w = MODEL.weight_n * va * (MODEL.cd0 + MODEL.k * cl * cl) / cl
    assert c.converged and c.h_max_m > 100.0
    assert -0.6 * glide_power_w < c.mean_power_w < 0.0


def test_min_gradient_lies_strictly_between_0015_and_0019_and_is_energy_neutral(min_cycle):
    c = min_cycle
    assert c.converged and c.objective == "min_gradient"
    assert 0.015 < c.beta < 0.019
    assert_allclose(c.va[-1], c.va[0], atol=1e-6)
    assert_allclose([c.gamma[-1], c.psi[-1], c.h[-1]], [c.gamma[0], c.psi[0], c.h[0]], atol=1e-6)
    assert abs(c.energy_gain_J) < 1e-3


@pytest.mark.parametrize("beta_start", [0.012, 0.023])
def test_min_gradient_is_the_same_from_other_starting_gradients(min_cycle, beta_start):
    c = plan_min_gradient(MODEL, OPTS, beta_start=beta_start)
    assert c.converged
    assert_allclose(c.beta, min_cycle.beta, rtol=1e-5)
    assert_allclose(c.period_s, min_cycle.period_s, rtol=1e-3)


def test_min_gradient_agrees_with_the_maximum_gain_problem(min_cycle):
    """Just below beta_min the best cycle loses energy, just above it gains."""
    below = plan_cycle(MODEL, 0.97 * min_cycle.beta, OPTS)
    above = plan_cycle(MODEL, 1.03 * min_cycle.beta, OPTS)
    assert below.converged and above.converged
    assert below.energy_gain_J < 0.0 < above.energy_gain_J


# -- constraints and dynamics at every node ------------------------------------------------


def _all_cases(cycles, min_cycle, imaging_cycle):
    return [cycles[0.015], cycles[0.023], min_cycle, imaging_cycle]


def test_converged_cycles_satisfy_every_constraint_at_every_node(cycles, min_cycle, imaging_cycle):
    tol = 1e-6
    for c in _all_cases(cycles, min_cycle, imaging_cycle):
        o = c.options
        assert c.converged, c.status
        assert np.all(c.cl >= MODEL.cl_min - tol) and np.all(c.cl <= MODEL.cl_max + tol)          # eq. 7
        assert np.all(np.abs(load_factor(MODEL, c.va, c.cl)) <= MODEL.n_max + tol)                 # eq. 8
        assert np.all(np.abs(c.phi) <= o.phi_max + tol)                                           # eq. 10
        assert np.all(c.psi >= o.psi_min - tol) and np.all(c.psi <= o.psi_max + tol)              # eq. 11
        assert np.all(c.h >= o.h_min - tol)
        assert np.all(c.va >= o.va_min - tol) and np.all(c.va <= o.va_max + tol)
        assert np.all(np.abs(c.gamma) <= o.gamma_max + tol)
        assert o.t_min - tol <= c.period_s <= o.t_max + tol
        # one cycle: climb to a single top, descend back; periodic gamma, psi and controls
        top = c.nodes
        assert_allclose(c.t[top], c.climb_s)
        assert np.all(c.gamma[: top + 1] >= -tol) and np.all(c.gamma[top:] <= tol)
        assert_allclose([c.h[0], c.h[-1]], [o.h_min, o.h_min], atol=tol)
        assert_allclose([c.gamma[-1], c.psi[-1], c.cl[-1], c.phi[-1]], [c.gamma[0], c.psi[0], c.cl[0], c.phi[0]],
                        atol=tol)


def test_collocated_states_satisfy_the_numpy_model(cycles, min_cycle, imaging_cycle):
    """Hermite–Simpson defects recomputed with the numpy right-hand side (not CasADi's)."""
    for c in _all_cases(cycles, min_cycle, imaging_cycle):
        wind = LinearShear(c.beta)
        f = np.array([derivative([0, 0, -h, va, g, p], [cl, phi], MODEL, wind)
                      for h, va, g, p, cl, phi in zip(c.h, c.va, c.gamma, c.psi, c.cl, c.phi)])
        rates = np.column_stack([-f[:, 2], f[:, 3], f[:, 4], f[:, 5]])
        s = np.column_stack([c.h, c.va, c.gamma, c.psi])
        scale = np.array([100.0, 10.0, 0.1, 0.1])
        for k in range(c.nodes):
            a, m, b = 2 * k, 2 * k + 1, 2 * k + 2
            dt = c.t[b] - c.t[a]
            simpson = s[b] - s[a] - dt / 6 * (rates[a] + 4 * rates[m] + rates[b])
            midpoint = s[m] - 0.5 * (s[a] + s[b]) - dt / 8 * (rates[a] - rates[b])
            assert np.all(np.abs(simpson) / scale < 1e-5) and np.all(np.abs(midpoint) / scale < 1e-5), k


@pytest.mark.parametrize("beta", [0.019, 0.023])
def test_open_loop_scipy_integration_reproduces_the_planned_energy_gain(cycles, beta):
    c = cycles[beta]
    wind = LinearShear(beta, c.options.h_ref, c.options.w0)

    def rhs(t, state):
        cl, phi = c.controls_at(t)
        return derivative(state, [cl, phi], MODEL, wind)

    sol = solve_ivp(rhs, (0.0, c.period_s), c.initial_state(), method="DOP853", rtol=1e-10, atol=1e-8,
                    max_step=c.period_s / c.nodes / 4)
    assert sol.success
    end = sol.y[:, -1]
    gain = total_energy_j(MODEL, -end[2], end[3]) - total_energy_j(MODEL, c.h[0], c.va[0])
    assert_allclose(gain, c.energy_gain_J, rtol=0.01)
    assert abs(-end[2] - c.h[-1]) < 5.0 and abs(end[0] - c.x[-1]) < 10.0  # and it flew the planned path


# -- reliability and warm start ------------------------------------------------------------


@pytest.mark.parametrize("beta", [0.019, 0.023])
def test_default_start_and_very_different_guesses_reach_the_same_best_cycle(beta):
    opts = PlanOptions(nodes=40)
    best = plan_cycle(MODEL, beta, opts)
    assert best.converged and best.start == "cold" and best.energy_gain_J > 0.0
    level = initial_guess(MODEL, beta, opts, height_m=0.1, period_s=60.0, va_bottom_m_s=40.0)
    guesses = [level, initial_guess(MODEL, beta, opts, height_m=5.0, period_s=12.0, va_bottom_m_s=36.0)]
    for seed in range(4):
        rng = np.random.default_rng(seed)
        guesses.append(initial_guess(MODEL, beta, opts, height_m=rng.uniform(20, 2500), period_s=rng.uniform(15, 300),
                                     va_bottom_m_s=rng.uniform(36, 120), rng=rng, noise=0.1))
    for guess in guesses:
        c = plan_cycle(MODEL, beta, opts, guess=guess)
        assert c.converged and c.start == "guess"  # from the guess itself, not the cold fallback
        assert_allclose(c.energy_gain_J, best.energy_gain_J, rtol=1e-3)
        assert_allclose(c.period_s, best.period_s, rtol=1e-2)


def test_warm_start_converges_in_fewer_iterations_to_the_same_cycle():
    opts = PlanOptions(nodes=N)
    cold = plan_cycle(MODEL, 0.019, opts)
    from_analytic = plan_cycle(MODEL, 0.019, opts, guess=initial_guess(MODEL, 0.019, opts))
    previous = plan_cycle(MODEL, 0.019 * 1.02, opts)
    warm = plan_cycle(MODEL, 0.019, opts, guess=previous)
    assert warm.converged and warm.start == "guess"
    assert warm.iterations < from_analytic.iterations / 2 and warm.iterations < cold.iterations / 4
    assert_allclose(warm.energy_gain_J, cold.energy_gain_J, rtol=1e-4)
    assert_allclose(warm.period_s, cold.period_s, rtol=1e-4)
    # from a cycle planned for another density (onboard: a new estimate each cycle)
    denser = replace(MODEL, rho_kg_m3=1.03 * MODEL.rho_kg_m3)
    replanned = plan_cycle(denser, 0.019, opts, guess=cold)
    assert replanned.converged and replanned.iterations < from_analytic.iterations / 2
    assert_allclose(replanned.energy_gain_J, plan_cycle(denser, 0.019, opts).energy_gain_J, rtol=1e-4)
    # from a cycle of another resolution (onboard: a coarse plan refined)
    coarse = plan_cycle(MODEL, 0.019, PlanOptions(nodes=20))
    refined = plan_cycle(MODEL, 0.019, opts, guess=coarse)
    assert refined.converged and refined.nodes == N
    assert_allclose(refined.energy_gain_J, cold.energy_gain_J, rtol=1e-4)


def test_min_gradient_warm_starts_from_a_cycle(min_cycle, cycles):
    warm = plan_min_gradient(MODEL, OPTS, guess=cycles[0.019])
    assert warm.converged and warm.start == "guess"
    assert_allclose(warm.beta, min_cycle.beta, rtol=1e-5)


# -- imaging window ------------------------------------------------------------------------


def test_imaging_window_bounds_bank_and_body_rates_around_the_top(cycles, imaging_cycle):
    c, o = imaging_cycle, imaging_cycle.options
    assert c.converged
    start, end = c.imaging_window_s
    assert start < c.climb_s < end
    assert_allclose(end - start, o.imaging_fraction * c.period_s, rtol=0.05)
    inside = (c.t >= start - 1e-9) & (c.t <= end + 1e-9)
    p, q, r = c.body_rates()
    assert np.all(np.abs(c.phi[inside]) <= o.imaging_phi_max + 1e-6)
    for rate in (p, q, r):
        assert np.all(np.abs(rate[inside]) <= o.imaging_rate_max + 1e-6)
    # the unconstrained cycle banks hard at the top: the constraint is what changed it
    free = cycles[0.023]
    near_top = np.abs(free.t - free.climb_s) <= 0.5 * (end - start)
    assert np.max(np.abs(free.phi[near_top])) > o.imaging_phi_max + 0.3
    # it costs energy but the cycle still gains at 0.023 1/s
    assert 0.0 < c.energy_gain_J < free.energy_gain_J


def test_rate_limits_bound_the_control_rates_between_points(cycles):
    limits = replace(OPTS, phi_rate_max=0.05, cl_rate_max=0.05)
    c = plan_cycle(MODEL, 0.023, limits)
    assert c.converged
    dt = np.diff(c.t)
    assert np.max(np.abs(np.diff(c.phi)) / dt) <= 0.05 + 1e-6
    assert np.max(np.abs(np.diff(c.cl)) / dt) <= 0.05 + 1e-6
    free = cycles[0.023]
    assert np.max(np.abs(np.diff(free.phi)) / np.diff(free.t)) > 0.06  # the limit is active
    assert 0.0 < c.energy_gain_J < free.energy_gain_J


def test_a_ceiling_bounds_the_cycle_and_costs_gain(cycles):
    free = cycles[0.023]
    top = float(np.max(free.h))
    ceiling = OPTS.h_min + 0.7 * (top - OPTS.h_min)
    c = plan_cycle(MODEL, 0.023, replace(OPTS, h_max=ceiling))
    assert c.converged
    assert float(np.max(c.h)) <= ceiling + 1e-3 < top  # the ceiling is active (IPOPT tolerance)
    assert 0.0 < c.energy_gain_J < free.energy_gain_J
    with pytest.raises(ValueError, match="h_min < h_max"):
        PlanOptions(h_min=100.0, h_max=100.0)


# -- sign conventions ----------------------------------------------------------------------


def test_without_shear_every_cycle_loses_the_drag_work(cycles):
    c = cycles[0.0]
    assert c.converged and c.energy_gain_J < 0.0
    qs = 0.5 * MODEL.rho_kg_m3 * MODEL.wing_area_m2 * c.va ** 2
    power = (MODEL.cd0 + MODEL.k * c.cl ** 2) * qs * c.va
    drag_work = sum((c.t[2 * k + 2] - c.t[2 * k]) / 6 * (power[2 * k] + 4 * power[2 * k + 1] + power[2 * k + 2])
                    for k in range(c.nodes))
    assert_allclose(c.energy_gain_J, -drag_work, rtol=2e-3)


def _level_cl(va):
    return MODEL.weight_n / (0.5 * MODEL.rho_kg_m3 * MODEL.wing_area_m2 * va ** 2)


def test_signs_climb_decelerates_level_flight_holds_right_bank_turns_right():
    still = LinearShear(0.0)
    va = 50.0
    climb = derivative([0, 0, -100, va, math.radians(10), 0.0], [_level_cl(va), 0.0], MODEL, still)
    assert climb[2] < 0.0 and climb[3] < -MODEL.g_m_s2 * math.sin(math.radians(10)) + 1e-9  # z down: climbing
    dive = derivative([0, 0, -100, va, math.radians(-10), 0.0], [_level_cl(va), 0.0], MODEL, still)
    assert dive[3] > 0.0
    level = derivative([0, 0, -100, va, 0.0, 0.3], [_level_cl(va), 0.0], MODEL, still)
    assert_allclose(level[4], 0.0, atol=1e-12)  # L = m g holds gamma (the paper's eq. 4 signs would not)
    assert_allclose(level[:2], [va * math.cos(0.3), va * math.sin(0.3)])  # psi from x toward y
    turn = derivative([0, 0, -100, va, 0.0, 0.0], [_level_cl(va) * 2, math.radians(60)], MODEL, still)
    assert turn[5] > 0.0 and abs(turn[4]) < 1e-12  # right wing down turns toward +y; 2 g at 60 deg is level
    left = derivative([0, 0, -100, va, 0.0, 0.0], [_level_cl(va) * 2, math.radians(-60)], MODEL, still)
    assert_allclose(left[5], -turn[5])


def test_shear_pays_climbing_into_the_wind_and_costs_climbing_downwind():
    shear = LinearShear(0.02, h_ref_m=1.0, w0_m_s=0.0)
    va, gamma, cl = 50.0, math.radians(30), 0.5
    drag_power = (MODEL.cd0 + MODEL.k * cl ** 2) * 0.5 * MODEL.rho_kg_m3 * MODEL.wing_area_m2 * va ** 3

    def e_dot(psi):
        rates = derivative([0, 0, -300, va, gamma, psi], [cl, 0.0], MODEL, shear)
        return MODEL.mass_kg * (MODEL.g_m_s2 * -rates[2] + va * rates[3])

    assert e_dot(math.pi) > -drag_power + 1.0   # upwind climb: the shear adds energy
    assert e_dot(0.0) < -drag_power - 1.0       # downwind climb: it takes energy
    assert_allclose(e_dot(math.pi / 2), -drag_power)  # crosswind: drag only
    assert_allclose(e_dot(math.pi), energy_rate_w(MODEL, 0.02, va, gamma, math.pi, cl))
    # the wind blows toward +x and grows with height
    assert derivative([0, 0, -301, va, 0.0, math.pi / 2], [cl, 0.0], MODEL, shear)[0] == pytest.approx(0.02 * 300)


def test_casadi_and_numpy_right_hand_sides_agree():
    f = casadi_rhs(MODEL, h_ref_m=1.0, w0_m_s=2.0)
    rng = np.random.default_rng(7)
    for _ in range(20):
        state = [rng.uniform(-50, 50), rng.uniform(-50, 50), -rng.uniform(1, 2000), rng.uniform(20, 120),
                 rng.uniform(-1, 1), rng.uniform(-3, 3)]
        control = [rng.uniform(-1.2, 1.2), rng.uniform(-1, 1)]
        beta = rng.uniform(0, 0.05)
        assert_allclose(np.array(f(state, control, beta)).ravel(),
                        derivative(state, control, MODEL, LinearShear(beta, 1.0, 2.0)), rtol=1e-12, atol=1e-12)


# -- API: parameters, references, output, bad input ----------------------------------------


def test_point_mass_from_flight_software_parameters():
    store = ParamStore(all_params(), {"AF_MASS": 6.0, "AF_AR": 20.0, "AF_OSWALD": 0.9})
    m = PointMass.from_params(store, rho_kg_m3=0.02, g_m_s2=3.71)
    assert (m.mass_kg, m.wing_area_m2, m.cd0, m.cl_max, m.cl_min, m.n_max) == (6.0, 2.07, 0.015, 1.2, -1.2, 2.0)
    assert_allclose(m.k, 1.0 / (math.pi * 0.9 * 20.0))
    assert (m.rho_kg_m3, m.g_m_s2) == (0.02, 3.71)
    paper = PointMass.from_params(None, 0.0137, 3.72)
    assert paper == MODEL


def test_planner_parameters_are_declared_once_and_drive_the_options():
    names = [p.name for p in all_params()]
    assert all(p.name in names and p.name.startswith("PL_") and len(p.name) <= 16 for p in pl.PARAMS)
    assert PlanOptions.from_params(None) == PlanOptions()  # the declared defaults are the options' defaults
    store = ParamStore(all_params(), {"PL_NODES": 60, "PL_PHI_MAX": 0.8, "PL_H_MIN": 50.0, "PL_IMG_RATE": 0.1})
    o = PlanOptions.from_params(store, imaging=True)
    assert (o.nodes, o.phi_max, o.h_min, o.imaging_rate_max, o.imaging) == (60, 0.8, 50.0, 0.1, True)


def test_references_interpolate_the_collocation_and_repeat_every_period(cycles):
    c = cycles[0.023]
    for j in (0, 7, 33, c.nodes, 2 * c.nodes - 1):
        ref = c.reference(c.t[j])
        assert_allclose([ref.cl, ref.phi_rad, ref.gamma_rad, ref.psi_rad, ref.va_m_s, ref.h_m],
                        [c.cl[j], c.phi[j], c.gamma[j], c.psi[j], c.va[j], c.h[j]], atol=1e-9)
    later = c.reference(3 * c.period_s + 12.3)
    now = c.reference(12.3)
    assert later.cycle_index == 3 and now.cycle_index == 0
    assert_allclose([later.cl, later.phi_rad, later.h_m], [now.cl, now.phi_rad, now.h_m], atol=1e-9)
    summary = json.loads(c.to_json())
    for key in ("gradient_per_s", "converged", "energy_gain_J", "period_s", "h_max_m", "va_min_m_s", "va_max_m_s",
                "load_factor_max", "solve_s"):
        assert key in summary
    assert summary["energy_gain_J"] == c.energy_gain_J
    assert len(json.loads(c.to_json(arrays=True))["phi"]) == 2 * c.nodes + 1


def test_the_scalar_reference_is_the_vectorised_interpolation(cycles, imaging_cycle):
    # the flight software's per-step reference is scalar arithmetic; the planner's
    # re-integration uses controls_at/states_at on arrays: the two must be one interpolation
    rng = np.random.default_rng(7)
    for c in (cycles[0.023], imaging_cycle):
        times = np.concatenate([rng.uniform(-c.period_s, 4 * c.period_s, 300), c.t, c.t + 2 * c.period_s,
                                [0.0, c.period_s, np.nextafter(c.period_s, 0.0)]])
        cl, phi = c.controls_at(times)
        h, va, gamma, psi = c.states_at(times)
        for j, t in enumerate(times):
            ref = c.reference(float(t))
            assert [ref.cl, ref.phi_rad, ref.h_m, ref.va_m_s, ref.gamma_rad, ref.psi_rad] == pytest.approx(
                [cl[j], phi[j], h[j], va[j], gamma[j], psi[j]], rel=1e-12, abs=1e-12)
            assert ref.phase_s == pytest.approx(float(np.mod(t, c.period_s)), abs=1e-12)


def test_bad_input_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="beta"):
        plan_cycle(MODEL, -0.01, OPTS)
    with pytest.raises(ValueError, match="beta"):
        plan_cycle(MODEL, float("nan"), OPTS)
    with pytest.raises(ValueError, match="even"):
        PlanOptions(nodes=51)
    with pytest.raises(ValueError, match="phi_max"):
        PlanOptions(phi_max=2.0)
    with pytest.raises(ValueError, match="objective"):
        PlanOptions(objective="fastest")
