"""Telemetry messages built from the vehicle's snapshot: what the streams and requests send.

Public surface
--------------
:class:`TelemetryBuilders`
    ``build(msg_id)`` (None when there is no data yet, or the value cannot be carried:
    counted and reported as RADIO_ERROR), ``ids`` (what can be built: every stream of
    :mod:`flight_sw.radio.streams` and AUTOPILOT_VERSION), ``mission_current()``,
    ``autopilot_version()``.
``CAPABILITIES``, ``FLIGHT_SW_VERSION``
    What AUTOPILOT_VERSION says.

From system ``system_id``, component 1 (``MAV_COMP_ID_AUTOPILOT1``, which MAVSDK needs to
see an autopilot): HEARTBEAT (``MAV_TYPE_FIXED_WING``, ``MAV_AUTOPILOT_GENERIC``,
``custom_mode`` = SAILPLANE_MODE, ``base_mode`` = CUSTOM_MODE_ENABLED | SAFETY_ARMED |
STABILIZE_ENABLED plus AUTO/GUIDED by mode: a sailplane is always flying), SYS_STATUS,
ATTITUDE, GLOBAL_POSITION_INT, VFR_HUD, WIND_COV, HOME_POSITION, HIGH_LATENCY2,
SOARING_STATUS, MISSION_CURRENT, CURRENT_MODE (``intended_custom_mode``: the mode the
ground last commanded, 0 until it commands one), AUTOPILOT_VERSION.

SYS_STATUS: ``errors_count1`` uplink frames dropped unsigned, ``errors_count2`` bad
signature, ``errors_count3`` replayed (saturating at 65535, :mod:`flight_sw.radio.signing`),
``errors_comm`` the link's unparsed runs of bytes; a device the health monitor failed
loses its health bit. No battery model: voltage UINT16_MAX, current and remaining -1.

HIGH_LATENCY2 carries the deep-space queue's summary in its custom fields (given by
:meth:`flight_sw.radio.deep_space.DeepSpace.summary`): ``custom0`` = commands pending
onboard (clamped to 127), ``custom1`` = low 8 bits of ``last_executed_seq`` (two's
complement int8; -1 = none yet when the seq is UINT32_MAX), ``custom2`` = low 8 bits of the
count of commands refused or expired (int8, wraps). ``failure_flags`` stays 0 (no
HL_FAILURE_FLAG applies to the queue).

Parameters travel with ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``
(:mod:`flight_sw.radio.params_service`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from flight_sw.mission import MissionStore
from flight_sw.radio.interface import RadioPort
from flight_sw.radio.standard_modes import STANDARD_MODE_OF
from flight_sw.types import Mode, SensorFault
from protocols.mavlink import dialect

__all__ = ["CAPABILITIES", "FLIGHT_SW_VERSION", "TelemetryBuilders"]

_d = dialect()

#: Protocol version of this flight software, AUTOPILOT_VERSION.flight_sw_version
#: (major, minor, patch, FIRMWARE_VERSION_TYPE_DEV = 0).
FLIGHT_SW_VERSION = (0, 1, 0, 0)

CAPABILITIES = (
    _d.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _d.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _d.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | _d.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

# SYS_STATUS onboard_control_sensors_health bit of each device the health monitor judges
_SENSOR_HEALTH_BITS = (
    (SensorFault.GYRO, _d.MAV_SYS_STATUS_SENSOR_3D_GYRO),
    (SensorFault.ACCEL, _d.MAV_SYS_STATUS_SENSOR_3D_ACCEL),
    (SensorFault.BARO, _d.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE),
    (SensorFault.AIRSPEED, _d.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE),
    (SensorFault.NAV, _d.MAV_SYS_STATUS_SENSOR_GPS),
)


class TelemetryBuilders:
    """Every message the radio builds from the vehicle's state (see the module docstring).

    Parameters
    ----------
    port : RadioPort
        This poll's telemetry, sim time, ids, counters.
    mission : MissionStore
        The mission (current and reached item, for HIGH_LATENCY2 and MISSION_CURRENT).
    command_summary : callable
        ``() -> (pending, last executed seq, refused or expired)`` of the deep-space queue.
    intended_mode : callable
        ``() -> int``: the custom mode the ground last commanded (0 none).
    """

    def __init__(self, port: RadioPort, mission: MissionStore, command_summary: Callable[[], tuple[int, int, int]],
                 intended_mode: Callable[[], int]) -> None:
        self._port = port
        self._mission = mission
        self._command_summary = command_summary
        self._intended_mode = intended_mode
        self._by_id: dict[int, Callable[[], Any]] = {
            _d.MAVLINK_MSG_ID_HEARTBEAT: self._build_heartbeat,
            _d.MAVLINK_MSG_ID_SYS_STATUS: self._build_sys_status,
            _d.MAVLINK_MSG_ID_ATTITUDE: self._build_attitude,
            _d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._build_global_position_int,
            _d.MAVLINK_MSG_ID_VFR_HUD: self._build_vfr_hud,
            _d.MAVLINK_MSG_ID_WIND_COV: self._build_wind_cov,
            _d.MAVLINK_MSG_ID_HOME_POSITION: self._build_home_position,
            _d.MAVLINK_MSG_ID_HIGH_LATENCY2: self._build_high_latency2,
            _d.MAVLINK_MSG_ID_SOARING_STATUS: self._build_soaring_status,
            _d.MAVLINK_MSG_ID_MISSION_CURRENT: self._build_mission_current,
            _d.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._build_autopilot_version,
            _d.MAVLINK_MSG_ID_CURRENT_MODE: self._build_current_mode,
        }

    @property
    def ids(self) -> frozenset[int]:
        """The message ids :meth:`build` knows."""
        return frozenset(self._by_id)

    def mission_current(self) -> Any:
        """MISSION_CURRENT now (unguarded: the caller counts what it raises)."""
        return self._build_mission_current()

    def autopilot_version(self) -> Any:
        """AUTOPILOT_VERSION (REQUEST_AUTOPILOT_CAPABILITIES)."""
        return self._build_autopilot_version()

    def build(self, msg_id: int) -> Any:
        """``msg_id`` from this poll's telemetry; None without data (or if it failed: counted, reported)."""
        try:
            return self._by_id[msg_id]()
        except Exception as exc:  # a telemetry value the message cannot carry
            self._port.report_error(f"radio: message {msg_id}: {type(exc).__name__}: {exc}")
            return None

    def _time_boot_ms(self) -> int:
        return ((self._port.now_us - self._port.boot_us) // 1000) & 0xFFFFFFFF

    def _build_heartbeat(self) -> Any:
        tel = self._port.telemetry()
        mode = tel.mode if tel is not None else Mode.SAFE
        base = (_d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _d.MAV_MODE_FLAG_SAFETY_ARMED
                | _d.MAV_MODE_FLAG_STABILIZE_ENABLED | _BASE_MODE_BY_MODE.get(mode, 0))
        state = _d.MAV_STATE_CRITICAL if mode == Mode.SAFE else _d.MAV_STATE_ACTIVE
        return _d.MAVLink_heartbeat_message(_d.MAV_TYPE_FIXED_WING, _d.MAV_AUTOPILOT_GENERIC, base, int(mode), state, 3)

    def _build_sys_status(self) -> Any:
        tel = self._port.telemetry()
        est = tel.estimate if tel is not None else None
        s = _d
        present = (s.MAV_SYS_STATUS_SENSOR_3D_GYRO | s.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | s.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | s.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
                   | s.MAV_SYS_STATUS_SENSOR_GPS | s.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | s.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | s.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | s.MAV_SYS_STATUS_AHRS)
        health = present
        if est is None or not est.aligned:
            health &= ~s.MAV_SYS_STATUS_AHRS
        if est is None or not est.nav_valid:
            health &= ~(s.MAV_SYS_STATUS_SENSOR_GPS | s.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
        if est is not None and est.sensor_faults:
            # the sensor-health monitor's verdict (flight_sw.health): a failed device's bit
            for fault, bit in _SENSOR_HEALTH_BITS:
                if est.sensor_faults & fault:
                    health &= ~bit
        errors = min(self._port.link_stats.rx_bad, 0xFFFF)
        st = self._port.stats  # uplink frames dropped by the signature check, by cause (module docstring)
        unsigned, bad, replayed = (min(n, 0xFFFF) for n in (st.uplink_unsigned, st.uplink_bad_signature,
                                                            st.uplink_replayed))
        # No battery model on the wire: voltage UINT16_MAX, current and remaining -1 (unknown).
        return _d.MAVLink_sys_status_message(present, present, health, 0, 0xFFFF, -1, -1, 0, errors,
                                             unsigned, bad, replayed, 0)

    def _estimate(self) -> Any:
        tel = self._port.telemetry()
        return None if tel is None else tel.estimate

    def _build_attitude(self) -> Any:
        est = self._estimate()
        if est is None:
            return None
        r, p, y = est.euler_rad
        return _d.MAVLink_attitude_message(self._time_boot_ms(), r, p, y, *est.rates_body_rad_s)

    def _build_global_position_int(self) -> Any:
        tel = self._port.telemetry()
        est = tel.estimate if tel is not None else None
        if tel is None or est is None:
            return None
        home_alt = tel.home_alt_m if tel.home_alt_m is not None else est.alt_m
        vn, ve, vd = est.vel_ned_m_s
        return _d.MAVLink_global_position_int_message(
            self._time_boot_ms(), _deg_e7(est.lat_rad), _deg_e7(est.lon_rad), _clamp_i32(est.alt_m * 1000),
            _clamp_i32((est.alt_m - home_alt) * 1000), _clamp_i16(vn * 100), _clamp_i16(ve * 100),
            _clamp_i16(vd * 100), _cdeg(est.euler_rad[2]))

    def _build_vfr_hud(self) -> Any:
        est = self._estimate()
        if est is None:
            return None
        vn, ve, vd = est.vel_ned_m_s
        heading = int(round(math.degrees(est.euler_rad[2]))) % 360
        return _d.MAVLink_vfr_hud_message(est.airspeed_m_s, math.hypot(vn, ve), heading, 0, est.alt_m, -vd)

    def _build_wind_cov(self) -> Any:
        est = self._estimate()
        if est is None:
            return None
        var = est.wind_sigma_m_s**2
        wn, we, wd = est.wind_ned_m_s
        return _d.MAVLink_wind_cov_message(self._port.now_us, wn, we, wd, var, var, est.alt_m, est.wind_sigma_m_s,
                                           est.wind_sigma_m_s)

    def _build_home_position(self) -> Any:
        tel = self._port.telemetry()
        if tel is None or tel.home_lat_rad is None or tel.home_lon_rad is None or tel.home_alt_m is None:
            return None
        return _d.MAVLink_home_position_message(
            _deg_e7(tel.home_lat_rad), _deg_e7(tel.home_lon_rad), _clamp_i32(tel.home_alt_m * 1000),
            0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, self._port.now_us)

    def _build_high_latency2(self) -> Any:
        tel = self._port.telemetry()
        if tel is None:
            return None
        est = tel.estimate
        item = self._mission.current_item()
        if est is None:
            lat = lon = 0
            alt = airspeed = groundspeed = windspeed = climb = 0
            heading = wind_heading = eph = epv = 0
        else:
            vn, ve, vd = est.vel_ned_m_s
            wn, we, _ = est.wind_ned_m_s
            lat, lon = _deg_e7(est.lat_rad), _deg_e7(est.lon_rad)
            alt = _clamp(round(est.alt_m), -32768, 32767)
            heading = int(math.degrees(est.euler_rad[2]) % 360.0 / 2) % 180
            airspeed = _clamp(round(est.airspeed_m_s * 5), 0, 255)
            groundspeed = _clamp(round(math.hypot(vn, ve) * 5), 0, 255)
            windspeed = _clamp(round(math.hypot(wn, we) * 5), 0, 255)
            # Direction the wind blows from, as a weather report gives it.
            wind_heading = int(math.degrees(math.atan2(-we, -wn)) % 360.0 / 2) % 180
            eph = _clamp(round(est.position_sigma_m * 10), 0, 255)
            epv = _clamp(round(est.position_sigma_m * 10), 0, 255)
            climb = _clamp(round(-vd * 10), -128, 127)
        target = item.alt_amsl_m(tel.home_alt_m) if item is not None and item.is_global else None
        target_alt = _clamp(round(target), -32768, 32767) if target is not None else 0
        return _d.MAVLink_high_latency2_message(
            (self._port.now_us // 1000) & 0xFFFFFFFF, _d.MAV_TYPE_FIXED_WING, _d.MAV_AUTOPILOT_GENERIC, int(tel.mode),
            lat, lon, alt, target_alt, heading, 0, 0, 0, airspeed, 0, groundspeed, windspeed, wind_heading,
            eph, epv, 0, climb, -1, self._mission.current_seq & 0xFFFF, 0, *self._command_summary())

    def _build_soaring_status(self) -> Any:
        tel = self._port.telemetry()
        if tel is None:
            return None
        est = tel.estimate
        nan = float("nan")
        return _d.MAVLink_soaring_status_message(
            tel.time_us, int(tel.mode),
            est.total_energy_j if est is not None else nan, est.energy_rate_w if est is not None else nan,
            est.wind_gradient_per_s if est is not None else nan,
            est.wind_gradient_sigma_per_s if est is not None else nan,
            tel.cycle_index, tel.cycle_phase, tel.planned_gain_j, tel.measured_gain_j)

    def _build_mission_current(self) -> Any:
        n = len(self._mission.items)
        tel = self._port.telemetry()
        if n == 0:
            state = _d.MISSION_STATE_NO_MISSION
        elif tel is not None and tel.mode == Mode.MISSION:
            state = _d.MISSION_STATE_ACTIVE
        elif self._mission.reached_seq == n - 1:
            state = _d.MISSION_STATE_COMPLETE
        elif self._mission.reached_seq >= 0:
            state = _d.MISSION_STATE_PAUSED
        else:
            state = _d.MISSION_STATE_NOT_STARTED
        in_mission = 1 if tel is not None and tel.mode == Mode.MISSION else 2
        return _d.MAVLink_mission_current_message(self._mission.current_seq, n if n else 0xFFFF, state, in_mission)

    def _build_current_mode(self) -> Any:
        tel = self._port.telemetry()
        if tel is None:
            return None
        return _d.MAVLink_current_mode_message(STANDARD_MODE_OF.get(tel.mode, _d.MAV_STANDARD_MODE_NON_STANDARD),
                                               int(tel.mode), self._intended_mode())

    def _build_autopilot_version(self) -> Any:
        major, minor, patch, kind = FLIGHT_SW_VERSION
        version = major << 24 | minor << 16 | patch << 8 | kind
        return _d.MAVLink_autopilot_version_message(
            CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            self._port.system_id << 8 | self._port.component_id)


#: HEARTBEAT base_mode flags by mode (a sailplane is always flying).
_BASE_MODE_BY_MODE = {
    Mode.DEPLOY: _d.MAV_MODE_FLAG_AUTO_ENABLED,
    Mode.GLIDE: _d.MAV_MODE_FLAG_GUIDED_ENABLED,
    Mode.LOITER: _d.MAV_MODE_FLAG_GUIDED_ENABLED,
    Mode.MISSION: _d.MAV_MODE_FLAG_AUTO_ENABLED | _d.MAV_MODE_FLAG_GUIDED_ENABLED,
    Mode.SOAR: _d.MAV_MODE_FLAG_AUTO_ENABLED,
    Mode.SAFE: _d.MAV_MODE_FLAG_AUTO_ENABLED,
}


def _clamp(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return 0
    return int(max(lo, min(hi, v)))


def _clamp_i32(v: float) -> int:
    return _clamp(round(v) if math.isfinite(v) else 0, -(2**31), 2**31 - 1)


def _clamp_i16(v: float) -> int:
    return _clamp(round(v) if math.isfinite(v) else 0, -32768, 32767)


def _deg_e7(angle_rad: float) -> int:
    return _clamp_i32(math.degrees(angle_rad) * 1e7) if math.isfinite(angle_rad) else 0


def _cdeg(angle_rad: float) -> int:
    if not math.isfinite(angle_rad):
        return 0xFFFF  # unknown
    return int(round(math.degrees(angle_rad) * 100)) % 36000
