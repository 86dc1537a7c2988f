"""Lateral axis: bank tracking with aileron, turn coordination and yaw damping with rudder.

One LQR law for both surfaces (see :mod:`flight_sw.control.design`)::

    z = (beta, p - p_ref, r - r_ref, phi - phi_ref, da - da_ref, dr - dr_ref, int(phi - phi_ref))
    (da, dr)_cmd = (da, dr)_ref - K_lat z

The references are those of the steady coordinated turn at the commanded bank
(``psi_dot = g tan(phi_ref) / V``, ``p_ref = -psi_dot sin(theta)``,
``r_ref = psi_dot cos(phi_ref) cos(theta)``, beta 0) and its trim surfaces, so in a turn
the rudder does not fight the yaw rate the turn needs (turn coordination) while the
feedback on ``r`` and ``beta`` damps the Dutch roll and the aileron/rudder cross gains
cancel the adverse yaw.

Sideslip: there is no sideslip sensor. ``beta`` comes from the estimate's air-relative
velocity (``vel_ned - wind_ned`` rotated into the body) and is clamped to
``+-CTL_BETA_MAX``; the sideslip gain is moderate (Bryson weight ``CTL_LQ_BETA``), so a wind
error of 1 m/s at 40 m/s (1.4 deg of beta) costs at most a fraction of a degree of rudder.
``da``, ``dr`` are the controller's own servo model (lag ``AF_ACT_TAU``, slew
``AF_ACT_RATE``, travel), there being no surface feedback. Anti-windup: the integral
freezes whenever a saturated surface would be driven further into its limit.
"""

from __future__ import annotations

import math

from flight_sw.model import AirframeModel, servo_move

__all__ = ["LateralLoop"]


class LateralLoop:
    """State of the roll/yaw law between steps (integrator, servo model)."""

    def __init__(self, model: AirframeModel, integrator_frac: float) -> None:
        self.model = model
        self.integrator_frac = integrator_frac
        self._servo_dt: float | None = None
        self._servo: tuple[float | None, float] = (None, 0.0)  # (lag factor, slew per step)
        self.reset()

    def reset(self) -> None:
        self.int_phi = 0.0
        self.da = 0.0
        self.dr = 0.0

    def update(self, k_lat, phi_ref: float, airspeed_m_s: float, density_kg_m3: float,
               beta: float, p: float, r: float, phi: float, theta: float, cl: float,
               dt_s: float) -> tuple[float, float]:
        """Surface commands (da, dr) in rad, saturated at the travel limits.

        ``k_lat``: the two gain rows (aileron, rudder), each indexable by the 7 states of
        ``z`` (lists of floats are the fast case).
        """
        m = self.model
        v = airspeed_m_s
        psi_dot = m.g_m_s2 * math.tan(phi_ref) / v
        sin_th, cos_th = math.sin(theta), math.cos(theta)
        p_ref = -psi_dot * sin_th
        q_ref = psi_dot * math.sin(phi_ref) * cos_th
        r_ref = psi_dot * math.cos(phi_ref) * cos_th
        qs = 0.5 * density_kg_m3 * v * v * m.wing_area_m2
        da_ref, dr_ref = m.lateral_trim_surfaces(v, qs, cl, p_ref, q_ref, r_ref)
        e_phi = phi - phi_ref
        z1, z2, z4, z5, z6 = p - p_ref, r - r_ref, self.da - da_ref, self.dr - dr_ref, self.int_phi
        k0, k1 = k_lat[0], k_lat[1]
        # u_ref - K z, summed left to right from 0 as sum() does
        da_u = da_ref - (0.0 + k0[0] * beta + k0[1] * z1 + k0[2] * z2 + k0[3] * e_phi + k0[4] * z4
                         + k0[5] * z5 + k0[6] * z6)
        dr_u = dr_ref - (0.0 + k1[0] * beta + k1[1] * z1 + k1[2] * z2 + k1[3] * e_phi + k1[4] * z4
                         + k1[5] * z5 + k1[6] * z6)
        da_max, dr_max = m.da_max_rad, m.dr_max_rad
        da = min(da_max, max(-da_max, da_u))
        dr = min(dr_max, max(-dr_max, dr_u))
        # Integrate unless that pushes a saturated surface further into its limit.
        d_int = e_phi * dt_s
        push_a = -k0[6] * d_int * (da_u - da)
        push_r = -k1[6] * d_int * (dr_u - dr)
        if push_a <= 0.0 and push_r <= 0.0:
            self.int_phi += d_int
            ki = abs(k0[6])
            if ki > 0.0:
                lim = self.integrator_frac * da_max / ki
                self.int_phi = max(-lim, min(lim, self.int_phi))
        if dt_s != self._servo_dt:
            self._servo_dt, self._servo = dt_s, m.servo_coefficients(dt_s)
        lag, max_step = self._servo
        self.da = servo_move(self.da, da, da_max, lag, max_step)
        self.dr = servo_move(self.dr, dr, dr_max, lag, max_step)
        return da, dr
