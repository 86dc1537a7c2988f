"""Scenario files: initial state, planet, atmosphere, wind, sensors, seed, duration, HIL, link.

A scenario is a TOML file under ``examples/scenarios/``. It may be named by path or by its
stem (``deploy`` means ``examples/scenarios/deploy.toml``). The airframe file it names is
resolved relative to the scenario file. Every error names the file and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from sitl.airframe import Airframe, load_airframe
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

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "examples" / "scenarios"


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
            g_m_s2=sec.number("g_m_s2", 3.72, min=0.0, min_exclusive=True),
            radius_m=sec.number("radius_m", 3_389_500.0, min=0.0, min_exclusive=True),
            origin_lat_rad=math.radians(sec.number("origin_lat_deg", 0.0, min=-89.0, max=89.0)),
            origin_lon_rad=math.radians(sec.number("origin_lon_deg", 0.0, min=-180.0, max=360.0)),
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
        s = cls(
            altitude_m=sec.number("altitude_m", min=0.0, min_exclusive=True),
            airspeed_m_s=sec.number("airspeed_m_s", min=1.0, max=300.0),
            heading_rad=math.radians(sec.number("heading_deg", 0.0, min=-360.0, max=360.0)),
            flight_path_rad=math.radians(sec.number("flight_path_deg", 0.0, min=-90.0, max=90.0)),
            roll_rad=math.radians(sec.number("roll_deg", 0.0, min=-180.0, max=180.0)),
            alpha_rad=math.radians(sec.number("alpha_deg", 0.0, min=-30.0, max=30.0)),
            rates_rad_s=tuple(math.radians(r) for r in rates),
            position_ne_m=sec.vector("position_ne_m", 2, (0.0, 0.0)),
            deployed=sec.boolean("deployed", True),
        )
        sec.finish()
        return s


@dataclass(frozen=True)
class HilParams:
    """HIL link: step rate and the Zenoh publication rates (all in simulation time)."""

    rate_hz: float = 250.0
    truth_rate_hz: float = 50.0
    clock_rate_hz: float = 50.0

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
        )
        sec.finish()
        if 1e6 / h.rate_hz != round(1e6 / h.rate_hz):
            raise sec.error("rate_hz", "must divide 1e6 us evenly (the step is a whole number of us)")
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
    """A path as given, or a bare name looked up in ``examples/scenarios``."""
    p = Path(name_or_path)
    if p.suffix or p.parent != Path("."):
        return p
    return SCENARIO_DIR / f"{p}.toml"


def _perturbed(airframe: Airframe, sec: Section) -> Airframe:
    """Apply ``[airframe_scale]``: field = factor, e.g. ``mass_kg = 1.2`` (robustness runs).

    Any numeric airframe field (or ``inertia_kg_m2``, scaled as a whole) may be scaled by a
    factor in [0.5, 2]; actuator and geometry records are not scalable here.
    """
    changes = {}
    numeric = {name for name, value in vars(airframe).items()
               if isinstance(value, float) or name == "inertia_kg_m2"}
    for key in sec.keys():
        if key not in numeric:
            raise sec.error(key, "not a scalable airframe field")
        factor = sec.number(key, min=0.5, max=2.0)
        value = getattr(airframe, key)
        changes[key] = tuple(v * factor for v in value) if isinstance(value, tuple) else value * factor
    sec.finish()
    return replace(airframe, **changes)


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
    airframe_path = (path.parent / airframe_rel).resolve()
    if not airframe_path.is_file():
        raise root.error("airframe", f"no such airframe file: {airframe_path}")
    scenario = Scenario(
        name=root.string("name", path.stem),
        source=str(path),
        duration_s=root.number("duration_s", min=0.0, min_exclusive=True),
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
