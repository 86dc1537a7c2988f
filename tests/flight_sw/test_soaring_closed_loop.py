"""Dynamic soaring in the 6-DOF plant with the real estimator, planner and controller
(tests/support/closed_loop.py): the ground's soaring command arms it, the flight software
estimates dW/dh, plans, enters and tracks cycles; ground truth decides whether it gains."""

import dataclasses
import math

import numpy as np
import pytest

from flight_sw.soaring.onboard import SoarPhase
from flight_sw.types import Mode
from protocols.mavlink import dialect
from sitl.scenario import load_scenario
from support.closed_loop import ClosedLoop

d = dialect()
SOAR = d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING
NAN = float("nan")


def truth_energy(cl: ClosedLoop) -> float:
    """m (g h + Va^2 / 2) of the plant (air-relative, as the paper's E)."""
    out = cl.plant.current_outputs()
    af = cl.plant.af
    return af.mass_kg * (cl.plant.scenario.planet.g_m_s2 * -cl.plant.state[2] + 0.5 * out.airspeed_m_s ** 2)


class Watch:
    """Per-step oracle: truth energy at engagement and at each cycle end, limits in SOAR."""

    def __init__(self) -> None:
        self.engaged_energy = None
        self.cycle_end_energy: list[float] = []
        self.max_load_factor = 0.0
        self.max_bank_deg = 0.0
        self.modes: list[tuple[float, str, str]] = []
        self._cycle = 0
        self._mode = None

    def __call__(self, cl: ClosedLoop) -> None:
        m = cl.fsw.modes
        if m.mode is not self._mode:
            self.modes.append((cl.time_s, m.mode.name, m.reason))
            self._mode = m.mode
            if m.mode is Mode.SOAR and self.engaged_energy is None:
                self.engaged_energy = truth_energy(cl)
        if m.mode is not Mode.SOAR:
            return
        out = cl.plant.current_outputs()
        self.max_load_factor = max(self.max_load_factor, out.load_factor)
        self.max_bank_deg = max(self.max_bank_deg, abs(math.degrees(cl.plant.truth(out).euler_rad[0])))
        if m.cycle_index != self._cycle:
            self._cycle = m.cycle_index
            self.cycle_end_energy.append(truth_energy(cl))


@pytest.mark.timeout(600)
@pytest.mark.parametrize("cycles", [4, pytest.param(10, marks=pytest.mark.slow)])  # ten: make test-all
def test_soaring_cycles_gain_energy_within_load_and_bank_limits(cycles):
    cl = ClosedLoop("soar_shear", overrides={"MODE_LOSS_S": 0.0})
    cl.run(20.0)
    assert cl.fsw.modes.mode is Mode.GLIDE
    # the ground's command: start, no minimum gradient beyond the default, band 30..8000 m
    result, text = cl.fsw.command(SOAR, (1, NAN, 30, 8000, NAN, 0), cl.plant.time_us)
    assert result == 0 and "armed" in text
    watch = Watch()
    soaring = cl.fsw.modes.soaring
    cl.run(1400.0, hook=lambda c: watch(c) or len(watch.cycle_end_energy) >= cycles + 1)
    assert watch.engaged_energy is not None, watch.modes
    assert cl.fsw.modes.mode is Mode.SOAR, watch.modes
    # the first "cycle" is the part from the entry point (the top) to the first bottom
    full = watch.cycle_end_energy[1:]
    assert len(full) >= cycles, (watch.cycle_end_energy, watch.modes)
    assert min(full) >= watch.engaged_energy, (watch.engaged_energy, full)
    assert watch.max_load_factor <= 2.0
    assert watch.max_bank_deg <= 60.0
    # the vehicle's own account agrees: planned and measured gains positive, estimate near truth
    st = soaring.status
    assert st.planned_gain_j > 0 and all(g > 0 for g in st.gains_j[1:])
    assert cl.fsw.estimate.wind_gradient_per_s == pytest.approx(0.023, rel=0.08)
    # and it said why it engaged
    assert any(mode == "SOAR" and "planned gain" in why for _, mode, why in watch.modes)
    # the dynamic-soaring cycles (2 g pull-ups, steep banks) on healthy sensors: no health alarm
    assert cl.fsw.estimator.health.history == []


