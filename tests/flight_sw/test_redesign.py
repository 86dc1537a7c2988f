"""A controller redesign asked for in flight (a PARAM_SET of an AF_* or design CTL_* parameter)
runs off the step: the old gains fly until the new schedule is taken SCH_DESIGN_S later, and a
set of values with no design is set back (PARAM_REVERTED) with the old gains still flying.
In process, so the design is made inline; the due-time semantics are those of the worker
(tests/flight_sw/test_offload.py)."""

from __future__ import annotations

import pytest

from flight_sw.types import Mode
from support.closed_loop import ClosedLoop


@pytest.fixture(scope="module")
def flight():
    cl = ClosedLoop("soar_shear")
    cl.run(10.0)
    assert cl.fsw.modes.mode is Mode.GLIDE
    return cl


def _events(cl):
    return [e for e in cl.fsw.events.recent if e.definition.name == "PARAM_REVERTED"]


def test_a_redesign_is_taken_at_its_due_time_and_a_run_time_gain_at_once(flight):
    cl, p = flight, flight.fsw.params
    before = cl.fsw.controller
    assert len(before.schedule.points[0]) == 8
    t0 = cl.time_s
    p.set("CTL_SCH_N_SPD", 9)
    assert cl.fsw.controller is before  # the old gains fly on
    cl.run(t0 + p["SCH_DESIGN_S"] - 0.01)
    assert cl.fsw.controller is before
    cl.run(t0 + p["SCH_DESIGN_S"] + 0.02)
    assert cl.fsw.controller is not before and len(cl.fsw.controller.schedule.points[0]) == 9
    # a run-time limit needs no design: at once, on the same schedule
    designed = cl.fsw.controller
    p.set("CTL_ROLL_MAX", 0.9)
    assert cl.fsw.controller is not designed and cl.fsw.controller.schedule is designed.schedule
    assert cl.fsw.controller.roll_max_rad == 0.9


def test_values_with_no_design_are_set_back_and_the_old_gains_fly_on(flight):
    cl, p = flight, flight.fsw.params
    t0 = cl.time_s
    p.set("AF_CD0", p.declaration("AF_CD0").max)  # designable alone
    cl.run(t0 + p["SCH_DESIGN_S"] + 0.02)
    designed = cl.fsw.controller
    assert designed.model.cd0 == pytest.approx(p.declaration("AF_CD0").max)
    mass = p["AF_MASS"]
    t1 = cl.time_s
    p.set("AF_MASS", p.declaration("AF_MASS").min)  # with AF_CD0 at its top: no LQR solution
    assert p["AF_MASS"] == p.declaration("AF_MASS").min  # accepted: the design is not made in the step
    cl.run(t1 + p["SCH_DESIGN_S"] + 0.02)
    assert p["AF_MASS"] == mass and cl.fsw.controller is designed
    (ev,) = _events(cl)
    assert f"AF_MASS={mass:g}" in ev.text and "Hamiltonian" in ev.text
    assert cl.fsw.model.mass_kg == pytest.approx(mass)  # the belief is set back with it
    cl.run(cl.time_s + 5.0)
    assert cl.fsw.modes.mode is Mode.GLIDE
