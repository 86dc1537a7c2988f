"""Scenario files: initial state, planet, atmosphere, wind, sensors, seed, duration, HIL, link.

A scenario is a TOML file. It may be named by path or by the stem of a shipped example
(``deploy`` means ``examples/scenarios/deploy.toml``, found by
:func:`protocols.data.resolve_scenario` wherever the package is installed). The airframe
file it names is resolved relative to the scenario file. Every error names the file and the
field, on one line; a file that loads gives a plant whose formulas and HIL encoders stay
finite (the bounds below say why each is where it is).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from protocols.data import UnknownExample, example_dir, resolve_scenario
from sitl.airframe import Airframe, check_scaled, load_airframe
from sitl.atmosphere import AtmosphereParams
from sitl.config import ConfigError, Section, load_toml
from sitl.link_emulator import LinkParams, parse_link
from sitl.sensors import SensorParams
from sitl.wind import WindParams

__all__ = [
    "HilParams",
    "InitialState",
    "Planet",
    "Scenario",
    "SCENARIO_DIR",
    "load_scenario",
    "resolve_scenario_path",
]

SCENARIO_DIR = example_dir("scenarios")

# Bounds that keep the plant's formulas and the HIL encoders finite, each with its reason.
#: ~113 sols; a run's end in us, round(duration * 1e6), must be finite (1e308 s is not), and
#: time_us * 1e-6 stays exact to the microsecond in a double below 2^53 us (285 years).
MAX_DURATION_S = 1.0e7
#: Glenn's temperature fit reaches 0 K at 112.5 km, where its density diverges; 50 km is
#: far above any Mars sailplane flight (HIL_GPS carries altitude in int32 mm: 2,147 km).
MAX_ALTITUDE_M = 50_000.0
#: The local plane is mapped onto the sphere linearly (Plant.lat_lon_rad): beyond ~1000 km
#: (17 degrees of Mars arc) that mapping means nothing.
MAX_POSITION_M = 1.0e6
#: Full scale of a MEMS gyro; HIL_SENSOR carries rates as float32.
MAX_RATE_DEG_S = 2000.0
#: Surface gravity [m/s^2]: a 100 km moon's ~0.1 to above Jupiter's 24.8. F/m and the
#: load factor -fz/(m g) divide by it.
G_RANGE_M_S2 = (0.1, 30.0)
#: Planet radius [m]: a 100 km moon to Jupiter's 7e7. north/R and east/(R cos lat) turn a
#: flight into latitude and longitude (1e-300 m made them infinite).
RADIUS_RANGE_M = (1.0e5, 1.0e8)
#: |origin latitude| [deg]: east/(R cos lat) divides by cos(lat), 0 at a pole.
MAX_ORIGIN_LAT_DEG = 89.0
#: Longitudes are [-180, 180] deg; HIL_GPS and HIL_STATE_QUATERNION carry degE7 in int32
#: (+-214.7 deg), which 300 deg overflowed.
MAX_ORIGIN_LON_DEG = 180.0


@dataclass(frozen=True)
class Planet:
    """Gravity and the local tangent plane's origin (Mars-local latitude/longitude)."""

    g_m_s2: float = 3.72
    radius_m: float = 3_389_500.0
    origin_lat_rad: float = 0.0
    origin_lon_rad: float = 0.0

    @classmethod
    def from_section(cls, sec: Section) -> Planet:
        p = cls(
            g_m_s2=sec.number("g_m_s2", 3.72, min=G_RANGE_M_S2[0], max=G_RANGE_M_S2[1]),
            radius_m=sec.number("radius_m", 3_389_500.0, min=RADIUS_RANGE_M[0],
                                max=RADIUS_RANGE_M[1]),
            origin_lat_rad=math.radians(sec.number("origin_lat_deg", 0.0, min=-MAX_ORIGIN_LAT_DEG,
                                                   max=MAX_ORIGIN_LAT_DEG)),
            origin_lon_rad=math.radians(sec.number("origin_lon_deg", 0.0, min=-MAX_ORIGIN_LON_DEG,
                                                   max=MAX_ORIGIN_LON_DEG)),
        )
        sec.finish()
        return p