@pytest.mark.timeout(300)
def test_weak_shear_is_declined_with_the_reason():
    sc = load_scenario("soar_shear")
    sc = dataclasses.replace(sc, wind=dataclasses.replace(sc.wind, gradient_per_s=0.015))
    cl = ClosedLoop(sc, overrides={"MODE_LOSS_S": 0.0})
    cl.run(20.0)
    result, _ = cl.fsw.command(SOAR, (1, 0.005, 30, 8000, NAN, 0), cl.plant.time_us)
    assert result == 0
    cl.run(600.0, hook=lambda c: c.fsw.modes.soaring.phase is SoarPhase.IDLE)
    declined = [e for e in cl.fsw.events.recent if e.definition.name == "SOAR_DECLINED"]
    soaring = cl.fsw.modes.soaring
    assert soaring.phase is SoarPhase.IDLE
    assert cl.fsw.modes.mode is Mode.GLIDE  # never entered SOAR
    assert "SOAR declined: planned gain" in soaring.reason and "1/s" in soaring.reason
    assert cl.fsw.events.counts["SOAR_DECLINED"] == 1  # the event for the ground, its text the reason
    assert [e.text for e in declined] == [soaring.reason] and "planned gain" in declined[0].args["why"]
    assert cl.fsw.estimate.wind_gradient_per_s == pytest.approx(0.015, abs=0.003)


def test_soaring_command_validation_and_stop():
    cl = ClosedLoop("soar_shear", overrides={"MODE_LOSS_S": 0.0})
    modes = cl.fsw.modes
    assert cl.fsw.command(SOAR, (1,), 0)[0] == 1  # before the first step: temporarily rejected
    cl.run(20.0)
    assert modes.mode is Mode.GLIDE
    now = cl.plant.time_us
    assert cl.fsw.command(SOAR, (1, NAN, 3000, 1000, NAN, 0), now) == (2, "altitude band [3000, 1000] m is empty")
    assert cl.fsw.command(SOAR, (1, 0.9, 0, 0, NAN, 0), now)[0] == 2
    assert cl.fsw.command(SOAR, (1, NAN, 0, 0, 400, 0), now)[0] == 2  # heading outside 0..360
    assert cl.fsw.command(d.MAV_CMD_SAILPLANE_SET_MODE, (Mode.SOAR,), now)[0] == 2  # only via the command
    assert cl.fsw.command(SOAR, (1, 0.01, 100, 5000, 90, 1), now)[0] == 0
    req = modes.soaring.request
    assert (req.min_gradient_per_s, req.alt_lower_m, req.alt_upper_m, req.imaging) == (0.01, 100, 5000, True)
    assert req.heading_rad == pytest.approx(math.pi / 2)
    assert modes.soaring.armed
    assert cl.fsw.command(SOAR, (0,), now) == (0, "soaring disarmed")
    assert not modes.soaring.armed and modes.mode is Mode.GLIDE


@pytest.mark.timeout(300)
def test_preferred_heading_and_imaging_constraint_shape_the_flown_cycle():
    cl = ClosedLoop("soar_shear", overrides={"MODE_LOSS_S": 0.0})
    cl.run(20.0)
    # preferred mean heading east (the wind blows to the north), imaging on
    assert cl.fsw.command(SOAR, (1, NAN, 30, 8000, 90.0, 1), cl.plant.time_us)[0] == 0
    soaring = cl.fsw.modes.soaring
    banks_in_window = []
    track = []

    def hook(c):
        if c.fsw.modes.mode is not Mode.SOAR:
            return c.time_s > 400.0
        a, cyc = soaring.anchor, soaring.cycle
        tau = a.tau0_s + (c.plant.time_us - a.start_us) * 1e-6
        out = c.plant.current_outputs()
        track.append((c.plant.state[0], c.plant.state[1]))
        lo, hi = cyc.imaging_window_s
        if soaring.status.cycle_index >= 1 and lo + 3.0 <= tau % cyc.period_s <= hi:
            banks_in_window.append(abs(math.degrees(c.plant.truth(out).euler_rad[0])))
        return soaring.status.cycle_index >= 2

    cl.run(700.0, hook=hook)
    assert soaring.status.cycle_index >= 2, cl.fsw.modes.reason
    cyc = soaring.cycle
    assert cyc.options.imaging and cyc.imaging_window_s is not None and cyc.energy_gain_J > 0
    # the mirror image that drifts east was chosen, and the vehicle went east
    assert soaring.anchor.mirror == -1.0
    east = track[-1][1] - track[0][1]
    assert east > 500.0, track[-1]
    # in the imaging window (after the roll-out from the turn) the wings stay near level
    assert banks_in_window and max(banks_in_window) <= math.degrees(cyc.options.imaging_phi_max) + 5.0


