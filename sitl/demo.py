"""``python -m sitl demo``: the plant flown open loop by a scripted input, with a summary.

Until the flight software and ground station exist this is the demo: the deployment
scenario (released stowed at 100 m/s and 1.8 km), hands off through inflation, then a
scripted elevator setting for best L/D and a gentle turn. It prints a table of the flight
every 20 simulated seconds and a summary that compares the settled glide with the polar.
"""

from __future__ import annotations

import argparse
import math

from sitl.plant import ControlInput, Plant
from sitl.scenario import load_scenario

__all__ = ["SCRIPT", "main"]

#: (time s, roll, pitch, yaw) normalised commands, linearly interpolated between rows.
#: The elevator is eased from neutral (trim near CL 0.2, ~1.4 g at release speed) to about
#: -4.5 deg (trim near CL 0.87, best L/D) over 100 s: a step would loop the glider.
SCRIPT = (
    (0.0, 0.0, 0.0, 0.0),
    (20.0, 0.0, 0.0, 0.0),
    (120.0, 0.0, 0.18, 0.0),
    (200.0, 0.0, 0.18, 0.0),
    (203.0, 0.03, 0.18, 0.0),   # a gentle right roll input
    (206.0, 0.0, 0.18, 0.0),
)


def _command(t_s: float) -> ControlInput:
    for (t0, *c0), (t1, *c1) in zip(SCRIPT, SCRIPT[1:]):
        if t0 <= t_s < t1:
            f = (t_s - t0) / (t1 - t0)
            roll, pitch, yaw = (a + f * (b - a) for a, b in zip(c0, c1))
            return ControlInput(roll=roll, pitch=pitch, yaw=yaw)
    _, roll, pitch, yaw = SCRIPT[-1]
    return ControlInput(roll=roll, pitch=pitch, yaw=yaw)


def main(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    plant = Plant(scenario)
    g = scenario.planet.g_m_s2
    steps = round(args.duration / plant.dt_s)
    print(f"scenario {scenario.name}: {scenario.source}")
    print(f"airframe {plant.af.name}: (L/D)max {plant.af.max_lift_to_drag:.1f} at CL "
          f"{plant.af.cl_best_glide:.3f}, stall {plant.af.stall_speed_m_s(0.0137, g):.1f} m/s at "
          f"0.0137 kg/m^3")
    print(f"{'t_s':>6} {'alt_m':>7} {'Va_m_s':>7} {'CL':>6} {'n':>5} {'roll_deg':>8} "
          f"{'pitch_deg':>9} {'hdg_deg':>7}")
    window = []
    for k in range(steps):
        t = plant.time_us * 1e-6
        plant.set_controls(_command(t))
        plant.sample_sensors()
        if k % round(20.0 / plant.dt_s) == 0:
            tr = plant.truth()
            r, p, y = (math.degrees(a) for a in tr.euler_rad)
            print(f"{t:6.0f} {tr.altitude_m:7.0f} {tr.out.airspeed_m_s:7.1f} {tr.out.cl:6.3f} "
                  f"{tr.out.load_factor:5.2f} {r:8.1f} {p:9.1f} {y % 360:7.1f}")
        if 150.0 <= t <= 200.0 and k % 25 == 0:
            out = plant.current_outputs()
            window.append((plant.state[0], plant.state[1], -plant.state[2] + out.airspeed_m_s ** 2 / (2 * g),
                           out.cl))
        plant.step()
        if plant.ended:
            break
    print()
    if len(window) > 2:
        (n0, e0, he0, _), (n1, e1, he1, _) = window[0], window[-1]
        mean_cl = sum(w[3] for w in window) / len(window)
        ratio = math.hypot(n1 - n0, e1 - e0) / (he0 - he1)
        print(f"glide 150-200 s: glide ratio {ratio:.1f} over energy height, mean CL "
              f"{mean_cl:.3f}; the polar gives L/D {plant.af.lift_to_drag(mean_cl):.1f} at that CL")
    print(f"max load factor {plant.max_load_factor:.2f} (limit {plant.af.load_limit:g}), "
          f"flight time {plant.time_us * 1e-6:.0f} s, "
          f"altitude {-plant.state[2]:.0f} m, " + (plant.ended or "still flying"))
    return 0
