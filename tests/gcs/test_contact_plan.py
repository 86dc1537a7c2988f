"""The contact plan the launcher gives the flight software (``gcs.up.scenario_fsw_params``):
``MODE_LINK_GAP_S`` derived from a scenario's ``[link]``, checked against the link emulator's own
:class:`~sitl.link_emulator.ContactSchedule` (gcs may not import sitl; a test may), and the fault
cases that used to switch SAFE off (``MODE_LOSS_S: 0``) now covered by the plan."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs import up
from gcs.faults.case import scenario_toml
from gcs.faults.schema import load_matrix
from protocols.data import resolve_example
from sitl.config import load_toml
from sitl.link_emulator import SOL_S, ContactSchedule, LinkParams, parse_link
from sitl.scenario import load_scenario


def emulator_gap_s(link: LinkParams) -> float:
    """The longest time without an uplink frame at the vehicle, from the emulator's schedule:
    the first frame the ground sent at sim time 0 arrives after the uplink delay, in the
    window containing it or the next; later ones whenever a window is open."""
    delay_us = (link.light_time_s + link.up.store_forward_s + link.up.jitter_s) * 1e6
    schedule = ContactSchedule(link)
    start_us, _ = schedule.window(delay_us)
    first_us = max(start_us, delay_us)
    windows = schedule.passes(0.0, 3 * SOL_S * 1e6)
    blackout_us = max((a2 - b1 for (_, b1), (a2, _) in zip(windows, windows[1:])), default=0.0)
    return max(first_us, blackout_us) * 1e-6


def params(scenario: str | Path) -> dict[str, float]:
    return {k: float(v) for k, v in (p.split("=", 1) for p in up.scenario_fsw_params(str(scenario)))}


def test_the_relay_scenario_gives_the_gap_to_its_first_uplink_frame():
    got = params("relay")
    link = load_scenario(resolve_example("scenarios", "relay")).link
    assert link is not None
    # light time 750 s > the 03:00 pass (60-540 s): nothing from the ground until the 15:00 pass
    assert got["MODE_LINK_GAP_S"] == 44_448.0
    assert abs(got["MODE_LINK_GAP_S"] - emulator_gap_s(link)) < 1.0
    # the scenario's own [flight_software.params] still come through
    assert got["DEP_CTRL_S"] == 0.0 and got["CTL_SCH_ALT_MAX"] == 4000.0


def test_the_dte_scenario_gives_its_overnight_blackout():
    link = load_scenario(resolve_example("scenarios", "dte")).link
    assert link is not None
    assert params("dte")["MODE_LINK_GAP_S"] == pytest.approx(emulator_gap_s(link), abs=1.0)
    assert params("dte")["MODE_LINK_GAP_S"] == pytest.approx(16 * SOL_S / 24, abs=1.0)  # 17:00 to 09:00


@pytest.mark.parametrize("scenario", ["interactive", "cruise", "glide", "deploy", "soar_shear"])
def test_continuous_contact_without_delay_adds_nothing(scenario):
    assert "MODE_LINK_GAP_S" not in params(scenario)


LINKS = [
    {"profile": "interactive", "light_time_s": 180.0},
    {"profile": "interactive", "light_time_s": 60.0, "up": {"jitter_s": 5.0}},
    {"profile": "dte"},
    {"profile": "dte", "windows_h": [[22.0, 2.0], [9.0, 17.0]], "start_local_time_h": 23.0},
    {"profile": "dte", "windows_h": [[0.0, 24.0]], "light_time_s": 60.0},
    {"profile": "dte", "windows_h": [[9.0, 14.0], [12.0, 17.0]]},
    {"profile": "relay"},
    {"profile": "relay", "pass_centers_h": [3.0, 10.0, 20.0], "pass_duration_s": 900.0, "light_time_s": 60.0},
    {"profile": "relay", "start_local_time_h": 2.9, "light_time_s": 1.0, "store_forward_s": 60.0,
     "up": {"store_forward_s": 30.0}},
    {"profile": "relay", "light_time_s": 1400.0, "up": {"store_forward_s": 3.5 * SOL_S}},
]


@pytest.mark.parametrize("link", LINKS, ids=[str(i) for i in range(len(LINKS))])
def test_the_derived_gap_is_the_emulators(tmp_path, link):
    """The same figure as the emulator's schedule for the profile defaults, wrapping windows,
    overlapping windows, irregular passes, store-and-forward per direction and jitter."""
    path = tmp_path / "s.toml"
    lines = ["[link]", *(f"{k} = {v!r}".replace("'", '"') for k, v in link.items() if k != "up")]
    if "up" in link:
        lines += ["[link.up]", *(f"{k} = {v!r}" for k, v in link["up"].items())]
    path.write_text("\n".join(lines) + "\n")
    want_s = emulator_gap_s(parse_link(load_toml(path).section("link")))  # the plant's reading of it
    assert up.contact_plan_gap_s(link) == pytest.approx(want_s, abs=1e-3)
    assert params(path).get("MODE_LINK_GAP_S", 0.0) == pytest.approx(want_s, abs=1.0)


def test_the_scenarios_own_parameter_wins(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[link]\nprofile = "relay"\n[flight_software.params]\nMODE_LINK_GAP_S = 1200.0\n')
    # (a relay link also gets the telemetry budget, RAD_DL_*, and the signing rule, RAD_SIGN_ALL=1)
    # (and the record files' CFDP round trip, REC_FD_RTT_S: 2 x 750 s of light time + the orbiter's 3600 s)
    # (and, on a deep-space link, the periodic streams pause through an outage: RAD_DL_PAUSE)
    assert up.scenario_fsw_params(str(path)) == ["REC_FD_RTT_S=5100.0", "RAD_DL_BPS=32000.0", "RAD_DL_OVH_B=16",
                                                 "MODE_LINK_GAP_S=1200.0", "RAD_DL_PAUSE=1", "RAD_SIGN_ALL=1"]


def test_the_record_files_round_trip_is_the_links(tmp_path):
    # relay.toml: 750 s of light time each way, the orbiter holds the downlink 60 s, the uplink 0 s
    assert params(resolve_example("scenarios", "relay"))["REC_FD_RTT_S"] == 1560.0
    assert up.link_round_trip_s({"profile": "dte", "light_time_s": 100.0}) == 202.0  # + 1 s each way
    assert up.link_round_trip_s({"profile": "interactive"}) == 0.0
    limits = up.record_file_limits(str(resolve_example("scenarios", "relay")))
    assert limits is not None and limits.nak_interval_s == 1.5 * 1560.0
    # one transaction outlives the gap between passes
    assert limits.nak_interval_s * limits.nak_limit > up.contact_plan_gap_s({"profile": "relay"})


@pytest.mark.parametrize("link", ['profile = "relay"\npass_centers_h = "3"', 'profile = "moon"',
                                  'profile = "dte"\nwindows_h = [[9.0]]', 'profile = "dte"\nlight_time_s = "far"'])
def test_a_link_it_cannot_read_derives_nothing(tmp_path, link):
    """The plant rejects such a file, naming the field; the launcher must not fail first."""
    path = tmp_path / "s.toml"
    path.write_text(f"[link]\n{link}\n[flight_software.params]\nDEP_CTRL_S = 0.0\n")
    # no contact-plan parameter; a dte/relay profile still gets the signing rule and its
    # telemetry budget (the profile is readable)
    derived = [p for p in up.scenario_fsw_params(str(path)) if p != "RAD_SIGN_ALL=1" and not p.startswith("RAD_DL_")]
    assert derived == ["DEP_CTRL_S=0.0"]


def test_the_profile_defaults_copied_into_gcs_are_the_emulators():
    for profile in ("interactive", "dte", "relay"):
        d = LinkParams.defaults(profile)
        assert up._PROFILE_LIGHT_TIME_S[profile] == d.light_time_s
        assert up._PROFILE_UP_STORE_FORWARD_S[profile] == d.up.store_forward_s
    d = LinkParams()
    assert (up._DEFAULT_START_LOCAL_TIME_H, up._DEFAULT_PASS_CENTERS_H, up._DEFAULT_PASS_DURATION_S,
            up._DEFAULT_WINDOWS_H) == (d.start_local_time_h, d.pass_centers_h, d.pass_duration_s, d.windows_h)
    assert up._SOL_S == SOL_S


@pytest.mark.parametrize("name", ["relay-sol", "blackout-2h"])
def test_the_fault_cases_blackouts_are_inside_the_plan(tmp_path, name):
    """The cases that soar alone through a blackout need no SAFE switch-off any more: the gap
    the plan gives is at least the longest blackout in the case's duration, and it is the one
    the case's own link has."""
    matrix = load_matrix(resolve_example("faults", "default"))
    (case,) = [c.as_dict() for c in matrix.expand() if c.name == name]
    assert "MODE_LOSS_S" not in case["fsw_params"]
    path = tmp_path / "case.toml"
    path.write_text(scenario_toml(case))
    scenario = load_scenario(path)
    assert scenario.link is not None
    got = params(path)
    assert "MODE_LOSS_S" not in got
    assert got["MODE_LINK_GAP_S"] == pytest.approx(emulator_gap_s(scenario.link), abs=1.0)
    windows = ContactSchedule(scenario.link).passes(0.0, case["duration_s"] * 1e6)
    longest_us = max(a2 - b1 for (_, b1), (a2, _) in zip(windows, windows[1:] + [(case["duration_s"] * 1e6, 0.0)]))
    assert longest_us * 1e-6 < got["MODE_LINK_GAP_S"]
