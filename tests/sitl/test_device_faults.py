"""Device failures (sitl.faults) on the plant's sensor frames: what each FAILURE_TYPE does to
each emulated device, its defaults and overrides, scheduling on sim time, determinism."""

from __future__ import annotations

import math

import pytest
from numpy.testing import assert_allclose

from protocols.mavlink import FrameParser, dialect, new_mav
from sitl.atmosphere import pressure_altitude_m
from sitl.faults import DEFAULTS, TYPES, UNITS, FaultError, FaultInjector, make_fault
from sitl.hil import encode_sensor_frame
from sitl.plant import ALL_FIELDS_UPDATED, Plant, SensorFrame
from sitl.scenario import load_scenario
from sitl.sensors import NavFix

DT_US = 4000
NAV_EVERY = 50  # a fix every 50 steps (5 Hz at 250 Hz)
BITS = {"accel": 0x7, "gyro": 0x38, "baro": 0x1A00, "airspeed": 0x400}


def frame(k: int) -> SensorFrame:
    """Step k's true frame: every value a distinct function of k (a fix every NAV_EVERY steps)."""
    x = float(k)
    nav = NavFix(k * DT_US / 1e6, (10.0 + x, 20.0 + x, -1000.0 - x), (30.0, 1.0, 0.1 * x)) if k % NAV_EVERY == 0 else None
    p = 600.0 + 0.01 * x
    return SensorFrame(k * DT_US, (0.1 + x, 0.2, -3.7), (0.01 * x, -0.02, 0.03), p, 20.0 + 0.1 * x,
                       pressure_altitude_m(p), 210.0 + 0.001 * x, nav)


def run(faults: FaultInjector, steps: int, start: int = 0) -> list[SensorFrame]:
    return [faults.process(frame(k)) for k in range(start, start + steps)]


def injector(unit: str, type: str, params: dict | None = None, seed: int = 7, at_us: int = 0) -> FaultInjector:
    f = FaultInjector(seed)
    f.schedule(make_fault(unit, type, params), at_us)
    return f


def value(f: SensorFrame, unit: str):
    return {"gyro": f.gyro_body_rad_s, "accel": f.accel_body_m_s2,
            "baro": (f.abs_pressure_pa, f.pressure_alt_m, f.temperature_k),
            "airspeed": f.diff_pressure_pa, "nav": f.nav}[unit]


def others_unchanged(out: SensorFrame, k: int, unit: str) -> bool:
    true = frame(k)
    return all(value(out, u) == value(true, u) for u in UNITS if u != unit) \
        and out.fields_updated | BITS.get(unit, 0) == ALL_FIELDS_UPDATED


SCALAR_UNITS = ("gyro", "accel", "baro", "airspeed")


@pytest.mark.parametrize("unit", SCALAR_UNITS)
def test_off_clears_the_units_bits_and_holds_its_onset_sample(unit):
    out = run(injector(unit, "off", at_us=10 * DT_US), 30)
    assert all(f.fields_updated == ALL_FIELDS_UPDATED for f in out[:10])
    for k, f in enumerate(out[10:], start=10):
        assert f.fields_updated == ALL_FIELDS_UPDATED & ~BITS[unit]
        assert value(f, unit) == value(frame(10), unit)
        assert others_unchanged(f, k, unit)


def test_nav_off_sends_no_fix_and_touches_nothing_else():
    out = run(injector("nav", "off"), 200)
    assert all(f.nav is None and f.fields_updated == ALL_FIELDS_UPDATED for f in out)
    assert [f.gyro_body_rad_s for f in out] == [frame(k).gyro_body_rad_s for k in range(200)]


