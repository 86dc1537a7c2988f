"""Attitude control: gain design over the envelope and the scheduled LQR inner loops.

Modules: :mod:`~flight_sw.control.design` (trim, linearise, LQR, margins, schedule),
:mod:`~flight_sw.control.lateral` (bank, turn coordination, yaw damping),
:mod:`~flight_sw.control.longitudinal` (airspeed through pitch, or CL with load-factor
protection), :mod:`~flight_sw.control.attitude` (the controller the scheduler calls),
:mod:`~flight_sw.control.cli` (``python -m flight_sw design``).
"""

from flight_sw.control.attitude import RUNTIME_PARAMS, AttitudeController, ControllerStatus
from flight_sw.control.cli import design_cli, format_table
from flight_sw.control.design import (DESIGN_PARAMS, LOOPS, DesignPoint, Gains, Schedule, design_point,
                                      design_report, design_schedule, loop_margins, schedule_grid)

__all__ = [
    "PARAMS",
    "LOOPS",
    "AttitudeController",
    "ControllerStatus",
    "DesignPoint",
    "Gains",
    "Schedule",
    "design_cli",
    "design_point",
    "design_report",
    "design_schedule",
    "format_table",
    "loop_margins",
    "schedule_grid",
]

PARAMS = RUNTIME_PARAMS + DESIGN_PARAMS
