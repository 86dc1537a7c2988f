"""Longitudinal axis: airspeed through pitch (glide), or lift coefficient (soaring).

A glider has no throttle: it trades height for speed, so airspeed is held with the
elevator, the total energy bleeding at the polar's rate. Two LQR laws (see
:mod:`flight_sw.control.design`), chosen by the setpoint:

- airspeed mode (``sp.airspeed_m_s``)::

      z = (V - V_ref, alpha - alpha_ref, q - q_ref, theta - theta_ref, de - de_ref, int(V - V_ref))

  with the references of the model's steady gliding turn at ``V_ref`` and the measured bank
  (:meth:`flight_sw.model.AirframeModel.trim`: more lift and a steeper path in a turn).
  ``V_ref`` slews towards the setpoint at ``CTL_SPD_SLEW`` and the speed error is clamped
  to ``+-CTL_SPD_ERR`` so that a large speed change becomes a controlled dive or pull-up;
- CL mode (``sp.cl``)::

      z = (alpha - alpha_ref, q - q_ref, de - de_ref, int(alpha - alpha_ref))

  with ``alpha_ref`` from the model's lift curve at the commanded CL and the pitch rate the
  resulting load factor gives (``q = gamma_dot cos(phi) + psi_dot cos(theta) sin(phi)``).

Protection (both modes): CL is limited to ``CTL_CL_FRAC`` of CLmax/CLmin and to
``CTL_N_FRAC * AF_NLIM`` g at the current dynamic pressure. The limits are *closed-loop*:
the elevator command is kept between the commands the CL law (its proportional part, gains
``k_cl``) would give with the CL limit as its target, so when a large speed error asks for
more than the limit the vehicle is flown onto the limit with the CL loop's damping. (A
static clamp at the deflection that *trims* the limit leaves the short period open loop at
the clamp, zeta 0.26: from the release at 100 m/s it overshot n = 2 by 30 %.)
Anti-windup: the integral freezes while the elevator sits on a limit and would be driven
further; on a mode change the new integral is preset so that the elevator command does
not jump (bumpless transfer).

Airspeed is fed back through a first-order low-pass ``CTL_SPD_TAU`` (pitot noise of
~0.2 m/s per sample at 43 m/s, gusts); the margin analysis includes that lag.

Angle of attack is not measured: ``alpha`` is the model's lift curve inverted at the
measured lift coefficient ``CL = n W / (qbar S)`` (estimate's load factor and dynamic
pressure, corrected for the drag component), so the "alpha" loop is a normal-load loop on
the accelerometer and does not depend on the wind estimate.
"""

from __future__ import annotations

import math

from flight_sw.model import AirframeModel, servo_move

__all__ = ["LongitudinalLoop", "SPEED", "LIFT"]

SPEED = "airspeed"
LIFT = "cl"


