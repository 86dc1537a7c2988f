"""Device failure injection: the emulated sensors fail as MAVLink's FAILURE_UNIT / FAILURE_TYPE name it.

Units (:data:`protocols.faults.FAULT_UNITS`): ``gyro``, ``accel`` (the IMU's two halves),
``baro`` (static pressure, pressure altitude and temperature), ``airspeed`` (the pitot's
differential pressure) and ``nav`` (the navigation fix, MAVLink's GPS unit). One failure per
unit at a time: a new one replaces the unit's current one; ``ok`` clears it.

What a failure does to the unit's samples (each plant step for the IMU, baro and pitot; each
due fix for ``nav``), and its parameters with their defaults (a request's ``params`` override
them; unknown names and values out of range are refused with the reason):

============  =====================================================================  ==========================
type          effect on the emulated device                                          parameters (default)
============  =====================================================================  ==========================
off           produces no sample: its HIL_SENSOR ``fields_updated`` bits are clear    none
              (its fields keep the value of the onset sample); ``nav``: no HIL_GPS
stuck         reports the first sample after the onset at every later sample (bits   none
              set: the device looks alive)
garbage       each sample uniform random over a plausible but wrong range (finite,   gyro ``low`` -3, ``high`` 3
              seeded); baro: the pressure (pressure altitude follows it, the         rad/s; accel -30, 30 m/s^2;
              temperature stays true); nav: the fix plus a uniform offset per axis    baro 100, 1500 Pa; airspeed
                                                                                     0, 150 Pa; nav
                                                                                     ``position_m`` 1000,
                                                                                     ``velocity_m_s`` 50
wrong         ``scale * value + bias``; baro on the pressure (pressure altitude      gyro ``scale`` 1, ``bias``
              follows); nav: position + ``bias_m``, velocity +                       0.05 rad/s; accel 1,
              ``velocity_bias_m_s``; a 3-axis bias is a number (every axis) or a     0.5 m/s^2; baro 1, 30 Pa
              list [x, y, z] / [n, e, d]                                             (~540 m at the surface);
                                                                                     airspeed 0.5, 0 Pa (reads
                                                                                     0.71 x airspeed); nav
                                                                                     ``bias_m`` [200, 0, 0],
                                                                                     ``velocity_bias_m_s`` 0
slow          only every ``divisor``-th sample from the onset is produced (the first  ``divisor`` 10 (integer
              one included); the others as ``off``                                   2..10000)
delayed       each sample is delivered ``delay_s`` late (the frame carries the        ``delay_s`` 0.5 (0..60 s)
              sample taken ``delay_s`` earlier); none arrives in the first
              ``delay_s`` after the onset
intermittent  alternates off and on periods, starting off; each period exponential    ``off_s`` 1.0, ``on_s`` 2.0
              with mean ``off_s`` / ``on_s`` (seeded); while on, the device is       (means, 0.001..3600 s)
              healthy
ok            clears the unit's failure                                              none
============  =====================================================================  ==========================

Sim time only. The failure streams are deterministic for the scenario seed: unit ``i``
(in :data:`UNITS` order) draws from ``SeedSequence(seed, spawn_key=(FAULTS_STREAM_KEY, i))``,
and only while a ``garbage`` or ``intermittent`` failure on it needs draws; the sensors'
own noise streams advance exactly as without failures. With no failure active, a plant step
pays one comparison (:attr:`FaultInjector.next_us`).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from protocols.faults import FAULT_TYPES, FAULT_UNITS, HIL_SENSOR_BITS, fault_type, fault_unit
from sitl.atmosphere import pressure_altitude_m
from sitl.sensors import NavFix

if TYPE_CHECKING:
    from sitl.plant import SensorFrame

__all__ = ["DEFAULTS", "DeviceFault", "FAULTS_STREAM_KEY", "FaultError", "FaultInjector", "TYPES", "UNITS",
           "make_fault"]

UNITS = tuple(FAULT_UNITS)
TYPES = tuple(FAULT_TYPES)
FAULTS_STREAM_KEY = 0x4641554C  # "FAUL"
#: Most entries kept in :meth:`FaultInjector.snapshot`'s history.
HISTORY_KEPT = 1000
_NEVER_US = 1 << 62

_VECTOR_UNITS = ("gyro", "accel", "nav")
_BIAS_LIMIT = 1.0e4     # |bias| in the unit's SI unit
_SCALE_LIMIT = 100.0
_GARBAGE_LIMIT = 1.0e6  # |low|, |high|: within float32, far beyond any physical reading

#: Default parameters: type -> unit -> name -> value (see the module table).
DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "garbage": {
        "gyro": {"low": -3.0, "high": 3.0},
        "accel": {"low": -30.0, "high": 30.0},
        "baro": {"low": 100.0, "high": 1500.0},
        "airspeed": {"low": 0.0, "high": 150.0},
        "nav": {"position_m": 1000.0, "velocity_m_s": 50.0},
    },
    "wrong": {
        "gyro": {"scale": 1.0, "bias": (0.05, 0.05, 0.05)},
        "accel": {"scale": 1.0, "bias": (0.5, 0.5, 0.5)},
        "baro": {"scale": 1.0, "bias": 30.0},
        "airspeed": {"scale": 0.5, "bias": 0.0},
        "nav": {"bias_m": (200.0, 0.0, 0.0), "velocity_bias_m_s": (0.0, 0.0, 0.0)},
    },
    "slow": {u: {"divisor": 10} for u in UNITS},
    "delayed": {u: {"delay_s": 0.5} for u in UNITS},
    "intermittent": {u: {"off_s": 1.0, "on_s": 2.0} for u in UNITS},
}


class FaultError(ValueError):
    """A failure request the plant refuses (unknown unit, type or parameter, value out of range)."""


@dataclass(frozen=True)
class DeviceFault:
    """A validated failure of one unit: ``type`` and its complete parameters (defaults filled in)."""

    unit: str
    type: str
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"unit": self.unit, "type": self.type,
                "params": {k: list(v) if isinstance(v, tuple) else v for k, v in self.params.items()}}


def _number(name: str, v: Any, lo: float, hi: float, *, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise FaultError(f"param '{name}': must be a finite number, got {v!r}")
    if v > hi or v < lo or (lo_open and v == lo):
        low = f"> {lo:g}" if lo_open else f">= {lo:g}"
        raise FaultError(f"param '{name}': must be {low} and <= {hi:g}, got {v!r}")
    return float(v)


def _param(unit: str, name: str, v: Any) -> Any:
    """One parameter value checked and converted (tuples for 3-axis values)."""
    if name in ("bias", "bias_m", "velocity_bias_m_s") and unit in _VECTOR_UNITS:
        values = v if isinstance(v, (list, tuple)) else [v] * 3
        if len(values) != 3:
            raise FaultError(f"param '{name}': must be a number or a list of 3, got {v!r}")
        return tuple(_number(f"{name}[{i}]", x, -_BIAS_LIMIT, _BIAS_LIMIT) for i, x in enumerate(values))
    if isinstance(v, (list, tuple)):
        raise FaultError(f"param '{name}': must be a number, got {v!r}")
    if name == "bias":
        return _number(name, v, -_BIAS_LIMIT, _BIAS_LIMIT)
    if name == "scale":
        return _number(name, v, -_SCALE_LIMIT, _SCALE_LIMIT)
    if name in ("low", "high"):
        return _number(name, v, -_GARBAGE_LIMIT, _GARBAGE_LIMIT)
    if name in ("position_m", "velocity_m_s"):
        return _number(name, v, 0.0, _GARBAGE_LIMIT)
    if name == "divisor":
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        if isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= 10_000:
            raise FaultError(f"param 'divisor': must be an integer in [2, 10000], got {v!r}")
        return v
    if name == "delay_s":
        return _number(name, v, 0.0, 60.0, lo_open=True)
    if name in ("off_s", "on_s"):
        return _number(name, v, 0.001, 3600.0)
    raise AssertionError(name)  # pragma: no cover (names come from DEFAULTS)


def make_fault(unit: str, type: str, params: Mapping[str, Any] | None = None) -> DeviceFault:
    """A :class:`DeviceFault` with the type's defaults overridden by ``params``.

    ``unit`` and ``type`` may be short or full MAVLink names. Raises :class:`FaultError` saying
    what is wrong (unknown unit, type or parameter name, a value out of range).
    """
    try:
        unit = fault_unit(unit)
    except ValueError as exc:
        raise FaultError(f"unit {exc}") from None
    try:
        type = fault_type(type)
    except ValueError as exc:
        raise FaultError(f"type {exc}") from None
    defaults = DEFAULTS.get(type, {}).get(unit, {})
    given = dict(params or {})
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        allowed = ", ".join(defaults) or "none"
        raise FaultError(f"param '{unknown[0]}': unknown for a {type} {unit} failure (allowed: {allowed})")
    resolved = {name: _param(unit, name, given.get(name, default)) for name, default in defaults.items()}
    if type == "garbage" and "low" in resolved and not resolved["low"] < resolved["high"]:
        raise FaultError(f"params 'low', 'high': low must be < high, got {resolved['low']!r}, {resolved['high']!r}")
    return DeviceFault(unit, type, resolved)


class _Failing:
    """The running state of one unit's failure."""

    __slots__ = ("fault", "since_us", "held", "count", "queue", "delay_us", "on", "switch_us")

    def __init__(self, fault: DeviceFault, since_us: int) -> None:
        self.fault = fault
        self.since_us = since_us
        self.held: Any = None          # the value the device's fields carry when it produces none
        self.count = 0                 # samples seen since the onset (slow)
        self.queue: deque = deque()    # (sample time us, sample) (delayed)
        self.delay_us = round(fault.params.get("delay_s", 0.0) * 1e6)
        self.on = False                # intermittent: in an on period
        self.switch_us = since_us      # intermittent: end of the current period


