"""Gain design and stability margins over the flight envelope (the gain schedule).

Consumes: the flight software's airframe model (:mod:`flight_sw.model`, ``AF_*``,
``ENV_G``) and the design parameters below. Produces: a :class:`Schedule` of gains over a
grid of (density, airspeed) and a JSON-able margins report.

Why LQR and not loop shaping. The lateral axis is a genuinely two-input, coupled problem
(strong adverse yaw Cn_da = -0.03 against a weak rudder Cn_dr = -0.022, a divergent spiral
and a Dutch roll with zeta 0.08), and the longitudinal axis of an L/D 29 glider must hold
airspeed with the elevator alone through a phugoid with zeta 0.03. Loop shaping would mean
choosing a loop-closure order, crossfeeds and a dozen compensator corner frequencies per
flight condition. LQR on the model's own linearisation, augmented with the servo lag and
integral states, gives all channels at once from a handful of physically meaningful Bryson
weights (acceptable error per state, acceptable surface deflection) that stay the same
over the grid; the gains follow the dynamic pressure by themselves. A full-state LQR loop
broken at any input has at least infinite/-6 dB gain margin and 60 deg phase margin; what
erodes that in the real loop (the 4 ms transport delay, the servo lag) is put into the
margin computation, which is done loop at a time with ``control.margin`` and tested.

Design models (deviations from a wings-level trim of the model at each grid point):

- lateral ``z = (beta, p, r, phi, da, dr, int(phi - phi_ref))``, inputs ``(da_cmd, dr_cmd)``;
- longitudinal, airspeed mode ``z = (V, alpha, q, theta, de, int(V - V_ref))``, input
  ``de_cmd``;
- longitudinal, CL mode ``z = (alpha, q, de, int(alpha - alpha_ref))``, designed on the
  short-period part of the model (alpha, q) and *checked* on the full longitudinal model
  (the phugoid is left free: the soaring reference, not the controller, owns the energy).

Servos are first-order lags ``tau = AF_ACT_TAU``; for the margins the transport delay
``CTL_DELAY_S`` (one 4 ms HIL step) is added at every actuator input as a Pade approximant
of order ``CTL_PADE_N``. Each loop is broken at its actuator command with every other loop
closed; gain margins are reported as returned by ``control.margin`` (the one closest to
0 dB: negative when the binding margin is a gain *reduction*, which the conditionally
stable spiral can produce), together with the smallest upward and downward margins.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import control
import numpy as np

from flight_sw.model import AirframeModel, LinearModel, glenn_density_kg_m3, param_value
from flight_sw.params import Param

__all__ = [
    "DESIGN_PARAMS",
    "DesignPoint",
    "Gains",
    "Schedule",
    "design_point",
    "design_report",
    "design_schedule",
    "loop_margins",
    "schedule_grid",
]

DESIGN_PARAMS: tuple[Param, ...] = (
    # Bryson weights: the deviation of each state (or deflection of each surface) that costs
    # one unit. Smaller = tighter.
    Param("CTL_LQ_BETA", 0.03, "rad", 0.001, 1.0, "LQR weight: acceptable sideslip"),
    Param("CTL_LQ_P", 1.0, "rad/s", 0.01, 10.0, "LQR weight: acceptable roll-rate error"),
    Param("CTL_LQ_R", 0.2, "rad/s", 0.01, 10.0, "LQR weight: acceptable yaw-rate error"),
    Param("CTL_LQ_PHI", 0.1, "rad", 0.005, 2.0, "LQR weight: acceptable bank error"),
    Param("CTL_LQ_IPHI", 0.1, "rad s", 0.005, 10.0, "LQR weight: acceptable integral of bank error"),
    Param("CTL_LQ_DA", 0.35, "rad", 0.01, 2.0, "LQR weight: acceptable aileron deflection"),
    Param("CTL_LQ_DR", 0.44, "rad", 0.01, 2.0, "LQR weight: acceptable rudder deflection"),
    Param("CTL_LQ_V", 10.0, "m/s", 0.05, 50.0, "LQR weight: acceptable airspeed error"),
    Param("CTL_LQ_IV", 80.0, "m", 0.05, 500.0, "LQR weight: acceptable integral of airspeed error"),
    Param("CTL_LQ_ALPHA", 0.2, "rad", 0.002, 1.0, "LQR weight: acceptable alpha error (airspeed mode)"),
    Param("CTL_LQ_Q", 1.0, "rad/s", 0.01, 10.0, "LQR weight: acceptable pitch-rate error"),
    Param("CTL_LQ_THETA", 0.5, "rad", 0.005, 2.0, "LQR weight: acceptable pitch error (airspeed mode)"),
    Param("CTL_LQ_A_CL", 0.08, "rad", 0.001, 1.0, "LQR weight: acceptable alpha error (CL mode)"),
    Param("CTL_LQ_IA", 0.1, "rad s", 0.001, 10.0, "LQR weight: acceptable integral of alpha error (CL mode)"),
    Param("CTL_LQ_DE", 0.44, "rad", 0.01, 2.0, "LQR weight: acceptable elevator deflection"),
    # Schedule grid.
    Param("CTL_SCH_ALT_MAX", 2000.0, "m", 0.0, 7000.0, "Top of the schedule's altitude band (Glenn density)"),
    Param("CTL_SCH_N_ALT", 3, "", 1, 10, "Number of densities in the schedule", integer=True),
    Param("CTL_SCH_N_SPD", 8, "", 2, 30, "Number of airspeeds per density in the schedule", integer=True),
    Param("CTL_SCH_VMIN_K", 1.1, "", 1.0, 2.0, "Lowest scheduled airspeed as a multiple of the 1 g stall speed"),
    Param("CTL_SCH_VMAX", 100.0, "m/s", 20.0, 200.0, "Highest scheduled airspeed"),
    # Margin analysis.
    Param("CTL_SPD_TAU", 0.5, "s", 0.0, 5.0,
          "Low-pass time constant on the measured airspeed fed to the speed law (pitot noise, gusts)"),
    Param("CTL_DELAY_S", 0.004, "s", 0.0, 0.1, "Transport delay at each actuator input (margin analysis)"),
    Param("CTL_PADE_N", 2, "", 1, 6, "Order of the Pade approximant of that delay", integer=True),
)

_MIN_TAU_S = 1e-3  # a zero servo lag is modelled as this (keeps the state structure)

LAT_STATES = ("beta", "p", "r", "phi", "da", "dr", "int_phi")
SPD_STATES = ("V", "alpha", "q", "theta", "de", "int_V")
CL_STATES = ("alpha", "q", "de", "int_alpha")
LOOPS = ("aileron", "rudder", "elevator_speed", "elevator_cl")


@dataclass(frozen=True)
class Gains:
    """State-feedback gains ``u = u_ref - K z`` (see the module docstring for ``z``)."""

    # arrays from the design; lists of floats from Schedule.gain_lists (the controller's
    # fast case: its arithmetic on numpy scalars costs ~4x more)
    k_lat: np.ndarray | list[list[float]]  # (2, 7): rows aileron, rudder
    k_spd: np.ndarray | list[float]  # (6,)
    k_cl: np.ndarray | list[float]  # (4,)


@dataclass(frozen=True)
class DesignPoint:
    """Gains, linear models and margins at one flight condition."""

    airspeed_m_s: float
    density_kg_m3: float
    altitude_m: float
    gains: Gains
    lon: LinearModel
    lat: LinearModel
    margins: dict[str, dict[str, float]]
    closed_loop_poles: dict[str, np.ndarray]

    def report(self) -> dict:
        """JSON-able summary of this point."""
        loops = {name: {k: (float(v) if math.isfinite(v) else None) for k, v in m.items()}
                 for name, m in self.margins.items()}
        return {"airspeed_m_s": float(self.airspeed_m_s), "density_kg_m3": float(self.density_kg_m3),
                "altitude_m": float(self.altitude_m), "loops": loops,
                "max_closed_loop_real_part": {k: float(np.max(v.real)) for k, v in self.closed_loop_poles.items()}}


def _w(params, name: str) -> float:
    return param_value(params, name, _DESIGN_DEFAULTS[name])


_DESIGN_DEFAULTS = {p.name: p.default for p in DESIGN_PARAMS}


def _lateral_design_model(lat: LinearModel, tau: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.zeros((7, 7))
    b = np.zeros((7, 2))
    a[:4, :4] = lat.a
    a[:4, 4:6] = lat.b
    a[4, 4] = a[5, 5] = -1.0 / tau
    b[4, 0] = b[5, 1] = 1.0 / tau
    a[6, 3] = 1.0  # d/dt int(phi - phi_ref)
    return a, b


def _speed_design_model(lon: LinearModel, tau: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.zeros((6, 6))
    b = np.zeros((6, 1))
    a[:4, :4] = lon.a
    a[:4, 4] = lon.b[:, 0]
    a[4, 4] = -1.0 / tau
    b[4, 0] = 1.0 / tau
    a[5, 0] = 1.0  # d/dt int(V - V_ref)
    return a, b


def _speed_analysis_model(a: np.ndarray, b: np.ndarray, k: np.ndarray, tau_f: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The speed loop as implemented: V is fed back through the first-order filter ``tau_f``.

    States ``(V, alpha, q, theta, de, int(Vf - V_ref), Vf)``; the designed gain on ``V`` is
    applied to ``Vf`` and the integral integrates ``Vf`` (what the controller does), so the
    margins include the filter's lag.
    """
    if tau_f <= 0.0:
        return a, b, k
    n = a.shape[0]
    a2 = np.zeros((n + 1, n + 1))
    a2[:n, :n] = a
    a2[5, 0] = 0.0
    a2[5, n] = 1.0
    a2[n, 0] = 1.0 / tau_f
    a2[n, n] = -1.0 / tau_f
    b2 = np.vstack([b, np.zeros((1, b.shape[1]))])
    k = np.atleast_2d(k)
    k2 = np.concatenate([k, np.zeros((k.shape[0], 1))], axis=1)
    k2[:, n] = k2[:, 0]
    k2[:, 0] = 0.0
    return a2, b2, k2


