"""The ``restart: flight_sw`` sequence step against a scripted station and harness: the plant is
held at ``at``, the harness restarts the process, the plant resumes; without a harness or a hold
the step fails saying why; the schema refuses what cannot be restarted."""

from __future__ import annotations

import signal
from dataclasses import dataclass, field

import pytest

from gcs.sequence.runner import run_sequence
from gcs.sequence.schema import Sequence, SequenceError
from gcs.up import _signal_of


@dataclass
class Hold:
    action: str
    at_s: float | None
    state: str = "sent"
    reason: str | None = None
    ack_time_us: int | None = None

    @property
    def done(self) -> bool:
        return self.state in (("held", "rejected") if self.action == "hold" else ("resumed", "rejected"))


@dataclass
class HoldingStation:
    """Sim time in 20 ms steps; a hold falls due at its time (or is rejected), a resume answers at once."""

    reject_hold: str | None = None
    sim_time_us: int = 0
    held: bool = False
    requests: list = field(default_factory=list)
    log: list = field(default_factory=list)

    def wait_until(self, predicate, timeout_sim_s, *, wall_guard_s=None) -> bool:
        end = None if timeout_sim_s is None else self.sim_time_us + int(timeout_sim_s * 1e6)
        while not predicate(self):
            if self.held or (end is not None and self.sim_time_us >= end):
                return predicate(self)
            self.sim_time_us += 20_000
            for h in self.requests:
                if h.action == "hold" and h.state == "scheduled" and self.sim_time_us >= (h.at_s or 0) * 1e6:
                    h.state, h.ack_time_us, self.held = "held", self.sim_time_us, True
                    self.log.append(("held", self.sim_time_us))
        return True

    def hold(self, at_s=None):
        h = Hold("hold", at_s)
        h.state, h.reason = ("rejected", self.reject_hold) if self.reject_hold else ("scheduled", None)
        self.requests.append(h)
        return h

    def resume(self, *, wait=False, wall_guard_s=None):
        h = Hold("resume", None, "resumed" if self.held else "rejected")
        self.held = False
        self.log.append(("resumed", self.sim_time_us))
        return h


class Harness:
    def __init__(self, station, fail: str | None = None) -> None:
        self.station, self.fail, self.calls = station, fail, []

    def restart_flight_software(self, sig="KILL", *, sim_time_s=None):
        self.calls.append((sig, self.station.sim_time_us, self.station.held, sim_time_s))
        if self.fail:
            raise RuntimeError(self.fail)
        return {"old_pid": 100, "pid": 200, "old_signal": f"SIG{sig}", "resuming": True}


def _seq(tmp_path, step: str) -> Sequence:
    path = tmp_path / "s.yaml"
    path.write_text(f"name: t\nsteps:\n  - {step}\n")
    return Sequence.from_yaml(path)


def test_the_plant_is_held_at_the_time_while_the_process_restarts_then_resumed(tmp_path):
    station = HoldingStation()
    harness = Harness(station)
    report = run_sequence(_seq(tmp_path, "{restart: flight_sw, at: 12.5, signal: TERM}"), station, harness=harness)
    assert report.passed, report.table()
    assert harness.calls == [("TERM", 12_500_000, True, 12.5)]  # killed while held, at the exact time
    assert station.log == [("held", 12_500_000), ("resumed", 12_500_000)]  # no sim time passed
    assert "pid 100 ended by SIGTERM at t=12.500 s (plant held); pid 200 ready" in report.steps[0].detail


@pytest.mark.parametrize("harness, reject, match", [
    (None, None, "no launched stack"),
    ("boom", None, "boom"),
    ("ok", "already holding", "hold rejected by the plant: already holding"),
])
def test_a_restart_that_cannot_be_done_fails_the_step_saying_why(tmp_path, harness, reject, match):
    station = HoldingStation(reject_hold=reject)
    h = None if harness is None else Harness(station, fail=None if harness == "ok" else harness)
    report = run_sequence(_seq(tmp_path, "{restart: flight_sw, at: 1}"), station, harness=h)
    assert not report.passed and match in report.steps[0].detail
    assert not station.held  # a failed restart still resumes the plant


@pytest.mark.parametrize("step, match", [
    ("{restart: sitl}", "restart.*must be one of flight_sw"),
    ("{restart: flight_sw, signal: HUP}", "signal.*must be one of KILL, TERM"),
    ("{restart: flight_sw, at: -1}", "at"),
    ("{restart: flight_sw, when: 3}", "unknown field"),
])
def test_the_schema_refuses_what_cannot_be_restarted(tmp_path, step, match):
    with pytest.raises(SequenceError, match=match):
        _seq(tmp_path, step)


def test_signal_names_for_the_stack():
    assert _signal_of("KILL") is signal.SIGKILL and _signal_of("SIGTERM") is signal.SIGTERM
    assert _signal_of(9) is signal.SIGKILL
    with pytest.raises(ValueError, match="unknown signal"):
        _signal_of("NOPE")
