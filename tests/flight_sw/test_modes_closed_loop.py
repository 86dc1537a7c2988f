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


def test_pull_out_does_not_wait_for_the_heading(tmp_path):
    # The default fault matrix's Monte Carlo draw mc-glide-1 (seed 39908736, mass x0.961, drag
    # x1.046, log wind): the estimator's heading sigma took 57 s to fall below EST_ALIGN_YAW in
    # the straight pull-out (no magnetometer), and DEPLOY held the release speed until then:
    # GLIDE at 59 s instead of ~6 s, the case's 30 s wait failed. Roll and pitch were known.
    from pathlib import Path

    examples = Path(__file__).resolve().parents[2] / "examples"
    scenario = tmp_path / "mc-glide-1.toml"
    scenario.write_text(f"""name = "interactive/mc-glide-1"
duration_s = 150.0
seed = 39908736
airframe = "{examples / 'airframes' / 'mars_sailplane.toml'}"
[planet]
g_m_s2 = 3.72
origin_lat_deg = -5.4
origin_lon_deg = 137.8
[atmosphere]
model = "mars_glenn"
[wind]
profile = "log"
direction_to_deg = 90.0
friction_velocity_m_s = 0.249822636015708
roughness_length_m = 0.03
[initial]
altitude_m = 1800.0
airspeed_m_s = 45.0
heading_deg = 0.0
flight_path_deg = -2.0
alpha_deg = 6.0
deployed = true
[sensors.imu]
grade = "low_cost_mems"
[flight_software.params]
DEP_CTRL_S = 0.0
[airframe_scale]
mass_kg = 0.961191785285072
cd_min = 1.04562980821124
""")
    cl = ClosedLoop(str(scenario))
    cl.run(30.0, hook=lambda c: c.fsw.modes.mode is Mode.GLIDE)
    assert cl.fsw.modes.mode is Mode.GLIDE and cl.time_s < 15.0, (cl.time_s, cl.fsw.modes.mode)
    assert not cl.fsw.estimate.aligned  # the heading is still not known: the pull-out did not need it
