"""Dynamic soaring: the paper's point-mass model and the cycle planner.

Modules: :mod:`~flight_sw.soaring.pointmass` (3-DOF model in a linear shear, numpy and
CasADi right-hand sides, sign conventions), :mod:`~flight_sw.soaring.planner` (direct
collocation with IPOPT: maximum-gain cycle, minimum wind gradient, imaging constraint,
warm start), :mod:`~flight_sw.soaring.cli` (``python -m flight_sw plan`` / ``bench-plan``).
"""

from flight_sw.soaring.planner import (PARAMS, Cycle, CycleReference, PlanOptions, initial_guess, plan_cycle,
                                       plan_min_gradient)
from flight_sw.soaring.pointmass import LinearShear, PointMass

__all__ = [
    "PARAMS",
    "Cycle",
    "CycleReference",
    "LinearShear",
    "PlanOptions",
    "PointMass",
    "initial_guess",
    "plan_cycle",
    "plan_min_gradient",
]
