"""The flight software's airframe model: parameters against the airframe file, trim, modes."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flight_sw import model as fm
from flight_sw.model import PARAMS, AirframeModel, glenn_density_kg_m3
from flight_sw.params import ParamStore

AIRFRAME_FILE = Path(__file__).resolve().parents[2] / "examples" / "airframes" / "mars_sailplane.toml"


def _file_values() -> dict[str, float]:
    """Every AF_* parameter's value as the airframe file gives it (SI, radians)."""
    f = tomllib.loads(AIRFRAME_FILE.read_text())
    ms, geo, pol, lon, lat, act = f["mass"], f["geometry"], f["polar"], f["longitudinal"], f["lateral"], f["actuators"]
    taus = {act[s]["time_constant_s"] for s in ("aileron", "elevator", "rudder")}
    rates = {act[s]["rate_deg_s"] for s in ("aileron", "elevator", "rudder")}
    assert len(taus) == 1 and len(rates) == 1, "one AF_ACT_TAU / AF_ACT_RATE assumes equal servos"
    return {
        "AF_MASS": ms["mass_kg"], "AF_IXX": ms["inertia_kg_m2"][0], "AF_IYY": ms["inertia_kg_m2"][1],
        "AF_IZZ": ms["inertia_kg_m2"][2], "AF_IXZ": ms.get("ixz_kg_m2", 0.0),
        "AF_S": geo["wing_area_m2"], "AF_SPAN": geo["span_m"], "AF_CHORD": geo["chord_m"], "AF_AR": geo["aspect_ratio"],
        "AF_OSWALD": pol["oswald_efficiency"], "AF_CD0": pol["cd_min"], "AF_CLMAX": pol["cl_max"],
        "AF_CLMIN": pol["cl_min"], "AF_NLIM": pol["load_limit"],
        "AF_CL0": lon["cl0"], "AF_CLA": lon["cl_alpha_per_rad"], "AF_CLQ": lon["cl_q"],
        "AF_CLDE": lon["cl_elevator_per_rad"], "AF_CM0": lon["cm0"], "AF_CMA": lon["cm_alpha_per_rad"],
        "AF_CMQ": lon["cm_q"], "AF_CMDE": lon["cm_elevator_per_rad"],
        "AF_CYB": lat["cy_beta_per_rad"], "AF_CYDR": lat["cy_rudder_per_rad"], "AF_CLB": lat["croll_beta_per_rad"],
        "AF_CLP": lat["croll_p"], "AF_CLR_CL": lat["croll_r_per_cl"], "AF_CLDA": lat["croll_aileron_per_rad"],
        "AF_CLDR": lat["croll_rudder_per_rad"], "AF_CNB": lat["cyaw_beta_per_rad"], "AF_CNP_CL": lat["cyaw_p_per_cl"],
        "AF_CNR": lat["cyaw_r"], "AF_CNDA": lat["cyaw_aileron_per_rad"], "AF_CNDR": lat["cyaw_rudder_per_rad"],
        "AF_DA_MAX": math.radians(act["aileron"]["limit_deg"]), "AF_DE_MAX": math.radians(act["elevator"]["limit_deg"]),
        "AF_DR_MAX": math.radians(act["rudder"]["limit_deg"]), "AF_ACT_TAU": taus.pop(),
        "AF_ACT_RATE": math.radians(rates.pop()),
    }


def test_every_default_equals_the_airframe_file():
    expected = _file_values()
    declared = {p.name: p.default for p in PARAMS}
    assert set(declared) == set(expected)
    for name, value in expected.items():
        assert declared[name] == pytest.approx(value, rel=1e-12, abs=1e-15), name


def test_params_are_well_formed():
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names))
    for p in PARAMS:
        assert p.name.startswith("AF_") and len(p.name) <= 16
        assert p.unit is not None and p.description
    assert "ENV_G" not in names  # the estimator declares gravity


@pytest.fixture(scope="module")
def af() -> AirframeModel:
    return AirframeModel.from_params(ParamStore(PARAMS))


