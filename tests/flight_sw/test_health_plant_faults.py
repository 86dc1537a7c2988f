"""The plant's device failures (sitl.faults, default parameters) found by the flight software.

Closed loop (plant + flight software in one process through real MAVLink bytes): one
``deploy`` flight to ``ONSET_S`` is shared; each case continues a copy of it with one
failure injected at the plant (``ClosedLoop.inject``, as ``fault/set`` does), so the
flight software sees only what the HIL frames carry (fields_updated bits, values, missing
HIL_GPS). Asserted: the event named by contract C3 with its ``kind`` within the stated
delay. Two longer cases fly on for a few hundred seconds (nav lost, pitot failed) and
check survival on the truth.
"""

from __future__ import annotations

import copy
import math
import struct
import sys

import pytest

from flight_sw.health import PARAMS
from flight_sw.types import SensorFault
from sitl.faults import make_fault
from support.closed_loop import ClosedLoop

#: one xdist worker runs this file: its module fixtures (recorded flights, stacks) are built once
pytestmark = pytest.mark.xdist_group(__name__)

ONSET_S = 60.0
NAV_BACK_S = 260.0
STEP_S = 0.004
FIX_S = 0.2
HM = {p.name: p.default for p in PARAMS}
STALE = HM["HM_STALE_S"] + STEP_S
RATE_S = HM["HM_RATE_TAU"] * math.log(1.0 / (1.0 - HM["HM_RATE_MIN"])) + STEP_S

#: (unit, type) -> (event, kind, bound [s] after the onset). The plant's defaults
#: (sitl/faults.py): garbage within a plausible range (gyro +-3 rad/s, accel +-30 m/s^2,
#: baro 100..1500 Pa, pitot 0..150 Pa, nav +-1 km), wrong = gyro +0.05 rad/s and accel
#: +0.5 m/s^2 per axis, baro +30 Pa, pitot 0.5 x dp, nav +200 m north; slow = every 10th
#: sample (nav: every 10th fix, 2 s apart); delayed = 0.5 s late, nothing in the first
#: 0.5 s; intermittent = off ~1 s / on ~2 s, starting off.
# immutable: a copied flight may share the frame layouts (copy has no entry for them)
copy._deepcopy_dispatch.setdefault(struct.Struct, copy._deepcopy_atomic)  # type: ignore[attr-defined]