def _cl_design_model(lon: LinearModel, tau: float, full: bool) -> tuple[np.ndarray, np.ndarray]:
    """CL-mode model: short period only (design) or full longitudinal (analysis).

    Full state order ``(alpha, q, de, int_alpha, V, theta)`` so that the gain on the first
    four states is the designed one and V, theta carry zero gain.
    """
    idx = (1, 2, 0, 3) if full else (1, 2)  # alpha, q, [V, theta] in lon ordering
    n = len(idx)
    a = np.zeros((n + 2, n + 2))
    b = np.zeros((n + 2, 1))
    sub = lon.a[np.ix_(idx, idx)]
    # place alpha, q at 0, 1 and V, theta (if any) at 4, 5
    pos = (0, 1, 4, 5)[:n]
    for i, pi in enumerate(pos):
        for j, pj in enumerate(pos):
            a[pi, pj] = sub[i, j]
        a[pi, 2] = lon.b[idx[i], 0]
    a[2, 2] = -1.0 / tau
    b[2, 0] = 1.0 / tau
    a[3, 0] = 1.0  # d/dt int(alpha - alpha_ref)
    return a, b


def _lqr(a, b, q_diag, r_diag) -> np.ndarray:
    k, _, _ = control.lqr(a, b, np.diag(np.asarray(q_diag) ** -2.0), np.diag(np.asarray(r_diag) ** -2.0))
    return np.asarray(k)