def test_best_glide_matches_the_analytic_polar(af):
    k = 1.0 / (math.pi * 16.0)
    cl_star = math.sqrt(0.015 / k)
    trim = af.best_glide(0.0137)
    assert trim.cl == pytest.approx(cl_star, rel=1e-12)
    assert trim.cl == pytest.approx(0.868, abs=5e-4)
    assert trim.lift_to_drag == pytest.approx(28.94, abs=5e-3)
    assert af.max_lift_to_drag == pytest.approx(1.0 / (2.0 * math.sqrt(0.015 * k)), rel=1e-12)
    assert trim.airspeed_m_s == pytest.approx(40.8, abs=0.05)
    assert math.tan(-trim.gamma_rad) == pytest.approx(1.0 / 28.944, rel=1e-4)
    assert af.stall_speed_m_s(0.0137) == pytest.approx(34.7, abs=0.05)


@pytest.mark.parametrize("airspeed_m_s", [36.0, 40.8, 60.0, 100.0])
def test_wings_level_trim_is_an_equilibrium_of_the_models_own_equations(af, airspeed_m_s):
    trim = af.trim(airspeed_m_s, 0.0137)
    xdot = af.derivative(trim.state(), trim.surfaces(), 0.0137)
    assert_allclose(xdot[:8], 0.0, atol=1e-12)
    assert trim.load_factor == pytest.approx(math.cos(trim.gamma_rad), rel=1e-12)
    assert trim.cl == pytest.approx(2 * trim.load_factor * af.weight_n / (0.0137 * airspeed_m_s ** 2 * 2.07), rel=1e-12)


def test_steady_turn_trim_is_nearly_an_equilibrium(af):
    trim = af.trim(45.0, 0.0137, math.radians(30))
    xdot = af.derivative(trim.state(), trim.surfaces(), 0.0137)
    assert trim.load_factor == pytest.approx(math.cos(trim.gamma_rad) / math.cos(math.radians(30)), rel=1e-12)
    assert_allclose(xdot[:6], 0.0, atol=2e-4)  # small-angle bank about the velocity
    assert xdot[8] == pytest.approx(3.72 * math.tan(math.radians(30)) / 45.0, rel=0.01)


def test_open_loop_modes_match_the_plant_modes_in_the_readme(af):
    """README table: eigenvalues of the plant's own derivative at best glide, rho 0.0137."""
    lon, lat = af.linearize(af.best_glide(0.0137))
    ev_lon = sorted(lon.eigenvalues(), key=lambda z: (abs(z), z.imag))
    ev_lat = sorted(lat.eigenvalues(), key=lambda z: (z.real, z.imag))
    phugoid = [z for z in ev_lon if abs(z) < 0.5 and z.imag > 0][0]
    short = [z for z in ev_lon if abs(z) > 0.5 and z.imag > 0][0]
    assert_allclose([short.real, short.imag], [-0.56, 2.08], atol=0.01)
    assert_allclose([phugoid.real, phugoid.imag], [-0.0035, 0.125], atol=5e-4)
    roll = [z for z in ev_lat if z.real < -1][0]
    dutch = [z for z in ev_lat if z.imag > 0.5][0]
    spiral = [z for z in ev_lat if abs(z.imag) < 1e-9 and z.real > -1][0]
    assert roll.real == pytest.approx(-3.0, abs=0.01)
    assert_allclose([dutch.real, dutch.imag], [-0.11, 1.37], atol=0.01)
    assert spiral.real == pytest.approx(0.021, abs=0.001)


