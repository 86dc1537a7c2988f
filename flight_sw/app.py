"""The flight software's scheduler: one HIL step in, one actuator answer out.

Wiring (components never reach into each other)::

    HIL_SENSOR (+HIL_GPS) --decode--> SensorSample --Estimator--> Estimate
    radio (commands, params, missions) --VehicleCalls(telemetry, command)--> ModeManager
    ModeManager(Estimate) --> AttitudeSetpoint --AttitudeController--> SurfaceCommand
    SurfaceCommand --> HIL_ACTUATOR_CONTROLS with the same stamp

The tables are assembled here too, where the components are wired: :func:`all_params` (the
parameter table, in protocol index order) and :func:`all_events` (the event catalogue, by id);
the component modules declare their ``PARAMS`` and ``EVENTS`` and import none of this.
One :class:`~flight_sw.events.EventLog` (``FlightSoftware.events``) is handed to every
component that reports; the radio drains it.

Every HIL_SENSOR stamp is answered exactly once (a re-sent stamp is answered again with
the same command, never re-integrated: the estimator and the modes see each stamp once).
All time is the HIL stamp; the wall clock only paces I/O polling.

Restarts: with a :class:`flight_sw.persist.Persistence` attached (``persist``), each step
ends with its change check. After :meth:`FlightSoftware.begin_resume` the persisted mode
is back at once (telemetry shows it), but until the new estimator has its first nav fix
(at most ``APP_REINIT_S``) the surfaces stay neutral, the mode logic does not run and the
command queue executes nothing (the radio serves the link and answers receipts); then
the mode's positions are moved into the new navigation frame and it flies on.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from flight_sw import (command_queue, control, estimator, guidance, health, mission, model, modes, offload, params,
                       persist, radio, rate_groups, record_store, tlm_plan)
from flight_sw.radio import records as radio_records
from flight_sw.control import AttitudeController
from flight_sw.control.design import DESIGN_PARAMS, design_schedule
from flight_sw.estimator import Estimator
from flight_sw.events import EventDef, EventLog, check_catalogue
from flight_sw.mission import MissionStore
from flight_sw.model import AirframeModel
from flight_sw.modes import MAV_RESULT, ModeManager
from flight_sw.offload import DONE, Deferred, Offload, Worker
from flight_sw.params import PARAM_REVERTED, Param, ParamStore
from flight_sw.radio import RadioLink, VehicleCalls
from flight_sw.soaring import onboard, planner
from flight_sw.types import (UPDATED_ALL, AirData, Estimate, ImuSample, Mode, NavFix, SensorFault, SensorSample,
                             SurfaceCommand, Telemetry)
from protocols.framing import Framer, pack
from protocols.link import Link
from protocols.mavlink import dialect

if TYPE_CHECKING:
    from flight_sw.persist import Persistence

__all__ = ["ActuatorEncoder", "FlightSoftware", "HilStats", "all_events", "all_params", "decode_sensor", "decode_nav"]

#: Modules whose ``PARAMS`` make the parameter table, in protocol index order (new modules go last:
#: the indices of the others stay).
PARAM_MODULES = (model, estimator, health, control, guidance, modes, onboard, planner, mission, radio, command_queue, persist,
                 tlm_plan, record_store, radio_records, rate_groups, offload)
#: Modules whose ``EVENTS`` make the event catalogue (block 0x01 radio and commands, 0x02 modes,
#: 0x03 estimator and sensor health, 0x04 mission, 0x05 soaring, 0x06 parameters, 0x07 persistence,
#: 0x08 on-board records, 0x09 work off the step path).
EVENT_MODULES = (radio, tlm_plan, command_queue, modes, estimator, health, mission, onboard, params, persist,
                 radio_records, offload)


def all_params() -> list[Param]:
    """Every declared parameter of the flight software, in protocol index order."""
    out: list[Param] = []
    for module in PARAM_MODULES:
        out.extend(getattr(module, "PARAMS", ()))
    return out


def all_events() -> tuple[EventDef, ...]:
    """Every declared event of the flight software, by id; ValueError on a repeated id or name."""
    defs = [d for module in EVENT_MODULES for d in getattr(module, "EVENTS", ())]
    return tuple(sorted(check_catalogue(defs), key=lambda d: d.id))

#: the CTL_* parameters the gain schedule is designed from (with every AF_*): a change redesigns it
_DESIGN_NAMES = frozenset(p.name for p in DESIGN_PARAMS)

_DEG7 = math.pi / 180.0 * 1e-7


def decode_sensor(msg, nav: NavFix | None) -> SensorSample:
    """HIL_SENSOR (SI via the PX4 units: hPa, degC) into a SensorSample.

    ``fields_updated`` is carried over (contract C2): a cleared bit group means no new
    sample of that device this step, whatever its fields hold.
    """
    t = msg.time_usec
    return SensorSample(
        imu=ImuSample(t, (msg.xacc, msg.yacc, msg.zacc), (msg.xgyro, msg.ygyro, msg.zgyro)),
        air=AirData(t, msg.abs_pressure * 100.0, msg.diff_pressure * 100.0,
                    msg.temperature + 273.15, msg.pressure_alt),
        nav=nav,
        fields_updated=int(msg.fields_updated) & UPDATED_ALL,
    )


def decode_nav(msg) -> NavFix:
    """HIL_GPS (degE7, mm, cm/s) into a NavFix (rad, m, m/s)."""
    return NavFix(msg.time_usec, msg.lat * _DEG7, msg.lon * _DEG7, msg.alt * 1e-3,
                  (msg.vn * 0.01, msg.ve * 0.01, msg.vd * 0.01))


class ActuatorEncoder:
    """HIL_ACTUATOR_CONTROLS frames of the answers of :meth:`FlightSoftware.on_hil_messages`.

    ``controls[0..2]`` = roll, pitch, yaw, the rest 0; ``mode`` = armed; ``flags`` = 1. The
    bytes are exactly pymavlink's ``hil_actuator_controls_encode(...).pack(mav)``
    (``test_actuator_frames_match_pymavlink``), framed by :class:`protocols.framing.Framer`
    at a fraction of the cost; each frame advances ``mav.seq``. A ``mav`` that signs goes
    through pymavlink.
    """

    def __init__(self, mav) -> None:
        d = dialect()
        self._mav = mav
        self._mode = d.MAV_MODE_FLAG_SAFETY_ARMED
        self._framer = Framer(d.MAVLink_hil_actuator_controls_message)
        # time_usec, flags, controls[16], mode: controls 3..15 are 0.0, i.e. zero bytes
        self._payload = struct.Struct("<QQfff52xB")
        self._controls = [0.0] * 16

    def encode(self, answers: list[tuple[int, SurfaceCommand]]) -> bytes:
        mav = self._mav
        if not self._framer.usable(mav):
            return self._encode_pymavlink(answers)
        frame, payload, mode = self._framer.frame, self._payload.pack, self._mode
        out = b""
        for stamp, cmd in answers:  # one answer per step in lockstep
            out += frame(mav, payload(stamp, 1, cmd.roll, cmd.pitch, cmd.yaw, mode))
        return out

    def _encode_pymavlink(self, answers: list[tuple[int, SurfaceCommand]]) -> bytes:
        mav, controls, out = self._mav, self._controls, b""
        for stamp, cmd in answers:
            controls[0], controls[1], controls[2] = cmd.roll, cmd.pitch, cmd.yaw
            out += pack(mav, mav.hil_actuator_controls_encode(stamp, controls, self._mode, 1))
        return out


@dataclass
class HilStats:
    steps: int = 0
    repeated_stamps: int = 0
    out_of_order: int = 0
    other_messages: int = 0
    nav_fixes: int = 0


class FlightSoftware:
    """All flight-software components for one vehicle, stepped by HIL stamps."""

    def __init__(self, params: ParamStore | None = None, radio_link: Link | None = None, *,
                 signing_key: bytes | None = None, worker: Worker | None = None) -> None:
        self.params = params or ParamStore(all_params())
        self.model = AirframeModel.from_params(self.params)
        self._glide_model: AirframeModel | None = None
        self._glide_factors = (0.0, 1.0, 1.0)
        self._trim_model: AirframeModel | None = None
        self._trim_command = SurfaceCommand()
        #: events of every component, drained by the radio
        self.events = EventLog()
        #: work longer than a step (soaring plans, controller redesigns): in ``worker``, or inline without one
        self.offload = Offload(self.params, self.events, worker)
        self.estimator = Estimator(self.params, self.events)
        self.controller = AttitudeController(self.params)
        self.mission = MissionStore(self.params)
        self.modes = ModeManager(self.params, self.mission, self._glide_speed,
                                 on_item_reached=self._item_reached,
                                 stall_speed_m_s=lambda rho: self.model.stall_speed_m_s(rho),
                                 events=self.events, offload=self.offload)
        # the radio gets the two calls of the Vehicle API, not the flight software itself
        self.radio = (RadioLink(radio_link, self.params, VehicleCalls(self.telemetry, self.command), self.mission,
                                signing_key=signing_key, events=self.events)
                      if radio_link else None)
        #: the controller redesign a PARAM_SET asked for: wanted (requested at the next step),
        #: in the worker, and the design values the flown gains belong to (restored on a failure)
        self._redesign_wanted = False
        self._design: Deferred | None = None
        self._designed = self._design_values()
        self._reverting = False
        self.params.on_change(self._param_changed)
        self.stats = HilStats()
        self.estimate: Estimate | None = None
        self.command_out = SurfaceCommand()
        self._last_stamp: int | None = None
        self._pending_nav: NavFix | None = None
        self._mod = dialect()
        self.persist: Persistence | None = None  # attached by flight_sw.persist with --state-dir
        self.on_resumed: Callable[[dict[str, Any]], None] | None = None  # told once resumed (the run loop prints it)
        self._mode_time_us: dict[Mode, int] = {}  # completed time in each mode (sim µs)
        self._timed_mode: Mode | None = None
        self._timed_since_us = 0
        self._home: tuple[float, float, float] | None = None  # the navigation origin kept across a restart
        self._resume: tuple[float, float, float] | None | bool = None  # saved frame origin (or True) while resuming
        self._resume_t0_us: int | None = None

    # -- wiring -------------------------------------------------------------------------------
    def _glide_speed(self, density_kg_m3: float) -> float:
        """Best-L/D airspeed at this density: sqrt(2 W cos(gamma) / (rho S CL*))."""
        m = self.model
        if self._glide_model is not m:  # the density-free factors, once per airframe model
            cl = m.cl_best_glide
            cos_gamma = math.cos(math.atan(m.drag_coefficient(cl) / cl))
            self._glide_model, self._glide_factors = m, (2.0 * m.weight_n * cos_gamma, m.wing_area_m2, cl)
        num, area, cl = self._glide_factors
        return math.sqrt(num / (max(density_kg_m3, 1e-4) * area * cl))

    def _gyro_failed_command(self, density_kg_m3: float) -> SurfaceCommand:
        """Open loop: neutral aileron and rudder, the elevator of the best-glide trim."""
        m = self.model
        if self._trim_model is not m:  # once per airframe model; the trim barely moves with density
            trim = m.best_glide(max(density_kg_m3, 1e-3))
            _, pitch, _ = m.surfaces_to_command(0.0, trim.elevator_rad, 0.0)
            self._trim_model, self._trim_command = m, SurfaceCommand(0.0, pitch, 0.0)
        return self._trim_command

    def _param_changed(self, name: str, value: float) -> None:
        if name.startswith("AF_"):
            self.model = AirframeModel.from_params(self.params)
        if self._reverting or not name.startswith(("AF_", "CTL_")):
            return
        if name.startswith("AF_") or name in _DESIGN_NAMES:
            if self._last_stamp is None:  # booting: designed at once, a failure refuses the value
                self.controller = AttitudeController(self.params)
                self._designed = self._design_values()
                return
            # in flight: redesigned off the step from the next one on (SCH_DESIGN_S), the old gains fly
            self.offload.cancel(self._design)
            self._design = None
            self._redesign_wanted = True
        else:  # a run-time limit or gain: the same schedule, at once
            self.controller = AttitudeController(self.params, schedule=self.controller.schedule)

    def _design_values(self) -> dict[str, float]:
        return {n: v for n, v in self.params.snapshot().items() if n.startswith("AF_") or n in _DESIGN_NAMES}

    def _poll_design(self, stamp: int) -> None:
        """Request the redesign a PARAM_SET asked for; take it when due (lockstep: waited for)."""
        if self._redesign_wanted:
            self._redesign_wanted = False
            self._design = self.offload.request("controller redesign", design_schedule, (self.params.snapshot(),),
                                                stamp, self.params["SCH_DESIGN_S"])
        if self._design is None:
            return
        got = self.offload.take(self._design, stamp)
        if got.state != DONE:
            return
        self._design = None
        if got.ok:
            self.controller = AttitudeController(self.params, schedule=got.value)
            self._designed = self._design_values()
            return
        # no design for these values: back to those the gains flown were designed for
        restore = {n: v for n, v in self._designed.items() if self.params[n] != v}
        self._reverting = True
        try:
            for n, v in restore.items():
                self.params.set(n, v)
        finally:
            self._reverting = False
        self.events.emit(PARAM_REVERTED, stamp, values=", ".join(f"{n}={v:g}" for n, v in restore.items()),
                         why=got.value)

    def _item_reached(self, seq: int) -> None:
        if self.radio is not None:
            self.radio.notify_mission_item_reached(seq)

    # -- figures and restarts ------------------------------------------------------------
    @property
    def last_stamp_us(self) -> int | None:
        return self._last_stamp

    def home(self) -> tuple[float, float, float] | None:
        """Home (lat rad, lon rad, alt m): the first nav fix of the flight, kept across restarts."""
        if self._home is not None:
            return self._home
        return self.estimator.origin() if hasattr(self.estimator, "origin") else None

    def mode_time_us(self, now_us: int | None = None) -> dict[Mode, int]:
        """Sim time spent in each mode so far (µs), the current one up to ``now_us``."""
        out = dict(self._mode_time_us)
        now = self._last_stamp if now_us is None else now_us
        if self._timed_mode is not None and now is not None:
            out[self._timed_mode] = out.get(self._timed_mode, 0) + max(0, now - self._timed_since_us)
        return out

    def _time_modes(self, stamp: int) -> None:
        mode = self.modes.mode
        if self._timed_mode is not None:
            self._mode_time_us[self._timed_mode] = (self._mode_time_us.get(self._timed_mode, 0)
                                                    + stamp - self._timed_since_us)
        self._timed_mode, self._timed_since_us = mode, stamp

    def nav_frame_origin(self) -> tuple[float, float, float] | None:
        """Origin (lat rad, lon rad, alt m) of the frame the modes' NE positions are in: the
        estimator's, or while resuming the saved one they have not been moved out of yet."""
        if isinstance(self._resume, tuple):
            return self._resume
        if self._resume is not None:
            return None
        return self.estimator.origin() if hasattr(self.estimator, "origin") else None

    def begin_resume(self, modes_state: dict, home: tuple[float, float, float] | None,
                     frame_origin: tuple[float, float, float] | None,
                     mode_time_us: dict[Mode, int], saved_us: int) -> None:
        """Resume from a persisted state: the mode now (ValueError if ``modes_state`` is not one);
        neutral surfaces and a paused command queue until the estimator has a frame, into
        which the mode's positions are then moved from the saved one (``frame_origin``)."""
        self.modes.restore_state(modes_state)
        self._resume = frame_origin if frame_origin is not None else True
        if self.radio is not None:
            self.radio.cmdq.pause()
        self._home = home
        self._mode_time_us = dict(mode_time_us)
        # The saved figures hold the current mode's time up to saved_us; it runs on from there
        # (the mode did not change after the save: a change would have saved again).
        mode = Mode[str(modes_state["mode"])]
        self._mode_time_us[mode] = self._mode_time_us.get(mode, 0) - saved_us
        self._timed_mode, self._timed_since_us = mode, 0

    def _resume_ready(self, est: Estimate, stamp: int) -> bool:
        """True once the persisted mode flies again (the estimator has its nav fix, or the wait ran out)."""
        assert self._resume is not None
        if self._resume_t0_us is None:
            self._resume_t0_us = stamp
        waited_s = (stamp - self._resume_t0_us) * 1e-6
        if not est.nav_valid and waited_s < self.params["APP_REINIT_S"]:
            return False
        saved = self._resume if isinstance(self._resume, tuple) else None
        offset = (0.0, 0.0)
        new = self.estimator.origin() if hasattr(self.estimator, "origin") else None
        if saved is not None and new is not None:
            radius = self.params["ENV_R_PLANET"] if "ENV_R_PLANET" in self.params else 3_389_500.0
            offset = ((saved[0] - new[0]) * radius, (saved[1] - new[1]) * radius * math.cos(new[0]))
        if self._home is None:
            self._home = new  # no fix before the restart: this is the flight's first
        self.modes.shift_ne(offset)
        self._resume = None
        if self.radio is not None:
            self.radio.cmdq.resume(stamp)
        if self.persist is not None and self.radio is not None:
            definition, args = self.persist.resumed_text()
            log = getattr(self, "events", None)  # the event log, once the events are wired (C3)
            if isinstance(log, EventLog):
                log.emit(definition, stamp, **args)
            else:
                self.radio.status_text(int(definition.severity), definition.render(args))
        if self.on_resumed is not None:
            self.on_resumed({"sim_time_s": stamp * 1e-6, "waited_s": waited_s, "nav_valid": est.nav_valid,
                             "mode": self.modes.mode.name, "offset_ne_m": list(offset),
                             "restarts": self.persist.restarts if self.persist is not None else 0})
        return True

    # -- the Vehicle API the radio calls ---------------------------------------------------
    def telemetry(self) -> Telemetry:
        est = self.estimate
        home = self.home()
        return Telemetry(
            time_us=self._last_stamp or 0,
            mode=self.modes.mode,
            estimate=est,
            home_lat_rad=home[0] if home else None,
            home_lon_rad=home[1] if home else None,
            home_alt_m=home[2] if home else None,
            mission_current_seq=self.mission.current_seq,
            cycle_index=self.modes.cycle_index,
            cycle_phase=self.modes.cycle_phase,
            planned_gain_j=self.modes.soaring.status.planned_gain_j,
            measured_gain_j=self.modes.soaring.status.measured_gain_j,
            status_text=self.modes.reason,
        )

    def command(self, command: int, params: tuple[float, ...], time_us: int) -> tuple[int, str]:
        mod = self._mod
        p = list(params) + [0.0] * (7 - len(params))
        if command == mod.MAV_CMD_DO_SET_MODE:
            if not (int(p[0]) & mod.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return MAV_RESULT.DENIED, "only custom modes (SAILPLANE_MODE) exist"
            return self.modes.request(int(p[1]), time_us)
        if command == mod.MAV_CMD_SAILPLANE_SET_MODE:
            return self.modes.request(int(p[0]), time_us)
        if command == mod.MAV_CMD_MISSION_START:
            if self.mission.items and 0 <= int(p[0]) < len(self.mission.items):
                self.mission.set_current(int(p[0]))
            return self.modes.request(Mode.MISSION, time_us)
        if command == mod.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.modes.request(Mode.LOITER, time_us, circle=self._circle_at_home())
        if command == mod.MAV_CMD_NAV_LOITER_UNLIM:
            return self._loiter_at(p[4], p[5], p[2], time_us)
        if command == mod.MAV_CMD_DO_REPOSITION:
            return self._loiter_at(p[4], p[5], 0.0, time_us)
        if command == mod.MAV_CMD_DO_CHANGE_SPEED:
            return self.modes.set_airspeed(None if p[1] < 0 else p[1])
        if command == mod.MAV_CMD_SAILPLANE_DYNAMIC_SOARING:
            return self.modes.soar(tuple(p), time_us)
        if command == mod.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                return MAV_RESULT.ACCEPTED, "always armed: a glider in flight"
            return MAV_RESULT.DENIED, "a glider in flight cannot disarm"
        return MAV_RESULT.UNSUPPORTED, f"command {command} not supported"

    def _circle_at_home(self):
        from flight_sw.guidance import Circle
        return Circle((0.0, 0.0), self.params["GD_LOIT_RAD"])

    def _loiter_at(self, lat_deg: float, lon_deg: float, radius_m: float, time_us: int) -> tuple[int, str]:
        from flight_sw.guidance import Circle
        est = self.estimate
        if est is None:
            return MAV_RESULT.TEMPORARILY_REJECTED, "no position estimate yet"
        radius = abs(radius_m) if radius_m and math.isfinite(radius_m) else self.params["GD_LOIT_RAD"]
        if not (100.0 <= radius <= 5000.0):
            return MAV_RESULT.DENIED, f"loiter radius {radius:g} m outside 100..5000"
        if math.isfinite(lat_deg) and math.isfinite(lon_deg) and (lat_deg, lon_deg) != (0.0, 0.0):
            if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 360.0):
                return MAV_RESULT.DENIED, "latitude/longitude out of range"
            centre = self.modes.local_ne(est, math.radians(lat_deg), math.radians(lon_deg))
        else:
            centre = (est.pos_ned_m[0], est.pos_ned_m[1])
        return self.modes.request(Mode.LOITER, time_us, circle=Circle(centre, radius, radius_m >= 0))

    # -- one HIL step ---------------------------------------------------------------------------
    def on_hil_messages(self, msgs: list) -> list[tuple[int, SurfaceCommand]]:
        """Handle what arrived on the HIL port; returns (stamp, command) answers to send."""
        answers = []
        mod = self._mod
        for msg in msgs:
            mid = msg.get_msgId()
            if mid == mod.MAVLINK_MSG_ID_HIL_GPS:
                self._pending_nav = decode_nav(msg)
                self.stats.nav_fixes += 1
            elif mid == mod.MAVLINK_MSG_ID_HIL_SENSOR:
                stamp = msg.time_usec
                if self._last_stamp is not None and stamp <= self._last_stamp:
                    # a re-sent step: answer it again, do not integrate it twice
                    if stamp == self._last_stamp:
                        self.stats.repeated_stamps += 1
                        answers.append((stamp, self.command_out))
                    else:
                        self.stats.out_of_order += 1
                    continue
                nav, self._pending_nav = self._pending_nav, None
                if nav is not None and nav.time_us != stamp:
                    nav = None
                answers.append((stamp, self.step(decode_sensor(msg, nav))))
            else:
                self.stats.other_messages += 1
        return answers

    def step(self, sample: SensorSample) -> SurfaceCommand:
        stamp = sample.time_us
        dt_s = 0.004 if self._last_stamp is None else (stamp - self._last_stamp) * 1e-6
        self._last_stamp = stamp
        self.stats.steps += 1
        if self._redesign_wanted or self._design is not None:
            self._poll_design(stamp)
        est = self.estimator.update(sample)
        self.estimate = est
        if self._resume is not None and not self._resume_ready(est, stamp):
            self.controller.reset()
            self.command_out = SurfaceCommand()  # neutral until the estimator has a frame again
            if self.radio is not None:
                self.radio.poll(stamp)  # the link (and the plant's radio: a new peer) at once; this step's events
            return self.command_out
        link_ok = self.radio.link_ok(stamp) if self.radio is not None else False
        sp = self.modes.step(est, stamp, link_ok)
        if self.modes.mode is not self._timed_mode:
            self._time_modes(stamp)
        boot_us = stamp if self.modes.boot_us is None else self.modes.boot_us  # modes.step() has set it
        if self.modes.mode is Mode.DEPLOY and (stamp - boot_us) * 1e-6 < self.params["DEP_CTRL_S"]:
            cmd = SurfaceCommand()
            self.controller.reset()
        elif est.sensor_faults & SensorFault.GYRO:
            # no measured rotation: the attitude only coasts, and a controller on it diverges;
            # the airframe's own stability flies, wings level at the best-glide elevator trim
            cmd = self._gyro_failed_command(est.density_kg_m3)
            self.controller.reset()
        else:
            cmd = self.controller.update(est, sp, dt_s)
        self.command_out = cmd
        if self.radio is not None:
            self.radio.poll(stamp)  # sends this step's events
        else:
            self.events.drain()  # no ground to tell: counted and kept in events.recent only
        if self.persist is not None:
            self.persist.after_step(stamp)
        return cmd
