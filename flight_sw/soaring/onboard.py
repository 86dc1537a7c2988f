"""Onboard dynamic soaring: engage on the ground's command, plan from the wind-gradient
estimate, track the cycle, re-plan every cycle, leave when it does not pay.

The ground's ``MAV_CMD_SAILPLANE_DYNAMIC_SOARING`` (param 1 enable, 2 minimum gradient,
3–4 altitude band, 5 preferred mean heading, 6 imaging constraint) *arms* soaring
(:meth:`Soaring.arm`); the vehicle keeps its mode while it waits. Each step of an armed,
not yet soaring vehicle goes through :meth:`Soaring.poll_engage`:

1. **wait** until the estimator's ``dW/dh`` is at least the minimum with a 1-sigma below
   ``SOAR_GRAD_SIG`` (altitude changes are what make the gradient observable); give up after
   ``SOAR_ARM_S`` of sim time, saying why;
2. **plan** one cycle with :func:`flight_sw.soaring.planner.plan_cycle` at the estimated
   gradient, the flight software's own airframe (``AF_*``), the estimated density and
   ``ENV_G``, with tracking margins: bank ``SOAR_PLAN_PHI`` and load factor ``SOAR_PLAN_N``
   (the hard limits the tracker clamps to are ``SOAR_PHI_LIM`` and ``AF_NLIM``), above the
   band's bottom (and ``PL_H_MIN``). Every cycle is flown at least ``SOAR_H_MARGIN`` above that
   floor: its bottom, flown at its highest airspeed, keeps room for tracking error. A vehicle
   more than ``SOAR_H_MARGIN`` below the cycle's entry node is declined (a smaller cycle
   entered from there, tried, took a vehicle at 900 m down to 110 m and left it there on the
   energy rule). A plan that did not converge, that loses energy, or that does not fit the
   altitude band is **declined** with the reason (a status text, and soaring disarmed);
3. **align**: the entry point is the node of the cycle whose airspeed and flight-path angle
   are nearest the vehicle's (at small bank); the vehicle turns its air-relative heading onto
   that node's heading wings-level-ish (``SOAR_ALIGN_RAD``), then enters SOAR there, with the
   cycle's altitudes shifted to the vehicle's (with a linear profile only the gradient
   matters, not the absolute wind). Entered less than ``SOAR_H_MARGIN`` over its floor (or
   below the node: height lost in the turn), the first cycle's reference starts at the
   vehicle and rises to the margin over its descent: the vehicle reaches the bottom a little
   slower (~2 m/s for 50 m at 100 m/s), not lower.

In SOAR, :meth:`Soaring.step` turns the cycle into attitude references every step (time
``tau`` since the cycle start, wrapped by the period)::

    gamma_cmd = gamma_r + SOAR_K_H (h_r - h) / Va
    n_cmd     = n_r + Va SOAR_K_GAM (gamma_cmd - gamma) / (g cos(phi_r))      (n_r = CL_r q_r S / W)
    CL_cmd    = n_cmd W / (q S)                       (the planned *load factor* at the actual q)
    phi_cmd   = phi_r + atan(Va SOAR_K_PSI wrap(psi_r - psi) / g), clamped to +-SOAR_PHI_LIM

``gamma`` and ``psi`` are the air-relative flight-path angle and heading from the estimated
velocity minus the estimated wind; the cycle's frame has ``x`` along the estimated wind.
Flying the planned load factor rather than the planned CL keeps the turn geometry when the
airspeed is off the plan. At each cycle end the measured gain (estimated total energy at the
end minus at the start) is recorded, the cycle is re-planned from the latest gradient
estimate (warm-started from the current cycle); the next cycle starts at the vehicle's
altitude and its reference moves over the period to where its start energy equals the
vehicle's, but no higher than keeps its top ``SOAR_H_MARGIN`` under the band's top (there
the energy gained is flown as speed; the planner's ceiling is the band's top less twice the
margin). The vehicle leaves SOAR for GLIDE if the new plan loses energy; from the top of a
cycle on if the estimated energy is so far below the plan's lowest within ``SOAR_E_LAG_S`` of
the cycle's phase (a vehicle late is not losing energy) that the cycle would lose more than
``SOAR_E_MARGIN`` (a deficit beyond the planned gain; a smaller one only makes the next
cycle, planned for the energy the vehicle has, a little slower); at any time if the altitude
leaves the band; or when the ground disables soaring.
Left on one of those tracking rules (not for a plan that loses energy, not by the ground),
soaring stays armed (``SOAR_REARM``): the vehicle glides, waits for the gradient, plans and
enters again, so that an autonomous vehicle between passes is not left gliding to the ground
by one cycle it could not follow.
The band's bottom is checked where a pull-out would end: the altitude minus the height lost
levelling off from the present descent at ``CTL_N_FRAC * AF_NLIM`` g,
``Va^2 / (g (n - 1)) (1 - cos gamma)`` (at 100 m/s and 7 deg down about 25 m), so that the
GLIDE that takes over still has the height to pull out.

Conventions of the planner (see :mod:`flight_sw.soaring.pointmass`): ``psi`` from the
downwind direction, clockwise seen from above, bank positive right wing down. The mirror
image of a cycle (``psi -> -psi``, ``phi -> -phi``) is the same cycle drifting to the other
side of the wind; a preferred heading picks the mirror whose mean drift is nearest to it.

Planning runs off the step path (:mod:`flight_sw.offload`: a worker process in the flight
software, inline in the in-process tests, with the same sim-time semantics). The first plan is
requested when the gradient qualifies and taken ``SCH_PLAN_S`` of sim time later (the vehicle
keeps its mode meanwhile; a cold solve is ~3 s of CPU); the next cycle is planned from the
estimate ``SCH_REPLAN_S`` before the cycle's end (a warm solve is 0.05-0.3 s) and taken at the
end. In lockstep a plan not done by then is waited for, so runs are deterministic; in real time
it is a deadline miss (``SCH_LATE``): the cycle flown is flown once more and the next one is
planned again. The planner is imported on first use so that a vehicle that never soars does not
load CasADi (the worker imports it when it first plans).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

from flight_sw.events import EventDef, EventLog, Severity
from flight_sw.guidance import wrap_pi
from flight_sw.model import param_value
from flight_sw.offload import DONE, LATE, Deferred, Offload
from flight_sw.params import Param, ParamStore
from flight_sw.types import AttitudeSetpoint, Estimate

if TYPE_CHECKING:  # the planner loads CasADi: imported on first use (see the module docstring)
    from flight_sw.soaring.planner import Cycle, CycleReference

__all__ = ["EVENTS", "PARAMS", "SOAR_ARMED", "SOAR_DECLINED", "SOAR_DISARMED", "Soaring", "SoarPhase", "SoarRequest"]

SOAR_ARMED = EventDef(0x0501, "SOAR_ARMED", Severity.INFO,
                      "soaring armed: engage at dW/dh >= {min_gradient_per_s:.4f} 1/s{band}",
                      "MAV_CMD_SAILPLANE_DYNAMIC_SOARING armed soaring: min_gradient_per_s, band (the "
                      "altitude band as text, empty when none).")
SOAR_DECLINED = EventDef(0x0502, "SOAR_DECLINED", Severity.WARNING, "SOAR declined: {why}",
                         "Armed soaring gave up before SOAR: the gradient was not found in SOAR_ARM_S, the "
                         "planner did not converge or planned no gain, or the cycle cannot be entered: why.")
SOAR_DISARMED = EventDef(0x0503, "SOAR_DISARMED", Severity.INFO, "soaring disarmed by the ground",
                         "The ground stopped soaring before SOAR was entered.")
EVENTS = (SOAR_ARMED, SOAR_DECLINED, SOAR_DISARMED)

PARAMS = (
    Param("SOAR_GRAD_MIN", 0.017, "1/s", 0.0, 0.5,
          "minimum estimated dW/dh to engage when the command gives none (NaN or < 0)"),
    Param("SOAR_GRAD_SIG", 0.006, "1/s", 1e-4, 0.1, "engage only when the gradient's 1-sigma is below this"),
    Param("SOAR_ARM_S", 900.0, "s", 1.0, 1e6, "armed soaring gives up waiting for the gradient after this"),
    Param("SOAR_E_MARGIN", 600.0, "J", 0.0, 1e6,
          "SOAR is left (from the top of a cycle on) when the estimated energy is so far below the plan's "
          "that the cycle would lose more than this: deficit > planned gain + SOAR_E_MARGIN"),
    Param("SOAR_E_LAG_S", 8.0, "s", 0.0, 60.0,
          "the energy rule compares with the plan's lowest energy within this much of the cycle's "
          "phase: a vehicle a few seconds behind its reference in the climb is late, not losing energy"),
    Param("SOAR_PLAN_PHI", 0.96, "rad", 0.1, 1.5, "bank bound of the onboard plan (margin to SOAR_PHI_LIM)"),
    Param("SOAR_PLAN_N", 1.75, "g", 1.0, 10.0,
          "load-factor bound of the onboard plan (the controller flies at most CTL_N_FRAC AF_NLIM)"),
    Param("SOAR_PLAN_CLK", 0.85, "", 0.3, 1.0,
          "the onboard plan's CL limits as a fraction of AF_CLMAX/AF_CLMIN (the controller's: CTL_CL_FRAC)"),
    Param("SOAR_PHI_LIM", 1.0, "rad", 0.1, 1.5,
          "bank command limit while soaring (57 deg: margin under the paper's 60 deg of eq. 10 for overshoot)"),
    Param("SOAR_K_GAM", 0.5, "1/s", 0.0, 5.0, "flight-path-angle tracking bandwidth"),
    Param("SOAR_K_H", 0.05, "1/s", 0.0, 2.0, "altitude error into the flight-path reference"),
    Param("SOAR_K_PSI", 0.5, "1/s", 0.0, 5.0, "air-relative heading tracking gain"),
    Param("SOAR_ALIGN_RAD", 0.15, "rad", 0.01, 1.0, "enter the cycle when the heading is within this of the entry"),
    Param("SOAR_ALIGN_BANK", 0.44, "rad", 0.05, 1.0, "bank limit while turning onto the entry heading"),
    Param("SOAR_REARM", 1, "", 0, 1,
          "1: after SOAR is left on a tracking rule (energy below the plan, altitude band, airspeed floor) "
          "soaring stays armed and engages again when a cycle can be entered; 0: it is disarmed", integer=True),
    Param("SOAR_REARM_S", 60.0, "s", 0.0, 3600.0,
          "after SOAR is left on a tracking rule, glide this long before planning again (the gradient "
          "estimate settles: planned at once it was 0.019 instead of 0.023 1/s)"),
    Param("SOAR_H_MARGIN", 50.0, "m", 0.0, 2000.0,
          "the onboard plan's floor is this far above the band's bottom and PL_H_MIN: room for the "
          "tracking error at the bottom of the cycle, where the airspeed is highest"),
)


class SoarPhase(Enum):
    IDLE = 0
    ARMED = 1  # waiting for an engageable gradient
    ALIGN = 2  # planned; turning onto the entry heading
    TRACK = 3  # in SOAR, flying the cycle


@dataclass(frozen=True)
class SoarRequest:
    """The ground's soaring command, validated (SI, radians)."""

    min_gradient_per_s: float
    alt_lower_m: float
    alt_upper_m: float
    heading_rad: float | None
    imaging: bool


