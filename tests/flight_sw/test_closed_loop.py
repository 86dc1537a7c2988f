"""Closed loop with the real estimator: plant + flight software in one process (MAVLink bytes).

Measured (seeded scenarios, so deterministic), asserted bounds in brackets:

- ``deploy``, 200 s: peak truth load factor 1.97 [<= 2.0] (at 23 s, riding the controller's
  1.8 g limit through the pull-out in 0.5 m/s turbulence); GLIDE at 72 s; last 60 s:
  |roll| <= 1.2 deg [< 5], airspeed peak-to-peak 2.65 m/s [< 6], mean 43.0 m/s [38-50],
  alpha <= 8.7 deg [< 10], sink 1.65 m/s [0.5-3].
- 30 deg bank step in GLIDE at 120 s (the heading-hold bank replaced by the step): overshoot
  6.5 % [<= 15 %], settled to +-1.5 deg in 2.6 s [<= 4 s], airspeed within 1.1 m/s of its
  pre-step mean [3], n <= 1.28 [2]. robust_off20: 8.9 %, 3.5 s, 2.5 m/s, n 1.19.
- ``robust_off20`` (plant 20 % off the belief), 200 s: peak n 1.61 [<= 2]; GLIDE at 79 s; last
  60 s: |roll| <= 0.9 deg [< 8], airspeed p-p 0.23 m/s [< 8], mean 42.8 m/s [38-50], sink
  1.58 m/s [0.5-3]; alpha 11.7 deg, below that airframe's own 13.0 deg stall [asserted:
  1 deg below]: the 20 % heavier, 20 % weaker-lifting wing flown at the nominal best-L/D
  speed sits at CL ~1.0 (a belief problem, not a loop problem).
- LOITER requested at 100 s (a clockwise circle of GD_LOIT_RAD = 1500 m tangent to the
  vehicle's course): the distance from the centre stays within -5..+12 m of the radius over
  160-420 s [+-30 m]; bank 9-33 deg, steepest downwind in the 13 m/s wind.
"""

import math

import numpy as np
import pytest

from support.closed_loop import ClosedLoop


def _window(cl, t0, t1=math.inf):
    r = cl.record
    t = np.array(r.time_s)
    return (t >= t0) & (t < t1), t


def _check_glide(cl, roll_deg, va_pp, alpha_max_deg):
    r = cl.record
    assert cl.plant.ended is None
    assert "GLIDE" in r.mode
    assert cl.max_load_factor <= 2.0
    sel, t = _window(cl, cl.time_s - 60.0)
    assert set(np.array(r.mode)[sel]) == {"GLIDE"}
    assert np.degrees(np.abs(np.array(r.roll_rad)[sel])).max() < roll_deg
    va = np.array(r.airspeed_m_s)[sel]
    assert np.ptp(va) < va_pp
    assert 38.0 <= va.mean() <= 50.0
    assert np.degrees(np.array(r.alpha_rad)[sel]).max() < alpha_max_deg
    h = np.array(r.altitude_m)[sel]
    sink = -(h[-1] - h[0]) / (t[sel][-1] - t[sel][0])
    assert 0.5 <= sink <= 3.0


def test_deploy_pulls_out_below_the_load_limit_and_glides_steadily():
    cl = ClosedLoop("deploy")
    cl.run(200.0)
    _check_glide(cl, roll_deg=5.0, va_pp=6.0, alpha_max_deg=10.0)


def test_deploy_is_robust_to_a_20_percent_wrong_airframe():
    cl = ClosedLoop("robust_off20")
    cl.run(200.0)
    stall_deg = math.degrees(cl.plant.af.alpha_stall_pos_rad)  # 13.0 deg for this airframe
    _check_glide(cl, roll_deg=8.0, va_pp=8.0, alpha_max_deg=stall_deg - 1.0)


BANK = math.radians(30.0)
T_STEP = 120.0


@pytest.mark.parametrize("scenario", ["deploy", "robust_off20"])
def test_bank_step_in_glide_with_the_real_estimator(scenario, monkeypatch):
    import flight_sw.guidance as guidance

    cl = ClosedLoop(scenario)
    heading_hold = guidance.bank_for_heading
    monkeypatch.setattr(guidance, "bank_for_heading",
                        lambda params, est, course: BANK if cl.time_s >= T_STEP else heading_hold(params, est, course))
    cl.run(T_STEP - 5.0)
    assert cl.fsw.modes.mode.name == "GLIDE"
    cl.run(T_STEP + 20.0, record_every=1)
    sel, t = _window(cl, T_STEP - 5.0)
    t = t[sel] - T_STEP
    phi = np.array(cl.record.roll_rad)[sel]
    va = np.array(cl.record.airspeed_m_s)[sel]
    after = t >= 0.0
    overshoot = (phi[after].max() - BANK) / BANK
    outside = np.nonzero(np.abs(phi[after] - BANK) > max(0.05 * BANK, math.radians(1.5)))[0]
    settling = t[after][outside[-1]] if len(outside) else 0.0
    assert overshoot <= 0.15
    assert settling <= 4.0
    assert np.abs(va[after] - va[~after].mean()).max() <= 3.0
    assert max(np.array(cl.record.load_factor)[sel]) <= 2.0
    assert cl.max_load_factor <= 2.0


def test_loiter_holds_its_circle_after_one_lap():
    cl = ClosedLoop("deploy", overrides={"MODE_LOSS_S": 0.0})  # no ground here: no SAFE
    cl.run(100.0)
    assert cl.fsw.modes.mode.name == "GLIDE"
    result, _ = cl.fsw.modes.request(2, cl.plant.time_us)
    assert result == 0 and cl.fsw.modes.mode.name == "LOITER"
    circle, est = cl.fsw.modes._circle, cl.fsw.estimate
    # circle centre in the plant's frame (estimator origin offset at this instant)
    cn = circle.center_ne_m[0] + cl.plant.state[0] - est.pos_ned_m[0]
    ce = circle.center_ne_m[1] + cl.plant.state[1] - est.pos_ned_m[1]
    cl.run(420.0)
    sel, _ = _window(cl, 160.0)  # the circle starts tangent to the vehicle; settled within 60 s
    r = cl.record
    dist = np.hypot(np.array(r.north_m)[sel] - cn, np.array(r.east_m)[sel] - ce)
    assert np.all(np.abs(dist - circle.radius_m) <= 30.0)  # measured 12 m
    assert cl.max_load_factor <= 2.0
    # 420 s of healthy sensors (release, pull-out, glide, loiter in turbulence): no health alarm
    assert cl.fsw.estimator.health.history == [] and not cl.fsw.estimate.sensor_faults
