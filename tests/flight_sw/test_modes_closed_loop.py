"""SOAR (tracking a CL(t), bank(t) reference) and SAFE (link loss), closed loop with the
real estimator and the 6-DOF plant (tests/support/closed_loop.py)."""

import math

import numpy as np

from flight_sw.modes import SoarReference
from flight_sw.types import Mode
from support.closed_loop import ClosedLoop

PERIOD_S = 20.0  # away from the ~50 s phugoid, which a CL reference would pump


def sinus_reference() -> SoarReference:
    t = np.linspace(0.0, PERIOD_S, 81)
    cl = 0.7 + 0.15 * np.sin(2 * math.pi * t / PERIOD_S)
    roll = np.radians(25.0) * np.sin(2 * math.pi * t / PERIOD_S)
    return SoarReference(tuple(t), tuple(cl), tuple(roll))


def test_soar_tracks_a_lift_and_bank_reference():
    cl = ClosedLoop("cruise", overrides={"DEP_CTRL_S": 0.0, "MODE_LOSS_S": 0.0})
    cl.run(40.0)
    modes = cl.fsw.modes
    assert modes.request(Mode.SOAR, cl.plant.time_us)[0] != 0  # no reference yet: refused
    ref = sinus_reference()
    modes.set_soar_reference(ref)
    assert modes.request(Mode.SOAR, cl.plant.time_us)[0] == 0
    start = cl.time_s
    errors_cl, errors_roll = [], []

    def hook(c):
        if c.fsw.modes.mode is not Mode.SOAR or c.time_s < start + 10.0:
            return
        want_cl, want_roll, _, _ = ref.sample(c.time_s - start)
        out = c.plant.current_outputs()
        errors_cl.append(out.cl - want_cl)
        errors_roll.append(c.plant.truth(out).euler_rad[0] - want_roll)

    cl.run(start + 3.5 * PERIOD_S, hook=hook)
    assert cl.fsw.modes.mode is Mode.SOAR, cl.fsw.modes.reason
    assert modes.cycle_index == 3
    e_cl, e_roll = np.array(errors_cl), np.degrees(errors_roll)
    # lag of the roll loop against a 20 s sinusoid of 25 deg: a few degrees at most
    assert np.sqrt(np.mean(e_cl ** 2)) < 0.05, np.sqrt(np.mean(e_cl ** 2))
    assert np.sqrt(np.mean(e_roll ** 2)) < 3.0, np.sqrt(np.mean(e_roll ** 2))
    assert cl.max_load_factor <= 2.0


def test_soar_is_left_for_glide_when_the_airspeed_falls_below_its_floor():
    cl = ClosedLoop("cruise", overrides={"DEP_CTRL_S": 0.0, "MODE_LOSS_S": 0.0})
    cl.run(30.0)
    # a reference that only pulls: the glider bleeds speed until the floor stops it
    cl.fsw.modes.set_soar_reference(SoarReference((0.0, 10.0), (1.15, 1.15), (0.0, 0.0)))
    assert cl.fsw.modes.request(Mode.SOAR, cl.plant.time_us)[0] == 0
    cl.run(150.0)
    assert cl.fsw.modes.mode is Mode.GLIDE
    assert "below the SOAR floor" in cl.fsw.modes.reason
    assert min(cl.record.airspeed_m_s) > cl.fsw.model.stall_speed_m_s(0.0125)
    assert cl.max_load_factor <= 2.0


def test_link_loss_enters_safe_keeps_flying_and_waits_for_the_ground():
    cl = ClosedLoop("cruise", overrides={"DEP_CTRL_S": 0.0, "MODE_LOSS_S": 30.0})
    cl.run(40.0)
    assert cl.fsw.modes.mode is Mode.SAFE and "no link" in cl.fsw.modes.reason
    cl.run(200.0)
    assert cl.fsw.modes.mode is Mode.SAFE  # it waits: no return without the ground
    assert cl.plant.ended is None
    r = cl.record
    t = np.array(r.time_s)
    late = t > 120.0
    # flying slowly near SAFE_CL (minimum sink within the stall margin), circling
    out_cl = cl.plant.current_outputs().cl
    assert abs(out_cl - cl.fsw.params["SAFE_CL"]) < 0.1
    assert np.ptp(np.array(r.north_m)[late]) < 4 * cl.fsw.params["GD_LOIT_RAD"]
    assert cl.max_load_factor <= 2.0
    result, _ = cl.fsw.modes.request(Mode.GLIDE, cl.plant.time_us)
    assert result == 0 and cl.fsw.modes.mode is Mode.GLIDE
