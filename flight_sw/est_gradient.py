"""Vertical wind-gradient estimator: dW/dh along the wind from (altitude, wind) samples.

Consumes the state estimator's wind vector and altitude at a low rate; produces the
gradient ``beta`` [1/s] of the horizontal wind component along the mean wind direction
with an honest 1-sigma, as the dynamic-soaring planner needs (paper eq. 12,
``W = W0 + beta (h - h_i)``).

Method: a two-state Kalman filter / recursive least squares on ``theta = [W_ref, beta]``
with the regressor ``[1, h - h_ref]`` and exponential forgetting (covariance divided by
``lambda = exp(-Ts / tau)`` per sample, i.e. an effective memory ``tau``). The
measurement variance is learnt from the a-posteriori residuals (so turbulence and
estimator noise set it, not a guess), floored by the estimator's own wind variance, and
inflated by ``max(1, 2 T_corr / Ts)`` because successive wind estimates are correlated
over ``T_corr`` (variance of a mean of AR(1) samples), otherwise sigma would be
optimistic. Without altitude excitation the information on ``beta`` decays and its
sigma grows back to the cap ``sigma0``: ``sigma`` is large when altitude hardly varies.

``h_ref`` follows the weighted mean altitude (re-centred exactly: ``W_ref`` and the
covariance are transformed, not reset) so ``W_ref`` and ``beta`` stay decorrelated.
Pure arithmetic on floats, no numpy (2x2).
"""

from __future__ import annotations

import math

__all__ = ["WindGradientEstimator"]


class WindGradientEstimator:
    """Recursive estimate of ``dW/dh`` along the mean wind direction.

    Parameters
    ----------
    sample_period_s : float
        Interval between :meth:`update` calls [s].
    memory_s : float
        Forgetting time constant [s].
    corr_time_s : float
        Correlation time of the wind-estimate errors [s] (noise inflation).
    sigma0_per_s : float
        Initial and maximum 1-sigma of the gradient [1/s].
    wind_sigma0_m_s : float
        Initial and maximum 1-sigma of the reference wind [m/s].
    """

    def __init__(self, sample_period_s: float, memory_s: float, corr_time_s: float,
                 sigma0_per_s: float, wind_sigma0_m_s: float = 30.0) -> None:
        self.configure(sample_period_s, memory_s, corr_time_s, sigma0_per_s, wind_sigma0_m_s)
        self.reset()

    def configure(self, sample_period_s: float, memory_s: float, corr_time_s: float,
                  sigma0_per_s: float, wind_sigma0_m_s: float = 30.0) -> None:
        self.sample_period_s = float(sample_period_s)
        self._lam = math.exp(-self.sample_period_s / max(memory_s, 1e-6))
        self._inflation = max(1.0, 2.0 * corr_time_s / self.sample_period_s)
        self._p00_max = wind_sigma0_m_s ** 2
        self._p11_max = sigma0_per_s ** 2
        self._res_alpha = 1.0 - self._lam

    def reset(self) -> None:
        self.w_ref_m_s = 0.0
        self.beta_per_s = 0.0
        self._p00, self._p01, self._p11 = self._p00_max, 0.0, self._p11_max
        self._h_ref: float | None = None
        self._h_mean = 0.0
        self._res_var = 1.0          # (m/s)^2, learnt
        self._dir_n, self._dir_e = 0.0, 0.0  # low-passed wind vector (direction)
        self.samples = 0
        self._refresh()

    def _refresh(self) -> None:
        """Sigma and direction as read every estimator step (the state changes at 1 Hz)."""
        self._sigma = math.sqrt(max(self._p11, 0.0))
        norm = math.hypot(self._dir_n, self._dir_e)
        self._direction = (self._dir_n / norm, self._dir_e / norm) if norm > 1e-3 else (0.0, 0.0)

    @property
    def sigma_per_s(self) -> float:
        return self._sigma

    @property
    def direction(self) -> tuple[float, float]:
        """Unit vector (north, east) of the mean wind the gradient is measured along; (0, 0)
        before there is one."""
        return self._direction

    def update(self, altitude_m: float, wind_n_m_s: float, wind_e_m_s: float,
               wind_sigma_m_s: float) -> None:
        """One sample: altitude [m], horizontal wind [m/s] and its 1-sigma [m/s]."""
        if not (math.isfinite(altitude_m) and math.isfinite(wind_n_m_s)
                and math.isfinite(wind_e_m_s) and math.isfinite(wind_sigma_m_s)):
            return
        a = self._res_alpha
        if self._h_ref is None:
            self._h_ref = self._h_mean = altitude_m
            self._dir_n, self._dir_e = wind_n_m_s, wind_e_m_s
        self._dir_n += a * (wind_n_m_s - self._dir_n)
        self._dir_e += a * (wind_e_m_s - self._dir_e)
        norm = math.hypot(self._dir_n, self._dir_e)
        if norm > 1e-3:
            un, ue = self._dir_n / norm, self._dir_e / norm
        else:
            un, ue = 1.0, 0.0
        y = wind_n_m_s * un + wind_e_m_s * ue

        # re-centre on the weighted mean altitude: W_ref' = W_ref + beta dh (exact)
        self._h_mean += a * (altitude_m - self._h_mean)
        dh = self._h_mean - self._h_ref
        if abs(dh) > 10.0:
            self.w_ref_m_s += self.beta_per_s * dh
            p00 = self._p00 + 2.0 * dh * self._p01 + dh * dh * self._p11
            self._p01 += dh * self._p11
            self._p00 = p00
            self._h_ref = self._h_mean

        # forgetting, capped (no covariance windup without excitation)
        lam = self._lam
        p00 = min(self._p00 / lam, self._p00_max)
        p11 = min(self._p11 / lam, self._p11_max)
        p01 = self._p01 / lam
        lim = math.sqrt(p00 * p11) * 0.999
        p01 = max(-lim, min(lim, p01))

        x = altitude_m - self._h_ref
        r = max(self._res_var, wind_sigma_m_s ** 2) * self._inflation
        ph0 = p00 + p01 * x
        ph1 = p01 + p11 * x
        s = ph0 + ph1 * x + r
        k0, k1 = ph0 / s, ph1 / s
        innov = y - (self.w_ref_m_s + self.beta_per_s * x)
        self.w_ref_m_s += k0 * innov
        self.beta_per_s += k1 * innov
        self._p00 = p00 - k0 * ph0
        self._p01 = p01 - k0 * ph1
        self._p11 = p11 - k1 * ph1
        post = y - (self.w_ref_m_s + self.beta_per_s * x)
        self._res_var += a * (post * post - self._res_var)
        self.samples += 1
        self._refresh()