CASES = {
    ("gyro", "off"): ("EST_GYRO_FAULT", "stale", STALE),
    ("gyro", "stuck"): ("EST_GYRO_FAULT", "stuck", HM["HM_STUCK_S"] + STEP_S),
    ("gyro", "garbage"): ("EST_GYRO_FAULT", "range", 2 * HM["HM_RANGE_S"]),
    ("gyro", "wrong"): ("EST_GYRO_FAULT", "innovation", 10.0),      # measured 6.0 s
    ("gyro", "slow"): ("EST_GYRO_FAULT", "stale", RATE_S),
    ("gyro", "delayed"): ("EST_GYRO_FAULT", "stale", STALE),
    ("gyro", "intermittent"): ("EST_GYRO_FAULT", "stale", STALE),
    ("accel", "off"): ("EST_ACCEL_FAULT", "stale", STALE),
    ("accel", "stuck"): ("EST_ACCEL_FAULT", "stuck", HM["HM_STUCK_S"] + STEP_S),
    ("accel", "garbage"): ("EST_ACCEL_FAULT", "range", 3 * HM["HM_RANGE_S"]),   # fewer jumps > 30 m/s^2
    ("accel", "wrong"): ("EST_ACCEL_FAULT", "innovation", 10.0),    # measured 5.5 s
    ("accel", "slow"): ("EST_ACCEL_FAULT", "stale", RATE_S),
    ("accel", "delayed"): ("EST_ACCEL_FAULT", "stale", STALE),
    ("accel", "intermittent"): ("EST_ACCEL_FAULT", "stale", STALE),
    ("baro", "off"): ("EST_BARO_FAULT", "stale", STALE),
    ("baro", "stuck"): ("EST_BARO_FAULT", "stuck", HM["HM_STUCK_S"] + STEP_S),
    ("baro", "garbage"): ("EST_BARO_FAULT", "range", 2 * HM["HM_RANGE_S"]),
    ("baro", "wrong"): ("EST_BARO_FAULT", "innovation", HM["HM_INNOV_S"] + 0.5),
    ("baro", "slow"): ("EST_BARO_FAULT", "stale", RATE_S),
    ("baro", "delayed"): ("EST_BARO_FAULT", "stale", STALE),
    ("baro", "intermittent"): ("EST_BARO_FAULT", "stale", STALE),
    ("airspeed", "off"): ("EST_AIRSPEED_FAULT", "stale", STALE),
    ("airspeed", "stuck"): ("EST_AIRSPEED_FAULT", "stuck", HM["HM_STUCK_S"] + STEP_S),
    ("airspeed", "garbage"): ("EST_AIRSPEED_FAULT", "range", 2 * HM["HM_RANGE_S"]),
    ("airspeed", "wrong"): ("EST_AIRSPEED_FAULT", "innovation", HM["HM_INNOV_S"] + 0.5),
    ("airspeed", "slow"): ("EST_AIRSPEED_FAULT", "stale", RATE_S),
    ("airspeed", "delayed"): ("EST_AIRSPEED_FAULT", "stale", STALE),
    ("airspeed", "intermittent"): ("EST_AIRSPEED_FAULT", "stale", STALE),
    ("nav", "off"): ("EST_NAV_LOST", "stale", HM["HM_NAV_STALE_S"] + STEP_S),
    ("nav", "stuck"): ("EST_NAV_LOST", "stuck", (HM["HM_NAV_BAD_N"] - 1) * FIX_S + STEP_S),
    ("nav", "garbage"): ("EST_NAV_LOST", "innovation", (HM["HM_NAV_GATE_N"] - 1) * FIX_S + STEP_S),
    ("nav", "wrong"): ("EST_NAV_LOST", "innovation", (HM["HM_NAV_GATE_N"] - 1) * FIX_S + STEP_S),
    ("nav", "slow"): ("EST_NAV_LOST", "stale", HM["HM_NAV_STALE_S"] + STEP_S),
}
#: Not detected, flown through (asserted below): nav delayed 0.5 s (20 m along track, inside
#: the fix gate; no gap beyond HM_NAV_STALE_S). Nav intermittent (off ~1 s) is lost only in
#: the off periods longer than HM_NAV_STALE_S: not a table case.


@pytest.fixture(scope="module")
def at_onset() -> ClosedLoop:
    cl = ClosedLoop("deploy")
    cl.run(ONSET_S)
    assert cl.fsw.estimate.aligned and not [n for n in cl.fsw.events.counts if n.startswith("EST_")]
    return cl


def continued(at_onset: ClosedLoop, unit: str, type: str) -> ClosedLoop:
    """A copy of the shared flight (modules, e.g. the MAVLink dialect, are shared, not copied)."""
    cl = copy.deepcopy(at_onset, {id(m): m for m in list(sys.modules.values())})
    cl.inject(unit, type, ONSET_S)
    return cl


@pytest.mark.parametrize("unit,type", sorted(CASES))
def test_plant_failure_detected_within_its_delay(at_onset, unit, type):
    name, kind, bound_s = CASES[(unit, type)]
    cl = continued(at_onset, unit, type)
    events = cl.fsw.events
    cl.run(ONSET_S + bound_s + 0.5, hook=lambda c: name in c.fsw.events.counts)
    assert name in events.counts, (unit, type, dict(events.counts))
    delay_s = events.first_us[name] * 1e-6 - ONSET_S
    print(f"{unit} {type}: {name} ({kind}) {delay_s:.3f} s after the onset")
    assert 0.0 <= delay_s <= bound_s + 1e-9, delay_s
    first = next(e for e in events.recent if e.definition.name == name)
    assert first.args == {"kind": kind}
    assert cl.fsw.estimate.sensor_faults & SensorFault[unit.upper()]
    assert cl.plant.ended is None


def test_plant_nav_fix_half_a_second_late_is_flown_through(at_onset):
    cl = continued(at_onset, "nav", "delayed")
    cl.run(ONSET_S + 20.0)
    assert cl.plant.ended is None and "EST_NAV_LOST" not in cl.fsw.events.counts
    x, e = cl.plant.state, cl.fsw.estimate
    assert e.nav_valid and math.hypot(e.pos_ned_m[0] - x[0], e.pos_ned_m[1] - x[1]) < 40.0