@dataclass
class _Anchor:
    """How the planned cycle sits in the world: time, altitude and heading offsets."""

    start_us: int  # sim time at tau = tau0
    tau0_s: float  # phase of the cycle at start_us
    h_offset_m: float  # where the cycle is flown: its altitudes plus this (from the ramp's end)
    wind_dir_rad: float  # direction the wind blows toward (NED course)
    mirror: float  # +1: psi_ned = wind_dir + psi; -1: the mirror image
    energy_offset_j: float = 0.0  # vehicle energy minus the plan's at the cycle's start
    #: the offset at tau0, where the vehicle is, and the phase by which it is h_offset_m: a
    #: cycle entered less than SOAR_H_MARGIN over its floor takes the rest out of its descent
    #: (the vehicle then reaches the bottom a little slower, not lower)
    h_offset_start_m: float = 0.0
    ramp_end_s: float = 0.0

    def offset_at(self, tau_s: float) -> float:
        if tau_s >= self.ramp_end_s or self.ramp_end_s <= self.tau0_s:
            return self.h_offset_m
        f = max(0.0, (tau_s - self.tau0_s) / (self.ramp_end_s - self.tau0_s))
        return self.h_offset_start_m + (self.h_offset_m - self.h_offset_start_m) * f


@dataclass
class SoarStatus:
    planned_gain_j: float = float("nan")
    measured_gain_j: float = float("nan")
    cycle_index: int = 0
    cycle_phase: float = 0.0
    engaged_energy_j: float = float("nan")
    engaged_us: int | None = None
    cycle_start_energy_j: float = float("nan")
    gains_j: list = field(default_factory=list)  # measured gain of every completed cycle
    plans: int = 0