@pytest.mark.parametrize("unit", UNITS)
def test_stuck_repeats_the_first_sample_after_the_onset_and_looks_alive(unit):
    out = run(injector(unit, "stuck", at_us=3 * DT_US), 160)
    if unit == "nav":
        fixes = [f.nav for f in out if f.nav is not None]
        assert len(fixes) == 4  # fixes keep coming at their rate, each the first one's position
        assert all(n.pos_ned_m == frame(50).nav.pos_ned_m and n.vel_ned_m_s == frame(50).nav.vel_ned_m_s
                   for n in fixes[1:])
        assert fixes[0] == frame(0).nav and [n.time_s for n in fixes] == [0.0, 0.2, 0.4, 0.6]
        return
    assert all(f.fields_updated == ALL_FIELDS_UPDATED for f in out)
    assert all(value(f, unit) == value(frame(3), unit) for f in out[3:])
    assert value(out[2], unit) == value(frame(2), unit)


@pytest.mark.parametrize("unit", SCALAR_UNITS)
def test_garbage_is_uniform_over_the_default_range_finite_and_seeded(unit):
    low, high = DEFAULTS["garbage"][unit]["low"], DEFAULTS["garbage"][unit]["high"]
    out = run(injector(unit, "garbage"), 400)
    raw = [value(f, unit) for f in out]
    xs = [v[0] if isinstance(v, tuple) else v for v in raw]
    assert all(math.isfinite(x) and low <= x <= high for x in xs)
    assert abs(sum(xs) / len(xs) - (low + high) / 2) < 0.1 * (high - low)  # uniform: the mean is mid-range
    assert min(xs) < low + 0.1 * (high - low) and max(xs) > high - 0.1 * (high - low)
    assert all(f.fields_updated == ALL_FIELDS_UPDATED for f in out)
    if unit == "baro":  # the pressure altitude follows the garbage pressure; the temperature stays true
        assert all(v[1] == pytest.approx(pressure_altitude_m(v[0])) for v in raw)
        assert [v[2] for v in raw] == [frame(k).temperature_k for k in range(400)]
    again = run(injector(unit, "garbage"), 400)
    assert [value(f, unit) for f in again] == raw  # the same seed: the same garbage
    other = run(injector(unit, "garbage", seed=8), 400)
    assert [value(f, unit) for f in other] != raw


def test_garbage_range_and_nav_offsets_follow_the_params():
    out = run(injector("gyro", "garbage", {"low": 5.0, "high": 6.0}), 50)
    assert all(5.0 <= x <= 6.0 for f in out for x in f.gyro_body_rad_s)
    nav = [(f.nav, frame(k).nav) for k, f in enumerate(run(injector("nav", "garbage", {"position_m": 10.0}), 500))
           if f.nav is not None]
    assert len(nav) == 10
    for got, true in nav:
        d = [a - b for a, b in zip(got.pos_ned_m, true.pos_ned_m)]
        assert all(abs(x) <= 10.0 for x in d) and any(abs(x) > 0.1 for x in d)
        assert all(abs(a - b) <= 50.0 for a, b in zip(got.vel_ned_m_s, true.vel_ned_m_s))


@pytest.mark.parametrize("unit, params, expect", [
    ("gyro", None, lambda t: tuple(x + 0.05 for x in t.gyro_body_rad_s)),
    ("gyro", {"scale": 2.0, "bias": [0.0, 1.0, -1.0]},
     lambda t: (2 * t.gyro_body_rad_s[0], 2 * t.gyro_body_rad_s[1] + 1, 2 * t.gyro_body_rad_s[2] - 1)),
    ("accel", None, lambda t: tuple(x + 0.5 for x in t.accel_body_m_s2)),
    ("airspeed", None, lambda t: 0.5 * t.diff_pressure_pa),
    ("baro", {"bias": -5.0}, lambda t: (t.abs_pressure_pa - 5.0, pressure_altitude_m(t.abs_pressure_pa - 5.0),
                                        t.temperature_k)),
])
def test_wrong_scales_and_biases_the_reading(unit, params, expect):
    out = run(injector(unit, "wrong", params), 20)
    for k, f in enumerate(out):
        assert_allclose(value(f, unit), expect(frame(k)), rtol=1e-12)
        assert others_unchanged(f, k, unit) and f.fields_updated == ALL_FIELDS_UPDATED


