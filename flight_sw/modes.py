"""Flight modes: DEPLOY, GLIDE, LOITER, MISSION, SOAR, SAFE, and the guidance each runs.

Consumes the :class:`~flight_sw.types.Estimate` and mode requests (from the radio's
command handler); produces an :class:`~flight_sw.types.AttitudeSetpoint` for the attitude
controller and events (``EVENTS``, block 0x02, into the flight software's
:class:`~flight_sw.events.EventLog`) for the ground. Every timer runs on the HIL stamp.

DEPLOY (the paper's sequence): the vehicle boots at release (first HIL stamp), the wing
inflates (3 s) and the booms extend (10 s) with the surfaces neutral; at ``DEP_CTRL_S``
(15 s) the controls come alive and the pull-out starts: wings level, the airspeed
reference eased from the release speed down to the best-L/D speed at ``DEP_DECEL``, so
the energy goes into a climb at modest load factor (the controller also limits n). When
the airspeed is within ``DEP_DONE_VA`` of the glide speed the vehicle enters GLIDE.

SAFE (link loss beyond the contact plan): keep flying, conserve energy (circle at
``SAFE_CL``, close to minimum sink within the stall margin), wait: the vehicle stays in SAFE
until the ground commands a mode. A *contact* is a step on which the radio's ``link_ok``
holds (a ground-station HEARTBEAT within ``RAD_LOSS_S``) or a mode or soaring command from
the ground was accepted (a time-tagged one when it executes); boot counts as one. The
contact plan is ``MODE_LINK_GAP_S``: the longest time without contact the link is expected
to impose (light time before the first uplink frame, the blackout between relay passes or
direct-to-Earth windows; 0 = continuous contact). The launcher derives it from the
scenario's ``[link]`` (``gcs.up.scenario_fsw_params``), the ground may set it like any
parameter; this module never reads a scenario. The vehicle enters SAFE (from GLIDE, LOITER,
MISSION or SOAR) once the time since the last contact exceeds ``MODE_LINK_GAP_S +
MODE_LOSS_S`` (:meth:`ModeManager.link_loss_limit_s`): on a relay link it keeps its mission
between passes and falls back only when the pass the plan promised brought nothing for
``MODE_LOSS_S`` more. ``MODE_LOSS_S = 0``: never SAFE for link loss. The rule keeps no
state beyond ``last_contact_us``, which :meth:`~ModeManager.export_state` carries across
restarts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from flight_sw import guidance
from flight_sw.events import EventDef, EventLog, Severity
from flight_sw.mission import MISSION_COMPLETE, MISSION_ITEM_REACHED, MissionStore
from flight_sw.params import Param, ParamStore
from flight_sw.offload import Offload
from flight_sw.soaring.onboard import SOAR_DISARMED, Soaring, SoarPhase
from flight_sw.types import AttitudeSetpoint, Estimate, Mode

__all__ = ["EVENTS", "MODE_CHANGED", "PARAMS", "RELEASED", "ModeManager", "MAV_RESULT"]

MODE_CHANGED = EventDef(0x0201, "MODE_CHANGED", Severity.INFO, "mode {mode}: {reason}",
                        "The vehicle entered a mode: mode (SAILPLANE_MODE name), reason (commanded, pull-out "
                        "complete, no link, mission complete, SOAR engaged or left and why).")
RELEASED = EventDef(0x0202, "RELEASED", Severity.INFO, "released: DEPLOY",
                    "The first HIL step: the vehicle was released and starts in DEPLOY.")
EVENTS = (MODE_CHANGED, RELEASED)

PARAMS = (
    Param("DEP_CTRL_S", 15.0, "s", 0.0, 120.0, "time from release at which the controls are active"),
    Param("DEP_DECEL", 1.0, "m/s^2", 0.1, 5.0, "airspeed reference ramp rate during the pull-out"),
    Param("DEP_DONE_VA", 3.0, "m/s", 0.5, 20.0, "pull-out complete within this of the glide speed"),
    Param("MODE_LOSS_S", 300.0, "s", 0.0, 1e6,
          "margin beyond MODE_LINK_GAP_S without ground contact before SAFE (0 = never SAFE for link loss)"),
    Param("MODE_LINK_GAP_S", 0.0, "s", 0.0, 1e7,
          "contact plan: longest time without ground contact the link is expected to impose, from boot "
          "or between contacts (light time, blackouts between passes or windows; 0 = continuous contact)"),
    Param("SAFE_CL", 1.0, "", 0.3, 1.15, "lift coefficient flown in SAFE (minimum sink within stall margin)"),
    Param("GLIDE_VA_OFS", 0.0, "m/s", -10.0, 30.0, "airspeed added to the best-L/D speed in GLIDE/LOITER/MISSION"),
    Param("SOAR_VA_MIN_K", 1.05, "", 1.0, 2.0,
          "SOAR is left for GLIDE below this multiple of the 1 g stall speed (energy floor)"),
)


class MAV_RESULT:  # noqa: N801 (the MAVLink enum's own name)
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class ModeManager:
    """The mode state machine and its guidance."""

    def __init__(self, params: ParamStore, mission: MissionStore,
                 glide_speed_m_s: Callable[[float], float],
                 on_item_reached: Callable[[int], None] = lambda seq: None,
                 stall_speed_m_s: Callable[[float], float] | None = None,
                 events: EventLog | None = None, offload: Offload | None = None) -> None:
        self.params = params
        self.mission = mission
        self.glide_speed_m_s = glide_speed_m_s
        # 1 g stall speed at a density; without a model, best-L/D speed / 1.18 (CL* / CLmax)
        self.stall_speed_m_s = stall_speed_m_s or (lambda rho: glide_speed_m_s(rho) / 1.18)
        self.on_item_reached = on_item_reached
        self.mode = Mode.DEPLOY
        self.boot_us: int | None = None
        self.entered_us = 0
        self.last_contact_us = 0
        self.events = events if events is not None else EventLog()  # drained by the radio
        self.reason = "released"
        self.transitions = 0
        self.soaring = Soaring(params, events=self.events, offload=offload)  # plans off the step path
        self._handlers = {m: getattr(self, f"_step_{m.name.lower()}") for m in Mode}  # per-step dispatch
        self._speed_ref: float | None = None
        self._heading_rad = 0.0
        self._circle: guidance.Circle | None = None
        self._leg_start_ne: tuple[float, float] | None = None
        self._airspeed_override: float | None = None
        self._last_est: Estimate | None = None
        self._step_us: int | None = None  # previous step's stamp: the ramp uses the real step
        self._dt_s = 0.0

    # -- transitions ----------------------------------------------------------------------
    def _event(self, definition: EventDef, time_us: int, **args: Any) -> None:
        self.events.emit(definition, time_us, **args)

    def _enter(self, mode: Mode, time_us: int, reason: str) -> None:
        est = self._last_est
        self.mode = mode
        self.entered_us = time_us
        self.reason = reason
        self.transitions += 1
        self._event(MODE_CHANGED, time_us, mode=mode.name, reason=reason)
        if est is not None:
            self._heading_rad = guidance._course(est)
            if mode in (Mode.LOITER, Mode.SAFE) and self._circle is None:
                self._circle = self._circle_from_here(est)
            if mode is Mode.MISSION:
                self._leg_start_ne = (est.pos_ned_m[0], est.pos_ned_m[1])

    def _circle_from_here(self, est: Estimate) -> guidance.Circle:
        """A clockwise circle the vehicle is already on: centre one radius to its right."""
        radius = self.params["GD_LOIT_RAD"]
        course = guidance._course(est)
        return guidance.Circle((est.pos_ned_m[0] - radius * math.sin(course),
                                est.pos_ned_m[1] + radius * math.cos(course)), radius)

    def request(self, mode: float, time_us: int, *, circle: guidance.Circle | None = None,
                source: str = "ground") -> tuple[int, str]:
        """A mode change asked for by a command (``mode``: a SAILPLANE_MODE, as the float a
        command parameter carries). Returns (MAV_RESULT, explanation); a non-finite or
        fractional value is DENIED, never converted."""
        if not (math.isfinite(mode) and mode == int(mode) and int(mode) in Mode._value2member_map_):
            return MAV_RESULT.DENIED, f"no such mode {mode:g}"
        target = Mode(int(mode))
        if self.boot_us is None or self._last_est is None:
            return MAV_RESULT.TEMPORARILY_REJECTED, "not initialised yet"
        since_boot_s = (time_us - self.boot_us) * 1e-6
        if self.mode is Mode.DEPLOY and since_boot_s < self.params["DEP_CTRL_S"]:
            return MAV_RESULT.TEMPORARILY_REJECTED, "deploying: controls not active yet"
        if target is Mode.DEPLOY:
            return MAV_RESULT.DENIED, "DEPLOY happens once, at release"
        if target is Mode.MISSION and not self.mission.items:
            return MAV_RESULT.DENIED, "no mission loaded"
        if target is Mode.SOAR and self.soaring.phase is not SoarPhase.TRACK:
            return MAV_RESULT.DENIED, "SOAR is entered by the dynamic-soaring command once a cycle is planned"
        if target is not Mode.SOAR and self.soaring.phase is not SoarPhase.IDLE:
            self.soaring.disarm(f"mode {target.name} commanded")
        self._circle = circle if target in (Mode.LOITER, Mode.SAFE) else None
        self.last_contact_us = time_us
        self._enter(target, time_us, f"commanded by {source}")
        return MAV_RESULT.ACCEPTED, f"mode {target.name}"

    def set_airspeed(self, airspeed_m_s: float | None) -> tuple[int, str]:
        if airspeed_m_s is None:
            self._airspeed_override = None
            return MAV_RESULT.ACCEPTED, "airspeed back to best L/D"
        if not (math.isfinite(airspeed_m_s) and 30.0 <= airspeed_m_s <= 100.0):
            return MAV_RESULT.DENIED, f"airspeed {airspeed_m_s} outside 30..100 m/s"
        self._airspeed_override = airspeed_m_s
        return MAV_RESULT.ACCEPTED, f"airspeed {airspeed_m_s:.1f} m/s"

    def set_heading(self, course_rad: float) -> tuple[int, str]:
        """Ground course held in GLIDE (heading hold through ``guidance.bank_for_heading``)."""
        if not math.isfinite(course_rad):
            return MAV_RESULT.DENIED, "course must be finite"
        self._heading_rad = guidance.wrap_pi(course_rad)
        return MAV_RESULT.ACCEPTED, f"course {math.degrees(self._heading_rad):.0f} deg"

    def soar(self, params: tuple[float, ...], time_us: int) -> tuple[int, str]:
        """MAV_CMD_SAILPLANE_DYNAMIC_SOARING: arm (param 1 = 1) or stop (0) soaring."""
        if not params or not math.isfinite(params[0]):
            return MAV_RESULT.DENIED, "param 1 must be 0 (stop) or 1 (start)"
        if params[0] < 0.5:
            if self.mode is Mode.SOAR:
                self.soaring.disarm("stopped by the ground")
                self._enter(Mode.GLIDE, time_us, "soaring stopped by the ground")
                return MAV_RESULT.ACCEPTED, "soaring stopped"
            if self.soaring.phase is not SoarPhase.IDLE:
                self.soaring.disarm("stopped by the ground")
                self._event(SOAR_DISARMED, time_us)
                return MAV_RESULT.ACCEPTED, "soaring disarmed"
            return MAV_RESULT.ACCEPTED, "not soaring"
        if self.boot_us is None or self._last_est is None or self.mode is Mode.DEPLOY:
            return MAV_RESULT.TEMPORARILY_REJECTED, "not gliding yet"
        if self.mode is Mode.SOAR:
            return MAV_RESULT.ACCEPTED, "already soaring"
        request = Soaring.parse(tuple(params))
        if isinstance(request, str):
            return MAV_RESULT.DENIED, request
        self.last_contact_us = time_us
        text = self.soaring.arm(request, time_us)  # reports SOAR_ARMED
        if self.mode is Mode.SAFE:
            self._enter(Mode.GLIDE, time_us, "soaring commanded by ground")
        return MAV_RESULT.ACCEPTED, text

    # -- restarts ------------------------------------------------------------------------------
    def export_state(self) -> dict:
        """What a restarted process needs to fly on in this mode (JSON-ready; NE in metres of
        the estimator's navigation frame at the time of the export)."""
        c = self._circle
        return {"mode": self.mode.name, "reason": self.reason, "boot_us": self.boot_us,
                "entered_us": self.entered_us, "last_contact_us": self.last_contact_us,
                "transitions": self.transitions, "heading_rad": self._heading_rad,
                "circle": None if c is None else [c.center_ne_m[0], c.center_ne_m[1], c.radius_m, c.clockwise],
                "leg_start_ne_m": None if self._leg_start_ne is None else list(self._leg_start_ne),
                "airspeed_override_m_s": self._airspeed_override}

    def restore_state(self, data: dict) -> None:
        """Take over an :meth:`export_state` (its NE positions as saved: see :meth:`shift_ne`). Soaring (plan, cycle, arming) is not kept: SOAR resumes
        as GLIDE. ValueError (nothing changed) on data that is not such a state."""
        try:
            mode = Mode[str(data["mode"])]
            boot = None if data["boot_us"] is None else int(data["boot_us"])
            entered, contact = int(data["entered_us"]), int(data["last_contact_us"])
            transitions, heading = int(data["transitions"]), float(data["heading_rad"])
            c = data["circle"]
            circle = None if c is None else guidance.Circle(
                (float(c[0]), float(c[1])), float(c[2]), bool(c[3]))
            leg = data["leg_start_ne_m"]
            leg_ne = None if leg is None else (float(leg[0]), float(leg[1]))
            speed = data["airspeed_override_m_s"]
            speed = None if speed is None else float(speed)
            reason = str(data["reason"])
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f"not a mode state: {type(exc).__name__}: {exc}") from None
        if mode is Mode.SOAR:
            mode, reason = Mode.GLIDE, "restart: soaring plan lost, gliding"
        self.mode, self.reason, self.boot_us, self.entered_us = mode, reason, boot, entered
        self.last_contact_us, self.transitions, self._heading_rad = contact, transitions, heading
        self._circle, self._leg_start_ne, self._airspeed_override = circle, leg_ne, speed

    def shift_ne(self, offset_ne_m: tuple[float, float]) -> None:
        """Move the NE positions held (circle centre, leg start) by ``offset_ne_m``: the same
        places in a navigation frame whose origin moved (a restarted estimator's)."""
        dn, de = offset_ne_m
        c = self._circle
        if c is not None:
            self._circle = guidance.Circle((c.center_ne_m[0] + dn, c.center_ne_m[1] + de), c.radius_m, c.clockwise)
        if self._leg_start_ne is not None:
            self._leg_start_ne = (self._leg_start_ne[0] + dn, self._leg_start_ne[1] + de)

    @property
    def cycle_index(self) -> int:
        return self.soaring.status.cycle_index

    @property
    def cycle_phase(self) -> float:
        return self.soaring.status.cycle_phase if self.mode is Mode.SOAR else 0.0

    def link_loss_limit_s(self) -> float | None:
        """Time without contact after which the vehicle enters SAFE: the contact plan's expected
        gap ``MODE_LINK_GAP_S`` plus the margin ``MODE_LOSS_S``; None when ``MODE_LOSS_S`` is 0
        (no SAFE for link loss)."""
        margin_s = self.params["MODE_LOSS_S"]
        if margin_s <= 0:
            return None
        return self.params["MODE_LINK_GAP_S"] + margin_s

    # -- the per-step work --------------------------------------------------------------------
    def _cruise_speed(self, est: Estimate) -> float:
        if self._airspeed_override is not None:
            return self._airspeed_override
        return self.glide_speed_m_s(est.density_kg_m3) + self.params["GLIDE_VA_OFS"]

    def step(self, est: Estimate, time_us: int, link_ok: bool) -> AttitudeSetpoint:
        """Advance the mode logic by one HIL step and return the setpoint."""
        if self.boot_us is None:
            self.boot_us = time_us
            self.last_contact_us = time_us
            self._event(RELEASED, time_us)
        self._last_est = est
        self._dt_s = (time_us - self._step_us) * 1e-6 if self._step_us is not None else 0.0
        self._step_us = time_us
        if link_ok:
            self.last_contact_us = time_us
        limit_s = self.link_loss_limit_s()
        if (limit_s is not None and self.mode not in (Mode.DEPLOY, Mode.SAFE)
                and (time_us - self.last_contact_us) * 1e-6 > limit_s):
            self._circle = None
            self._enter(Mode.SAFE, time_us, f"no link for {limit_s:g} s")
        if self.soaring.armed and self.mode in (Mode.GLIDE, Mode.LOITER, Mode.MISSION):
            out = self.soaring.poll_engage(est, time_us)
            if isinstance(out, AttitudeSetpoint):
                return out
            if out is not None:
                verdict, why = out
                if verdict == "engage":
                    self._enter(Mode.SOAR, time_us, why)  # a decline reported SOAR_DECLINED
        return self._handlers[self.mode](est, time_us)

    def _step_deploy(self, est: Estimate, time_us: int) -> AttitudeSetpoint:
        t_s = (time_us - (time_us if self.boot_us is None else self.boot_us)) * 1e-6  # step() set boot_us
        glide = self._cruise_speed(est)
        # a wings-level pull-out needs roll and pitch, not heading: in straight flight the
        # heading becomes observable only slowly (no magnetometer; one Monte Carlo draw took
        # 57 s), and waiting for it held the release speed that long
        tilt_sigma = max(est.attitude_sigma_rad[0], est.attitude_sigma_rad[1])
        tilt_ok = est.aligned or tilt_sigma < (self.params["EST_ALIGN_SD"] if "EST_ALIGN_SD" in self.params
                                               else math.radians(2.0))
        if t_s < self.params["DEP_CTRL_S"] or not tilt_ok:
            self._speed_ref = est.airspeed_m_s
            return AttitudeSetpoint(roll_rad=0.0, airspeed_m_s=max(est.airspeed_m_s, glide))
        if self._speed_ref is None:
            self._speed_ref = est.airspeed_m_s
        self._speed_ref = max(glide, self._speed_ref - self.params["DEP_DECEL"] * self._dt_s)
        if self._speed_ref <= glide and abs(est.airspeed_m_s - glide) < self.params["DEP_DONE_VA"]:
            self._enter(Mode.GLIDE, time_us, "pull-out complete")
            return self._step_glide(est, time_us)
        return AttitudeSetpoint(roll_rad=0.0, airspeed_m_s=self._speed_ref)

    def _step_glide(self, est: Estimate, time_us: int) -> AttitudeSetpoint:
        roll = guidance.bank_for_heading(self.params, est, self._heading_rad)
        return AttitudeSetpoint(roll_rad=roll, airspeed_m_s=self._cruise_speed(est))

    def _step_loiter(self, est: Estimate, time_us: int) -> AttitudeSetpoint:
        if self._circle is None:
            self._circle = self._circle_from_here(est)
        roll = guidance.bank_for_circle(self.params, est, self._circle)
        return AttitudeSetpoint(roll_rad=roll, airspeed_m_s=self._cruise_speed(est))

    def _step_safe(self, est: Estimate, time_us: int) -> AttitudeSetpoint:
        if self._circle is None:
            self._circle = self._circle_from_here(est)
        roll = guidance.bank_for_circle(self.params, est, self._circle)
        return AttitudeSetpoint(roll_rad=roll, cl=self.params["SAFE_CL"])

    def local_ne(self, est: Estimate, lat_rad: float, lon_rad: float) -> tuple[float, float]:
        """Local north/east of a latitude/longitude in the estimator's tangent plane."""
        radius = self.params["ENV_R_PLANET"] if "ENV_R_PLANET" in self.params else 3_389_500.0
        lat0 = est.lat_rad - est.pos_ned_m[0] / radius
        lon0 = est.lon_rad - est.pos_ned_m[1] / (radius * math.cos(lat0))
        return (lat_rad - lat0) * radius, (lon_rad - lon0) * radius * math.cos(lat0)

    def _step_mission(self, est: Estimate, time_us: int) -> AttitudeSetpoint:
        items = self.mission.items
        seq = self.mission.current_seq
        # skip what is not a position to fly to (the glider cannot hold altitude: the
        # item's altitude is reported, not flown)
        while seq < len(items) and not _is_position_item(items[seq]):
            seq += 1
        if seq >= len(items):
            last = next((it for it in reversed(items) if _is_position_item(it)), None)
            centre = self.local_ne(est, last.lat_rad, last.lon_rad) if last else (est.pos_ned_m[0], est.pos_ned_m[1])
            self._circle = guidance.Circle(centre, self.params["GD_LOIT_RAD"])
            self._event(MISSION_COMPLETE, time_us, count=len(items))
            self._enter(Mode.LOITER, time_us, "mission complete")
            return self._step_loiter(est, time_us)
        if seq != self.mission.current_seq:
            self.mission.set_current(seq)
        item = items[seq]
        target = self.local_ne(est, item.lat_rad, item.lon_rad)
        accept_m = self.mission.acceptance_radius_m(item)
        if math.hypot(target[0] - est.pos_ned_m[0], target[1] - est.pos_ned_m[1]) <= accept_m:
            self.on_item_reached(seq)
            self._event(MISSION_ITEM_REACHED, time_us, seq=seq)
            self._leg_start_ne = target
            if seq + 1 < len(items):
                self.mission.set_current(seq + 1)
                return self._step_mission(est, time_us)
            centre = target
            self._circle = guidance.Circle(centre, self.params["GD_LOIT_RAD"])
            self._event(MISSION_COMPLETE, time_us, count=len(items))
            self._enter(Mode.LOITER, time_us, "mission complete")
            return self._step_loiter(est, time_us)
        start = self._leg_start_ne or (est.pos_ned_m[0], est.pos_ned_m[1])
        roll = guidance.bank_for_waypoint(self.params, est, start, target)
        return AttitudeSetpoint(roll_rad=roll, airspeed_m_s=self._cruise_speed(est))

    def _step_soar(self, est: Estimate, time_us: int) -> AttitudeSetpoint:
        floor = self.params["SOAR_VA_MIN_K"] * self.stall_speed_m_s(est.density_kg_m3)
        if est.airspeed_m_s < floor:
            why = self.soaring.leave(f"airspeed {est.airspeed_m_s:.1f} m/s below the SOAR floor {floor:.1f}", time_us)
            self._enter(Mode.GLIDE, time_us, why)
            return self._step_glide(est, time_us)
        out = self.soaring.step(est, time_us)
        if isinstance(out, AttitudeSetpoint):
            return out
        self._enter(Mode.GLIDE, time_us, f"left SOAR: {out[1]}")
        return self._step_glide(est, time_us)


def _is_position_item(item) -> bool:
    # NAV_WAYPOINT 16, NAV_LOITER_UNLIM 17, NAV_LOITER_TURNS 18, NAV_LOITER_TIME 19
    return item.command in (16, 17, 18, 19) and math.isfinite(item.lat_rad) and not (
        item.lat_rad == 0.0 and item.lon_rad == 0.0)
