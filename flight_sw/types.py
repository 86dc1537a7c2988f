"""Messages between flight-software components: frozen, timestamped, units in the names.

The scheduler (:mod:`flight_sw.app`) wires components with these; components do not
reach into each other. Time is the HIL stamp in microseconds of simulation time
(``time_us``); nothing in the flight software reads a wall clock for behaviour.

The messages made every HIL step (the samples, :class:`Estimate`, the setpoint and the
command) are frozen dataclasses like the others, given by :func:`step_message` an
``__init__`` that stores all fields at once (a frozen dataclass's own stores each field with
``object.__setattr__``: 9 us instead of 4 for an :class:`Estimate` on the project machine).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import TypeVar

__all__ = [
    "AirData",
    "Telemetry",
    "AttitudeSetpoint",
    "Estimate",
    "ImuSample",
    "Mode",
    "NavFix",
    "SensorSample",
    "SensorFault",
    "SurfaceCommand",
    "UPDATED_ACCEL",
    "UPDATED_ALL",
    "UPDATED_BARO",
    "UPDATED_DIFF_PRESSURE",
    "UPDATED_GYRO",
]

Vec3 = tuple[float, float, float]

_T = TypeVar("_T")


def step_message(cls: type[_T]) -> type[_T]:
    """Give a frozen dataclass an ``__init__`` that sets its instance dict in one store.

    Applied above ``@dataclass(frozen=True)``. Everything else is the dataclass's own
    (``FrozenInstanceError`` on assignment, ``==``, ``hash``, ``repr``,
    :func:`dataclasses.replace`); the signature, defaults included, is the one the dataclass
    generated. No ``__post_init__``, no slots, no default factories.
    """
    params_ = getattr(cls, "__dataclass_params__", None)
    if params_ is None or not params_.frozen or "__slots__" in cls.__dict__:
        raise TypeError(f"{cls.__name__}: step_message goes above @dataclass(frozen=True) (no slots)")
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]  # a dataclass: checked above
    namespace: dict = {"_set": object.__setattr__}
    params = []
    for f in fields:
        if f.default_factory is not dataclasses.MISSING or f.init is False:
            raise TypeError(f"{cls.__name__}.{f.name}: step messages take plain defaults only")
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        else:
            namespace[f"_default_{f.name}"] = f.default
            params.append(f"{f.name}=_default_{f.name}")
    stores = ", ".join(f"{f.name!r}: {f.name}" for f in fields)
    exec(f"def __init__(self, {', '.join(params)}):\n    _set(self, '__dict__', {{{stores}}})\n", namespace)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__annotations__ = {**{f.name: f.type for f in fields}, "return": None}
    setattr(cls, "__init__", init)
    return cls

# HIL_SENSOR fields_updated bit groups (contract C2): a cleared group = no new sample
UPDATED_ACCEL = 0x7
UPDATED_GYRO = 0x38
UPDATED_BARO = 0x1A00          # abs_pressure | pressure_alt | temperature
UPDATED_DIFF_PRESSURE = 0x400
UPDATED_ALL = UPDATED_ACCEL | UPDATED_GYRO | UPDATED_BARO | UPDATED_DIFF_PRESSURE


class SensorFault(IntFlag):
    """Devices the sensor-health monitor (:mod:`flight_sw.health`) holds unhealthy."""

    NONE = 0
    GYRO = 1
    ACCEL = 2
    BARO = 4
    AIRSPEED = 8
    NAV = 16


class Mode(IntEnum):
    """Flight modes; values are the dialect's SAILPLANE_MODE enum (also HEARTBEAT custom_mode)."""

    DEPLOY = 0
    GLIDE = 1
    LOITER = 2
    MISSION = 3
    SOAR = 4
    SAFE = 5


@step_message
@dataclass(frozen=True)
class ImuSample:
    time_us: int
    accel_body_m_s2: Vec3  # specific force, body FRD
    gyro_body_rad_s: Vec3