class Soaring:
    """Arming, planning, entry, tracking and re-planning of dynamic-soaring cycles."""

    def __init__(self, params: ParamStore, planner=None, events: EventLog | None = None,
                 offload: Offload | None = None) -> None:
        self.params = params
        self.events = events if events is not None else EventLog()  # SOAR_ARMED, SOAR_DECLINED go here
        self.offload = offload if offload is not None else Offload(params, self.events)  # inline without a worker
        self._pending: Deferred | None = None  # a plan requested, not taken yet
        self.phase = SoarPhase.IDLE
        self.request: SoarRequest | None = None
        self.status = SoarStatus()
        self.cycle: Cycle | None = None  # the planner's cycle being flown (or about to be)
        self.anchor: _Anchor | None = None
        self.reason = ""
        self._armed_us = 0
        self._hold_until_us = 0  # no plan before (after SOAR was left on a tracking rule)
        self._planner = planner  # module-level (model, beta, options, guess) -> Cycle; default: plan_cycle
        self._entry_index = 0
        self.last_reference: CycleReference | None = None  # the cycle's references at the last step (for logs and tests)
        self._node_energy: tuple | None = None  # (cycle, m (g h + va^2 / 2) at its nodes, m g)

    # -- the ground's command -----------------------------------------------------------------
    @staticmethod
    def parse(params: tuple[float, ...]) -> SoarRequest | str:
        """The command's parameters 2..6 as a request, or the reason they are refused."""
        p = list(params) + [float("nan")] * (7 - len(params))
        grad, lo, hi, hdg, imaging = p[1], p[2], p[3], p[4], p[5]
        lo = -math.inf if not math.isfinite(lo) or (lo == 0.0 and (hi == 0.0 or not math.isfinite(hi))) else lo
        hi = math.inf if not math.isfinite(hi) or hi == 0.0 else hi
        if lo >= hi:
            return f"altitude band [{lo:g}, {hi:g}] m is empty"
        if math.isfinite(grad) and grad > 0.5:
            return f"minimum gradient {grad:g} 1/s out of range (0..0.5)"
        heading = None
        if math.isfinite(hdg):
            if not (0.0 <= hdg <= 360.0):
                return f"heading {hdg:g} deg outside 0..360"
            heading = math.radians(hdg)
        return SoarRequest(grad if math.isfinite(grad) and grad >= 0.0 else float("nan"), lo, hi, heading,
                           bool(math.isfinite(imaging) and imaging >= 0.5))

    def arm(self, request: SoarRequest, time_us: int) -> str:
        self.request = request
        self.phase = SoarPhase.ARMED
        self._armed_us = time_us
        self._hold_until_us = 0
        self.reason = "armed"
        band = ("" if not math.isfinite(request.alt_lower_m)
                else f", band {request.alt_lower_m:.0f}..{request.alt_upper_m:.0f} m")
        return self.events.emit(SOAR_ARMED, time_us, min_gradient_per_s=self.min_gradient(), band=band).text

    def disarm(self, reason: str) -> None:
        self.phase = SoarPhase.IDLE
        self.reason = reason
        self.anchor = None
        self._drop_pending()

    def _drop_pending(self) -> None:
        self.offload.cancel(self._pending)
        self._pending = None

    def leave(self, why: str, time_us: int) -> str:
        """SOAR is left on a tracking rule: armed again (``SOAR_REARM``; the gradient wait and
        the plan start over) or disarmed. Returns the reason, saying which."""
        if self.params["SOAR_REARM"] < 0.5 or self.request is None:
            self.disarm(why)
            return why
        self.phase = SoarPhase.ARMED
        self._hold_until_us = time_us + int(self.params["SOAR_REARM_S"] * 1e6)
        self._armed_us = self._hold_until_us  # SOAR_ARM_S counts from the end of the hold
        self.anchor = None
        self._drop_pending()
        self.reason = f"{why}; soaring stays armed"
        return self.reason

    @property
    def armed(self) -> bool:
        return self.phase in (SoarPhase.ARMED, SoarPhase.ALIGN)

    def min_gradient(self) -> float:
        g = self.request.min_gradient_per_s if self.request else float("nan")
        return g if math.isfinite(g) else self.params["SOAR_GRAD_MIN"]

    # -- planning -------------------------------------------------------------------------------
    def _request_plan(self, what: str, est: Estimate, beta: float, time_us: int, budget_s: float,
                      guess: Cycle | None = None, va_max_m_s: float = math.inf) -> Deferred:
        """A plan at ``beta`` for the vehicle as estimated now, taken ``budget_s`` later."""
        from flight_sw.soaring import planner as pl

        self.status.plans += 1
        return self.offload.request(what, self._planner or pl.plan_cycle,
                                    self._plan_args(est, beta, guess, va_max_m_s), time_us, budget_s)

    def _plan_args(self, est: Estimate, beta: float, guess: Cycle | None, va_max_m_s: float) -> tuple:
        """The planner's arguments: ``(model, beta, options, guess)``."""
        from flight_sw.soaring import planner as pl

        p = self.params
        model = pl.PointMass.from_params(p, est.density_kg_m3, param_value(p, "ENV_G"))
        n_ctl = p["CTL_N_FRAC"] * model.n_max if "CTL_N_FRAC" in p else model.n_max
        model = dataclasses.replace(model, n_max=min(n_ctl, p["SOAR_PLAN_N"]), cl_max=p["SOAR_PLAN_CLK"] * model.cl_max,
                         cl_min=p["SOAR_PLAN_CLK"] * model.cl_min)
        options = pl.PlanOptions.from_params(p)
        floor_va = p["SOAR_VA_MIN_K"] * model.stall_speed_m_s(1.0) if "SOAR_VA_MIN_K" in p else 0.0
        h_min, h_max = self._plan_floor(), self._plan_ceiling()
        options = dataclasses.replace(options, phi_max=min(options.phi_max, p["SOAR_PLAN_PHI"]),
                           imaging=bool(self.request and self.request.imaging) or options.imaging,
                           va_min=max(options.va_min, 1.03 * floor_va), h_min=h_min,
                           h_max=max(h_max, h_min + 1.0))
        if va_max_m_s < options.va_max:
            options = dataclasses.replace(options, va_max=max(va_max_m_s, options.va_min + 1.0))
        return model, beta, options, guess

    def _plan_floor(self) -> float:
        """The planner's floor: the band's bottom or ``PL_H_MIN``. The cycle is flown at least
        ``SOAR_H_MARGIN`` above it (its altitude offset; with a linear shear the air-relative
        cycle does not depend on where it sits)."""
        band_lo = self.request.alt_lower_m if self.request else -math.inf
        pl_h_min = self.params["PL_H_MIN"] if "PL_H_MIN" in self.params else 1.0
        return max(pl_h_min, band_lo)

    def _plan_ceiling(self) -> float:
        """The planned cycles' highest altitude: ``PL_H_MAX``, and the band's top less twice
        ``SOAR_H_MARGIN`` (a cycle flown the margin over its floor keeps the margin under the
        top too)."""
        band_hi = self.request.alt_upper_m if self.request else math.inf
        pl_h_max = self.params["PL_H_MAX"] if "PL_H_MAX" in self.params else math.inf
        return min(pl_h_max, band_hi - 2.0 * self.params["SOAR_H_MARGIN"])

    def poll_engage(self, est: Estimate, time_us: int) -> tuple[str, str] | AttitudeSetpoint | None:
        """For an armed vehicle not yet in SOAR: None (keep the current mode), a setpoint
        (turning onto the entry heading), ``("engage", why)`` or ``("decline", why)``."""
        if self.phase is SoarPhase.ARMED and self._pending is None:
            waited = (time_us - self._armed_us) * 1e-6
            beta, sigma = est.wind_gradient_per_s, est.wind_gradient_sigma_per_s
            if not (est.aligned and est.nav_valid) or time_us < self._hold_until_us:
                return None
            if not (math.isfinite(beta) and beta >= self.min_gradient() and sigma <= self.params["SOAR_GRAD_SIG"]):
                if waited > self.params["SOAR_ARM_S"]:
                    return self._decline(time_us, f"dW/dh {beta:.4f} +- {sigma:.4f} 1/s not >= "
                                         f"{self.min_gradient():.4f} with sigma <= "
                                         f"{self.params['SOAR_GRAD_SIG']:.4f} within {waited:.0f} s")
                return None
            floor = self._plan_floor() + self.params["SOAR_H_MARGIN"]
            if est.alt_m <= floor + 1.0:
                return self._decline(time_us, f"the vehicle at {est.alt_m:.0f} m is not above the cycles' "
                                     f"floor {floor:.0f} m (band bottom or PL_H_MIN + SOAR_H_MARGIN)")
            # planned off the step: the vehicle keeps its mode until the plan is taken (SCH_PLAN_S on)
            self._pending = self._request_plan("soaring plan", est, beta, time_us, self.params["SCH_PLAN_S"])
        if self.phase is SoarPhase.ARMED and self._pending is not None:
            got = self.offload.take(self._pending, time_us)
            if got.state != DONE:
                return None
            self._pending = None
            if not got.ok:
                return self._decline(time_us, f"the planner failed: {got.value}")
            cycle = got.value
            beta = float(cycle.beta)
            why = self._unusable(cycle, beta)
            if why is None:
                why = self._choose_entry(est, cycle, time_us)
            if why is not None:
                return self._decline(time_us, why)
            self.cycle = cycle
            self.status.planned_gain_j = float(cycle.energy_gain_J)
            self.phase = SoarPhase.ALIGN
        if self.phase is SoarPhase.ALIGN:
            cycle, a = self._flown()
            target = a.wind_dir_rad + a.mirror * float(cycle.psi[self._entry_index])
            err = wrap_pi(target - _air_heading(est))
            if abs(err) < self.params["SOAR_ALIGN_RAD"]:
                self._start_track(est, time_us)
                return "engage", (f"planned gain {cycle.energy_gain_J:+.0f} J per {cycle.period_s:.0f} s "
                                  f"cycle at dW/dh {cycle.beta:.4f} 1/s")
            g = param_value(self.params, "ENV_G")
            lim = self.params["SOAR_ALIGN_BANK"]
            bank = max(-lim, min(lim, math.atan(est.airspeed_m_s * err / (g * self.params["GD_HDG_TAU"]))))
            return AttitudeSetpoint(roll_rad=bank, airspeed_m_s=float(cycle.va[self._entry_index]))
        return None

    def _decline(self, time_us: int, why: str) -> tuple[str, str]:
        event = self.events.emit(SOAR_DECLINED, time_us, why=why)
        self.disarm(event.text)
        return "decline", event.text

    def _flown(self) -> tuple[Cycle, _Anchor]:
        """The cycle and where it sits: both set from ALIGN on (an invariant of the phases)."""
        if self.cycle is None or self.anchor is None:
            raise RuntimeError(f"soaring in {self.phase.name} without a cycle and its anchor")
        return self.cycle, self.anchor

    def _unusable(self, cycle: Cycle, beta: float) -> str | None:
        if not cycle.converged:
            return f"the planner did not converge at dW/dh {beta:.4f} 1/s"
        if not cycle.energy_gain_J > 0.0:
            return (f"planned gain {cycle.energy_gain_J:+.0f} J per cycle at dW/dh {beta:.4f} 1/s "
                    "(the shear cannot sustain the glider)")
        return None

    def _entry(self, est: Estimate, cycle: Cycle) -> tuple[int, float, float]:
        """Where the vehicle would enter ``cycle``: the node (airspeed, flight-path angle, small
        bank), the heading mirror and the wind direction."""
        gamma = _air_gamma(est)
        cost = (((cycle.va - est.airspeed_m_s) / 5.0) ** 2 + ((cycle.gamma - gamma) / 0.1) ** 2
                + (cycle.phi / 0.5) ** 2)
        k = int(np.argmin(cost[:-1]))
        wind_dir = math.atan2(est.wind_ned_m_s[1], est.wind_ned_m_s[0])
        mirror = 1.0
        band = self.request
        if band is not None and band.heading_rad is not None:
            drift = _mean_drift(cycle)  # plan frame (x downwind, y right)
            heading = band.heading_rad

            def course_error(s: float) -> float:
                return abs(wrap_pi(wind_dir + math.atan2(s * drift[1], drift[0]) - heading))

            mirror = min((1.0, -1.0), key=course_error)  # the image drifting nearer the heading; a tie: +1
        return k, mirror, wind_dir

    def _choose_entry(self, est: Estimate, cycle: Cycle, time_us: int) -> str | None:
        """The entry node, the heading mirror and the altitude offset; or why the cycle cannot
        be entered from here."""
        k, mirror, wind_dir = self._entry(est, cycle)
        self._entry_index = k
        h_offset = est.alt_m - float(cycle.h[k])
        margin = self.params["SOAR_H_MARGIN"]
        if h_offset < -margin:
            return (f"the cycle is entered at {float(cycle.h[k]):.0f} m and {float(cycle.va[k]):.0f} m/s; "
                    f"the vehicle will be {-h_offset:.0f} m lower, more than SOAR_H_MARGIN {margin:.0f} m "
                    f"(the cycle would go below its floor {float(np.min(cycle.h)):.0f} m)")
        h_offset = max(h_offset, margin)
        band = self.request
        hi = band.alt_upper_m if band else math.inf
        h_hi = float(np.max(cycle.h)) + h_offset
        if h_hi > hi:
            return f"the cycle reaches {h_hi:.0f} m from here, above the band's top {hi:.0f} m"
        self.anchor = _Anchor(time_us, float(cycle.t[k]), h_offset, wind_dir, mirror)
        return None

    def _start_track(self, est: Estimate, time_us: int) -> None:
        cycle, a = self._flown()
        k = self._entry_index
        a.start_us = time_us
        # from where the vehicle is (below the node when it lost height in ALIGN or was lower
        # to start with) to SOAR_H_MARGIN over the floor by the cycle's end
        a.h_offset_start_m = est.alt_m - float(cycle.h[k])
        a.h_offset_m = max(self.params["SOAR_H_MARGIN"], a.h_offset_start_m)
        a.ramp_end_s = float(cycle.period_s)
        a.energy_offset_j = est.total_energy_j - self._plan_energy(cycle.reference(a.tau0_s))
        self.phase = SoarPhase.TRACK
        st = self.status
        st.engaged_energy_j = est.total_energy_j
        st.engaged_us = time_us
        st.cycle_start_energy_j = est.total_energy_j
        st.cycle_index = 0
        st.gains_j = []

    # -- tracking -------------------------------------------------------------------------------
    def step(self, est: Estimate, time_us: int) -> AttitudeSetpoint | tuple[str, str]:
        """The setpoint in SOAR, or ``("leave", why)``."""
        if self.phase is not SoarPhase.TRACK or self.cycle is None or self.anchor is None:
            return "leave", "not tracking a cycle"
        st, a, p = self.status, self.anchor, self.params
        tau = a.tau0_s + (time_us - a.start_us) * 1e-6
        period = float(self.cycle.period_s)
        ref = self.cycle.reference(min(tau, period))
        # the energy rule: from the top on (the reference descending), where whether to dive
        # again is decided with the height still there, and only for a cycle that would lose
        # energy (a deficit beyond its planned gain): the next cycle is planned for the energy
        # the vehicle has. Left 600 J short of the plan (30 m of height) in the climb after a
        # re-plan, a vehicle gaining 700 J a cycle could not enter again and glided to the
        # ground (relay-sol, 2026-12-25)
        gain = float(self.cycle.energy_gain_J)
        deficit = (self._lowest_plan_energy(tau) + a.energy_offset_j - est.total_energy_j
                   if ref.gamma_rad <= 0.0 else -math.inf)
        if deficit > gain + p["SOAR_E_MARGIN"]:
            why = (f"energy {est.total_energy_j:.0f} J is {deficit:.0f} J below the plan: the cycle would lose "
                   f"{deficit - gain:.0f} J (floor {p['SOAR_E_MARGIN']:.0f} J)")
            return "leave", self.leave(why, time_us)
        band = self.request
        if band is not None:
            bottom = est.alt_m - self._pull_out_loss_m(est)
            if not (band.alt_lower_m <= bottom and est.alt_m <= band.alt_upper_m):
                why = (f"altitude {est.alt_m:.0f} m outside the band {band.alt_lower_m:.0f}..{band.alt_upper_m:.0f} m"
                       if bottom == est.alt_m or est.alt_m > band.alt_upper_m else
                       f"a pull-out from {est.alt_m:.0f} m at {est.airspeed_m_s:.0f} m/s would end at {bottom:.0f} m, "
                       f"below the band's bottom {band.alt_lower_m:.0f} m")
                return "leave", self.leave(why, time_us)
        if tau >= period:
            unusable = self._cycle_end(est, time_us)
            if unusable is not None:
                self.disarm(unusable)
                return "leave", unusable
            tau, period = 0.0, float(self.cycle.period_s)
            ref = self.cycle.reference(tau)
        elif self._pending is None and tau >= period - p["SCH_REPLAN_S"]:
            self._pending = self._request_replan(est, time_us, period - tau)  # taken at the cycle's end
        st.cycle_phase = tau / period
        return self._track(est, ref, self.anchor.offset_at(tau))

    def _pull_out_loss_m(self, est: Estimate) -> float:
        """Height lost levelling off from the present descent at the controller's load-factor
        limit (``CTL_N_FRAC * AF_NLIM``): ``Va^2 / (g (n - 1)) (1 - cos gamma)``; 0 climbing."""
        gamma = _air_gamma(est)
        if gamma >= 0.0:
            return 0.0
        p = self.params
        n = param_value(p, "AF_NLIM") * (p["CTL_N_FRAC"] if "CTL_N_FRAC" in p else 1.0)
        g = param_value(p, "ENV_G")
        return est.airspeed_m_s ** 2 / (g * max(n - 1.0, 0.05)) * (1.0 - math.cos(gamma))

    def _energy_j(self, h_m, va_m_s):
        """``m (g h + Va^2 / 2)`` [J] with the flight software's mass and gravity (floats or arrays)."""
        return param_value(self.params, "AF_MASS") * (param_value(self.params, "ENV_G") * h_m + 0.5 * va_m_s ** 2)

    def _plan_energy(self, ref: CycleReference) -> float:
        """The plan's energy at a reference, at the altitude the vehicle flies it (offset).
        ``anchor.energy_offset_j`` (the vehicle's energy minus this at the cycle's start, as
        its airspeed is not the plan's) is added where it is compared."""
        _, a = self._flown()
        return self._energy_j(ref.h_m + a.h_offset_start_m, ref.va_m_s)

    def _lowest_plan_energy(self, tau_s: float) -> float:
        """The plan's lowest energy (as :meth:`_plan_energy`) within ``SOAR_E_LAG_S`` of ``tau_s``
        in this cycle: at the nodes in the window and at its ends (linear between nodes). The
        nodes' energies are computed once per cycle (every step of the descent asks)."""
        cycle, a = self._flown()
        if self._node_energy is None or self._node_energy[0] is not cycle:
            self._node_energy = (cycle, self._energy_j(cycle.h, cycle.va), self._energy_j(1.0, 0.0))
        _, e, weight = self._node_energy  # weight: J per metre of height
        t = cycle.t
        period = float(cycle.period_s)
        lag = self.params["SOAR_E_LAG_S"]
        lo, hi = min(max(0.0, tau_s - lag), period), min(period, tau_s + lag)
        i, j = int(np.searchsorted(t, lo, side="right")), int(np.searchsorted(t, hi, side="left"))
        lowest = min(float(np.interp(lo, t, e)), float(np.interp(hi, t, e)))
        if j > i:
            lowest = min(lowest, float(e[i:j].min()))
        return lowest + weight * a.h_offset_start_m

    def _request_replan(self, est: Estimate, time_us: int, budget_s: float) -> Deferred:
        """The next cycle, planned from the estimate now (warm-started from the one flown)."""
        flown, _ = self._flown()
        beta = est.wind_gradient_per_s
        if not math.isfinite(beta) or beta <= 0.0:
            beta = float(flown.beta)
        # no faster than the vehicle's energy allows at the lowest the cycle may sit (the floor
        # plus SOAR_H_MARGIN): a cycle that needs more energy than the vehicle has is flown
        # short of it from its first turn
        e_height = est.total_energy_j / (param_value(self.params, "AF_MASS") * param_value(self.params, "ENV_G"))
        lowest = self._plan_floor() + self.params["SOAR_H_MARGIN"]
        va_cap = math.sqrt(2.0 * param_value(self.params, "ENV_G") * max(e_height - lowest, 1.0))
        return self._request_plan("soaring re-plan", est, beta, time_us, max(budget_s, 0.0), guess=flown,
                                  va_max_m_s=va_cap)

    def _cycle_end(self, est: Estimate, time_us: int) -> str | None:
        flown, a = self._flown()
        st = self.status
        st.measured_gain_j = est.total_energy_j - st.cycle_start_energy_j
        st.gains_j.append(st.measured_gain_j)
        st.cycle_index += 1
        st.cycle_start_energy_j = est.total_energy_j
        if self._pending is None:  # a first cycle entered less than SCH_REPLAN_S before its end
            self._pending = self._request_replan(est, time_us, 0.0)
        pending, self._pending = self._pending, None
        got = self.offload.take(pending, time_us, at_due=True)  # the cycle's end is its due time
        if got.state == LATE:  # real time: the cycle flown is flown again, the next is planned anew
            self.offload.cancel(pending)
            cycle = flown
        else:
            if not got.ok:
                return f"the planner failed: {got.value}"
            cycle = got.value
            why = self._unusable(cycle, float(cycle.beta))
            if why is not None:
                return why
        self.cycle = cycle
        st.planned_gain_j = float(cycle.energy_gain_J)
        a.start_us, a.tau0_s = time_us, 0.0
        # the next cycle starts where the vehicle is and rises (or sinks) over its period to
        # where its start energy equals the vehicle's: energy gained becomes height (never below
        # the floor plus SOAR_H_MARGIN), not ever more speed. Put there at once, a bottom 4 m/s
        # faster than the new cycle's was a reference 100 m higher, which the vehicle climbed
        # late and left SOAR on the energy rule (relay-sol, 2026-12-25).
        g = param_value(self.params, "ENV_G")
        e_per_weight = est.total_energy_j / (param_value(self.params, "AF_MASS") * g)
        margin = self.params["SOAR_H_MARGIN"]
        by_energy = e_per_weight - (float(cycle.h[0]) + float(cycle.va[0]) ** 2 / (2.0 * g))
        # ... up to the band's top less the margin: there the energy gained is flown as speed
        # (and drag), not height. Raised without a cap, a vehicle soaring for hours climbed
        # ~50 m a cycle toward the top, where the band rule would have taken it out of SOAR.
        band_hi = self.request.alt_upper_m if self.request else math.inf
        ceiling = band_hi - margin - float(np.max(cycle.h))
        a.h_offset_m = max(margin, min(by_energy, ceiling))
        a.h_offset_start_m = est.alt_m - float(cycle.h[0])
        a.ramp_end_s = float(cycle.period_s)
        a.energy_offset_j = est.total_energy_j - self._plan_energy(cycle.reference(0.0))
        return None

    def _track(self, est: Estimate, ref: CycleReference, h_offset_m: float) -> AttitudeSetpoint:
        _, a = self._flown()
        p = self.params
        h_r = ref.h_m + h_offset_m
        g = param_value(p, "ENV_G")
        weight = param_value(p, "AF_MASS") * g
        area = param_value(p, "AF_S")
        rho = est.density_kg_m3
        n_r = ref.cl * 0.5 * rho * ref.va_m_s ** 2 * area / weight
        gamma = _air_gamma(est)
        va = max(est.airspeed_m_s, 1.0)
        psi = a.mirror * wrap_pi(_air_heading(est) - a.wind_dir_rad)
        gam_cmd = ref.gamma_rad + p["SOAR_K_H"] * (h_r - est.alt_m) / va
        n_cmd = n_r + va * p["SOAR_K_GAM"] * (gam_cmd - gamma) / (g * max(math.cos(ref.phi_rad), 0.5))
        qbar = max(est.dynamic_pressure_pa, 1e-3)
        cl_cmd = n_cmd * weight / (qbar * area)
        phi_cmd = ref.phi_rad + math.atan(va * p["SOAR_K_PSI"] * wrap_pi(ref.psi_rad - psi) / g) / max(abs(n_r), 0.5)
        lim = p["SOAR_PHI_LIM"]
        phi_cmd = max(-lim, min(lim, phi_cmd))
        self.last_reference = ref
        return AttitudeSetpoint(roll_rad=a.mirror * phi_cmd, cl=cl_cmd)


def _air_velocity(est: Estimate) -> tuple[float, float, float]:
    v, w = est.vel_ned_m_s, est.wind_ned_m_s
    return v[0] - w[0], v[1] - w[1], v[2] - w[2]


def _air_heading(est: Estimate) -> float:
    an, ae, _ = _air_velocity(est)
    if math.hypot(an, ae) < 1.0:
        return est.euler_rad[2]
    return math.atan2(ae, an)


def _air_gamma(est: Estimate) -> float:
    """Air-relative flight-path angle from the estimated velocity and wind."""
    an, ae, ad = _air_velocity(est)
    speed = math.sqrt(an * an + ae * ae + ad * ad)
    return math.asin(max(-1.0, min(1.0, -ad / speed))) if speed > 1.0 else 0.0


def _mean_drift(cycle: Cycle) -> tuple[float, float]:
    """Mean ground velocity over the cycle in the plan frame (x downwind, y right)."""
    period = float(cycle.period_s)
    return (float(cycle.x[-1] - cycle.x[0]) / period, float(cycle.y[-1] - cycle.y[0]) / period)