@pytest.mark.timeout(600)
def test_soaring_engaged_low_never_takes_the_vehicle_below_the_band():
    # Armed at 202.6 s (1137 m, when relay-sol's command arrived): the best cycle is ~1050 m
    # tall with its bottom at the floor at 100 m/s, entered near its top. Before SOAR_H_MARGIN
    # (the cycle raised over its floor, the first one on its way down) and the pull-out-aware
    # band rule, the vehicle tracked it down to the band's bottom, left SOAR there at 100 m/s
    # and descending, and the glide's pull-out bottomed at ~9 m (the fault campaign's relay-sol
    # case hit the ground, 2026-12-25). Then, entered 40 m under the node (height lost in the
    # turn), the next cycle was placed by energy 100 m over the vehicle; it climbed late, left
    # SOAR on the energy rule, and 60 s later was declined 13 m under the node: it glided to
    # the ground. Now each cycle starts where the vehicle is, and the energy rule allows
    # SOAR_E_LAG_S of lateness.
    cl = ClosedLoop("soar_shear", overrides={"MODE_LOSS_S": 0.0})
    cl.run(202.6)
    assert cl.fsw.modes.mode is Mode.GLIDE
    assert cl.fsw.command(SOAR, (1, 0.01, 30, 8000, NAN, 0), cl.plant.time_us)[0] == 0
    watch = Watch()
    lowest = [math.inf]

    def hook(c):
        watch(c)
        lowest[0] = min(lowest[0], -c.plant.state[2])
        return len(watch.cycle_end_energy) >= 3

    cl.run(800.0, hook=hook)
    assert cl.fsw.modes.mode is Mode.SOAR, watch.modes  # still soaring: no band exit, no energy exit
    assert len(watch.cycle_end_energy) >= 3, watch.modes
    # truth: the first bottom is the lowest; the margin (50 m) takes the tracking error there
    assert lowest[0] > 30.0 + 0.25 * cl.fsw.params["SOAR_H_MARGIN"], lowest[0]
    full = watch.cycle_end_energy[1:]
    assert all(b > a for a, b in zip(full, full[1:])), full  # every full cycle gains
    assert watch.max_load_factor <= 2.0
    # the command clamp SOAR_PHI_LIM (57.3 deg) and the roll loop's overshoot at the top of a
    # climb flown faster than planned (60.2 deg)
    assert watch.max_bank_deg <= math.degrees(cl.fsw.params["SOAR_PHI_LIM"]) + 3.0