def test_nav_lost_for_200_s_is_flown_through_and_reacquired(at_onset):
    """The nav fix off 60-260 s: dead reckoning (IMU, airspeed, wind estimate, baro), then
    re-acquired. Truth: no ground contact, bank and load within limits, the error inside
    the reported uncertainty."""
    cl = continued(at_onset, "nav", "off")
    cl.plant.faults.schedule(make_fault("nav", "ok"), round(NAV_BACK_S * 1e6))
    seen = {"bank": 0.0}

    def watch(c):
        if len(c.record.roll_rad):
            seen["bank"] = max(seen["bank"], abs(c.record.roll_rad[-1]))
        if NAV_BACK_S - 0.01 < c.time_s < NAV_BACK_S:
            e, x = c.fsw.estimate, c.plant.state
            seen["error"] = math.hypot(e.pos_ned_m[0] - x[0], e.pos_ned_m[1] - x[1])
            seen["sigma"] = e.position_sigma_m
            seen["nav_valid"] = e.nav_valid

    cl.run(NAV_BACK_S + 15.0, hook=watch)
    assert cl.plant.ended is None and min(cl.record.altitude_m) > 300.0
    assert seen["bank"] < math.radians(50.0) and cl.max_load_factor < 2.5
    assert not seen["nav_valid"] and seen["error"] < 3.0 * seen["sigma"]
    counts, first = cl.fsw.events.counts, cl.fsw.events.first_us
    assert counts["EST_NAV_LOST"] == 1 and counts["EST_NAV_OK"] == 1
    assert first["EST_NAV_OK"] * 1e-6 - NAV_BACK_S <= HM["HM_RECOVER_S"] + FIX_S + STEP_S
    assert {n for n in counts if n.startswith("EST_")} == {"EST_NAV_LOST", "EST_NAV_OK"}
    assert cl.fsw.estimate.nav_valid and not cl.fsw.estimate.sensor_faults


def test_pitot_failed_is_flown_on_a_synthetic_airspeed(at_onset):
    """The pitot reads half the dynamic pressure (0.71 x airspeed) from 60 s to the end
    (200 s): rejected, the flight continues on |v - wind|. Truth: the airspeed flown stays
    near the glide speed the pitot would have given, no stall, no ground contact."""
    cl = continued(at_onset, "airspeed", "wrong")
    worst = {"synthetic_error": 0.0, "synthetic": True}

    def watch(c):
        if c.time_s > ONSET_S + 2.0 and len(c.record.airspeed_m_s):
            e = c.fsw.estimate
            worst["synthetic"] = worst["synthetic"] and e.airspeed_synthetic
            worst["synthetic_error"] = max(worst["synthetic_error"], abs(e.airspeed_m_s - c.record.airspeed_m_s[-1]))

    cl.run(200.0, hook=watch)
    assert cl.plant.ended is None and min(cl.record.altitude_m) > 300.0
    assert worst["synthetic"] and worst["synthetic_error"] < 4.0
    assert cl.max_load_factor < 2.5
    late = [va for t, va in zip(cl.record.time_s, cl.record.airspeed_m_s) if t > 100.0]
    assert min(late) > 30.0
    assert {n for n in cl.fsw.events.counts if n.startswith("EST_")} == {"EST_AIRSPEED_FAULT"}


def test_gyro_off_flies_open_loop_at_the_glide_trim(at_onset):
    """No rotation measurement: the controller is off, aileron and rudder neutral, the
    elevator at the best-glide trim; the airframe's own stability flies. It buys minutes,
    not a flight: the spiral mode builds up (measured: bank 47 deg by 200 s after the
    failure, 88 deg and 3.4 g by 540 s, not asserted here)."""
    cl = continued(at_onset, "gyro", "off")
    cl.run(ONSET_S + 120.0)
    assert cl.plant.ended is None and "EST_GYRO_FAULT" in cl.fsw.events.counts
    cmd = cl.fsw.command_out
    assert cmd.roll == 0.0 and cmd.yaw == 0.0 and -1.0 < cmd.pitch < 1.0
    late = [i for i, t in enumerate(cl.record.time_s) if t > ONSET_S]
    assert min(cl.record.altitude_m[i] for i in late) > cl.record.altitude_m[late[0]] - 400.0
