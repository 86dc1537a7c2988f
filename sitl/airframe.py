"""Airframe data: mass properties, polar, stability and control derivatives, actuators.

Loaded from a TOML airframe file (``examples/airframes/mars_sailplane.toml``); the file is
the only place these numbers live. Degrees in the file become radians here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from sitl.config import ConfigError, Section, load_toml

__all__ = ["ActuatorSpec", "Airframe", "FIELD_RANGES", "check_scaled", "load_airframe", "scaled_airframe"]


@dataclass(frozen=True)
class ActuatorSpec:
    """One control surface: travel, slew rate and first-order lag."""

    limit_rad: float
    rate_rad_s: float
    time_constant_s: float

    @classmethod
    def from_section(cls, sec: Section) -> ActuatorSpec:
        spec = cls(
            limit_rad=math.radians(sec.number("limit_deg", min=0.0, max=60.0, min_exclusive=True)),
            # the fastest servos slew ~1000 deg/s
            rate_rad_s=math.radians(sec.number("rate_deg_s", min=0.0, max=5000.0,
                                               min_exclusive=True)),
            time_constant_s=sec.number("time_constant_s", min=0.0, max=2.0),
        )
        sec.finish()
        return spec


@dataclass(frozen=True)
class Airframe:
    """Everything the plant knows about the vehicle (SI units, radians)."""

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    ixz_kg_m2: float
    wing_area_m2: float
    span_m: float
    chord_m: float
    aspect_ratio: float
    cd_min: float
    oswald_efficiency: float
    cl_max: float
    cl_min: float
    load_limit: float
    post_stall_lift_slope_per_rad: float
    cl0: float
    cl_alpha_per_rad: float
    cl_q: float
    cl_elevator_per_rad: float
    cm0: float
    cm_alpha_per_rad: float
    cm_q: float
    cm_elevator_per_rad: float
    cy_beta_per_rad: float
    cy_rudder_per_rad: float
    croll_beta_per_rad: float
    croll_p: float
    croll_r_per_cl: float
    croll_aileron_per_rad: float
    croll_rudder_per_rad: float
    cyaw_beta_per_rad: float
    cyaw_p_per_cl: float
    cyaw_r: float
    cyaw_aileron_per_rad: float
    cyaw_rudder_per_rad: float
    aileron: ActuatorSpec
    elevator: ActuatorSpec
    rudder: ActuatorSpec
    inflation_s: float
    booms_s: float
    controls_active_s: float
    stowed_drag_area_m2: float
    source: str = ""

    @property
    def k_induced(self) -> float:
        """Induced-drag factor k = 1/(pi e AR) of CD = CDmin + k CL^2 (paper eq. 2)."""
        return 1.0 / (math.pi * self.oswald_efficiency * self.aspect_ratio)

    @property
    def alpha_stall_pos_rad(self) -> float:
        """Angle of attack at which the linear lift curve reaches cl_max."""
        return (self.cl_max - self.cl0) / self.cl_alpha_per_rad

    @property
    def alpha_stall_neg_rad(self) -> float:
        return (self.cl_min - self.cl0) / self.cl_alpha_per_rad

    @property
    def cl_best_glide(self) -> float:
        """CL of maximum L/D for the parabolic polar: sqrt(CDmin/k)."""
        return math.sqrt(self.cd_min / self.k_induced)

    @property
    def max_lift_to_drag(self) -> float:
        """(L/D)max = 1 / (2 sqrt(CDmin k))."""
        return 1.0 / (2.0 * math.sqrt(self.cd_min * self.k_induced))

    def lift_to_drag(self, cl: float) -> float:
        """L/D of the polar at lift coefficient ``cl``."""
        return cl / (self.cd_min + self.k_induced * cl * cl)

    def stall_speed_m_s(self, density_kg_m3: float, g_m_s2: float, load_factor: float = 1.0) -> float:
        """Speed at which cl_max gives ``load_factor`` times the weight."""
        return math.sqrt(2.0 * load_factor * self.mass_kg * g_m_s2
                         / (density_kg_m3 * self.wing_area_m2 * self.cl_max))

    def trim_elevator_rad(self, cl: float) -> float:
        """Elevator that trims (Cm = 0, q = 0) the airframe at lift coefficient ``cl``."""
        # CL = cl0 + a alpha + CLde de ; Cm = cm0 + Cma alpha + Cmde de = 0
        a, cla_e = self.cl_alpha_per_rad, self.cl_elevator_per_rad
        cma, cmd = self.cm_alpha_per_rad, self.cm_elevator_per_rad
        # Solve the 2x2 linear system for (alpha, de).
        det = a * cmd - cla_e * cma
        return (a * (-self.cm0) - cma * (cl - self.cl0)) / det

    def trim_alpha_rad(self, cl: float) -> float:
        de = self.trim_elevator_rad(cl)
        return (cl - self.cl0 - self.cl_elevator_per_rad * de) / self.cl_alpha_per_rad


# Bounds that keep the plant's formulas finite. A file that passes them flies (or ends its
# flight with a named reason); none makes a step or a HIL frame overflow.
#: |a per-radian stability or control derivative|: real airframes stay within +-50.
DERIVATIVE_MAX = 100.0
#: Moments of inertia [kg m^2]: angular acceleration is M / I, and 1e-9 overflowed the
#: rates in one step; 1e-3 is a 100 g model, 1e6 a large transport.
INERTIA_RANGE_KG_M2 = (1.0e-3, 1.0e6)
#: dataclass field -> (file table, min, max, min exclusive). The reason for each bound:
FIELD_RANGES: dict[str, tuple[str, float, float, bool]] = {
    # 100 g model to a 10 t glider: F/m and the load factor -fz/(m g) divide by the mass
    "mass_kg": ("mass", 0.1, 1.0e4, False),
    # inertia tensor positive definite: |ixz| <= 0.9 sqrt(ixx izz) is checked below
    "ixz_kg_m2": ("mass", -INERTIA_RANGE_KG_M2[1], INERTIA_RANGE_KG_M2[1], False),
    # lift and drag are qbar S C; the stowed drag is added as a coefficient, area / S
    "wing_area_m2": ("geometry", 0.01, 1000.0, False),
    # rates are normalised p b / 2V, q c / 2V; moments are qbar S b C and qbar S c C
    "span_m": ("geometry", 0.1, 100.0, False),
    "chord_m": ("geometry", 0.01, 20.0, False),
    # k = 1 / (pi e AR) of the induced drag
    "aspect_ratio": ("geometry", 1.0, 50.0, False),
    # laminar sailplane wings reach 0.005; 2 is the model's own flat-plate drag at 90 deg
    # (2 sin^2 alpha); 1e30 made the first step's forces overflow
    "cd_min": ("polar", 1.0e-3, 2.0, False),
    "oswald_efficiency": ("polar", 0.3, 1.2, False),
    # high-lift devices reach ~3.5
    "cl_max": ("polar", 0.1, 4.0, False),
    "cl_min": ("polar", -4.0, 0.0, False),
    # a structure carries at least its weight (1 g); aerobatic ones ~10 g
    "load_limit": ("polar", 1.0, 20.0, False),
    "post_stall_lift_slope_per_rad": ("polar", -20.0, 0.0, False),
    # cl0 lies between cl_min and cl_max (checked below)
    "cl0": ("longitudinal", -4.0, 4.0, False),
    # the stall angles are (cl_max - cl0) / cl_alpha; thin-aerofoil theory gives 2 pi
    "cl_alpha_per_rad": ("longitudinal", 0.1, 10.0, False),
    "cl_q": ("longitudinal", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "cl_elevator_per_rad": ("longitudinal", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "cm0": ("longitudinal", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    # < 0 (statically stable) is checked below with its own message
    "cm_alpha_per_rad": ("longitudinal", -DERIVATIVE_MAX, 0.0, False),
    "cm_q": ("longitudinal", -DERIVATIVE_MAX, 0.0, False),
    # trim divides by cl_alpha cm_de - cl_de cm_alpha (checked below)
    "cm_elevator_per_rad": ("longitudinal", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "cy_beta_per_rad": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "cy_rudder_per_rad": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "croll_beta_per_rad": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "croll_p": ("lateral", -DERIVATIVE_MAX, 0.0, False),
    "croll_r_per_cl": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "croll_aileron_per_rad": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "croll_rudder_per_rad": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "cyaw_beta_per_rad": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "cyaw_p_per_cl": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "cyaw_r": ("lateral", -DERIVATIVE_MAX, 0.0, False),
    "cyaw_aileron_per_rad": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    "cyaw_rudder_per_rad": ("lateral", -DERIVATIVE_MAX, DERIVATIVE_MAX, False),
    # an hour covers any deployment; the inflated fraction is t / inflation_s
    "inflation_s": ("deployment", 0.0, 3600.0, False),
    "booms_s": ("deployment", 0.0, 3600.0, False),
    "controls_active_s": ("deployment", 0.0, 3600.0, False),
    # stowed stack face-on; a 10 m x 10 m packed vehicle is far beyond any
    "stowed_drag_area_m2": ("deployment", 0.0, 100.0, False),
}
#: fields a file may omit, with their value then
_DEFAULTS = {"ixz_kg_m2": 0.0}
_TABLES = ("mass", "geometry", "polar", "longitudinal", "lateral", "actuators", "deployment")


def _inconsistency(values: dict) -> tuple[str, str, str] | None:
    """(file table, key, problem) of the first cross-field rule ``values`` breaks, or None."""
    ixx, iyy, izz = values["inertia_kg_m2"]
    lo, hi = INERTIA_RANGE_KG_M2
    if not all(lo <= i <= hi for i in (ixx, iyy, izz)):
        return "mass", "inertia_kg_m2", (f"each moment must be within [{lo:g}, {hi:g}] kg m^2, "
                                         f"got {[ixx, iyy, izz]}")
    # Any rigid body: each moment is at most the sum of the other two (0.1 % for rounding).
    if 2.0 * max(ixx, iyy, izz) > 1.001 * (ixx + iyy + izz):
        return "mass", "inertia_kg_m2", (f"no rigid body has these moments: each must be <= "
                                         f"the sum of the other two, got {[ixx, iyy, izz]}")
    if abs(values["ixz_kg_m2"]) > 0.9 * math.sqrt(ixx * izz):
        return "mass", "ixz_kg_m2", ("must be within +-0.9 sqrt(ixx izz) (a positive-definite "
                                     f"inertia tensor), got {values['ixz_kg_m2']:g}")
    if not values["cl_min"] < values["cl0"] < values["cl_max"]:
        return "longitudinal", "cl0", "must lie between polar.cl_min and polar.cl_max"
    if values["cm_alpha_per_rad"] >= 0.0:
        return "longitudinal", "cm_alpha_per_rad", "must be < 0 (statically stable airframe)"
    det = (values["cl_alpha_per_rad"] * values["cm_elevator_per_rad"]
           - values["cl_elevator_per_rad"] * values["cm_alpha_per_rad"])
    if det >= 0.0:
        return "longitudinal", "cm_elevator_per_rad", (
            "the elevator cannot trim: cl_alpha cm_de - cl_de cm_alpha must be < 0 "
            f"(trailing edge up for more lift), got {det:g}")
    return None


def load_airframe(path: str | Path) -> Airframe:
    """Read and validate an airframe file; errors name the file and the field."""
    root = load_toml(path)
    name = root.string("name")
    tables = {key: root.section(key) for key in _TABLES}
    act = tables["actuators"]
    fields: dict = dict(name=name, inertia_kg_m2=tables["mass"].vector("inertia_kg_m2", 3))
    for field, (table, lo, hi, lo_exclusive) in FIELD_RANGES.items():
        default = (_DEFAULTS[field],) if field in _DEFAULTS else ()
        fields[field] = tables[table].number(field, *default, min=lo, max=hi,
                                             min_exclusive=lo_exclusive)
    fields.update(
        aileron=ActuatorSpec.from_section(act.section("aileron")),
        elevator=ActuatorSpec.from_section(act.section("elevator")),
        rudder=ActuatorSpec.from_section(act.section("rudder")),
        source=str(path),
    )
    problem = _inconsistency(fields)
    if problem is not None:
        table, key, text = problem
        raise tables[table].error(key, text)
    for sec in (*tables.values(), root):
        sec.finish()
    return Airframe(**fields)


def check_scaled(airframe: Airframe) -> tuple[str, str] | None:
    """(field, problem) if a scaled copy of an airframe leaves the bounds, else None.

    ``[airframe_scale]`` and :func:`scaled_airframe` multiply fields of a valid airframe;
    the product is held to the same bounds as a file.
    """
    values = vars(airframe)
    for field, (_, lo, hi, lo_exclusive) in FIELD_RANGES.items():
        v = values[field]
        if v < lo or v > hi or (lo_exclusive and v == lo):
            return field, f"{field} = {v:g} outside [{lo:g}, {hi:g}]"
    problem = _inconsistency(values)
    return None if problem is None else (problem[1], problem[2])


def scaled_airframe(airframe: Airframe, factor: float, fields: tuple[str, ...]) -> Airframe:
    """A copy with the named scalar fields multiplied by ``factor`` (robustness studies)."""
    if factor <= 0.0:
        raise ConfigError(airframe.source, "scale", f"factor must be > 0, got {factor}")
    changes: dict[str, Any] = {}
    for name in fields:
        value = getattr(airframe, name)
        if isinstance(value, tuple):
            changes[name] = tuple(v * factor for v in value)
        else:
            changes[name] = value * factor
    scaled = replace(airframe, **changes)
    problem = check_scaled(scaled)
    if problem is not None:
        raise ConfigError(airframe.source, "scale", f"{factor:g} x {', '.join(fields)}: {problem[1]}")
    return scaled