def loop_margins(a: np.ndarray, b: np.ndarray, k: np.ndarray, delay_s: float, pade_order: int
                 ) -> tuple[dict[str, dict[str, float]], np.ndarray]:
    """Loop-at-a-time margins of ``u = -K z`` on ``z' = A z + B u`` with an input delay.

    Returns per input channel ``gm_db`` (``control.margin``), ``gm_up_db`` /
    ``gm_down_db`` (smallest gain increase / decrease to instability, dB, positive
    numbers), ``pm_deg``, ``wc_rad_s`` (gain crossover of the phase margin) and
    ``w180_rad_s``; plus the closed-loop poles with the delay.
    """
    k = np.atleast_2d(k)
    n, m = b.shape
    if delay_s > 0.0:
        num, den = control.pade(delay_s, pade_order)
        d = control.ss(control.tf(num, den))
        ad, bd, cd, dd = (np.asarray(x) for x in (d.A, d.B, d.C, d.D))
        nd = ad.shape[0]
    else:
        ad = np.zeros((0, 0))
        bd = np.zeros((0, 1))
        cd = np.zeros((1, 0))
        dd = np.ones((1, 1))
        nd = 0
    # Series: u_cmd -> delay_i -> plant input i. States (z, delay_1..delay_m).
    big_n = n + m * nd
    a_full = np.zeros((big_n, big_n))
    b_full = np.zeros((big_n, m))
    a_full[:n, :n] = a
    for i in range(m):
        s = n + i * nd
        a_full[s:s + nd, s:s + nd] = ad
        b_full[s:s + nd, i] = bd[:, 0]
        a_full[:n, s:s + nd] = np.outer(b[:, i], cd[0, :])
        b_full[:n, i] = b[:, i] * dd[0, 0]
    c_full = np.zeros((n, big_n))
    c_full[:, :n] = np.eye(n)
    kc = k @ c_full  # (m, big_n)
    poles = np.linalg.eigvals(a_full - b_full @ kc)
    out: dict[str, dict[str, float]] = {}
    for i in range(m):
        a_i = a_full.copy()
        for j in range(m):
            if j != i:
                a_i -= np.outer(b_full[:, j], kc[j])
        loop = control.ss(a_i, b_full[:, [i]], kc[[i]], np.zeros((1, 1)))
        gm, pm, w180, wc = control.margin(loop)
        gms, pms, _, w180s, wcs, _ = control.stability_margins(loop, returnall=True)
        gms = np.atleast_1d(gms)
        ups = [g for g in gms if g > 1.0]
        downs = [g for g in gms if 0.0 < g < 1.0]
        out[str(i)] = {
            "gm_db": _db(gm),
            "gm_up_db": _db(min(ups)) if ups else math.inf,
            "gm_down_db": -_db(max(downs)) if downs else math.inf,
            "pm_deg": float(pm) if pm is not None else math.inf,
            "wc_rad_s": float(wc) if wc is not None and np.isfinite(wc) else math.nan,
            "w180_rad_s": float(w180) if w180 is not None and np.isfinite(w180) else math.nan,
        }
    return out, poles