@dataclass(frozen=True)
class InitialState:
    """Release state. Airspeed is relative to the air; the wind is added to get ground speed."""

    altitude_m: float
    airspeed_m_s: float
    heading_rad: float
    flight_path_rad: float
    roll_rad: float
    alpha_rad: float
    rates_rad_s: tuple[float, float, float]
    position_ne_m: tuple[float, float]
    deployed: bool

    @classmethod
    def from_section(cls, sec: Section) -> InitialState:
        rates = sec.vector("rates_deg_s", 3, (0.0, 0.0, 0.0))
        if max(map(abs, rates)) > MAX_RATE_DEG_S:
            raise sec.error("rates_deg_s", f"each must be within +-{MAX_RATE_DEG_S:g} deg/s, "
                                           f"got {list(rates)}")
        position = sec.vector("position_ne_m", 2, (0.0, 0.0))
        if max(map(abs, position)) > MAX_POSITION_M:
            raise sec.error("position_ne_m", f"each must be within +-{MAX_POSITION_M:g} m, "
                                             f"got {list(position)}")
        s = cls(
            altitude_m=sec.number("altitude_m", min=0.0, max=MAX_ALTITUDE_M, min_exclusive=True),
            airspeed_m_s=sec.number("airspeed_m_s", min=1.0, max=300.0),
            heading_rad=math.radians(sec.number("heading_deg", 0.0, min=-360.0, max=360.0)),
            flight_path_rad=math.radians(sec.number("flight_path_deg", 0.0, min=-90.0, max=90.0)),
            roll_rad=math.radians(sec.number("roll_deg", 0.0, min=-180.0, max=180.0)),
            alpha_rad=math.radians(sec.number("alpha_deg", 0.0, min=-30.0, max=30.0)),
            rates_rad_s=(math.radians(rates[0]), math.radians(rates[1]), math.radians(rates[2])),
            position_ne_m=(position[0], position[1]),
            deployed=sec.boolean("deployed", True),
        )
        sec.finish()
        return s