@step_message
@dataclass(frozen=True)
class AirData:
    time_us: int
    abs_pressure_pa: float
    diff_pressure_pa: float  # pitot total minus static
    temperature_k: float
    pressure_alt_m: float


@step_message
@dataclass(frozen=True)
class NavFix:
    """Navigation fix (terrain-relative vision / relay ranging): Mars-local geodetic."""

    time_us: int
    lat_rad: float
    lon_rad: float
    alt_m: float
    vel_ned_m_s: Vec3


@step_message
@dataclass(frozen=True)
class SensorSample:
    """Everything one HIL step delivers (nav is None between fixes).

    ``fields_updated``: the HIL_SENSOR bit groups (``UPDATED_*``) carrying a new sample this
    step; the values of a cleared group are not a measurement.
    """

    imu: ImuSample
    air: AirData
    nav: NavFix | None = None
    fields_updated: int = UPDATED_ALL

    @property
    def time_us(self) -> int:
        return self.imu.time_us


@step_message
@dataclass(frozen=True)
class Estimate:
    """The flight software's belief about its state (never ground truth)."""

    time_us: int
    quat: tuple[float, float, float, float]  # body->NED, scalar first
    euler_rad: Vec3  # roll, pitch, yaw (3-2-1)
    rates_body_rad_s: Vec3  # bias-corrected body rates
    pos_ned_m: Vec3  # relative to the navigation origin (home)
    vel_ned_m_s: Vec3
    lat_rad: float
    lon_rad: float
    alt_m: float
    airspeed_m_s: float  # true airspeed from pitot and barometric density
    density_kg_m3: float
    dynamic_pressure_pa: float
    wind_ned_m_s: Vec3
    wind_gradient_per_s: float  # dW/dh along the wind, 1/s
    wind_gradient_sigma_per_s: float
    load_factor: float  # -specific force z / g
    attitude_sigma_rad: Vec3 = (0.0, 0.0, 0.0)
    position_sigma_m: float = 0.0
    velocity_sigma_m_s: float = 0.0
    wind_sigma_m_s: float = 0.0
    total_energy_j: float = 0.0  # m g h + m Va^2 / 2 with the flight software's mass
    energy_rate_w: float = 0.0
    aligned: bool = False  # attitude filter initialised
    nav_valid: bool = False  # position/velocity from a fix within the timeout
    sensor_faults: SensorFault = SensorFault.NONE  # devices held unhealthy (flight_sw.health)
    airspeed_synthetic: bool = False  # airspeed_m_s and dynamic_pressure_pa from |v - wind|, not the pitot


@step_message
@dataclass(frozen=True)
class AttitudeSetpoint:
    """What guidance asks of the attitude controller.

    Lateral: bank angle ``roll_rad``. Longitudinal, exactly one of:
    ``airspeed_m_s`` (energy/airspeed outer loop through pitch) or ``cl`` (lift
    coefficient, as the soaring references give it).
    """

    roll_rad: float
    airspeed_m_s: float | None = None
    cl: float | None = None


@step_message
@dataclass(frozen=True)
class SurfaceCommand:
    """Normalised commands in [-1, 1]: HIL_ACTUATOR_CONTROLS controls[0..2].

    Positive roll = right wing down, pitch = nose up, yaw = nose right.
    """

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


@dataclass(frozen=True)
class Telemetry:
    """What the ground-facing side may report: a snapshot the scheduler hands the radio."""

    time_us: int
    mode: Mode
    estimate: Estimate | None
    home_lat_rad: float | None = None
    home_lon_rad: float | None = None
    home_alt_m: float | None = None
    mission_current_seq: int = 0
    cycle_index: int = 0  # dynamic soaring (SOARING_STATUS)
    cycle_phase: float = 0.0
    planned_gain_j: float = 0.0
    measured_gain_j: float = 0.0
    status_text: str = ""  # latest mode/event explanation, e.g. why SOAR was left
