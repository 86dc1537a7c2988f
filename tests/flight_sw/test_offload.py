"""Work off the step path (flight_sw.offload): results at their due sim time, lockstep waits,
real-time misses, a lost worker, a worker that dies with the flight software, and the soaring
plans the same in the worker as inline."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from flight_sw.app import all_params
from flight_sw.events import EventLog
from flight_sw.offload import DONE, LATE, WAITING, Offload, Worker
from flight_sw.params import ParamStore
from support import offload_jobs as jobs


@pytest.fixture
def offload():
    off = Offload(ParamStore(all_params()), EventLog(), Worker())
    yield off
    off.close()


def test_a_result_is_taken_at_its_due_time_not_before_and_lockstep_waits_for_it(offload, tmp_path):
    d = offload.request("square", jobs.square, (3.0,), now_us=1_000_000, budget_s=2.0)
    assert d.due_us == 3_000_000
    e = offload.request("square", jobs.square, (4.0,), now_us=1_000_000, budget_s=0.0)
    assert offload.take(e, 1_000_000).value == 16.0  # the worker answers in order: d is done too
    assert d.done
    assert offload.take(d, 2_999_999).state == WAITING  # ready, but not taken before its due time
    got = offload.take(d, 3_000_000)
    assert (got.state, got.ok, got.value) == (DONE, True, 9.0)
    # a job not done at its due time: lockstep (SCH_LOCKSTEP 1) waits for it
    fifo = tmp_path / "go"
    os.mkfifo(fifo)
    slow = offload.request("slow", jobs.wait_for_fifo, (str(fifo),), now_us=3_000_000, budget_s=0.004)
    with open(fifo, "w") as f:  # blocks until the worker opens it: the job is running
        f.write("released\n")
    got = offload.take(slow, 3_004_000)
    assert (got.state, got.value) == (DONE, "released")
    assert offload.stats.late == 0 and offload.stats.taken == 3


def test_in_real_time_a_late_result_is_a_counted_reported_miss(offload, tmp_path):
    offload.params.set("SCH_LOCKSTEP", 0)
    fifo = tmp_path / "go"
    os.mkfifo(fifo)
    d = offload.request("soaring re-plan", jobs.wait_for_fifo, (str(fifo),), now_us=0, budget_s=0.5)
    assert offload.take(d, 499_999).state == WAITING
    assert offload.take(d, 500_000).state == LATE
    assert offload.take(d, 504_000).state == LATE  # still late: one miss, told once
    assert offload.stats.late == 1
    events = offload.events.drain()
    assert [e.definition.name for e in events] == ["SCH_LATE"]
    assert "soaring re-plan late" in events[0].text and "miss 1" in events[0].text
    with open(fifo, "w") as f:
        f.write("done\n")
    offload.params.set("SCH_LOCKSTEP", 1)  # to wait for it here
    got = offload.take(d, 508_000)
    assert (got.state, got.ok, got.value) == (DONE, True, "done")


def test_work_that_raises_gives_its_reason(offload):
    d = offload.request("plan", jobs.fail, ("no convergence",), now_us=0, budget_s=0.0)
    got = offload.take(d, 0)
    assert (got.state, got.ok) == (DONE, False)
    assert got.value == "ValueError: no convergence"
    assert offload.stats.failed == 1


def test_a_worker_killed_fails_its_requests_is_reported_and_replaced(offload, tmp_path):
    first = offload.request("pid", jobs.pid, (), now_us=0, budget_s=0.0)
    pid = offload.take(first, 0).value
    assert pid == offload.worker.pid and pid != os.getpid()
    fifo = tmp_path / "never"
    os.mkfifo(fifo)
    d = offload.request("soaring plan", jobs.wait_for_fifo, (str(fifo),), now_us=10, budget_s=0.0)
    os.kill(pid, signal.SIGKILL)
    got = offload.take(d, 20)
    assert (got.state, got.ok) == (DONE, False)
    assert got.value == "worker process lost: killed by SIGKILL"
    events = offload.events.drain()
    assert [e.definition.name for e in events] == ["SCH_WORKER_LOST"]
    assert "soaring plan failed" in events[0].text
    assert offload.stats.worker_lost == 1
    again = offload.request("square", jobs.square, (5.0,), now_us=30, budget_s=0.0)
    assert offload.take(again, 30).value == 25.0
    assert offload.worker.starts == 2 and offload.worker.pid != pid


def test_the_worker_dies_with_the_flight_software():
    script = textwrap.dedent("""
        import os, sys
        from flight_sw.offload import Worker
        w = Worker()
        w.submit(1, os.getpid, ())
        (_, ok, pid), = w.results(block=True)
        print(pid, flush=True)
        sys.stdin.read()
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        pid = int(parent.stdout.readline())
        try:
            fd = os.pidfd_open(pid)
        except ProcessLookupError:
            pytest.fail("the worker ended before its parent")
        parent.kill()
        parent.wait()
        readable, _, _ = select.select([fd], [], [], 60.0)  # the worker's exit (pidfd: no polling)
        os.close(fd)
        assert readable, f"worker {pid} outlived its parent"
    finally:
        parent.kill()
        parent.wait()