@pytest.mark.timeout(600)
@pytest.mark.parametrize("rearm", [1, 0])
def test_soaring_left_on_a_tracking_rule_stays_armed(rearm):
    # The shear weakens after the first bottom (the plant's dW/dh 0.023 -> 0.008 1/s over 30 s):
    # the climb gains far less than planned and the vehicle runs short of energy near the top,
    # so a tracking rule takes it out of SOAR there (here the airspeed floor; or the energy rule
    # for a cycle that would lose energy), with its height. With SOAR_REARM (the default) soaring
    # stays armed: the vehicle glides SOAR_REARM_S, then plans again. With 0 it is disarmed at
    # once and never plans again. (A vehicle alone between relay passes was left gliding into
    # the ground by one cycle it could not follow: relay-sol, 2026-12-25.)
    cl = ClosedLoop("soar_shear", overrides={"MODE_LOSS_S": 0.0, "SOAR_REARM": rearm})
    cl.run(20.0)
    assert cl.fsw.command(SOAR, (1, NAN, 30, 8000, NAN, 0), cl.plant.time_us)[0] == 0
    soaring = cl.fsw.modes.soaring
    watch = Watch()
    left_at: list = []
    weakened: list = []
    wind = cl.plant.wind  # the plant's own field: its linear profile's gradient, eased down

    def hook(c):
        watch(c)
        if soaring.status.cycle_index >= 1 and not left_at:
            if not weakened:
                weakened.append(c.time_s)
            wind._beta = 0.023 - 0.015 * min(1.0, (c.time_s - weakened[0]) / 30.0)
        if not left_at and weakened and c.fsw.modes.mode is Mode.GLIDE:
            left_at.append((c.time_s, -c.plant.state[2], soaring.status.plans))
        return bool(left_at) and (soaring.status.plans > left_at[0][2] or c.time_s > left_at[0][0] + 90.0)

    cl.run(600.0, hook=hook)
    assert left_at, watch.modes
    t_left, h_left, plans = left_at[0]
    left = [w for t, m, w in watch.modes if m == "GLIDE" and t >= t_left - 0.01]
    assert left and ("below the plan" in left[0] or "below the SOAR floor" in left[0]), watch.modes
    assert h_left > 500.0, (t_left, h_left)  # high in the cycle, with the height
    if rearm:
        assert "stays armed" in left[0] and soaring.status.plans == plans + 1, (soaring.status.plans, soaring.reason)
        assert cl.time_s >= t_left + cl.fsw.params["SOAR_REARM_S"] - 0.1  # not before the hold ends
    else:
        assert soaring.status.plans == plans and not soaring.armed, watch.modes


@pytest.mark.timeout(600)
def test_soaring_under_the_bands_top_flies_the_gain_as_speed_not_out_of_the_band():
    # Every cycle gains ~50 m of height (energy gained becomes height). Soaring for hours (the
    # stack's relay-sol: 83 cycles from 225 s to 10,080 s, 1.5 -> 4.5 km) that climbs toward the
    # band's top, where the band rule would take the vehicle out of SOAR and a re-plan could no
    # longer fit. Under a 1,400 m top the fourth cycle reached it (SOAR left at 1,400 m, entered
    # again after SOAR_REARM_S): the cycles now stop SOAR_H_MARGIN under the top and the vehicle
    # soars on there (truth 1,361 m at most), the gain flown as speed.
    cl = ClosedLoop("soar_shear", overrides={"MODE_LOSS_S": 0.0})
    cl.run(20.0)
    top = 1400.0
    assert cl.fsw.command(SOAR, (1, NAN, 30, top, NAN, 0), cl.plant.time_us)[0] == 0
    watch = Watch()
    highest = [0.0]

    def hook(c):
        watch(c)
        if c.fsw.modes.mode is Mode.SOAR:
            highest[0] = max(highest[0], -c.plant.state[2])
        return len(watch.cycle_end_energy) >= 5

    cl.run(900.0, hook=hook)
    assert cl.fsw.modes.mode is Mode.SOAR, watch.modes
    assert len(watch.cycle_end_energy) >= 5, watch.modes
    assert [m for _, m, _ in watch.modes].count("SOAR") == 1, watch.modes  # never left (before: at the top)
    assert highest[0] <= top - 0.5 * cl.fsw.params["SOAR_H_MARGIN"], highest[0]  # truth, in SOAR
    margin = cl.fsw.params["SOAR_H_MARGIN"]
    cyc, a = cl.fsw.modes.soaring.cycle, cl.fsw.modes.soaring.anchor
    assert float(np.max(cyc.h)) + a.h_offset_m <= top - margin + 1e-6  # the reference's top
    assert float(np.max(cyc.h)) + a.h_offset_m >= top - margin - 60.0, (np.max(cyc.h), a.h_offset_m)  # at the cap
