"""Airframe data: mass properties, polar, stability and control derivatives, actuators.

Loaded from a TOML airframe file (``examples/airframes/mars_sailplane.toml``); the file is
the only place these numbers live. Degrees in the file become radians here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from sitl.config import ConfigError, Section, load_toml

__all__ = ["ActuatorSpec", "Airframe", "load_airframe", "scaled_airframe"]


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
            rate_rad_s=math.radians(sec.number("rate_deg_s", min=0.0, min_exclusive=True)),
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


def load_airframe(path: str | Path) -> Airframe:
    """Read and validate an airframe file; errors name the file and the field."""
    root = load_toml(path)
    name = root.string("name")
    mass = root.section("mass")
    geo = root.section("geometry")
    polar = root.section("polar")
    lon = root.section("longitudinal")
    lat = root.section("lateral")
    act = root.section("actuators")
    dep = root.section("deployment")
    inertia = mass.vector("inertia_kg_m2", 3)
    if min(inertia) <= 0.0:
        raise mass.error("inertia_kg_m2", f"moments of inertia must be > 0, got {inertia}")
    pos = dict(min=0.0, min_exclusive=True)
    fields = dict(
        name=name,
        mass_kg=mass.number("mass_kg", **pos),
        inertia_kg_m2=inertia,
        ixz_kg_m2=mass.number("ixz_kg_m2", 0.0),
        wing_area_m2=geo.number("wing_area_m2", **pos),
        span_m=geo.number("span_m", **pos),
        chord_m=geo.number("chord_m", **pos),
        aspect_ratio=geo.number("aspect_ratio", **pos),
        cd_min=polar.number("cd_min", **pos),
        oswald_efficiency=polar.number("oswald_efficiency", min=0.0, max=1.2, min_exclusive=True),
        cl_max=polar.number("cl_max", **pos),
        cl_min=polar.number("cl_min", max=0.0),
        load_limit=polar.number("load_limit", **pos),
        post_stall_lift_slope_per_rad=polar.number("post_stall_lift_slope_per_rad", max=0.0),
        cl0=lon.number("cl0"),
        cl_alpha_per_rad=lon.number("cl_alpha_per_rad", **pos),
        cl_q=lon.number("cl_q"),
        cl_elevator_per_rad=lon.number("cl_elevator_per_rad"),
        cm0=lon.number("cm0"),
        cm_alpha_per_rad=lon.number("cm_alpha_per_rad", max=0.0, min_exclusive=False),
        cm_q=lon.number("cm_q", max=0.0),
        cm_elevator_per_rad=lon.number("cm_elevator_per_rad"),
        cy_beta_per_rad=lat.number("cy_beta_per_rad"),
        cy_rudder_per_rad=lat.number("cy_rudder_per_rad"),
        croll_beta_per_rad=lat.number("croll_beta_per_rad"),
        croll_p=lat.number("croll_p", max=0.0),
        croll_r_per_cl=lat.number("croll_r_per_cl"),
        croll_aileron_per_rad=lat.number("croll_aileron_per_rad"),
        croll_rudder_per_rad=lat.number("croll_rudder_per_rad"),
        cyaw_beta_per_rad=lat.number("cyaw_beta_per_rad"),
        cyaw_p_per_cl=lat.number("cyaw_p_per_cl"),
        cyaw_r=lat.number("cyaw_r", max=0.0),
        cyaw_aileron_per_rad=lat.number("cyaw_aileron_per_rad"),
        cyaw_rudder_per_rad=lat.number("cyaw_rudder_per_rad"),
        aileron=ActuatorSpec.from_section(act.section("aileron")),
        elevator=ActuatorSpec.from_section(act.section("elevator")),
        rudder=ActuatorSpec.from_section(act.section("rudder")),
        inflation_s=dep.number("inflation_s", min=0.0),
        booms_s=dep.number("booms_s", min=0.0),
        controls_active_s=dep.number("controls_active_s", min=0.0),
        stowed_drag_area_m2=dep.number("stowed_drag_area_m2", min=0.0),
        source=str(path),
    )
    if fields["cl0"] >= fields["cl_max"] or fields["cl0"] <= fields["cl_min"]:
        raise lon.error("cl0", "must lie between polar.cl_min and polar.cl_max")
    if fields["cm_alpha_per_rad"] >= 0.0:
        raise lon.error("cm_alpha_per_rad", "must be < 0 (statically stable airframe)")
    for sec in (mass, geo, polar, lon, lat, act, dep, root):
        sec.finish()
    return Airframe(**fields)


def scaled_airframe(airframe: Airframe, factor: float, fields: tuple[str, ...]) -> Airframe:
    """A copy with the named scalar fields multiplied by ``factor`` (robustness studies)."""
    if factor <= 0.0:
        raise ConfigError(airframe.source, "scale", f"factor must be > 0, got {factor}")
    changes = {}
    for name in fields:
        value = getattr(airframe, name)
        if isinstance(value, tuple):
            changes[name] = tuple(v * factor for v in value)
        else:
            changes[name] = value * factor
    return replace(airframe, **changes)