def test_a_plan_in_the_worker_is_the_plan_inline():
    from flight_sw.soaring import planner as pl
    from flight_sw.soaring.pointmass import PointMass

    model = PointMass.from_params(None, 0.0154, 3.71)
    inline = Offload(ParamStore(all_params()))
    worker = Offload(ParamStore(all_params()), worker=Worker())
    try:
        cold = [o.take(o.request("plan", pl.plan_cycle, (model, 0.03, None, None), 0, 0.0), 0).value
                for o in (inline, worker)]
        warm = [o.take(o.request("plan", pl.plan_cycle, (model, 0.031, None, c), 0, 0.0), 0).value
                for o, c in zip((inline, worker), cold)]
    finally:
        worker.close()
    for a, b in (cold, warm):
        assert a.converged and b.converged
        assert a.start == b.start and a.iterations == b.iterations
        for name in ("t", "h", "va", "gamma", "psi", "cl", "phi"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert a.energy_gain_J == b.energy_gain_J


@pytest.mark.timeout(900)
def test_soaring_with_plans_in_the_worker_flies_exactly_as_inline():
    """Lockstep: the plans and a controller redesign are taken at their due sim times whatever
    the wall time they took, so the flight (truth and the vehicle's account) is the same, step
    for step."""
    from flight_sw.types import Mode
    from protocols.mavlink import dialect
    from support.closed_loop import ClosedLoop

    soar = dialect().MAV_CMD_SAILPLANE_DYNAMIC_SOARING
    nan = float("nan")
    flights = []
    for worker in (None, Worker()):
        cl = ClosedLoop("soar_shear", overrides={"MODE_LOSS_S": 0.0}, worker=worker)
        try:
            cl.run(20.0)
            cl.fsw.params.set("CTL_SCH_N_SPD", 9)  # a redesign, taken SCH_DESIGN_S later
            cl.fsw.command(soar, (1, nan, 30, 8000, nan, 0), cl.plant.time_us)
            cl.run(1400.0, hook=lambda c: c.fsw.modes.soaring.status.cycle_index >= 1, record_every=5)
        finally:
            cl.fsw.offload.close()
        st = cl.fsw.modes.soaring.status
        assert cl.fsw.modes.mode is Mode.SOAR and st.cycle_index == 1, cl.fsw.modes.reason
        assert st.plans == 2 and cl.fsw.offload.stats.taken == 3  # the redesign, the first plan, a re-plan
        assert len(cl.fsw.controller.schedule.points[0]) == 9
        flights.append((cl.time_s, np.array(cl.plant.state), cl.record, st.gains_j, st.planned_gain_j))
    (t_a, x_a, rec_a, gains_a, plan_a), (t_b, x_b, rec_b, gains_b, plan_b) = flights
    assert t_a == t_b
    np.testing.assert_array_equal(x_a, x_b)
    assert rec_a == rec_b
    assert gains_a == gains_b and plan_a == plan_b


def test_a_controller_redesign_in_the_worker_is_the_inline_one():
    from flight_sw.control.design import design_schedule

    values = ParamStore(all_params()).snapshot()
    values["CTL_SCH_N_SPD"] = 9
    worker = Offload(ParamStore(all_params()), worker=Worker())
    try:
        got = worker.take(worker.request("controller redesign", design_schedule, (values,), 0, 0.0), 0)
    finally:
        worker.close()
    assert got.ok, got.value
    inline = design_schedule(values)
    assert len(got.value.points[0]) == 9
    assert got.value._k == inline._k and got.value._v == inline._v and got.value._rho == inline._rho
