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

import numpy as np

from flight_sw.model import AirframeModel

__all__ = ["LateralLoop"]


class LateralLoop:
    """State of the roll/yaw law between steps (integrator, servo model)."""

    def __init__(self, model: AirframeModel, integrator_frac: float) -> None:
        self.model = model
        self.integrator_frac = integrator_frac
        self.reset()

    def reset(self) -> None:
        self.int_phi = 0.0
        self.da = 0.0
        self.dr = 0.0

    def update(self, k_lat: np.ndarray, phi_ref: float, airspeed_m_s: float, density_kg_m3: float,
               beta: float, p: float, r: float, phi: float, theta: float, cl: float,
               dt_s: float) -> tuple[float, float]:
        """Surface commands (da, dr) in rad, saturated at the travel limits."""
        m = self.model
        v = airspeed_m_s
        psi_dot = m.g_m_s2 * math.tan(phi_ref) / v
        p_ref = -psi_dot * math.sin(theta)
        q_ref = psi_dot * math.sin(phi_ref) * math.cos(theta)
        r_ref = psi_dot * math.cos(phi_ref) * math.cos(theta)
        qs = 0.5 * density_kg_m3 * v * v * m.wing_area_m2
        da_ref, dr_ref = m.lateral_trim_surfaces(v, qs, cl, p_ref, q_ref, r_ref)
        e_phi = phi - phi_ref
        z = (beta, p - p_ref, r - r_ref, e_phi, self.da - da_ref, self.dr - dr_ref, self.int_phi)
        k0, k1 = k_lat[0], k_lat[1]
        da_u = da_ref - sum(k0[i] * z[i] for i in range(7))
        dr_u = dr_ref - sum(k1[i] * z[i] for i in range(7))
        da = min(m.da_max_rad, max(-m.da_max_rad, da_u))
        dr = min(m.dr_max_rad, max(-m.dr_max_rad, dr_u))
        # Integrate unless that pushes a saturated surface further into its limit.
        d_int = e_phi * dt_s
        push_a = -k0[6] * d_int * (da_u - da)
        push_r = -k1[6] * d_int * (dr_u - dr)
        if push_a <= 0.0 and push_r <= 0.0:
            self.int_phi += d_int
            ki = abs(k0[6])
            if ki > 0.0:
                lim = self.integrator_frac * m.da_max_rad / ki
                self.int_phi = max(-lim, min(lim, self.int_phi))
        self.da = m.servo_step(self.da, da, m.da_max_rad, dt_s)
        self.dr = m.servo_step(self.dr, dr, m.dr_max_rad, dt_s)
        return da, dr
