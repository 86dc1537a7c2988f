"""The link-loss rule of :mod:`flight_sw.modes`: SAFE only beyond the contact plan.

Pure logic: a :class:`~flight_sw.modes.ModeManager` stepped at chosen sim times with a fixed
estimate and ``link_ok`` as the radio would report it. The plan is ``MODE_LINK_GAP_S`` (the
longest gap the link is expected to impose), the threshold ``MODE_LOSS_S`` (the margin beyond
it); the shipped relay scenario's plan is 44,448 s (gcs/up.py derives it, tests/gcs/test_contact_plan.py).
"""

from __future__ import annotations

import math

import pytest

from flight_sw.app import all_params
from flight_sw.mission import MissionStore
from flight_sw.modes import ModeManager
from flight_sw.params import ParamStore
from flight_sw.types import Estimate, Mode

S = 1_000_000  # µs per s
RELAY_GAP_S = 44_448.0  # relay.toml: from boot to the first uplink frame (the 15:00 pass)
BETWEEN_PASSES_S = 43_908.0  # 12 Mars hours minus one 480 s pass


def estimate(time_us: int) -> Estimate:
    return Estimate(
        time_us=time_us, quat=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0), rates_body_rad_s=(0.0, 0.0, 0.0),
        pos_ned_m=(0.0, 0.0, -1800.0), vel_ned_m_s=(41.0, 0.0, 1.0), lat_rad=math.radians(-5.4),
        lon_rad=math.radians(137.8), alt_m=1800.0, airspeed_m_s=41.0, density_kg_m3=0.0137,
        dynamic_pressure_pa=11.5, wind_ned_m_s=(0.0, 0.0, 0.0), wind_gradient_per_s=0.0,
        wind_gradient_sigma_per_s=0.0, load_factor=1.0, aligned=True, nav_valid=True)


def gliding(**params: float) -> ModeManager:
    """A manager booted at sim time 0 and in GLIDE (the pull-out completes on the first step)."""
    store = ParamStore(all_params(), {"DEP_CTRL_S": 0.0, **params})
    modes = ModeManager(store, MissionStore(store), glide_speed_m_s=lambda rho: 41.0)
    modes.step(estimate(0), 0, link_ok=False)
    assert modes.mode is Mode.GLIDE
    return modes


def step(modes: ModeManager, t_s: float, link_ok: bool = False) -> Mode:
    t_us = round(t_s * S)
    modes.step(estimate(t_us), t_us, link_ok)
    return modes.mode


def test_a_relay_vehicle_keeps_its_mode_from_boot_through_the_plans_gap():
    modes = gliding(MODE_LINK_GAP_S=RELAY_GAP_S)  # MODE_LOSS_S at its default, 300 s
    for t_s in (301.0, 600.0, 10_000.0, RELAY_GAP_S, RELAY_GAP_S + 299.0):
        assert step(modes, t_s) is Mode.GLIDE, t_s  # the old rule: SAFE at 300 s
    assert step(modes, RELAY_GAP_S + 301.0) is Mode.SAFE
    assert modes.reason == f"no link for {RELAY_GAP_S + 300:g} s"


def test_between_passes_the_mission_goes_on_and_each_pass_renews_the_contact():
    modes = gliding(MODE_LINK_GAP_S=BETWEEN_PASSES_S)
    pass_s = 480.0
    period_s = BETWEEN_PASSES_S + pass_s
    for k in range(3):  # three passes, each heard from its start to its end
        start_s = 100.0 + k * period_s
        for t_s in (start_s, start_s + pass_s / 2, start_s + pass_s):
            assert step(modes, t_s, link_ok=True) is Mode.GLIDE
        assert step(modes, start_s + pass_s + 300.1) is Mode.GLIDE  # past the old 300 s
        assert step(modes, start_s + period_s - 1.0) is Mode.GLIDE  # just before the next pass
    # a pass the plan promised brings nothing: SAFE MODE_LOSS_S after it should have started
    last_contact_s = 100.0 + 2 * period_s + pass_s
    assert step(modes, last_contact_s + BETWEEN_PASSES_S + 299.0) is Mode.GLIDE
    assert step(modes, last_contact_s + BETWEEN_PASSES_S + 301.0) is Mode.SAFE


@pytest.mark.parametrize("margin_s", [1.0, 60.0, 300.0, 5000.0])
def test_the_threshold_is_the_plans_gap_plus_the_margin_parameter(margin_s):
    gap_s = 1000.0
    modes = gliding(MODE_LINK_GAP_S=gap_s, MODE_LOSS_S=margin_s)
    assert modes.link_loss_limit_s() == gap_s + margin_s
    step(modes, 10.0, link_ok=True)
    assert step(modes, 10.0 + gap_s + margin_s - 0.5) is Mode.GLIDE
    assert step(modes, 10.0 + gap_s + margin_s + 0.5) is Mode.SAFE


def test_a_ground_parameter_change_of_the_plan_takes_effect_at_once():
    modes = gliding(MODE_LINK_GAP_S=RELAY_GAP_S)
    assert step(modes, 1000.0) is Mode.GLIDE
    modes.params.set("MODE_LINK_GAP_S", 0.0)  # e.g. PARAM_SET: continuous contact from now on
    assert step(modes, 1000.5) is Mode.SAFE


def test_margin_zero_never_enters_safe_for_link_loss():
    modes = gliding(MODE_LINK_GAP_S=100.0, MODE_LOSS_S=0.0)
    assert modes.link_loss_limit_s() is None
    assert step(modes, 1e7) is Mode.GLIDE


@pytest.mark.parametrize("loss_s", [300.0, 30.0])
def test_continuous_contact_keeps_the_old_rule(loss_s):
    """MODE_LINK_GAP_S 0 (interactive; the default): SAFE after MODE_LOSS_S, as before."""
    modes = gliding(MODE_LOSS_S=loss_s)
    assert step(modes, 5.0, link_ok=True) is Mode.GLIDE
    assert step(modes, 5.0 + loss_s - 0.5) is Mode.GLIDE
    assert step(modes, 5.0 + loss_s + 0.5) is Mode.SAFE
    assert modes.reason == f"no link for {loss_s:g} s"
    assert step(modes, 1e6, link_ok=True) is Mode.SAFE  # it waits for a ground command


def test_a_restart_in_the_gap_keeps_the_time_of_the_last_contact():
    modes = gliding(MODE_LINK_GAP_S=BETWEEN_PASSES_S)
    step(modes, 500.0, link_ok=True)
    assert step(modes, 20_000.0) is Mode.GLIDE
    saved = modes.export_state()
    assert saved["last_contact_us"] == 500 * S

    store = ParamStore(all_params(), {"DEP_CTRL_S": 0.0, "MODE_LINK_GAP_S": BETWEEN_PASSES_S})
    again = ModeManager(store, MissionStore(store), glide_speed_m_s=lambda rho: 41.0)
    again.restore_state(saved)
    # neither a new 300 s count from the restart nor a new gap from it: the same deadline
    assert step(again, 20_400.0) is Mode.GLIDE
    assert step(again, 500.0 + BETWEEN_PASSES_S + 299.0) is Mode.GLIDE
    assert step(again, 500.0 + BETWEEN_PASSES_S + 301.0) is Mode.SAFE