@dataclass(frozen=True)
class HilParams:
    """``[hil]``: the HIL link's step rate, the Zenoh publication rates (simulation time) and ground sync.

    Fields
    ------
    rate_hz : float
        Lockstep steps per simulated second, in [10, 2000], dividing 1e6 us evenly (250).
    truth_rate_hz, clock_rate_hz : float
        ``sim/truth`` and ``sim/clock`` publications per simulated second, in [0, 2000]
        (0 = never; 50 each).
    ground_sync : bool
        Ground sync (:mod:`protocols.ground_sync`, :mod:`sitl.ground_sync`): the plant runs
        the step at time ``t`` only once the ground has granted a time above ``t`` on
        ``radio/up``, and handles each tagged ground item at the step of its tag, so a run
        with a synchronised ground station is deterministic for a seed (false). Lockstep
        only: refused together with real-time mode; needs the radio emulator and Zenoh.
    """

    rate_hz: float = 250.0
    truth_rate_hz: float = 50.0
    clock_rate_hz: float = 50.0
    ground_sync: bool = False

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def dt_us(self) -> int:
        return round(1e6 / self.rate_hz)

    @classmethod
    def from_section(cls, sec: Section) -> HilParams:
        h = cls(
            rate_hz=sec.number("rate_hz", 250.0, min=10.0, max=2000.0),
            truth_rate_hz=sec.number("truth_rate_hz", 50.0, min=0.0, max=2000.0),
            clock_rate_hz=sec.number("clock_rate_hz", 50.0, min=0.0, max=2000.0),
            ground_sync=sec.boolean("ground_sync", False),
        )
        sec.finish()
        if 1e6 / h.rate_hz != round(1e6 / h.rate_hz):
            raise sec.error("rate_hz", "must divide 1e6 us evenly (the step is a whole number of us)")
        if h.ground_sync and h.clock_rate_hz <= 0:
            raise sec.error("ground_sync", "needs sim/clock (clock_rate_hz > 0): the ground grants on its samples")
        return h


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    duration_s: float
    seed: int
    airframe: Airframe
    planet: Planet
    atmosphere: AtmosphereParams
    wind: WindParams
    sensors: SensorParams
    initial: InitialState
    hil: HilParams
    #: ``[link]``: the radio link emulator (None if the file has no such table)
    link: LinkParams | None = None

    def with_airframe(self, airframe: Airframe) -> Scenario:
        return replace(self, airframe=airframe)


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or a bare name looked up among the shipped scenarios.

    :func:`protocols.data.resolve_scenario` with its UnknownExample as a ConfigError.
    """
    try:
        return resolve_scenario(name_or_path)
    except UnknownExample as exc:
        raise ConfigError(exc.source, "", exc.problem) from None


def _perturbed(airframe: Airframe, sec: Section) -> Airframe:
    """Apply ``[airframe_scale]``: field = factor, e.g. ``mass_kg = 1.2`` (robustness runs).

    Any numeric airframe field (or ``inertia_kg_m2``, scaled as a whole) may be scaled by a
    factor in [0.5, 2]; actuator and geometry records are not scalable here.
    """
    changes: dict[str, Any] = {}
    numeric = {name for name, value in vars(airframe).items()
               if isinstance(value, float) or name == "inertia_kg_m2"}
    for key in sec.keys():
        if key not in numeric:
            raise sec.error(key, "not a scalable airframe field")
        factor = sec.number(key, min=0.5, max=2.0)
        value = getattr(airframe, key)
        changes[key] = tuple(v * factor for v in value) if isinstance(value, tuple) else value * factor
    sec.finish()
    scaled = replace(airframe, **changes)
    problem = check_scaled(scaled)
    if problem is not None:
        field, text = problem
        raise sec.error(field if field in changes else sorted(changes)[0], f"scaled airframe: {text}")
    return scaled


def _flight_software_section(sec: Section) -> None:
    """``[flight_software] params = {NAME = value}``: boot parameters the launcher hands to
    the flight software for this scenario (e.g. DEP_CTRL_S = 0 for an already deployed
    start). The plant does not use them; it only checks that they are numbers."""
    params = sec.section("params", optional=True)
    for key in params.keys():
        params.number(key)
    params.finish()
    sec.finish()


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario; raises ConfigError naming file and field."""
    path = resolve_scenario_path(name_or_path)
    root = load_toml(path)
    airframe_rel = root.string("airframe")
    try:
        airframe_path = (path.parent / airframe_rel).resolve()
        found = airframe_path.is_file()
    except (OSError, ValueError, RuntimeError) as exc:  # NUL byte, name too long, symlink loop
        raise root.error("airframe", f"not a usable path: {exc}") from None
    if not found:
        raise root.error("airframe", f"no such airframe file: {airframe_path}")
    scenario = Scenario(
        name=root.string("name", path.stem),
        source=str(path),
        duration_s=root.number("duration_s", min=0.0, max=MAX_DURATION_S, min_exclusive=True),
        seed=root.integer("seed", 0, min=0, max=2**63 - 1),
        airframe=_perturbed(load_airframe(airframe_path), root.section("airframe_scale", optional=True)),
        planet=Planet.from_section(root.section("planet", optional=True)),
        atmosphere=AtmosphereParams.from_section(root.section("atmosphere", optional=True)),
        wind=WindParams.from_section(root.section("wind", optional=True)),
        sensors=SensorParams.from_section(root.section("sensors", optional=True)),
        initial=InitialState.from_section(root.section("initial")),
        hil=HilParams.from_section(root.section("hil", optional=True)),
        link=parse_link(root.section("link")) if root.has("link") else None,
    )
    _flight_software_section(root.section("flight_software", optional=True))
    root.finish()
    return scenario


__all__ += ["ConfigError"]
