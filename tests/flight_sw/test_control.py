"""Attitude control: margins over the schedule, and closed loop in the 6-DOF plant.

The closed-loop tests build the Estimate from plant truth (controller-level test; the
end-to-end test repeats them with the real estimator). Bounds asserted, nominal airframe:
30 deg bank step (and the roll-out back to 0) overshoot <= 15 %, settling to +-5 % or
+-1.5 deg (whichever is wider) within 2.5 s (3.0 s at 42 m/s in the Glenn atmosphere,
1.2 Vs), airspeed within +-2 m/s of the setpoint in the turn and wings level, load factor
<= 2. With the plant's airframe scaled by 0.8 or 1.2 (lift slope, Cm_alpha, aileron and
elevator power, inertia, mass) and the controller still believing the nominal one:
overshoot <= 25 %, settling within 4 s, airspeed within +-3 m/s, n <= 2.
Measured: overshoot 4.4 % / 6.5 %, settling 1.22 s / 1.47 s at 45 / 80 m/s (rho 0.0137),
5.2 % / 2.20 s at 42 m/s (Glenn, 1500 m); scaled airframes 4.2-6.5 %, 1.19-1.60 s;
airspeed within 0.1 m/s everywhere; n <= 1.28 after release.
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from flight_sw.control import (LOOPS, PARAMS, AttitudeController, design_cli, design_report, design_schedule,
                               schedule_grid)
from flight_sw.model import AirframeModel, glenn_density_kg_m3
from flight_sw.model import PARAMS as AF_PARAMS
from flight_sw.params import ParamStore
from flight_sw.types import AttitudeSetpoint, Estimate, SurfaceCommand

BANK_RAD = math.radians(30.0)


@pytest.fixture(scope="module")
def schedule():
    return design_schedule(None)


@pytest.fixture(scope="module")
def report(schedule):
    return design_report(None, schedule)


_GRID = [(h, rho, v) for h, rho, speeds in schedule_grid(AirframeModel.from_params(None)) for v in speeds]


# -- design and margins -----------------------------------------------------------------
def test_params_are_declared_once_with_units_and_ranges():
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names))
    assert all(n.startswith("CTL_") and len(n) <= 16 for n in names)
    assert not set(names) & {p.name for p in AF_PARAMS}
    assert "CTL_ROLL_MAX" in names
    ParamStore(list(AF_PARAMS) + list(PARAMS))  # defaults within their ranges


def test_grid_spans_stall_to_100_m_s_over_0_to_2_km():
    model = AirframeModel.from_params(None)
    grid = schedule_grid(model)
    rhos = [rho for _, rho, _ in grid]
    assert max(rhos) == pytest.approx(glenn_density_kg_m3(0.0)) and min(rhos) == pytest.approx(glenn_density_kg_m3(2000.0))
    for _, rho, speeds in grid:
        assert speeds[0] == pytest.approx(1.1 * model.stall_speed_m_s(rho))
        assert speeds[-1] == pytest.approx(100.0)
    assert 33.0 < model.stall_speed_m_s(glenn_density_kg_m3(0.0)) < 34.0 < model.stall_speed_m_s(0.0127) < 37.0


@pytest.mark.parametrize("index", range(len(_GRID)),
                         ids=[f"h{h:.0f}m-V{v:.1f}" for h, _, v in _GRID])
def test_every_loop_has_6_db_and_45_deg_at_every_scheduled_point(report, index):
    h, rho, v = _GRID[index]
    [point] = [p for p in report if p["airspeed_m_s"] == pytest.approx(v) and p["density_kg_m3"] == pytest.approx(rho)]
    assert point["altitude_m"] == pytest.approx(h)
    assert set(point["loops"]) == set(LOOPS)
    for name, m in point["loops"].items():
        # With the 4 ms delay every loop has a finite phase crossover and a gain crossover.
        assert m["gm_db"] is not None and m["pm_deg"] is not None and m["wc_rad_s"] is not None, name
        assert abs(m["gm_db"]) >= 6.0, name
        assert m["gm_up_db"] is not None and m["gm_up_db"] >= 6.0, name
        if m["gm_down_db"] is not None:  # conditionally stable: gain reduction margin
            assert m["gm_down_db"] >= 6.0, name
        assert m["pm_deg"] >= 45.0, name
        assert 0.1 < m["wc_rad_s"] < m["w180_rad_s"], name
    assert all(x < 0.0 for x in point["max_closed_loop_real_part"].values())


def test_report_is_json_and_the_cli_prints_it(report, capsys):
    text = json.dumps(report, allow_nan=False)
    assert len(json.loads(text)) == len(_GRID)
    assert design_cli(["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out[0]["loops"]["aileron"]["pm_deg"] == pytest.approx(report[0]["loops"]["aileron"]["pm_deg"])
    assert design_cli([]) == 0
    assert "minimum over" in capsys.readouterr().out


def test_schedule_interpolates_between_and_clamps_outside(schedule):
    p = schedule.points[0][3]
    g = schedule.gains(p.airspeed_m_s, p.density_kg_m3)
    np.testing.assert_allclose(g.k_lat, p.gains.k_lat, rtol=1e-12)
    a, b = schedule.points[0][3], schedule.points[0][4]
    mid = schedule.gains(0.5 * (a.airspeed_m_s + b.airspeed_m_s), a.density_kg_m3)
    np.testing.assert_allclose(mid.k_spd, 0.5 * (a.gains.k_spd + b.gains.k_spd), rtol=1e-12)
    edge = schedule.points[-1][-1]
    np.testing.assert_allclose(schedule.gains(500.0, 1.0).k_cl, edge.gains.k_cl)


# -- closed loop in the plant -------------------------------------------------------------
def _estimate(tr) -> Estimate:
    o = tr.out
    return Estimate(time_us=tr.time_us, quat=tr.quat, euler_rad=tr.euler_rad, rates_body_rad_s=tr.rates_body_rad_s,
                    pos_ned_m=tr.pos_ned_m, vel_ned_m_s=tr.vel_ned_m_s, lat_rad=0.0, lon_rad=0.0,
                    alt_m=-tr.pos_ned_m[2], airspeed_m_s=o.airspeed_m_s, density_kg_m3=o.density_kg_m3,
                    dynamic_pressure_pa=o.dynamic_pressure_pa, wind_ned_m_s=o.wind_ned_m_s,
                    wind_gradient_per_s=0.0, wind_gradient_sigma_per_s=0.0, load_factor=o.load_factor,
                    aligned=True, nav_valid=True)


def _scenario(airspeed_m_s: float, scale: float | None = None, atmosphere=None):
    from sitl.airframe import scaled_airframe
    from sitl.scenario import load_scenario

    sc = load_scenario("glide")
    # Released near the nominal trim (the plant's rigging is the controller's to find).
    rho = 0.0137 if atmosphere is None else glenn_density_kg_m3(sc.initial.altitude_m)
    trim = AirframeModel.from_params(None).trim(airspeed_m_s, rho)
    ini = dataclasses.replace(sc.initial, airspeed_m_s=airspeed_m_s, flight_path_rad=trim.gamma_rad,
                              alpha_rad=trim.alpha_rad + 0.01)
    sc = dataclasses.replace(sc, initial=ini)
    if atmosphere is not None:
        sc = dataclasses.replace(sc, atmosphere=atmosphere)
    if scale is not None:
        sc = sc.with_airframe(scaled_airframe(sc.airframe, scale, (
            "cl_alpha_per_rad", "cm_alpha_per_rad", "croll_aileron_per_rad", "cm_elevator_per_rad",
            "inertia_kg_m2", "mass_kg")))
    return sc


def _fly(sc, setpoint, duration_s, controller):
    """Columns: t, phi, airspeed, load factor, cl, roll, pitch, yaw commands."""
    from sitl.plant import ControlInput, Plant

    plant = Plant(sc)
    n = int(round(duration_s / plant.dt_s))
    log = np.zeros((n, 8))
    for k in range(n):
        tr = plant.truth()
        t = k * plant.dt_s
        cmd = controller.update(_estimate(tr), setpoint(t), plant.dt_s)
        plant.set_controls(ControlInput(cmd.roll, cmd.pitch, cmd.yaw))
        log[k] = (t, tr.euler_rad[0], tr.out.airspeed_m_s, tr.out.load_factor, tr.out.cl, cmd.roll, cmd.pitch, cmd.yaw)
        plant.step()
        assert plant.ended is None, plant.ended
    return log


def _step_response(log, t_step, t_end, target):
    sel = (log[:, 0] >= t_step) & (log[:, 0] < t_end)
    t, phi = log[sel, 0] - t_step, log[sel, 1]
    overshoot = (phi.max() - target) / target
    band = max(0.05 * target, math.radians(1.5))
    outside = np.nonzero(np.abs(phi - target) > band)[0]
    settling = t[outside[-1]] + (t[1] - t[0]) if len(outside) else 0.0
    return overshoot, settling


T_STEP, T_BACK, T_END = 15.0, 40.0, 55.0


def _bank_step_run(schedule, airspeed_m_s, scale=None, atmosphere=None):
    ctl = AttitudeController(None, schedule)
    sp = lambda t: AttitudeSetpoint(roll_rad=BANK_RAD if T_STEP <= t < T_BACK else 0.0,  # noqa: E731
                                    airspeed_m_s=airspeed_m_s)
    return _fly(_scenario(airspeed_m_s, scale, atmosphere), sp, T_END, ctl)


@pytest.mark.parametrize("airspeed_m_s", [45.0, 80.0])
def test_bank_step_is_tracked_while_airspeed_holds(schedule, airspeed_m_s):
    log = _bank_step_run(schedule, airspeed_m_s)
    overshoot, settling = _step_response(log, T_STEP, T_BACK, BANK_RAD)
    assert overshoot <= 0.15
    assert settling <= 2.5
    back_over, back_settling = _step_response(  # the roll-out, as a step from 30 deg to 0
        np.column_stack([log[:, 0], BANK_RAD - log[:, 1]]), T_BACK, T_END, BANK_RAD)
    assert back_over <= 0.15 and back_settling <= 2.5
    held = log[log[:, 0] >= 8.0]
    assert np.all(np.abs(held[:, 2] - airspeed_m_s) <= 2.0)  # in the turn and wings level
    assert log[:, 3].max() <= 2.0
    assert np.all(np.abs(log[:, 5:8]) <= 1.0)


def test_bank_step_in_the_glenn_atmosphere_near_stall(schedule):
    from sitl.atmosphere import AtmosphereParams

    log = _bank_step_run(schedule, 42.0, atmosphere=AtmosphereParams())  # rho(1500 m) = 0.0132
    overshoot, settling = _step_response(log, T_STEP, T_BACK, BANK_RAD)
    assert overshoot <= 0.15 and settling <= 3.0  # 1.2 Vs: less aileron authority
    assert np.all(np.abs(log[log[:, 0] >= 8.0, 2] - 42.0) <= 2.0)
    assert log[:, 3].max() <= 2.0


@pytest.mark.parametrize(("airspeed_m_s", "scale"), [(45.0, 0.8), (45.0, 1.2), (80.0, 0.8), (80.0, 1.2)])
def test_bank_step_is_robust_to_a_20_percent_wrong_airframe(schedule, airspeed_m_s, scale):
    log = _bank_step_run(schedule, airspeed_m_s, scale)
    overshoot, settling = _step_response(log, T_STEP, T_BACK, BANK_RAD)
    assert overshoot <= 0.25
    assert settling <= 4.0
    assert np.all(np.abs(log[log[:, 0] >= 8.0, 2] - airspeed_m_s) <= 3.0)
    assert log[:, 3].max() <= 2.0


def test_cl_mode_tracks_lift_and_the_load_limit_caps_it(schedule):
    ctl = AttitudeController(None, schedule)

    def sp(t):
        if t < 10.0:
            return AttitudeSetpoint(roll_rad=0.0, airspeed_m_s=45.0)
        if t < 25.0:
            return AttitudeSetpoint(roll_rad=BANK_RAD, cl=0.9)
        return AttitudeSetpoint(roll_rad=0.0, cl=1.2)  # 0.9 CLmax = 1.08, and n <= 0.95 AF_NLIM
    log = _fly(_scenario(45.0), sp, 30.0, ctl)
    window = log[(log[:, 0] > 15.0) & (log[:, 0] < 25.0)]
    assert np.all(np.abs(window[:, 4] - 0.9) < 0.03)
    window = log[log[:, 0] > 27.0]
    assert np.all(np.abs(window[:, 4] - 1.08) < 0.03)
    # Switching speed -> CL mode is bumpless.
    k = int(np.searchsorted(log[:, 0], 10.0))
    assert abs(log[k, 6] - log[k - 1, 6]) < 0.05
    assert log[:, 3].max() <= 2.0


def test_cl_mode_protects_the_load_limit_at_high_speed(schedule):
    ctl = AttitudeController(None, schedule)
    sp = lambda t: AttitudeSetpoint(roll_rad=0.0, airspeed_m_s=80.0) if t < 8.0 else AttitudeSetpoint(0.0, cl=1.2)  # noqa: E731
    log = _fly(_scenario(80.0), sp, 14.0, ctl)
    assert log[:, 3].max() <= 2.0
    assert log[log[:, 0] > 10.0, 3].max() > 1.7  # it does pull, up to the limit


def test_bad_input_gives_neutral_or_finite_commands(schedule):
    ctl = AttitudeController(None, schedule)
    base = dict(time_us=0, quat=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0), rates_body_rad_s=(0.0, 0.0, 0.0),
                pos_ned_m=(0.0, 0.0, -1000.0), vel_ned_m_s=(45.0, 0.0, 1.0), lat_rad=0.0, lon_rad=0.0, alt_m=1000.0,
                airspeed_m_s=45.0, density_kg_m3=0.0137, dynamic_pressure_pa=13.9, wind_ned_m_s=(0.0, 0.0, 0.0),
                wind_gradient_per_s=0.0, wind_gradient_sigma_per_s=0.0, load_factor=1.0)
    assert ctl.update(Estimate(**{**base, "airspeed_m_s": 2.0}), AttitudeSetpoint(0.0, 45.0), 0.004) == SurfaceCommand()
    assert ctl.update(Estimate(**{**base, "airspeed_m_s": math.nan}), AttitudeSetpoint(0.0, 45.0), 0.004) == SurfaceCommand()
    for sp in (AttitudeSetpoint(math.nan, 45.0), AttitudeSetpoint(3.0, None), AttitudeSetpoint(0.2, cl=math.inf)):
        cmd = ctl.update(Estimate(**{**base, "load_factor": math.nan, "dynamic_pressure_pa": 0.0}), sp, math.nan)
        assert all(math.isfinite(c) and -1.0 <= c <= 1.0 for c in (cmd.roll, cmd.pitch, cmd.yaw))
    assert ctl.status.roll_ref_rad == pytest.approx(0.2)
    ctl.update(Estimate(**base), AttitudeSetpoint(3.0, 45.0), 0.004)
    assert ctl.status.roll_ref_rad == pytest.approx(ctl.roll_max_rad) == pytest.approx(1.047)  # CTL_ROLL_MAX