def _db(g) -> float:
    g = float(g)
    if not math.isfinite(g) or g <= 0.0:
        return math.inf
    return 20.0 * math.log10(g)


def design_point(model: AirframeModel, airspeed_m_s: float, density_kg_m3: float,
                 params=None, altitude_m: float = math.nan) -> DesignPoint:
    """Trim, linearise, design the three gain sets and compute the margins at one point."""
    tau = max(model.actuator_tau_s, _MIN_TAU_S)
    trim = model.trim(airspeed_m_s, density_kg_m3)
    lon, lat = model.linearize(trim)
    w = lambda name: _w(params, name)  # noqa: E731
    delay, order = w("CTL_DELAY_S"), int(w("CTL_PADE_N"))

    a_lat, b_lat = _lateral_design_model(lat, tau)
    big = 1e3  # servo states are not penalised: their weight is the control weight
    k_lat = _lqr(a_lat, b_lat,
                 [w("CTL_LQ_BETA"), w("CTL_LQ_P"), w("CTL_LQ_R"), w("CTL_LQ_PHI"), big, big, w("CTL_LQ_IPHI")],
                 [w("CTL_LQ_DA"), w("CTL_LQ_DR")])
    a_spd, b_spd = _speed_design_model(lon, tau)
    k_spd = _lqr(a_spd, b_spd,
                 [w("CTL_LQ_V"), w("CTL_LQ_ALPHA"), w("CTL_LQ_Q"), w("CTL_LQ_THETA"), big, w("CTL_LQ_IV")],
                 [w("CTL_LQ_DE")])
    a_sp, b_sp = _cl_design_model(lon, tau, full=False)
    k_cl = _lqr(a_sp, b_sp, [w("CTL_LQ_A_CL"), w("CTL_LQ_Q"), big, w("CTL_LQ_IA")], [w("CTL_LQ_DE")])

    margins: dict[str, dict[str, float]] = {}
    poles: dict[str, np.ndarray] = {}
    m_lat, poles["lateral"] = loop_margins(a_lat, b_lat, k_lat, delay, order)
    margins["aileron"], margins["rudder"] = m_lat["0"], m_lat["1"]
    a_spf, b_spf, k_spf = _speed_analysis_model(a_spd, b_spd, k_spd, w("CTL_SPD_TAU"))
    m_spd, poles["elevator_speed"] = loop_margins(a_spf, b_spf, k_spf, delay, order)
    margins["elevator_speed"] = m_spd["0"]
    a_clf, b_clf = _cl_design_model(lon, tau, full=True)
    k_clf = np.concatenate([k_cl[0], [0.0, 0.0]])
    m_cl, poles["elevator_cl"] = loop_margins(a_clf, b_clf, k_clf, delay, order)
    margins["elevator_cl"] = m_cl["0"]
    gains = Gains(k_lat=k_lat, k_spd=k_spd[0], k_cl=k_cl[0])
    return DesignPoint(airspeed_m_s, density_kg_m3, altitude_m, gains, lon, lat, margins, poles)


