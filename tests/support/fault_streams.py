"""Synthetic sensor failures applied to recorded SensorSample streams (tests only).

The plant's own fault injection (sitl.faults) models the same kinds at the source; these
act on what the flight software decodes, so the health monitor can be tested without a
plant: off (fields_updated bits cleared / no fix), stuck (the value at the onset, still
flagged new), garbage (seeded uniform values), wrong (a plausible offset), slow (a new
sample every 10th step / every 25th fix), delayed (the fix's content 2 s old) and
intermittent (70 % of the samples / 90 % of the fixes dropped).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace

import numpy as np

from flight_sw.types import (UPDATED_ACCEL, UPDATED_BARO, UPDATED_DIFF_PRESSURE, UPDATED_GYRO, NavFix,
                             SensorSample)
from sitl.plant import pressure_altitude_m

__all__ = ["BITS", "DEVICES", "KINDS", "apply"]

DEVICES = ("gyro", "accel", "baro", "airspeed", "nav")
KINDS = ("off", "stuck", "garbage", "wrong", "slow", "delayed", "intermittent")
BITS = {"gyro": UPDATED_GYRO, "accel": UPDATED_ACCEL, "baro": UPDATED_BARO,
        "airspeed": UPDATED_DIFF_PRESSURE}
R_MARS_M = 3_389_500.0


def _get(s: SensorSample, device: str):
    if device == "gyro":
        return s.imu.gyro_body_rad_s
    if device == "accel":
        return s.imu.accel_body_m_s2
    if device == "baro":
        return (s.air.abs_pressure_pa, s.air.temperature_k, s.air.pressure_alt_m)
    return s.air.diff_pressure_pa


def _set(s: SensorSample, device: str, value) -> SensorSample:
    if device == "gyro":
        return replace(s, imu=replace(s.imu, gyro_body_rad_s=value))
    if device == "accel":
        return replace(s, imu=replace(s.imu, accel_body_m_s2=value))
    if device == "baro":
        p, t, alt = value
        return replace(s, air=replace(s.air, abs_pressure_pa=p, temperature_k=t, pressure_alt_m=alt))
    return replace(s, air=replace(s.air, diff_pressure_pa=value))


def _wrong(device: str, value):
    if device == "gyro":
        return (value[0], value[1], value[2] + 0.1)          # +5.7 deg/s yaw-rate bias
    if device == "accel":
        return (value[0] + 1.5, value[1], value[2])          # +1.5 m/s^2 along x
    if device == "baro":
        p = value[0] + 30.0                                   # +30 Pa (~ -500 m)
        return (p, value[1], pressure_altitude_m(p))
    return value * 2.25                                       # airspeed x 1.5


def _garbage(device: str, rng: np.random.Generator):
    if device == "gyro":
        return tuple(rng.uniform(-30.0, 30.0, 3).tolist())
    if device == "accel":
        return tuple(rng.uniform(-150.0, 150.0, 3).tolist())
    if device == "baro":
        p = float(rng.uniform(1.0, 2000.0))
        return (p, float(rng.uniform(100.0, 400.0)), float(rng.uniform(-5000.0, 30000.0)))
    return float(rng.uniform(-100.0, 500.0))


def apply(samples: Iterable[SensorSample], device: str, kind: str, seed: int = 7,
          prior: Sequence[SensorSample] = ()) -> Iterator[SensorSample]:
    """The stream with ``device`` failed in the way ``kind`` from its first sample on.

    ``prior``: the samples before the onset (a delayed fix reaches back into them).
    """
    rng = np.random.default_rng(seed)
    if device == "nav":
        yield from _nav(samples, kind, rng, [s.nav for s in prior if s.nav is not None])
        return
    bits = BITS[device]
    onset = None
    for k, s in enumerate(samples):
        if onset is None:
            onset = _get(s, device)
        if kind == "off":
            s = replace(s, fields_updated=s.fields_updated & ~bits)
        elif kind == "stuck":
            s = _set(s, device, onset)
        elif kind == "garbage":
            s = _set(s, device, _garbage(device, rng))
        elif kind == "wrong":
            s = _set(s, device, _wrong(device, _get(s, device)))
        elif kind == "slow" and k % 10:
            s = replace(s, fields_updated=s.fields_updated & ~bits)
        elif kind == "intermittent" and rng.random() < 0.7:
            s = replace(s, fields_updated=s.fields_updated & ~bits)
        elif kind == "delayed":
            raise ValueError("delayed is modelled for the nav fix only")
        yield s


def _nav(samples: Iterable[SensorSample], kind: str, rng: np.random.Generator,
         history: list[NavFix]) -> Iterator[SensorSample]:
    onset: NavFix | None = None
    n_fix = 0
    for s in samples:
        fix = s.nav
        if fix is None:
            yield s
            continue
        n_fix += 1
        history.append(fix)
        onset = onset or fix
        new: NavFix | None = fix
        if kind == "off":
            new = None
        elif kind == "stuck":
            new = replace(onset, time_us=fix.time_us)
        elif kind == "garbage":
            d = rng.uniform(-0.01, 0.01, 2)
            new = replace(fix, lat_rad=onset.lat_rad + float(d[0]), lon_rad=onset.lon_rad + float(d[1]),
                          alt_m=float(rng.uniform(0.0, 3000.0)),
                          vel_ned_m_s=tuple(rng.uniform(-100.0, 100.0, 3).tolist()))
        elif kind == "wrong":
            new = replace(fix, lat_rad=fix.lat_rad + 500.0 / R_MARS_M)
        elif kind == "slow":
            new = fix if n_fix % 25 == 1 else None
        elif kind == "delayed":
            old = history[max(0, len(history) - 11)]       # 10 fixes (2 s) old, current stamp
            new = replace(old, time_us=fix.time_us)
        elif kind == "intermittent":
            new = fix if rng.random() >= 0.9 else None
        yield replace(s, nav=new)