class LongitudinalLoop:
    """State of the pitch law between steps (integrators, servo model, speed reference)."""

    def __init__(self, model: AirframeModel, *, cl_frac: float, n_frac: float, speed_slew_m_s2: float,
                 speed_err_m_s: float, integrator_frac: float, speed_tau_s: float = 0.0) -> None:
        self.model = model
        self.cl_frac = cl_frac
        self.n_frac = n_frac
        self.speed_slew_m_s2 = speed_slew_m_s2
        self.speed_err_m_s = speed_err_m_s
        self.integrator_frac = integrator_frac
        self.speed_tau_s = speed_tau_s
        self._trim_key: tuple[int, int, int] | None = None
        self._trim_value: tuple[float, float, float] | None = None
        self._dt: float | None = None  # dt of the cached per-step coefficients below
        self._servo: tuple[float | None, float] = (None, 0.0)  # (lag factor, slew per step)
        self._speed_lag = 1.0
        self.reset()

    def reset(self) -> None:
        self.mode: str | None = None
        self.int_v = 0.0
        self.int_alpha = 0.0
        self.de = 0.0
        self.de_cmd = 0.0
        self.v_ref: float | None = None
        self.v_filt: float | None = None
        self.cl_ref = 0.0
        self.alpha_ref = 0.0

    def cl_limits(self, qbar_s: float) -> tuple[float, float]:
        m = self.model
        n_cl = self.n_frac * m.load_limit * m.weight_n / max(qbar_s, 1e-6)
        return max(self.cl_frac * m.cl_min, -n_cl), min(self.cl_frac * m.cl_max, n_cl)

    def _trim(self, airspeed_m_s: float, density_kg_m3: float, bank_rad: float) -> tuple[float, float, float]:
        """The model's trim ``(cl, q, theta)``, reused while the condition is within 0.05 m/s,
        ~0.05 % of density and 0.5 deg of bank: the trim solve is the costliest part of a
        step and the reference condition changes slowly at 250 Hz."""
        key = (round(airspeed_m_s * 20.0), round(density_kg_m3 * 1.5e5), round(bank_rad * 115.0))
        value = self._trim_value
        if key != self._trim_key or value is None:
            self._trim_key = key
            value = self._trim_value = self.model.trim_reference(airspeed_m_s, density_kg_m3, bank_rad)
        return value

    def update(self, gains, *, mode: str, target: float, airspeed_m_s: float, density_kg_m3: float,
               qbar_s: float, alpha: float, q: float, theta: float, phi: float, gamma: float,
               dt_s: float) -> float:
        """Elevator command (rad, standard sign: positive nose down).

        ``gains.k_spd`` and ``gains.k_cl`` are indexable (lists of floats are the fast case).
        """
        m = self.model
        v = airspeed_m_s
        cl_lo, cl_hi = self.cl_limits(qbar_s)
        c2v = m.chord_m / (2.0 * v)
        if dt_s != self._dt:
            self._dt = dt_s
            self._servo = m.servo_coefficients(dt_s)
            if self.speed_tau_s > 0.0:
                self._speed_lag = 1.0 - math.exp(-dt_s / self.speed_tau_s)
        if self.v_filt is None or not math.isfinite(self.v_filt):
            self.v_filt = v
        elif self.speed_tau_s > 0.0:
            self.v_filt += (v - self.v_filt) * self._speed_lag
        else:
            self.v_filt = v
        cos_phi, sin_phi, cos_gamma, cos_theta = math.cos(phi), math.sin(phi), math.cos(gamma), math.cos(theta)
        de_now = self.de
        if mode == SPEED:
            if self.mode != SPEED or self.v_ref is None:
                self.v_ref = self.v_filt
            step = self.speed_slew_m_s2 * dt_s
            v_min = 1.1 * m.stall_speed_m_s(density_kg_m3, 1.0 / max(cos_phi, 0.3))
            goal = max(target, v_min)
            self.v_ref += max(-step, min(step, goal - self.v_ref))
            trim_cl, q_ref, theta_ref = self._trim(self.v_ref, density_kg_m3, phi)
            cl_ref = min(cl_hi, max(cl_lo, trim_cl))
            alpha_ref, de_ref = m.alpha_elevator_for(cl_ref, q_ref * c2v)
            e_v = max(-self.speed_err_m_s, min(self.speed_err_m_s, self.v_filt - self.v_ref))
            k = gains.k_spd
            # K z_p over z_p = (e_v, alpha - alpha_ref, q - q_ref, theta - theta_ref, de - de_ref),
            # summed left to right from 0 as sum() does
            prop = (0.0 + k[0] * e_v + k[1] * (alpha - alpha_ref) + k[2] * (q - q_ref)
                    + k[3] * (theta - theta_ref) + k[4] * (de_now - de_ref))
            ki = k[5]
        else:
            cl_ref = min(cl_hi, max(cl_lo, target))
            q_ref = self._pull_rate(cl_ref, qbar_s, v, cos_phi, sin_phi, cos_gamma, cos_theta)
            alpha_ref, de_ref = m.alpha_elevator_for(cl_ref, q_ref * c2v)
            k = gains.k_cl
            prop = 0.0 + k[0] * (alpha - alpha_ref) + k[1] * (q - q_ref) + k[2] * (de_now - de_ref)
            ki = k[3]
            e_v = 0.0
        if mode != self.mode and self.mode is not None and ki != 0.0:
            # Bumpless transfer: preset the new integral to reproduce the last command.
            preset = (de_ref - prop - self.de_cmd) / ki
            if mode == SPEED:
                self.int_v = preset
            else:
                self.int_alpha = preset
        self.mode = mode
        integ = self.int_v if mode == SPEED else self.int_alpha
        de_u = de_ref - prop - ki * integ
        # Elevator range: travel, and the CL law's commands towards the CL limits.
        k_cl = gains.k_cl
        de_max = m.de_max_rad
        de_floor = max(-de_max, self._limit_command(k_cl, cl_hi, qbar_s, v, cos_phi, sin_phi, cos_gamma,
                                                    cos_theta, alpha, q))
        de_ceil = min(de_max, self._limit_command(k_cl, cl_lo, qbar_s, v, cos_phi, sin_phi, cos_gamma,
                                                  cos_theta, alpha, q))
        de = min(de_ceil, max(de_floor, de_u))
        err = e_v if mode == SPEED else alpha - alpha_ref
        d_int = err * dt_s
        # Conditional integration: the speed integral trims steady errors; a large error
        # (a pull-out, a commanded speed change) is the proportional path's job.
        large = mode == SPEED and abs(e_v) > 0.5 * self.speed_err_m_s
        if not large and -ki * d_int * (de_u - de) <= 0.0:
            integ += d_int
            if ki != 0.0:
                lim = self.integrator_frac * de_max / abs(ki)
                integ = max(-lim, min(lim, integ))
            if mode == SPEED:
                self.int_v = integ
            else:
                self.int_alpha = integ
        self.cl_ref, self.alpha_ref = cl_ref, alpha_ref
        self.de_cmd = de
        lag, max_step = self._servo
        self.de = servo_move(de_now, de, de_max, lag, max_step)
        return de

    def _pull_rate(self, cl: float, qbar_s: float, v: float, cos_phi: float, sin_phi: float,
                   cos_gamma: float, cos_theta: float) -> float:
        """Body pitch rate of the manoeuvre flown at lift coefficient ``cl`` and bank ``phi``
        (cosines and sine of bank, path and pitch angles given)."""
        m = self.model
        g = m.g_m_s2
        n = cl * qbar_s / m.weight_n
        gamma_dot = g * (n * cos_phi - cos_gamma) / v
        psi_dot = g * n * sin_phi / (v * max(cos_gamma, 0.1))
        return gamma_dot * cos_phi + psi_dot * cos_theta * sin_phi

    def _limit_command(self, k_cl, cl: float, qbar_s: float, v: float, cos_phi: float, sin_phi: float,
                       cos_gamma: float, cos_theta: float, alpha: float, q: float) -> float:
        """Elevator the CL law (proportional part) commands to fly the lift coefficient ``cl``."""
        m = self.model
        q_c = self._pull_rate(cl, qbar_s, v, cos_phi, sin_phi, cos_gamma, cos_theta)
        alpha_c, de_c = m.alpha_elevator_for(cl, q_c * m.chord_m / (2.0 * v))
        return de_c - (k_cl[0] * (alpha - alpha_c) + k_cl[1] * (q - q_c) + k_cl[2] * (self.de - de_c))
