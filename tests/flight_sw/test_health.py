"""Sensor-health monitor: each device x failure kind detected within its stated delay.

One closed-loop ``deploy`` flight (plant + flight software through real MAVLink bytes) is
flown once per module to 90 s and its decoded SensorSamples recorded with the truth. The
failures of :mod:`support.fault_streams` are applied from ``ONSET_S`` (aligned, gliding)
to a copy of an estimator replayed to that point, open loop: detection, delay, events,
recovery and the degraded estimate are asserted against the truth. The plant's own
failures, closed loop, are in test_health_plant_faults.py.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import pytest

from flight_sw.estimator import Estimator
from flight_sw.events import EventLog
from flight_sw.health import EVENTS, KINDS, PARAMS, SensorHealth
from flight_sw.app import all_params
from flight_sw.params import ParamStore
from flight_sw.types import UPDATED_ALL, UPDATED_DIFF_PRESSURE, SensorFault
from support import fault_streams as fs
from support.closed_loop import ClosedLoop

#: one xdist worker runs this file: its module fixtures (recorded flights, stacks) are built once
pytestmark = pytest.mark.xdist_group(__name__)

ONSET_S = 60.0
STEP_S = 0.004
HM = {p.name: p.default for p in PARAMS}
FIX_S = 0.2                                    # the scenario's 5 Hz nav fix

#: (device, kind) -> (first event, its kind, detection-delay bound [s] from the onset)
#: Bounds follow from the defaults: stale after HM_STALE_S (nav HM_NAV_STALE_S after the last
#: fix); stuck after HM_STUCK_S (nav: the HM_NAV_BAD_N-th identical fix); range after
#: HM_RANGE_S of bad samples; slow/intermittent when the new-sample fraction, averaged over
#: HM_RATE_TAU, falls below HM_RATE_MIN; innovation after HM_INNOV_S beyond the gate, nav
#: at the HM_NAV_GATE_N-th gated fix; the IMU "wrong" bounds are measured (the filter must
#: first need a steady correction; see the module docstring of flight_sw.health).
EXPECTED = {
    ("gyro", "off"): ("EST_GYRO_FAULT", "stale", HM["HM_STALE_S"] + STEP_S),
    ("gyro", "stuck"): ("EST_GYRO_FAULT", "stuck", HM["HM_STUCK_S"] + STEP_S),
    ("gyro", "garbage"): ("EST_GYRO_FAULT", "range", 2 * HM["HM_RANGE_S"]),
    ("gyro", "wrong"): ("EST_GYRO_FAULT", "innovation", 20.0),
    ("gyro", "slow"): ("EST_GYRO_FAULT", "stale", 0.5),
    ("gyro", "intermittent"): ("EST_GYRO_FAULT", "stale", 0.6),
    ("accel", "off"): ("EST_ACCEL_FAULT", "stale", HM["HM_STALE_S"] + STEP_S),
    ("accel", "stuck"): ("EST_ACCEL_FAULT", "stuck", HM["HM_STUCK_S"] + STEP_S),
    ("accel", "garbage"): ("EST_ACCEL_FAULT", "range", 2 * HM["HM_RANGE_S"]),
    ("accel", "wrong"): ("EST_ACCEL_FAULT", "innovation", 12.0),
    ("accel", "slow"): ("EST_ACCEL_FAULT", "stale", 0.5),
    ("accel", "intermittent"): ("EST_ACCEL_FAULT", "stale", 0.6),
    ("baro", "off"): ("EST_BARO_FAULT", "stale", HM["HM_STALE_S"] + STEP_S),
    ("baro", "stuck"): ("EST_BARO_FAULT", "stuck", HM["HM_STUCK_S"] + STEP_S),
    ("baro", "garbage"): ("EST_BARO_FAULT", "range", 2 * HM["HM_RANGE_S"]),
    ("baro", "wrong"): ("EST_BARO_FAULT", "innovation", HM["HM_INNOV_S"] + 0.5),
    ("baro", "slow"): ("EST_BARO_FAULT", "stale", 0.5),
    ("baro", "intermittent"): ("EST_BARO_FAULT", "stale", 0.6),
    ("airspeed", "off"): ("EST_AIRSPEED_FAULT", "stale", HM["HM_STALE_S"] + STEP_S),
    ("airspeed", "stuck"): ("EST_AIRSPEED_FAULT", "stuck", HM["HM_STUCK_S"] + STEP_S),
    ("airspeed", "garbage"): ("EST_AIRSPEED_FAULT", "range", 2 * HM["HM_RANGE_S"]),
    ("airspeed", "wrong"): ("EST_AIRSPEED_FAULT", "innovation", HM["HM_INNOV_S"] + 0.5),
    ("airspeed", "slow"): ("EST_AIRSPEED_FAULT", "stale", 0.5),
    ("airspeed", "intermittent"): ("EST_AIRSPEED_FAULT", "stale", 0.6),
    ("nav", "off"): ("EST_NAV_LOST", "stale", HM["HM_NAV_STALE_S"] + STEP_S),
    ("nav", "stuck"): ("EST_NAV_LOST", "stuck", (HM["HM_NAV_BAD_N"] - 1) * FIX_S + STEP_S),
    ("nav", "garbage"): ("EST_NAV_LOST", "innovation", (HM["HM_NAV_GATE_N"] - 1) * FIX_S + STEP_S),
    ("nav", "wrong"): ("EST_NAV_LOST", "innovation", (HM["HM_NAV_GATE_N"] - 1) * FIX_S + STEP_S),
    ("nav", "slow"): ("EST_NAV_LOST", "stale", HM["HM_NAV_STALE_S"] + STEP_S),
    ("nav", "delayed"): ("EST_NAV_LOST", "innovation", (HM["HM_NAV_GATE_N"] - 1) * FIX_S + STEP_S),
    ("nav", "intermittent"): ("EST_NAV_LOST", "stale", HM["HM_NAV_STALE_S"] + STEP_S),
}
#: an accelerometer gone wrong first makes the nav fixes disagree with the prediction
ALSO_ALLOWED = {("accel", "wrong"): {"EST_NAV_LOST", "EST_NAV_OK"}}


class Flight:
    def __init__(self, until_s: float) -> None:
        cl = ClosedLoop("deploy")
        self.samples: list = []
        step = cl.fsw.step

        def recording_step(sample):
            self.samples.append(sample)
            return step(sample)

        cl.fsw.step = recording_step
        cl.run(until_s)
        self.record = cl.record
        self.params = cl.fsw.params.snapshot()
        self.fsw_events = dict(cl.fsw.events.counts)
        self.history = list(cl.fsw.estimator.health.history)

    def truth_at(self, t_s: float):
        """(north, east, altitude [m], airspeed [m/s]) recorded nearest to t_s (every 0.1 s)."""
        r = self.record
        i = min(range(len(r.time_s)), key=lambda k: abs(r.time_s[k] - t_s))
        return r.north_m[i], r.east_m[i], r.altitude_m[i], r.airspeed_m_s[i]


@pytest.fixture(scope="module")
def flight() -> Flight:
    return Flight(90.0)


@pytest.fixture(scope="module")
def at_onset(flight):
    """An estimator (with its EventLog) replayed to ONSET_S, and the index of the next sample."""
    events = EventLog()
    est = Estimator(ParamStore(all_params(), flight.params), events)
    k0 = round(ONSET_S / STEP_S)
    for s in flight.samples[:k0]:
        e = est.update(s)
    assert e.aligned and e.nav_valid and not e.sensor_faults
    return est, events, k0


def fresh(at_onset):
    est, events, k0 = copy.deepcopy(at_onset)
    est.health.events = events
    return est, events, k0


# -- the healthy flight -------------------------------------------------------------------
def test_healthy_flight_raises_no_alarm(flight):
    """The recorded 90 s (release, inflation, pull-out, glide in turbulence): no event."""
    assert flight.history == [] and not [n for n in flight.fsw_events if n.startswith("EST_")]


def test_events_are_declared_in_block_3_with_the_contract_names():
    names = {e.name for e in EVENTS}
    for dev in ("GYRO", "ACCEL", "BARO", "AIRSPEED"):
        assert {f"EST_{dev}_FAULT", f"EST_{dev}_OK"} <= names
    assert {"EST_NAV_LOST", "EST_NAV_OK"} <= names
    assert all(e.id >> 8 == 0x03 for e in EVENTS)
    assert all("{kind}" in e.format for e in EVENTS if e.name.endswith(("FAULT", "LOST")))


def test_health_params_are_in_the_table_with_units_and_ranges():
    table = {p.name: p for p in all_params()}
    for p in PARAMS:
        assert table[p.name] == p and p.min <= p.default <= p.max and p.description


# -- detection ------------------------------------------------------------------------------
@pytest.mark.parametrize("device,kind", sorted(EXPECTED))
def test_failure_detected_within_its_delay(at_onset, flight, device, kind):
    est, events, k0 = fresh(at_onset)
    name, check, bound_s = EXPECTED[(device, kind)]
    allowed = ALSO_ALLOWED.get((device, kind), set())
    stream = fs.apply(flight.samples[k0:k0 + round((bound_s + 1.0) / STEP_S)], device, kind,
                      prior=flight.samples[:k0])
    detected = None
    for s in stream:
        e = est.update(s)
        for ev in events.drain():
            assert ev.definition.name == name or ev.definition.name in allowed, (ev.definition.name, ev.args)
            if ev.definition.name == name:
                detected = ev
        if detected is not None:
            break
    assert detected is not None, f"{device} {kind}: no {name} within {bound_s + 1.0:.2f} s"
    delay_s = detected.time_us * 1e-6 - ONSET_S
    assert 0.0 <= delay_s <= bound_s + 1e-9
    assert detected.args == {"kind": check}
    flag = SensorFault[device.upper()]
    assert e.sensor_faults & flag


def test_single_bad_samples_are_rejected_without_a_fault(at_onset, flight):
    """One garbage sample in 20, on every device: each is dropped, none is declared failed."""
    est, events, k0 = fresh(at_onset)
    nan = float("nan")
    for i, s in enumerate(flight.samples[k0:k0 + 2500]):
        if i % 20 == 0:
            s = replace(s, imu=replace(s.imu, gyro_body_rad_s=(nan, 0.0, 0.0), accel_body_m_s2=(1e4, 0.0, 0.0)),
                        air=replace(s.air, abs_pressure_pa=-1.0, diff_pressure_pa=1e6))
        est.update(s)
    assert events.counts == {} and est.counters["bad_imu"] == 125 and est.counters["bad_air"] == 250


# -- recovery (hysteresis) ---------------------------------------------------------------------
@pytest.mark.parametrize("device", fs.DEVICES)
def test_recovery_after_the_declared_healthy_time(at_onset, flight, device):
    est, events, k0 = fresh(at_onset)
    off_n = round(3.0 / STEP_S)
    samples = flight.samples[k0:k0 + off_n + round((HM["HM_RECOVER_S"] + 2.0) / STEP_S)]
    list(map(est.update, fs.apply(samples[:off_n], device, "off")))
    assert est.health.faults == SensorFault[device.upper()]
    recovered = None
    for s in samples[off_n:]:
        e = est.update(s)
        if not e.sensor_faults:
            recovered = e.time_us * 1e-6 - (ONSET_S + 3.0)
            break
    name = "EST_NAV_OK" if device == "nav" else f"EST_{device.upper()}_OK"
    assert recovered is not None and events.counts[name] == 1
    # healthy again HM_RECOVER_S after the last failed check, not before: the nav fix's
    # staleness clears with the first fix, the others' when the new-sample fraction is back
    # above HM_RATE_MIN (its average over HM_RATE_TAU starts from 0)
    rate_s = HM["HM_RATE_TAU"] * math.log(1.0 / (1.0 - HM["HM_RATE_MIN"]))
    assert HM["HM_RECOVER_S"] - STEP_S - 1e-9 <= recovered <= HM["HM_RECOVER_S"] + rate_s + 2 * STEP_S


def test_imu_found_wrong_by_its_innovation_stays_failed(at_onset, flight):
    est, events, k0 = fresh(at_onset)
    n = round(15.0 / STEP_S)
    list(map(est.update, fs.apply(flight.samples[k0:k0 + n], "accel", "wrong", prior=flight.samples[:k0])))
    assert est.health.faults & SensorFault.ACCEL
    list(map(est.update, flight.samples[k0 + n:k0 + n + round(8.0 / STEP_S)]))  # healthy data again
    assert est.health.faults & SensorFault.ACCEL and "EST_ACCEL_OK" not in events.counts


# -- degraded estimate -------------------------------------------------------------------------
def test_nav_lost_dead_reckons_with_growing_uncertainty_and_reacquires(at_onset, flight):
    est, events, k0 = fresh(at_onset)
    lost_n = round(20.0 / STEP_S)
    sigmas, errors = [], []
    for i, s in enumerate(fs.apply(flight.samples[k0:k0 + lost_n], "nav", "off")):
        e = est.update(s)
        if i % 250 == 249:
            n, east, alt, _ = flight.truth_at(e.time_us * 1e-6)
            sigmas.append(e.position_sigma_m)
            errors.append((math.hypot(e.pos_ned_m[0] - n, e.pos_ned_m[1] - east), abs(e.alt_m - alt)))
    assert not e.nav_valid and e.sensor_faults == SensorFault.NAV
    assert all(b >= a for a, b in zip(sigmas[1:], sigmas[2:]))        # grows while dead reckoning
    assert sigmas[-1] > 2.0 * sigmas[0]
    horizontal, vertical = errors[-1]
    assert horizontal < 3.0 * sigmas[-1] and horizontal < 150.0          # 20 s of IMU + airspeed + wind
    assert vertical < 30.0 and est.counters["baro_fused"] > 0            # baro holds the altitude
    for s in flight.samples[k0 + lost_n:k0 + lost_n + round(7.0 / STEP_S)]:
        e = est.update(s)
    n, east, alt, _ = flight.truth_at(e.time_us * 1e-6)
    assert e.nav_valid and not e.sensor_faults and events.counts["EST_NAV_OK"] == 1
    assert math.hypot(e.pos_ned_m[0] - n, e.pos_ned_m[1] - east) < 15.0 and e.position_sigma_m < 10.0


def test_pitot_failed_gives_a_synthetic_airspeed_near_the_truth(at_onset, flight):
    est, events, k0 = fresh(at_onset)
    worst = 0.0
    for i, s in enumerate(fs.apply(flight.samples[k0:k0 + round(25.0 / STEP_S)], "airspeed", "stuck")):
        e = est.update(s)
        if e.airspeed_synthetic and i % 25 == 0:
            worst = max(worst, abs(e.airspeed_m_s - flight.truth_at(e.time_us * 1e-6)[3]))
            assert e.dynamic_pressure_pa == pytest.approx(0.5 * e.density_kg_m3 * e.airspeed_m_s ** 2)
    assert e.airspeed_synthetic and worst < 3.0


def test_baro_wrong_is_rejected_density_and_altitude_hold(at_onset, flight):
    est, events, k0 = fresh(at_onset)
    clean = copy.deepcopy(at_onset)[0]
    samples = flight.samples[k0:k0 + round(20.0 / STEP_S)]
    for s, bad in zip(samples, fs.apply(samples, "baro", "wrong")):
        e, ref = est.update(bad), clean.update(s)
    assert e.sensor_faults == SensorFault.BARO
    assert e.density_kg_m3 == pytest.approx(ref.density_kg_m3, rel=0.03)  # +30 Pa would be +4 %
    assert abs(e.alt_m - ref.alt_m) < 5.0


def test_fields_updated_cleared_is_no_new_sample(at_onset, flight):
    """C2: a pitot whose bits are cleared is not read, whatever its field holds."""
    est, events, k0 = fresh(at_onset)
    e0 = est.update(flight.samples[k0])
    s = flight.samples[k0 + 1]
    e1 = est.update(replace(s, air=replace(s.air, diff_pressure_pa=0.0),
                            fields_updated=UPDATED_ALL & ~UPDATED_DIFF_PRESSURE))
    assert e1.dynamic_pressure_pa == e0.dynamic_pressure_pa and est.counters["bad_air"] == 0


# -- cost -------------------------------------------------------------------------------------
def test_the_monitor_alone_finds_nothing_in_healthy_data(flight):
    """The monitor's own calls over 5000 healthy HIL steps, without the estimator: no fault.
    (Its cost per step is a benchmark figure, docs/faults.md, not a test's.)"""
    health = SensorHealth(ParamStore(all_params(), flight.params))
    samples = flight.samples[15000:20000]
    bias = (0.0, 0.0, 0.0)
    corr = [0.0] * 6
    for s in samples:
        t = s.imu.time_us
        u = s.fields_updated
        health.imu(t, STEP_S, u, s.imu.gyro_body_rad_s, s.imu.accel_body_m_s2)
        a = s.air
        health.air(t, STEP_S, u, a.abs_pressure_pa, a.diff_pressure_pa, a.temperature_k, a.pressure_alt_m)
        if s.nav is not None:
            health.nav_fix(t, (s.nav.lat_rad, s.nav.lon_rad, s.nav.alt_m))
            health.nav_gated(False)
        health.end_step(t, STEP_S, bias, bias, corr, a.pressure_alt_m, True, False)
    assert health.faults == SensorFault.NONE


def test_kinds_are_the_contract_kinds():
    assert KINDS == ("range", "stale", "stuck", "innovation")