class FaultInjector:
    """The failures of the plant's devices, applied to each :class:`sitl.plant.SensorFrame`.

    Parameters
    ----------
    seed : int
        The scenario seed (per-unit streams, module docstring).

    Attributes
    ----------
    active : bool
        True while some unit has a failure.
    next_us : int
        Sim time [us] from which :meth:`process` has work to do: 0 while a failure is active,
        else the earliest scheduled failure (huge when none). Frames before it pass unchanged.
    """

    def __init__(self, seed: int) -> None:
        self.seed = int(seed)
        self.active = False
        self.next_us = _NEVER_US
        self._failing: dict[str, _Failing] = {}
        self._scheduled: list[tuple[int, int, DeviceFault, Any]] = []  # (at_us, order, fault, tag)
        self._order = 0
        self._rngs: dict[str, np.random.Generator] = {}
        self._applied: list[tuple[Any, DeviceFault, int]] = []  # not yet drained (tag, fault, time_us)
        self.applied = 0
        self.history: deque[dict] = deque(maxlen=HISTORY_KEPT)

    # -- scheduling ---------------------------------------------------------------------------
    def schedule(self, fault: DeviceFault, at_us: int, tag: Any = None) -> None:
        """Make ``fault`` take effect at the first frame at or after sim time ``at_us``; ``tag``
        comes back from :meth:`drain_applied` (the harness's request)."""
        self._scheduled.append((int(at_us), self._order, fault, tag))
        self._order += 1
        self._scheduled.sort(key=lambda e: (e[0], e[1]))
        self.next_us = 0 if self.active else self._scheduled[0][0]

    def activate_due(self, now_us: int) -> None:
        """Apply every scheduled failure due at ``now_us`` (in the order scheduled)."""
        while self._scheduled and self._scheduled[0][0] <= now_us:
            _, _, fault, tag = self._scheduled.pop(0)
            if fault.type == "ok":
                self._failing.pop(fault.unit, None)
            else:
                self._failing[fault.unit] = _Failing(fault, now_us)
            self.applied += 1
            self._applied.append((tag, fault, now_us))
            self.history.append({"time_s": now_us / 1e6, **fault.as_dict()})
        self.active = bool(self._failing)
        self.next_us = 0 if self.active else self._scheduled[0][0] if self._scheduled else _NEVER_US

    @property
    def undrained(self) -> bool:
        """True if failures were applied since the last :meth:`drain_applied`."""
        return bool(self._applied)

    def drain_applied(self) -> list[tuple[Any, DeviceFault, int]]:
        """The failures applied since the last call: (tag, fault, sim time us)."""
        out, self._applied = self._applied, []
        return out

    def failure(self, unit: str) -> DeviceFault | None:
        """The unit's current failure, if any."""
        st = self._failing.get(unit)
        return None if st is None else st.fault

    def snapshot(self) -> dict:
        """Counters and state for the plant's ``finished`` summary (sim times in s)."""
        return {
            "applied": self.applied,
            "active": [{"since_s": st.since_us / 1e6, **st.fault.as_dict()} for st in self._failing.values()],
            "scheduled": [{"at_s": at / 1e6, **f.as_dict()} for at, _, f, _ in self._scheduled],
            "history": list(self.history),
        }

    # -- the per-frame model ----------------------------------------------------------------------
    def _rng(self, unit: str) -> np.random.Generator:
        rng = self._rngs.get(unit)
        if rng is None:
            rng = self._rngs[unit] = np.random.Generator(np.random.PCG64(
                np.random.SeedSequence(self.seed, spawn_key=(FAULTS_STREAM_KEY, UNITS.index(unit)))))
        return rng

    def _period_us(self, unit: str, mean_s: float) -> int:
        """One intermittent period [us]: exponential with mean ``mean_s``, at least 1 us."""
        return max(1, round(float(self._rng(unit).exponential(mean_s)) * 1e6))

    def process(self, frame: SensorFrame) -> SensorFrame:
        """Apply the failures due by ``frame.time_us``, then ``frame`` as the failing devices report it."""
        if self._scheduled and self._scheduled[0][0] <= frame.time_us:
            self.activate_due(frame.time_us)
        return self.apply(frame) if self.active else frame

    def apply(self, frame: SensorFrame) -> SensorFrame:
        """``frame`` as the failing devices report it (a new frame; ``frame`` is unchanged)."""
        t_us = frame.time_us
        bits = frame.fields_updated
        values: dict[str, Any] = {"gyro": frame.gyro_body_rad_s, "accel": frame.accel_body_m_s2,
                                  "baro": (frame.abs_pressure_pa, frame.pressure_alt_m, frame.temperature_k),
                                  "airspeed": frame.diff_pressure_pa, "nav": frame.nav}
        for unit, st in self._failing.items():
            value, produced = self._sample(st, unit, values[unit], t_us)
            if unit == "nav":
                values["nav"] = value if produced else None
                continue
            if not produced:
                bits &= ~HIL_SENSOR_BITS[unit]
            values[unit] = value
        p_pa, alt_m, t_k = values["baro"]
        return type(frame)(t_us, values["accel"], values["gyro"], p_pa, values["airspeed"], alt_m, t_k,
                           values["nav"], bits)

    def _sample(self, st: _Failing, unit: str, sample: Any, t_us: int) -> tuple[Any, bool]:
        """(value the device's fields carry, whether it produced a sample this frame)."""
        kind = st.fault.type
        p = st.fault.params
        if st.held is None and unit != "nav":
            st.held = sample  # the register before any produced sample: the onset sample
        if kind == "delayed":
            if sample is not None:
                st.queue.append((t_us, sample))
            cutoff = t_us - st.delay_us
            due = None
            while st.queue and st.queue[0][0] <= cutoff:
                due = st.queue.popleft()[1]
            if due is None:
                return st.held, False
            st.held = due
            return due, True
        if kind == "intermittent":
            if not st.count:  # the onset: an off period first
                st.count = 1
                st.switch_us += self._period_us(unit, p["off_s"])
            while t_us >= st.switch_us:
                st.on = not st.on
                st.switch_us += self._period_us(unit, p["on_s"] if st.on else p["off_s"])
            if not st.on or sample is None:
                return st.held, False
            st.held = sample
            return sample, True
        if sample is None:  # nav without a fix due: nothing to fail
            return None, False
        if kind == "off":
            return st.held, False
        if kind == "stuck":
            if unit == "nav":
                if st.held is None:
                    st.held = sample
                return NavFix(sample.time_s, st.held.pos_ned_m, st.held.vel_ned_m_s), True
            return st.held, True
        if kind == "slow":
            st.count += 1
            if (st.count - 1) % p["divisor"]:
                return st.held, False
            st.held = sample
            return sample, True
        if kind == "garbage":
            return _garbage(unit, sample, p, self._rng(unit)), True
        if kind == "wrong":
            return _wrong(unit, sample, p), True
        raise AssertionError(kind)  # pragma: no cover


