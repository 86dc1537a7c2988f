"""The plant: airframe + atmosphere + wind + actuators + sensors, stepped in sim time.

Time is an integer count of microseconds (``time_us``), advanced by exactly one HIL step
per :meth:`Plant.step`. Step convention (PX4 lockstep): sensors are sampled at ``t_k``,
the controller answers for ``t_k``, the surfaces are driven by that answer over
``[t_k, t_k+1)`` and the state is integrated to ``t_k+1``.

No sockets, no clocks, no files beyond construction: the I/O layer is :mod:`sitl.hil`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.atmosphere import air_temperature_k, density_function, pressure_altitude_m, pressure_pa
from sitl.airframe import ActuatorSpec
from protocols.faults import HIL_SENSOR_BITS
from sitl.dynamics import AeroScale, Dynamics, Environment, Outputs, euler_from_quat, quat_from_euler
from sitl.faults import FaultInjector
from sitl.scenario import Scenario
from sitl.sensors import NavFix, SensorSuite
from sitl.wind import WindField

__all__ = ["ALL_FIELDS_UPDATED", "ControlInput", "Plant", "SensorFrame", "Truth", "pressure_altitude_m"]

#: HIL_SENSOR ``fields_updated`` of a frame in which every device produced a sample: accel 0x7,
#: gyro 0x38, abs_pressure|pressure_alt|temperature 0x1A00, diff_pressure 0x400. Mars has no
#: global magnetic field and the vehicle carries no magnetometer: the mag bits 0x1C0 are never set.
ALL_FIELDS_UPDATED = sum(HIL_SENSOR_BITS.values())


@dataclass(frozen=True)
class ControlInput:
    """Normalised commands in [-1, 1] (PX4 HIL_ACTUATOR_CONTROLS controls[0..2]).

    Positive roll = right wing down, positive pitch = nose up, positive yaw = nose right.
    """

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


@dataclass(frozen=True)
class SensorFrame:
    """One HIL sensor sample at ``time_us`` (what crosses the HIL link, in SI units).

    ``fields_updated`` holds the HIL_SENSOR bits of the devices that produced a sample this
    step (:data:`ALL_FIELDS_UPDATED` unless a device failure, :mod:`sitl.faults`, withheld
    one); ``nav`` is None when no fix is due or the nav fix failed.
    """

    time_us: int
    accel_body_m_s2: tuple[float, float, float]
    gyro_body_rad_s: tuple[float, float, float]
    abs_pressure_pa: float
    diff_pressure_pa: float
    pressure_alt_m: float
    temperature_k: float
    nav: NavFix | None
    fields_updated: int = ALL_FIELDS_UPDATED


@dataclass(frozen=True)
class Truth:
    """Ground truth at ``time_us``: test oracles, scoring and plots only."""

    time_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    euler_rad: tuple[float, float, float]
    rates_body_rad_s: tuple[float, float, float]
    surfaces_rad: tuple[float, float, float]
    out: Outputs

    @property
    def altitude_m(self) -> float:
        return -self.pos_ned_m[2]


# The flight ends ("left the model envelope") when the state leaves the range where the
# models and the HIL encoders hold, before a diverging integration reaches float32's 3.4e38
# (HIL_SENSOR) or an integer field's range (HIL_GPS, HIL_STATE_QUATERNION).
#: Mars' escape speed is 5.0 km/s: no glide comes near it.
ENVELOPE_SPEED_M_S = 5_000.0
#: 160 revolutions per second: only a diverging integration spins so fast.
ENVELOPE_RATE_RAD_S = 1_000.0
#: Glenn's temperature fit reaches 0 K at 112.5 km, where its density diverges.
ENVELOPE_ALTITUDE_M = 100_000.0


def _clip_unit(u: float) -> float:
    """A normalised command clipped to [-1, 1]; non-finite is 0."""
    return max(-1.0, min(1.0, u)) if math.isfinite(u) else 0.0


class Plant:
    """A deterministic simulation of one scenario."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.af = scenario.airframe
        self.dt_us = scenario.hil.dt_us
        self.dt_s = self.dt_us * 1e-6
        self.time_us = 0
        self.wind = WindField(scenario.wind, scenario.seed, self.dt_s)
        self.sensors = SensorSuite(scenario.sensors, scenario.seed, self.dt_s)
        #: device failures (sitl.faults): scheduled and applied on sim time to each sample
        self.faults = FaultInjector(scenario.seed)
        atm = scenario.atmosphere
        self.env = Environment(
            g_m_s2=scenario.planet.g_m_s2,
            density_kg_m3=density_function(atm),
            wind_ned_m_s=self._wind_at,
        )
        self._t_s = 0.0
        self.dynamics = Dynamics(self.af, self.env.g_m_s2, self.env.density_kg_m3)
        self._specs: tuple[ActuatorSpec, ActuatorSpec, ActuatorSpec] = (
            self.af.aileron, self.af.elevator, self.af.rudder)
        # per surface, for one step: lag factor 1 - exp(-dt/tau) (None: no lag), slew, travel
        self._servos = tuple(
            ((1.0 - math.exp(-self.dt_s / s.time_constant_s)) if s.time_constant_s > 0.0 else None,
             s.rate_rad_s * self.dt_s, s.limit_rad) for s in self._specs)
        self.surfaces = (0.0, 0.0, 0.0)
        self.command = ControlInput()
        self.ended: str | None = None
        self.max_load_factor = 0.0
        self.min_load_factor = 0.0
        self.state = self._initial_state()

    # -- construction -------------------------------------------------------------------
    def _wind_at(self, altitude_m: float) -> tuple[float, float, float]:
        return self.wind.wind_ned(self._t_s, altitude_m)

    def _initial_state(self) -> tuple[float, ...]:
        ini = self.scenario.initial
        gamma, psi, phi = ini.flight_path_rad, ini.heading_rad, ini.roll_rad
        # Body pitch = flight path + alpha (wings level); the roll is about the velocity.
        q0, q1, q2, q3 = quat_from_euler(phi, gamma + ini.alpha_rad, psi)
        va = ini.airspeed_m_s
        wn, we, wd = self.wind.wind_ned(0.0, ini.altitude_m)
        vn = va * math.cos(gamma) * math.cos(psi) + wn
        ve = va * math.cos(gamma) * math.sin(psi) + we
        vd = -va * math.sin(gamma) + wd
        p, q, r = ini.rates_rad_s
        n0, e0 = ini.position_ne_m
        return (n0, e0, -ini.altitude_m, vn, ve, vd, q0, q1, q2, q3, p, q, r)

    # -- deployment -----------------------------------------------------------------------
    def aero_scale(self) -> AeroScale:
        return AeroScale(self._wing())

    def _wing(self) -> float:
        """Inflated fraction of the wing now (:attr:`AeroScale.wing`)."""
        if self.scenario.initial.deployed or self.af.inflation_s <= 0.0:
            return 1.0
        return min(1.0, self._t_s / self.af.inflation_s)

    def controls_active(self) -> bool:
        return self.scenario.initial.deployed or self._t_s >= self.af.controls_active_s

    # -- stepping -------------------------------------------------------------------------
    def set_controls(self, command: ControlInput) -> None:
        self.command = command

    def _surface_targets(self) -> tuple[float, float, float]:
        if not self.controls_active():
            return (0.0, 0.0, 0.0)
        c = self.command
        a, e, r = self._specs
        # Standard surface signs: +aileron rolls right, +elevator (TE down) pitches down,
        # +rudder (TE left) yaws left.
        return (_clip_unit(c.roll) * a.limit_rad, -_clip_unit(c.pitch) * e.limit_rad,
                -_clip_unit(c.yaw) * r.limit_rad)

    def _advance_actuators(self) -> None:
        new: list[float] = []
        for pos, target, (lag, max_step, limit) in zip(self.surfaces, self._surface_targets(), self._servos):
            step = (target - pos) * lag if lag is not None else target - pos
            # max(lo, min(hi, x)) written out (the same result, NaN and signed zeros included)
            step = step if step < max_step else max_step
            step = step if step > -max_step else -max_step
            x = pos + step
            x = x if x < limit else limit
            new.append(x if x > -limit else -limit)
        self.surfaces = (new[0], new[1], new[2])

    def step(self) -> None:
        """Integrate one HIL step with the current command. No-op once the flight ended."""
        if self.ended is not None:
            return
        self._advance_actuators()
        x = self.state
        wn, we, wd = self._wind_at(-x[2])
        self.wind.advance(self._t_s, math.sqrt((x[3] - wn) ** 2 + (x[4] - we) ** 2 + (x[5] - wd) ** 2))
        self.state = self.dynamics.rk4_step(x, self.dt_s, self.surfaces, self._wing(), self._wind_at)
        self.time_us += self.dt_us
        self._t_s = self.time_us * 1e-6
        x = self.state
        if not all(map(math.isfinite, x)):
            self.ended = f"numerical failure at t={self._t_s:.3f} s"
        elif -x[2] <= 0.0:
            vn, ve, vd = x[3:6]
            self.ended = (f"ground contact at t={self._t_s:.3f} s, "
                          f"speed {math.sqrt(vn * vn + ve * ve + vd * vd):.1f} m/s, "
                          f"sink {vd:.1f} m/s")
        elif (-x[2] > ENVELOPE_ALTITUDE_M
              or max(abs(x[3]), abs(x[4]), abs(x[5])) > ENVELOPE_SPEED_M_S
              or max(abs(x[10]), abs(x[11]), abs(x[12])) > ENVELOPE_RATE_RAD_S):
            self.ended = (f"left the model envelope at t={self._t_s:.3f} s (altitude "
                          f"{-x[2]:.6g} m, velocity {max(map(abs, x[3:6])):.6g} m/s, body rate "
                          f"{max(map(abs, x[10:13])):.6g} rad/s; limits {ENVELOPE_ALTITUDE_M:g}, "
                          f"{ENVELOPE_SPEED_M_S:g}, {ENVELOPE_RATE_RAD_S:g})")

    # -- observation ----------------------------------------------------------------------
    def current_outputs(self) -> Outputs:
        return self.dynamics.outputs(self.state, self.surfaces, self._wing(), self._wind_at)

    def sample_sensors(self, out: Outputs | None = None) -> SensorFrame:
        """Sample every sensor at the current time (call exactly once per step), as the
        devices report it: failures due by now (:attr:`faults`) are applied first."""
        out = out or self.current_outputs()
        x = self.state
        accel, gyro = self.sensors.imu(out.specific_force_body_m_s2, (x[10], x[11], x[12]))
        p_pa, t_k = self.sensors.baro(pressure_pa(-x[2]), air_temperature_k(self.scenario.atmosphere, -x[2]))
        dp = self.sensors.pitot(out.dynamic_pressure_pa)
        nav = self.sensors.nav_fix(self._t_s, (x[0], x[1], x[2]), (x[3], x[4], x[5]))
        self.max_load_factor = max(self.max_load_factor, out.load_factor)
        self.min_load_factor = min(self.min_load_factor, out.load_factor)
        frame = SensorFrame(self.time_us, accel, gyro, p_pa, dp, pressure_altitude_m(p_pa), t_k, nav)
        if self.faults.next_us <= self.time_us:  # a failure active or due (one comparison otherwise)
            return self.faults.process(frame)
        return frame

    def truth(self, out: Outputs | None = None) -> Truth:
        out = out or self.current_outputs()
        x = self.state
        return Truth(
            time_us=self.time_us,
            pos_ned_m=(x[0], x[1], x[2]),
            vel_ned_m_s=(x[3], x[4], x[5]),
            quat=(x[6], x[7], x[8], x[9]),
            euler_rad=euler_from_quat(x[6], x[7], x[8], x[9]),
            rates_body_rad_s=(x[10], x[11], x[12]),
            surfaces_rad=self.surfaces,
            out=out,
        )

    def lat_lon_rad(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Mars-local latitude/longitude of a local NED point (spherical Mars).

        Latitude is held within [-pi/2, pi/2] and longitude wrapped into [-pi, pi), as a
        navigation fix reports them (and as HIL_GPS's int32 degE7 fields can carry them).
        """
        pl = self.scenario.planet
        lat = pl.origin_lat_rad + north_m / pl.radius_m
        lon = pl.origin_lon_rad + east_m / (pl.radius_m * math.cos(pl.origin_lat_rad))
        half_pi = 0.5 * math.pi
        lat = lat if lat < half_pi else half_pi
        lat = lat if lat > -half_pi else -half_pi
        if not -math.pi <= lon < math.pi:
            lon = (lon + math.pi) % (2.0 * math.pi) - math.pi
        return lat, lon