def test_wrong_nav_offsets_the_fix():
    out = run(injector("nav", "wrong", {"velocity_bias_m_s": 1.0}), 101)
    got, true = out[100].nav, frame(100).nav
    assert_allclose(got.pos_ned_m, (true.pos_ned_m[0] + 200.0, true.pos_ned_m[1], true.pos_ned_m[2]))
    assert_allclose(got.vel_ned_m_s, [v + 1.0 for v in true.vel_ned_m_s])


@pytest.mark.parametrize("unit", SCALAR_UNITS)
def test_slow_produces_every_divisor_th_sample(unit):
    out = run(injector(unit, "slow", {"divisor": 4}, at_us=2 * DT_US), 22)
    produced = [k for k, f in enumerate(out) if f.fields_updated & BITS[unit]]
    assert produced == [0, 1, 2, 6, 10, 14, 18]
    assert value(out[5], unit) == value(frame(2), unit)  # between samples: the last one produced
    assert value(out[6], unit) == value(frame(6), unit)


def test_slow_nav_sends_every_tenth_fix_by_default():
    out = run(injector("nav", "slow"), 50 * 25)
    assert [k for k, f in enumerate(out) if f.nav is not None] == [0, 500, 1000]


@pytest.mark.parametrize("unit", UNITS)
def test_delayed_delivers_each_sample_delay_s_late(unit):
    delay_steps = 25 if unit != "nav" else 75  # 0.1 s; nav: 0.3 s
    out = run(injector(unit, "delayed", {"delay_s": delay_steps * DT_US / 1e6}, at_us=5 * DT_US), 300)
    if unit == "nav":
        sent = [(k, f.nav) for k, f in enumerate(out) if f.nav is not None]
        assert [k for k, _ in sent] == [0, 50 + 75, 100 + 75, 150 + 75, 200 + 75]
        assert sent[1][1] == frame(50).nav  # the fix taken 0.3 s earlier, as it was
        return
    assert all(f.fields_updated == ALL_FIELDS_UPDATED for f in out[:5])
    assert all(not f.fields_updated & BITS[unit] for f in out[5:5 + delay_steps])  # nothing in the pipe yet
    for k in range(5 + delay_steps, 300):
        assert out[k].fields_updated == ALL_FIELDS_UPDATED
        assert value(out[k], unit) == value(frame(k - delay_steps), unit)


def test_intermittent_starts_off_alternates_and_is_seeded():
    params = {"off_s": 0.2, "on_s": 0.4}
    out = run(injector("airspeed", "intermittent", params), 5000)
    up = [bool(f.fields_updated & BITS["airspeed"]) for f in out]
    assert up[0] is False
    switches = sum(a != b for a, b in zip(up, up[1:]))
    assert switches > 20
    on_fraction = sum(up) / len(up)
    assert 0.45 < on_fraction < 0.85  # mean on/(on + off) = 2/3
    for k, f in enumerate(out):
        if up[k]:
            assert f.diff_pressure_pa == frame(k).diff_pressure_pa  # while on: healthy
    again = run(injector("airspeed", "intermittent", params), 5000)
    assert [f.fields_updated for f in again] == [f.fields_updated for f in out]
    nav = run(injector("nav", "intermittent", params), 5000)
    fixes = sum(f.nav is not None for f in nav)
    assert 0 < fixes < 100  # 100 due, some of them in off periods


