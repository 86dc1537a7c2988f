"""Attitude controller: Estimate + AttitudeSetpoint -> SurfaceCommand, every HIL step.

Consumes :class:`flight_sw.types.Estimate` (attitude, body rates, NED velocity, wind,
airspeed, density, dynamic pressure, load factor; never truth) and
:class:`flight_sw.types.AttitudeSetpoint` (bank, and either airspeed or CL). Produces
:class:`flight_sw.types.SurfaceCommand` (normalised, [-1, 1], positive = right wing down /
nose up / nose right; standard surface signs are converted with ``AF_*_MAX``).

Inner loops: :mod:`flight_sw.control.lateral` (bank + turn coordination + yaw damping),
:mod:`flight_sw.control.longitudinal` (airspeed through pitch, or CL with load-factor
protection). Gains come from a :class:`flight_sw.control.design.Schedule`, interpolated at
the estimated airspeed and density. Measured figures (tests/flight_sw/test_control.py,
6-DOF plant, truth-built estimates): a 30 deg bank step is tracked with 4.4 % / 6.5 %
overshoot and settles to +-1.5 deg in 1.2 s / 1.5 s at 45 / 80 m/s (asserted: <= 15 %,
<= 2.5 s); airspeed stays within 0.1 m/s of the setpoint (asserted: 2 m/s); with the
plant's airframe scaled +-20 % the figures barely move (<= 6.5 %, <= 1.6 s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from flight_sw.control.design import DESIGN_PARAMS, Gains, Schedule, design_schedule
from flight_sw.control.lateral import LateralLoop
from flight_sw.control.longitudinal import LIFT, SPEED, LongitudinalLoop
from flight_sw.model import AirframeModel, param_value
from flight_sw.model import _pitch_for_path as pitch_for_path
from flight_sw.params import Param
from flight_sw.types import AttitudeSetpoint, Estimate, SurfaceCommand

__all__ = ["RUNTIME_PARAMS", "AttitudeController", "ControllerStatus"]

RUNTIME_PARAMS: tuple[Param, ...] = (
    Param("CTL_ROLL_MAX", 1.047, "rad", 0.05, 1.2,
          "Bank-angle limit applied to every roll setpoint (the paper's 60 deg, eq. 10; guidance modes bank at most GD_BANK_MAX)"),
    Param("CTL_SPD_SLEW", 1.0, "m/s^2", 0.05, 10.0, "Slew rate of the airspeed reference"),
    Param("CTL_SPD_ERR", 5.0, "m/s", 0.5, 50.0, "Airspeed error clamp seen by the pitch law"),
    Param("CTL_CL_FRAC", 0.9, "", 0.5, 1.0, "Usable fraction of CLmax and CLmin (stall margin)"),
    Param("CTL_N_FRAC", 0.9, "", 0.5, 1.0, "Usable fraction of the load limit AF_NLIM (0.1 g x 2 left for gusts at high dynamic pressure)"),
    Param("CTL_BETA_MAX", 0.3, "rad", 0.01, 1.0, "Clamp on the sideslip estimate fed back"),
    Param("CTL_I_FRAC", 0.5, "", 0.0, 1.0, "Largest share of surface travel an integrator may hold"),
    Param("CTL_MIN_SPD", 10.0, "m/s", 0.0, 50.0, "Below this airspeed the surfaces are held neutral"),
)

_MIN_DT_S, _MAX_DT_S = 0.0, 0.1


class ControllerStatus:
    """What the controller did on the last step (for telemetry and logs)."""

    __slots__ = ("mode", "roll_ref_rad", "airspeed_ref_m_s", "cl_ref", "alpha_ref_rad",
                 "alpha_est_rad", "beta_est_rad", "surfaces_rad")

    def __init__(self) -> None:
        self.mode: str | None = None
        self.roll_ref_rad = 0.0
        self.airspeed_ref_m_s: float | None = None
        self.cl_ref = 0.0
        self.alpha_ref_rad = 0.0
        self.alpha_est_rad = 0.0
        self.beta_est_rad = 0.0
        self.surfaces_rad = (0.0, 0.0, 0.0)


class AttitudeController:
    """Gain-scheduled LQR attitude controller.

    Parameters
    ----------
    params : ParamStore or mapping, optional
        ``AF_*``, ``ENV_G`` and ``CTL_*`` values; missing names take their defaults.
    schedule : Schedule, optional
        Pre-computed gains; designed from ``params`` when omitted (about 1 s).
    """

    def __init__(self, params: Mapping[str, float] | object | None = None,
                 schedule: Schedule | None = None) -> None:
        self.params = params
        self.model = AirframeModel.from_params(params)
        self.schedule = schedule if schedule is not None else design_schedule(params)
        v = lambda name: param_value(params, name, _RT_DEFAULTS[name])  # noqa: E731
        self.roll_max_rad = v("CTL_ROLL_MAX")
        self.beta_max_rad = v("CTL_BETA_MAX")
        self.min_airspeed_m_s = v("CTL_MIN_SPD")
        self.lateral = LateralLoop(self.model, v("CTL_I_FRAC"))
        self.longitudinal = LongitudinalLoop(
            self.model, cl_frac=v("CTL_CL_FRAC"), n_frac=v("CTL_N_FRAC"),
            speed_slew_m_s2=v("CTL_SPD_SLEW"), speed_err_m_s=v("CTL_SPD_ERR"),
            integrator_frac=v("CTL_I_FRAC"), speed_tau_s=v("CTL_SPD_TAU"))
        self.path_pitch = True
        self.status = ControllerStatus()
        #: gains by (airspeed cell, density cell) of ``schedule`` (fixed for the controller's life)
        self._gain_cells: dict[tuple[int, int], Gains] = {}

    def _cell_gains(self, key: tuple[int, int]) -> Gains:
        """The gains of one cell of :meth:`update`'s cache (as lists of floats: the loops'
        arithmetic on numpy scalars costs ~4x more)."""
        cells = self._gain_cells
        if len(cells) >= _GAIN_CELLS_KEPT:
            cells.clear()
        gains = cells[key] = Gains(*self.schedule.gain_lists(key[0] * 0.5, key[1] / _RHO_CELLS))
        return gains

    def reset(self) -> None:
        """Forget integrators and the servo model (e.g. on entering a controlled mode)."""
        self.lateral.reset()
        self.longitudinal.reset()

    def update(self, est: Estimate, sp: AttitudeSetpoint, dt_s: float) -> SurfaceCommand:
        """One control step: surface commands for this HIL stamp."""
        m = self.model
        dt_s = min(_MAX_DT_S, max(_MIN_DT_S, dt_s if math.isfinite(dt_s) else 0.0))
        va = est.airspeed_m_s
        rho = est.density_kg_m3
        if not (math.isfinite(va) and math.isfinite(rho)) or va < self.min_airspeed_m_s or rho <= 0.0:
            self.reset()
            return SurfaceCommand()
        phi, theta, _ = est.euler_rad
        p, q, r = est.rates_body_rad_s
        qbar = est.dynamic_pressure_pa
        if not (math.isfinite(qbar) and qbar > 0.0):
            qbar = 0.5 * rho * va * va
        qbar_s = qbar * m.wing_area_m2
        beta, gamma = self._air_angles(est)
        alpha, cl = self._alpha_from_load(est.load_factor, qbar_s, q * m.chord_m / (2 * va))
        # the schedule is smooth (8 airspeeds over 36-100 m/s): its gains at the centre of
        # the 0.5 m/s x ~0.5 %-of-density cell of the flight condition, interpolated once per
        # cell and kept (so the same condition always flies the same gains, whatever came before)
        key = (round(va * 2.0), round(rho * _RHO_CELLS))
        gains = self._gain_cells.get(key)
        if gains is None:
            gains = self._cell_gains(key)

        phi_ref = max(-self.roll_max_rad, min(self.roll_max_rad, sp.roll_rad if math.isfinite(sp.roll_rad) else 0.0))
        da, dr = self.lateral.update(gains.k_lat, phi_ref, va, rho, beta, p, r, phi, theta, cl, dt_s)

        if sp.cl is not None and math.isfinite(sp.cl):
            mode, target = LIFT, sp.cl
        else:
            mode = SPEED
            target = sp.airspeed_m_s if sp.airspeed_m_s is not None and math.isfinite(sp.airspeed_m_s) \
                else m.best_glide(rho).airspeed_m_s
        phi_lon = max(-self.roll_max_rad, min(self.roll_max_rad, phi))
        # The pitch law's attitude: the pitch that the estimated air-path angle and alpha give
        # (pitch_for_path), not the INS pitch. The INS tilt is only as good as accel bias / g
        # (~0.6-1.2 deg, moving with every nav update), and through the pitch gain that error
        # was the largest elevator disturbance; gamma from the nav-aided velocity is good to
        # ~0.1 deg and alpha comes from the accelerometer's normal load.
        theta_lon = pitch_for_path(gamma, alpha, phi_lon) if self.path_pitch else theta
        de = self.longitudinal.update(gains, mode=mode, target=target, airspeed_m_s=va, density_kg_m3=rho,
                                      qbar_s=qbar_s, alpha=alpha, q=q, theta=theta_lon, phi=phi_lon,
                                      gamma=gamma, dt_s=dt_s)
        st = self.status
        st.mode, st.roll_ref_rad = mode, phi_ref
        st.airspeed_ref_m_s = self.longitudinal.v_ref if mode == SPEED else None
        st.cl_ref, st.alpha_ref_rad = self.longitudinal.cl_ref, self.longitudinal.alpha_ref
        st.alpha_est_rad, st.beta_est_rad = alpha, beta
        st.surfaces_rad = (da, de, dr)
        roll, pitch, yaw = m.surfaces_to_command(da, de, dr)
        return SurfaceCommand(roll=roll, pitch=pitch, yaw=yaw)

    # -- helpers --------------------------------------------------------------------------
    def _air_angles(self, est: Estimate) -> tuple[float, float]:
        """(beta, gamma_air) from the estimate's air-relative velocity."""
        q0, q1, q2, q3 = est.quat
        an = est.vel_ned_m_s[0] - est.wind_ned_m_s[0]
        ae = est.vel_ned_m_s[1] - est.wind_ned_m_s[1]
        ad = est.vel_ned_m_s[2] - est.wind_ned_m_s[2]
        # Second column of body->NED: the body y axis in NED.
        v_body = (2 * (q1 * q2 - q0 * q3)) * an + (1 - 2 * (q1 * q1 + q3 * q3)) * ae + (2 * (q2 * q3 + q0 * q1)) * ad
        speed = math.sqrt(an * an + ae * ae + ad * ad)
        if not math.isfinite(speed) or speed < 1.0:
            return 0.0, 0.0
        beta = math.asin(max(-1.0, min(1.0, v_body / speed)))
        beta = max(-self.beta_max_rad, min(self.beta_max_rad, beta))
        gamma = math.asin(max(-1.0, min(1.0, -ad / speed)))
        return beta, gamma

    def _alpha_from_load(self, load_factor: float, qbar_s: float, qhat: float) -> tuple[float, float]:
        """(alpha, CL) from the measured normal load: n W = L cos(a) + D sin(a)."""
        m = self.model
        if not math.isfinite(load_factor):
            load_factor = 1.0
        cn = load_factor * m.weight_n / qbar_s
        de = self.longitudinal.de
        # m.alpha_from_cl and m.drag_coefficient written out (the same arithmetic)
        cl0, cl_q, cl_de, cl_alpha, cd0, k = m.cl0, m.cl_q, m.cl_de, m.cl_alpha, m.cd0, m.k_induced
        alpha = (cn - cl0 - cl_q * qhat - cl_de * de) / cl_alpha
        cl = cn
        for _ in range(2):
            cl = (cn - (cd0 + k * cl * cl) * math.sin(alpha)) / math.cos(alpha)
            alpha = (cl - cl0 - cl_q * qhat - cl_de * de) / cl_alpha
        return alpha, cl


#: density cells per kg/m^3 of the gain cache (~0.5 % of Mars density near 500 m)
_RHO_CELLS = 1.5e4
#: cells kept at most (a soaring cycle visits ~130 airspeed cells at one density)
_GAIN_CELLS_KEPT = 4096

_RT_DEFAULTS = {p.name: p.default for p in RUNTIME_PARAMS + DESIGN_PARAMS}