def _baro(pressure_pa: float, temperature_k: float) -> tuple[float, float, float]:
    return (pressure_pa, pressure_altitude_m(pressure_pa), temperature_k)


def _garbage(unit: str, sample: Any, p: Mapping[str, Any], rng: np.random.Generator) -> Any:
    if unit == "nav":
        w, v = p["position_m"], p["velocity_m_s"]
        e = rng.uniform(-1.0, 1.0, 6).tolist()
        n, ea, d = sample.pos_ned_m
        vn, ve, vd = sample.vel_ned_m_s
        return NavFix(sample.time_s, (n + w * e[0], ea + w * e[1], d + w * e[2]),
                      (vn + v * e[3], ve + v * e[4], vd + v * e[5]))
    lo, hi = p["low"], p["high"]
    if unit in ("gyro", "accel"):
        x = rng.uniform(lo, hi, 3).tolist()
        return (x[0], x[1], x[2])
    value = float(rng.uniform(lo, hi))
    return _baro(value, sample[2]) if unit == "baro" else value


def _wrong(unit: str, sample: Any, p: Mapping[str, Any]) -> Any:
    if unit == "nav":
        b, bv = p["bias_m"], p["velocity_bias_m_s"]
        pos, vel = sample.pos_ned_m, sample.vel_ned_m_s
        return NavFix(sample.time_s, (pos[0] + b[0], pos[1] + b[1], pos[2] + b[2]),
                      (vel[0] + bv[0], vel[1] + bv[1], vel[2] + bv[2]))
    k, b = p["scale"], p["bias"]
    if unit in ("gyro", "accel"):
        return (k * sample[0] + b[0], k * sample[1] + b[1], k * sample[2] + b[2])
    if unit == "baro":
        return _baro(k * sample[0] + b, sample[2])
    return k * sample + b