def test_linear_models_are_decoupled_and_have_the_documented_layout(af):
    trim = af.trim(50.0, 0.014)
    a, b = af.jacobians(trim)
    lon, lat = af.linearize(trim)
    assert lon.states == ("V", "alpha", "q", "theta") and lon.inputs == ("elevator",)
    assert lat.states == ("beta", "p", "r", "phi") and lat.inputs == ("aileron", "rudder")
    lon_i, lat_i = [0, 1, 4, 7], [2, 3, 5, 6]
    assert_allclose(a[np.ix_(lon_i, lat_i)], 0.0, atol=1e-9)
    assert_allclose(a[np.ix_(lat_i, lon_i)], 0.0, atol=1e-9)
    assert_allclose(b[np.ix_(lon_i, [0, 2])], 0.0, atol=1e-9)
    # Signs: +elevator (TE down) pitches nose down; +aileron rolls right; +rudder yaws left.
    assert lon.b[2, 0] < 0 and lat.b[1, 0] > 0 and lat.b[2, 1] < 0


def test_model_derivative_agrees_with_the_plant_at_an_arbitrary_state(af):
    """Independent check of the force/moment structure (tests may import sitl)."""
    from sitl.airframe import load_airframe
    from sitl.dynamics import AeroScale, Environment, derivative, inertia_inverse, quat_from_euler

    plant_af = load_airframe(AIRFRAME_FILE)
    env = Environment(3.72, lambda h: 0.0137, lambda h: (0.0, 0.0, 0.0))
    vv, alpha, beta, p, q, r, phi, theta, psi = 47.0, 0.08, 0.05, 0.2, -0.1, 0.15, 0.4, 0.05, 0.3
    surf = (0.05, -0.04, 0.03)
    u, v, w = vv * math.cos(alpha) * math.cos(beta), vv * math.sin(beta), vv * math.sin(alpha) * math.cos(beta)
    q0, q1, q2, q3 = quat_from_euler(phi, theta, psi)
    rot = np.array([[1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
                    [2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1)],
                    [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2)]])
    vel = rot @ np.array([u, v, w])
    x = (0.0, 0.0, -1000.0, *vel, q0, q1, q2, q3, p, q, r)
    d = derivative(x, surf, plant_af, env, AeroScale(1.0), inertia_inverse(plant_af))
    acc_body = rot.T @ np.array(d[3:6]) - np.cross([p, q, r], [u, v, w])  # (u', v', w')
    mine = af.derivative([vv, alpha, beta, p, q, r, phi, theta, psi], surf, 0.0137)
    du, dv, dw = acc_body
    v_dot = (u * du + v * dv + w * dw) / vv
    alpha_dot = (u * dw - w * du) / (u * u + w * w)
    assert_allclose(mine[3:6], d[10:13], rtol=1e-10, atol=1e-12)
    assert_allclose([mine[0], mine[1]], [v_dot, alpha_dot], rtol=1e-10, atol=1e-12)


def test_glenn_density_matches_the_notes_and_the_plant():
    from sitl.atmosphere import AtmosphereParams, density_kg_m3

    assert glenn_density_kg_m3(0.0) == pytest.approx(0.0150, abs=5e-5)
    assert glenn_density_kg_m3(500.0) == pytest.approx(0.0144, abs=5e-5)
    assert glenn_density_kg_m3(1000.0) == pytest.approx(0.0138, abs=5e-5)
    for h in (0.0, 700.0, 2000.0):
        assert glenn_density_kg_m3(h) == pytest.approx(density_kg_m3(AtmosphereParams(), h), rel=1e-12)


def test_from_params_reads_overrides_and_env_g():
    store = ParamStore(PARAMS, {"AF_MASS": 6.6})
    m = AirframeModel.from_params(store)
    assert m.mass_kg == 6.6 and m.g_m_s2 == fm.DEFAULT_G_M_S2
    m2 = AirframeModel.from_params({"ENV_G": 3.71, "AF_CLA": 6.0})
    assert m2.g_m_s2 == 3.71 and m2.cl_alpha == 6.0 and m2.mass_kg == 5.5


def test_command_mapping_uses_the_hil_signs(af):
    roll, pitch, yaw = af.surfaces_to_command(af.da_max_rad / 2, -af.de_max_rad / 2, -af.dr_max_rad)
    assert (roll, pitch, yaw) == pytest.approx((0.5, 0.5, 1.0))
    assert af.surfaces_to_command(10.0, -10.0, 10.0) == (1.0, 1.0, -1.0)
