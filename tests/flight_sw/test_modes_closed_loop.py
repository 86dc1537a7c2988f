"""SAFE (link loss), closed loop with the real estimator and the 6-DOF plant
(tests/support/closed_loop.py). SOAR: tests/flight_sw/test_soaring_closed_loop.py."""

import math

import numpy as np

from flight_sw.types import Mode
from support.closed_loop import ClosedLoop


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