def schedule_grid(model: AirframeModel, params=None) -> list[tuple[float, float, list[float]]]:
    """``[(altitude_m, density_kg_m3, [airspeeds_m_s])]``, density decreasing with altitude.

    Airspeeds run geometrically from ``CTL_SCH_VMIN_K`` times the 1 g stall speed at that
    density to ``CTL_SCH_VMAX`` (gains vary roughly with 1/dynamic pressure).
    """
    n_alt = int(_w(params, "CTL_SCH_N_ALT"))
    n_spd = int(_w(params, "CTL_SCH_N_SPD"))
    alt_max = _w(params, "CTL_SCH_ALT_MAX")
    v_max = _w(params, "CTL_SCH_VMAX")
    k_min = _w(params, "CTL_SCH_VMIN_K")
    alts = [0.0] if n_alt == 1 else [float(h) for h in np.linspace(0.0, alt_max, n_alt)]
    grid = []
    for h in alts:
        rho = glenn_density_kg_m3(h)
        v_min = k_min * model.stall_speed_m_s(rho)
        speeds = list(np.geomspace(v_min, max(v_max, v_min * 1.01), n_spd))
        grid.append((float(h), rho, [float(v) for v in speeds]))
    return grid


@dataclass(frozen=True)
class Schedule:
    """Gains over the (density, airspeed) grid, bilinearly interpolated and clamped.

    Rows are densities (any order in the input; stored increasing); each row has its own
    airspeeds (the lowest is tied to that density's stall speed). :meth:`gains` interpolates
    along airspeed inside the two bracketing rows, then linearly in density; outside the
    grid it clamps to the edge.
    """

    points: tuple[tuple[DesignPoint, ...], ...]
    # derived in __post_init__ (rows by increasing density):
    _rho: list[float] = field(init=False, repr=False, compare=False)  # kg/m^3 per row
    _v: list[list[float]] = field(init=False, repr=False, compare=False)  # m/s per row and point
    _k: list[list[list[float]]] = field(init=False, repr=False, compare=False)  # flat gains per point
    _dk: list[list[list[float]]] = field(init=False, repr=False, compare=False)  # to the next airspeed's
    _split: tuple[int, int, int] = field(init=False, repr=False, compare=False)  # ends of k_lat, k_spd; row width

    def __post_init__(self) -> None:
        rows = sorted(self.points, key=lambda row: row[0].density_kg_m3)
        object.__setattr__(self, "points", tuple(tuple(r) for r in rows))
        object.__setattr__(self, "_rho", [r[0].density_kg_m3 for r in rows])
        object.__setattr__(self, "_v", [[p.airspeed_m_s for p in r] for r in rows])
        # per row and airspeed, every gain as one flat list of floats (k_lat row-major, then
        # k_spd, then k_cl): the interpolation runs every few steps and is cheaper on floats
        object.__setattr__(self, "_k", [[np.concatenate([np.ravel(p.gains.k_lat), p.gains.k_spd,
                                                          p.gains.k_cl]).tolist() for p in r] for r in rows])
        # and the differences to the next airspeed's (interpolation is x + t (y - x))
        object.__setattr__(self, "_dk", [[[y - x for x, y in zip(ka, kb)] for ka, kb in zip(r, r[1:])]
                                         for r in self._k])
        g = rows[0][0].gains
        object.__setattr__(self, "_split", (np.size(g.k_lat), np.size(g.k_lat) + np.size(g.k_spd),
                                            np.shape(g.k_lat)[1]))

    def all_points(self) -> list[DesignPoint]:
        return [p for row in self.points for p in row]

    @staticmethod
    def _bracket(xs: list[float], x: float) -> tuple[int, int, float]:
        if x <= xs[0] or len(xs) == 1:
            return 0, 0, 0.0
        if x >= xs[-1]:
            return len(xs) - 1, len(xs) - 1, 0.0
        j = bisect.bisect_right(xs, x)
        return j - 1, j, (x - xs[j - 1]) / (xs[j] - xs[j - 1])

    def _row(self, i: int, v: float) -> list[float]:
        a, b, t = self._bracket(self._v[i], v)
        ka = self._k[i][a]
        if t == 0.0:
            return ka
        return [x + t * d for x, d in zip(ka, self._dk[i][a])]  # b = a + 1

    def gain_lists(self, airspeed_m_s: float, density_kg_m3: float) -> tuple[list[list[float]], list[float], list[float]]:
        """:meth:`gains` as lists of floats: ``([aileron row, rudder row], k_spd, k_cl)``."""
        i, j, t = self._bracket(self._rho, density_kg_m3)
        k = self._row(i, airspeed_m_s)
        if t != 0.0:
            k = [x + t * (y - x) for x, y in zip(k, self._row(j, airspeed_m_s))]
        n_lat, n_spd, width = self._split
        return ([k[r:r + width] for r in range(0, n_lat, width)], k[n_lat:n_spd], k[n_spd:])

    def gains(self, airspeed_m_s: float, density_kg_m3: float) -> Gains:
        """Interpolated gains at a flight condition."""
        k_lat, k_spd, k_cl = self.gain_lists(airspeed_m_s, density_kg_m3)
        return Gains(np.array(k_lat), np.array(k_spd), np.array(k_cl))

    def min_airspeed_m_s(self, density_kg_m3: float) -> float:
        i, j, t = self._bracket(self._rho, density_kg_m3)
        return self._v[i][0] + t * (self._v[j][0] - self._v[i][0])


def design_schedule(params: Mapping[str, float] | object | None = None) -> Schedule:
    """Design gains at every grid point from the model the parameters describe."""
    model = AirframeModel.from_params(params)
    rows = []
    for h, rho, speeds in schedule_grid(model, params):
        rows.append(tuple(design_point(model, v, rho, params, altitude_m=h) for v in speeds))
    return Schedule(tuple(rows))


def design_report(params: Mapping[str, float] | object | None = None,
                  schedule: Schedule | None = None) -> list[dict]:
    """One JSON-able dict per flight condition: airspeed, density, altitude, per-loop margins."""
    schedule = schedule or design_schedule(params)
    return [p.report() for p in schedule.all_points()]