def test_ok_clears_and_a_new_failure_replaces_the_old():
    f = FaultInjector(1)
    f.schedule(make_fault("gyro", "off"), 0)
    f.schedule(make_fault("gyro", "wrong", {"bias": 1.0}), 5 * DT_US)
    f.schedule(make_fault("FAILURE_UNIT_SENSOR_GYRO", "FAILURE_TYPE_OK"), 10 * DT_US)
    out = run(f, 15)
    assert all(not o.fields_updated & BITS["gyro"] for o in out[:5])
    assert out[7].gyro_body_rad_s == tuple(x + 1.0 for x in frame(7).gyro_body_rad_s)
    assert all(o == frame(k) for k, o in enumerate(out[10:], start=10)) and not f.active
    snap = f.snapshot()
    assert snap["applied"] == 3 and snap["active"] == [] and [h["type"] for h in snap["history"]] == \
        ["off", "wrong", "ok"]
    assert snap["history"][1]["time_s"] == 0.02


@pytest.mark.parametrize("unit, type, params, problem", [
    ("gps", "off", None, "unit must be one of gyro, accel, baro, airspeed, nav"),
    ("gyro", "broken", None, "type must be one of ok, off"),
    ("gyro", "off", {"delay_s": 1}, "param 'delay_s': unknown for a off gyro failure (allowed: none)"),
    ("gyro", "delayed", {"delay_s": 0}, "param 'delay_s': must be > 0 and <= 60"),
    ("gyro", "delayed", {"delay_s": 61}, "param 'delay_s': must be > 0 and <= 60"),
    ("nav", "slow", {"divisor": 2.5}, "param 'divisor': must be an integer in [2, 10000]"),
    ("baro", "wrong", {"bias": [1, 2, 3]}, "param 'bias': must be a number"),
    ("gyro", "wrong", {"bias": [1, 2]}, "param 'bias': must be a number or a list of 3"),
    ("gyro", "wrong", {"scale": float("nan")}, "param 'scale': must be a finite number"),
    ("accel", "garbage", {"low": 3, "high": 3}, "low must be < high"),
    ("airspeed", "intermittent", {"on_s": 0}, "param 'on_s': must be >= 0.001"),
])
def test_bad_failures_are_refused_with_the_reason(unit, type, params, problem):
    with pytest.raises(FaultError, match=problem.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        make_fault(unit, type, params)


def test_every_unit_has_every_type_with_documented_defaults():
    for type in TYPES:
        for unit in UNITS:
            fault = make_fault(unit, type)
            assert dict(fault.params) == {k: tuple(v) if isinstance(v, (list, tuple)) else v
                                          for k, v in DEFAULTS.get(type, {}).get(unit, {}).items()}


def test_on_the_plant_a_failure_changes_only_its_device_and_the_wire_says_so():
    """Plant.sample_sensors applies the failure at its exact sim time; the other devices' noise
    is the same as without it; HIL_SENSOR carries the cleared bits and no HIL_GPS goes out."""
    sc = load_scenario("deploy")
    healthy, failing = Plant(sc), Plant(sc)
    failing.faults.schedule(make_fault("baro", "off"), 40_000)
    failing.faults.schedule(make_fault("nav", "off"), 40_000)
    d = dialect()
    mav, parser = new_mav(1, 51), FrameParser(new_mav(1, 1))
    fixes_withheld = 0
    for k in range(120):
        a, b = healthy.sample_sensors(), failing.sample_sensors()
        msgs = parser.feed(encode_sensor_frame(mav, failing, b))
        sensor = [m for m in msgs if m.get_msgId() == d.MAVLINK_MSG_ID_HIL_SENSOR][0]
        gps = [m for m in msgs if m.get_msgId() == d.MAVLINK_MSG_ID_HIL_GPS]
        assert b.accel_body_m_s2 == a.accel_body_m_s2 and b.diff_pressure_pa == a.diff_pressure_pa
        if b.time_us < 40_000:
            assert b == a and sensor.fields_updated == ALL_FIELDS_UPDATED and len(gps) == (a.nav is not None)
        else:
            assert sensor.fields_updated == ALL_FIELDS_UPDATED & ~0x1A00 and not gps
            fixes_withheld += a.nav is not None
        healthy.step()
        failing.step()
    assert fixes_withheld == 2  # fixes at 0.2 and 0.4 s were due: the failing plant sent none
