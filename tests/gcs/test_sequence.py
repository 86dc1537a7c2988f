"""Sequence runner: loading and validation errors, predicates, windows (fake station), and
end to end with the real stack (``sailplane run``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Callable

import pytest

from gcs.ground import GroundState, GroundStation, LinkState, Reading, TruthState
from gcs.sequence import (Env, Predicate, Sequence, SequenceError, check, check_always, check_never, command,
                          environment, load_wpl, run_sequence, wait_until)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples" / "sequences"


# ------------------------------------------------------------------------------------------
# a fake of gcs.station.Station: scripted telemetry as a function of sim time
# ------------------------------------------------------------------------------------------
@dataclass
class FakeRecord:
    seq: int
    command: int | str
    params: tuple
    at_s: float | None
    after_s: float | None
    outcome: str
    outcome_at_s: float
    state: str = "radiated"
    result: str | None = None
    reason: str | None = None


@dataclass
class FakeParam:
    name: str
    value: float
    state: str = "accepted"

    @property
    def done(self) -> bool:
        return self.state != "sent"


@dataclass
class FakeLinkRecord:
    changes: dict
    state: str = "sent"
    reason: str | None = None

    @property
    def done(self) -> bool:
        return self.state != "sent"


def ground(t_s: float, values: dict, received_s: float | None = None) -> GroundState:
    """A GroundState at sim time ``t_s`` from plain values (``truth``/``link``: TruthState/LinkState)."""
    at = t_s if received_s is None else received_s
    return GroundState(sim_time_s=t_s, **{k: Reading(v, at, "fake") for k, v in values.items() if v is not None})


@dataclass
class FakeStation:
    """Scripted telemetry ``telemetry(t) -> {key: value}`` as a function of sim time; after
    ``frozen_after_s`` nothing new arrives (a blackout: the last values stay, and age)."""

    telemetry: Callable[[float], dict] = lambda t: {}
    step_us: int = 20_000
    sim_time_us: int = 0
    interactive: bool = True
    command_outcome: str = "executed"
    command_delay_s: float = 2.0
    link_rejection: str | None = None  # the plant's reason for rejecting every link change
    link_acks: bool = True
    frozen_after_s: float | None = None
    commands: list = field(default_factory=list)
    links: list = field(default_factory=list)
    params: list = field(default_factory=list)
    truth: object = None
    history: list = field(default_factory=list)
    updates: int = 0

    def state(self) -> GroundState:
        t = self.sim_time_us * 1e-6
        at = t if self.frozen_after_s is None else min(t, self.frozen_after_s)
        values = dict(self.telemetry(at))
        if "bank_rad" in values and values["bank_rad"] is not None:
            values.setdefault("bank_deg", math.degrees(values["bank_rad"]))
        if self.truth is not None:
            values["truth"] = TruthState.from_message(self.truth)
        return ground(t, values, received_s=at)

    def _tick(self) -> None:
        self.sim_time_us += self.step_us
        self.updates += 1
        t = self.sim_time_us * 1e-6
        for r in self.commands:
            if r.state not in ("executed", "refused") and t >= r.outcome_at_s:
                r.state = r.outcome
        st = self.state()
        self.history.append({"t_s": t, "altitude_m": st.value("altitude_m"), "airspeed_m_s": st.value("airspeed_m_s"),
                             "total_energy_j": 1.0, "bank_rad": st.value("bank_rad") or 0.0, "in_contact": True})
        for rec in self.links:
            if not rec.done and self.link_acks:
                rec.state, rec.reason = ("rejected", self.link_rejection) if self.link_rejection else ("applied", None)

    def wait_until(self, predicate, timeout_sim_s, *, wall_guard_s=None) -> bool:
        end = None if timeout_sim_s is None else self.sim_time_us + int(timeout_sim_s * 1e6)
        while True:
            if predicate(self):
                return True
            if end is not None and self.sim_time_us >= end:
                return False
            self._tick()

    def wait_sim(self, seconds, *, wall_guard_s=None) -> int:
        target = self.sim_time_us + int(seconds * 1e6)
        self.wait_until(lambda s: s.sim_time_us >= target, None)
        return self.sim_time_us

    def send_command(self, cmd, params=(), *, at_s=None, after_s=None):
        t = self.sim_time_us * 1e-6
        due = max(t + self.command_delay_s, at_s or 0.0)
        rec = FakeRecord(len(self.commands) + 1, cmd, tuple(params), at_s, after_s, self.command_outcome, due)
        self.commands.append(rec)
        return rec

    def set_param(self, name, value):
        rec = FakeParam(name, value)
        self.params.append(rec)
        return rec

    def set_link(self, **changes) -> FakeLinkRecord:
        rec = FakeLinkRecord(changes)
        self.links.append(rec)
        return rec

    # the harness channel's other requests (tests/gcs/test_sequence_faults.py runs those steps)
    def set_fault(self, unit, type, at_s=None, params=None):
        raise NotImplementedError("set_fault")

    def hold(self, at_s=None, *, wait=False, wall_guard_s=None):
        raise NotImplementedError("hold")

    def resume(self, *, wait=False, wall_guard_s=None):
        raise NotImplementedError("resume")

    def require_interactive(self, what: str) -> None:
        if not self.interactive:
            raise RuntimeError(f"{what} needs the interactive link; one-way latency is 750 s")


def glide(t: float) -> dict:
    """GLIDE after 10 s, altitude falling 1.5 m/s from 1800 m, airspeed 43 m/s, a roll blip at 30 s."""
    return {"mode": "DEPLOY" if t < 10 else "GLIDE", "altitude_m": 1800 - 1.5 * t, "airspeed_m_s": 43.0,
            "bank_rad": math.radians(8.0) if 30.0 <= t < 30.5 else 0.0, "in_contact": True}


def write(tmp_path: Path, text: str, name: str = "sequence.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


# ------------------------------------------------------------------------------------------
# loading and validation
# ------------------------------------------------------------------------------------------
VALIDATION_CASES = [  # (steps, the error they must give)
    ("- wait_until: {mode: GLIDE}\n  timeout_s: 0",
     r"sequence.yaml: step 1 \(wait_until\): field 'timeout_s': must be > 0"),
    ("- wait: 5\n- wait: 5\n- name: glide\n  wait_until: {mode: GLIDE}\n  timeout_s: -3",
     r"sequence.yaml: step 3 \(glide\): field 'timeout_s': must be > 0, got -3"),
    ("- wait_until: {mode: GLIDE}",
     r"step 1 \(wait_until\): field 'timeout_s': is required"),
    ("- check_always: {airspeed_m_s: {between: [50, 38]}}\n  window_s: 10",
     r"step 1 \(check_always\): field 'check_always.airspeed_m_s.between': low 50 > high 38"),
    ("- check: {airspeed_m_s: {about: 40}}",
     r"step 1 \(check\): field 'check.airspeed_m_s': unknown operator 'about'"),
    ("- check: {truth.altitude: {lt: 3}}",
     r"step 1 \(check\): field 'check.truth.altitude': unknown truth key"),
    ("- check_never: {mode: SAFE}",
     r"step 1 \(check_never\): field 'window_s': is required"),
    ("- command: MAV_CMD_SAILPLANE_SET_MODE\n  at: 10\n  after: 5",
     r"step 1 \(command\): field 'after': give either 'at'"),
    ("- command: MAV_CMD_SAILPLANE_SET_MODE\n  expect: done",
     r"step 1 \(command\): field 'expect': must be one of"),
    ("- command: MAV_CMD_SAILPLANE_SET_MODE\n  params: [1, 2, 3, 4, 5, 6, 7, 8]",
     r"step 1 \(command\): field 'params': must be a list of at most 7"),
    ("- set_param: {name: GD_LOIT_RAD, value: big}",
     r"step 1 \(set_param\): field 'set_param.value': must be a finite number"),
    ("- upload_mission: [{lat: 95, lon: 0, alt: 100}]",
     r"step 1 \(upload_mission\): field 'upload_mission\[0\].lat': must be within"),
    ("- link: {}", r"step 1 \(link\): field 'link': must be a non-empty mapping"),
    ("- wait: 5\n  timeout_s: 3", r"step 1 \(wait\): field 'timeout_s': unknown field for a wait step"),
    ("- wait: 5\n  check: {mode: GLIDE}", r"step 1 \(\?\): several step kinds"),
    ("- hover: 5", r"step 1 \(\?\): no step kind"),
]


def assert_load_error(tmp_path, steps: str, message: str) -> None:
    """A sequence of ``steps`` (YAML list items) is refused with an error matching ``message``."""
    path = write(tmp_path, "steps:\n" + textwrap.indent(steps, "  ") + "\n")
    with pytest.raises(SequenceError, match=message):
        Sequence.from_yaml(path)


@pytest.mark.parametrize("steps, message", VALIDATION_CASES)
def test_validation_errors_name_the_step_and_the_field(tmp_path, steps, message):
    assert_load_error(tmp_path, steps, message)


def test_file_level_errors(tmp_path):
    with pytest.raises(SequenceError, match=r"bad.yaml: not valid YAML"):
        Sequence.from_yaml(write(tmp_path, "steps: [wait: 5", "bad.yaml"))
    with pytest.raises(SequenceError, match=r"field 'steps': must be a non-empty list"):
        Sequence.from_yaml(write(tmp_path, "name: x\nsteps: []\n"))
    with pytest.raises(SequenceError, match=r"field 'colour': unknown"):
        Sequence.from_yaml(write(tmp_path, "colour: red\nsteps: [{wait: 1}]\n"))
    with pytest.raises(SequenceError, match=r"missing.yaml: file not found"):
        Sequence.from_yaml(tmp_path / "missing.yaml")


def test_python_steps_are_validated_the_same_way():
    with pytest.raises(SequenceError, match=r"<steps>: step 2 \(check_always\): field 'window_s': must be > 0"):
        Sequence(steps=[{"wait": 1}, {"check_always": {"mode": "GLIDE"}, "window_s": 0}])


EXAMPLE_FILES = sorted(EXAMPLES.glob("*.yaml"))


def test_the_examples_are_found():
    assert len(EXAMPLE_FILES) >= 5 and "deploy_checkout.yaml" in {p.name for p in EXAMPLE_FILES}


@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=lambda p: p.name)
def test_the_examples_load(path):
    seq = Sequence.from_yaml(path)
    assert seq.steps and seq.scenario
    out = subprocess.run([sys.executable, "-m", "gcs", "run", "--check", str(path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and f"valid ({len(seq.steps)} steps)" in out.stdout, out.stderr


def test_wpl_file_is_read_without_its_home_row(tmp_path):
    p = tmp_path / "m.waypoints"
    p.write_text("QGC WPL 110\n"
                 "0\t1\t0\t16\t0\t0\t0\t0\t-5.4\t137.8\t0\t1\n"
                 "1\t0\t3\t16\t0\t150\t0\t0\t-5.35\t137.8\t1500\t1\n"
                 "2\t0\t3\t16\t0\t0\t0\t0\t-5.30\t137.82\t1400\t1\n")
    assert load_wpl(p) == [{"lat": -5.35, "lon": 137.8, "alt": 1500.0, "acceptance_m": 150.0},
                           {"lat": -5.30, "lon": 137.82, "alt": 1400.0}]
    seq = Sequence.from_yaml(write(tmp_path, "steps:\n  - upload_mission: m.waypoints\n"))
    assert len(seq.steps[0].spec.upload_mission) == 2


# ------------------------------------------------------------------------------------------
# predicates
# ------------------------------------------------------------------------------------------
ENV = Env(ground(100.0, {"mode": "GLIDE", "altitude_m": 1450.0, "airspeed_m_s": 42.0, "bank_deg": -3.0,
                          "in_contact": True, "link": LinkState(in_contact=True),
                          "truth": TruthState(1449.0, 43.0, 1.0, 2.0, 0.0, 90.0, -1.0)}))
ENV_NO_TRUTH = Env(ground(100.0, {"mode": "GLIDE"}))


@pytest.mark.parametrize("spec, holds", [
    ({"mode": "GLIDE"}, True),
    ({"mode": "glide"}, True),
    ({"mode": "LOITER"}, False),
    ({"altitude_m": {"lt": 1500}}, True),
    ({"altitude_m": {"lt": 1500, "gt": 1450}}, False),
    ({"airspeed_m_s": {"between": [38, 50]}}, True),
    ({"airspeed_m_s": {"outside": [38, 50]}}, False),
    ({"bank_deg": {"abs_le": 5}}, True),
    ({"bank_deg": {"abs_gt": 5}}, False),
    ({"mode": {"in": ["LOITER", "GLIDE"]}}, True),
    ({"mode": {"ne": "SAFE"}}, True),
    ({"truth.altitude_m": {"ge": 1449}}, True),
    ({"truth.load_factor": {"lt": 2}}, True),
    ({"link.in_contact": True}, True),
    ({"any": [{"mode": "LOITER"}, {"altitude_m": {"lt": 2000}}]}, True),
    ({"not": {"mode": "SAFE"}}, True),
    ({"all": [{"mode": "GLIDE"}, {"in_contact": False}]}, False),
    ({"airspeed_m_s": {"gt": "fast"}}, None),       # invalid: validated
])
def test_predicates(spec, holds):
    if holds is None:
        with pytest.raises(ValueError, match="must be a number"):
            Predicate(spec)
        return
    assert Predicate(spec).holds(ENV) is holds


def test_truth_values_from_hil_state_quaternion():
    half = math.radians(30.0) / 2
    msg = SimpleNamespace(attitude_quaternion=[math.cos(half), math.sin(half), 0.0, 0.0], alt=1_500_000,
                          true_airspeed=4300, zacc=round(-1.2 * 3.72 / 9.80665e-3), vz=150)
    v = TruthState.from_message(msg)
    assert v.altitude_m == pytest.approx(1500.0)
    assert v.airspeed_m_s == pytest.approx(43.0)
    assert v.roll_deg == pytest.approx(30.0, abs=1e-9)
    assert v.load_factor == pytest.approx(1.2, abs=1e-3)
    assert v.climb_m_s == pytest.approx(-1.5)
    station = FakeStation(telemetry=glide, truth=msg)
    assert Predicate({"truth.roll_deg": {"between": [29, 31]}}).holds(environment(station))
    assert isinstance(station, GroundStation)


# ------------------------------------------------------------------------------------------
# steps on the fake station (sim time only: the fake advances 20 ms per update)
# ------------------------------------------------------------------------------------------
def test_wait_until_in_sim_time():
    st = FakeStation(telemetry=glide)
    r = wait_until(st, {"mode": "GLIDE"}, timeout_s=60)
    assert r.passed and r.ended_s == pytest.approx(10.0, abs=0.03)
    r = wait_until(st, {"altitude_m": {"lt": 1000}}, timeout_s=30)
    assert not r.passed and r.ended_s - r.started_s == pytest.approx(30.0, abs=0.03)
    assert "not within 30 s sim" in r.detail and "altitude_m=" in r.detail


def test_check_always_samples_every_update_and_reports_the_first_violation():
    st = FakeStation(telemetry=glide, sim_time_us=12_000_000)
    ok = check_always(st, {"bank_rad": {"abs_lt": math.radians(5)}}, window_s=15)
    assert ok.passed and ok.ended_s == pytest.approx(27.0, abs=0.03)
    samples = int(ok.detail.split(", ")[1].split()[0])
    assert 740 <= samples <= 760  # one per 20 ms update over 15 s
    bad = check_always(st, {"bank_rad": {"abs_lt": math.radians(5)}}, window_s=15)  # 27 s -> 42 s: blip at 30 s
    assert not bad.passed and "violated at t=30.0 s" in bad.detail and bad.ended_s == pytest.approx(30.0, abs=0.03)


def test_a_half_second_blip_is_caught_and_a_window_before_it_passes():
    st = FakeStation(telemetry=glide, sim_time_us=20_000_000)
    assert check_never(st, {"bank_rad": {"abs_gt": math.radians(5)}}, window_s=9.9).passed
    r = check_never(st, {"bank_rad": {"abs_gt": math.radians(5)}}, window_s=5)
    assert not r.passed and "became true at t=30.0 s" in r.detail


def test_check_is_now():
    st = FakeStation(telemetry=glide, sim_time_us=5_000_000)
    assert not check(st, {"mode": "GLIDE"}).passed
    assert check(st, {"mode": "DEPLOY"}).passed and st.updates == 0


def test_time_tagged_command_waits_for_its_outcome_in_sim_time():
    st = FakeStation(telemetry=glide)
    r = command(st, "MAV_CMD_SAILPLANE_SET_MODE", ["LOITER"], at_s=100.0, expect="executed", timeout_s=200)
    assert r.passed and r.ended_s == pytest.approx(100.0, abs=0.03)
    rec = st.commands[0]
    assert rec.params == (2.0,) and rec.at_s == 100.0  # LOITER = SAILPLANE_MODE_LOITER
    st.command_outcome = "refused"
    r = command(st, 31101, [9], expect="executed", timeout_s=10)
    assert not r.passed and "refused" in r.detail and "expected executed" in r.detail
    r = command(st, 31101, [9], expect="refused", timeout_s=10)
    assert r.passed
    st.command_delay_s = 50
    r = command(st, 31101, [1], expect="executed", timeout_s=10)
    assert not r.passed and "no 'executed' within 10 s sim" in r.detail


def test_run_sequence_table_stops_after_a_failure_and_writes_the_report(tmp_path):
    seq = Sequence(name="fake", steps=[
        {"name": "glide", "wait_until": {"mode": "GLIDE"}, "timeout_s": 30},
        {"link": {"bit_error_rate": 1e-5}},
        {"set_param": {"name": "GD_LOIT_RAD", "value": 1200}},
        {"command": "MAV_CMD_SAILPLANE_SET_MODE", "params": ["LOITER"], "after": 5, "id": "loiter", "wait": False},
        {"wait_until": {"command.loiter": "executed"}, "timeout_s": 20},
        {"check": {"altitude_m": {"gt": 5000}}, "on_fail": "continue"},
        {"name": "level", "check_always": {"bank_deg": {"abs_le": 5}}, "window_s": 30},
        {"wait": 10},
    ])
    st = FakeStation(telemetry=glide)
    report = run_sequence(seq, st)
    assert [s.status for s in report.steps] == ["pass", "pass", "pass", "pass", "pass", "fail", "fail", "skipped"]
    assert [r.changes for r in st.links] == [{"bit_error_rate": 1e-5}] and st.params[0].name == "GD_LOIT_RAD"
    assert st.commands[0].after_s == 5
    assert not report.passed
    table = report.table()
    assert "level" in table and "violated at t=30.0 s" in table and "FAIL" in table
    path = report.write(tmp_path)
    data = json.loads(path.read_text())
    assert data["passed"] is False and len(data["steps"]) == 8
    assert data["steps"][6]["status"] == "fail" and data["steps"][6]["started_s"] is not None
    for png in ("altitude", "airspeed", "energy", "bank", "link"):
        assert (tmp_path / f"{png}.png").stat().st_size > 1000


def test_upload_mission_fails_clearly_on_a_deep_space_link():
    st = FakeStation(telemetry=glide, interactive=False)
    seq = Sequence(steps=[{"upload_mission": [{"lat": -5.3, "lon": 137.8, "alt": 1500}]}])
    r = run_sequence(seq, st).steps[0]
    assert r.status == "fail" and "needs the interactive link" in r.detail


# ------------------------------------------------------------------------------------------
# end to end: `sailplane run` with the real stack
# ------------------------------------------------------------------------------------------
def sailplane_run(*args: str, cwd: Path, timeout_s: float = 280) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", "run", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout_s)


@pytest.mark.timeout(300)
def test_glide_checkout_passes_end_to_end_and_writes_the_report(tmp_path):
    out = sailplane_run(str(EXAMPLES / "glide_checkout.yaml"), "--report", str(tmp_path / "report"),
                        "--runs-dir", str(tmp_path / "runs"), cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    data = json.loads((tmp_path / "report" / "report.json").read_text())
    assert data["passed"] and all(s["status"] == "pass" for s in data["steps"])
    assert [c["state"] for c in data["commands"]] == ["executed"]
    for png in ("altitude", "airspeed", "energy", "bank", "link"):
        assert (tmp_path / "report" / f"{png}.png").stat().st_size > 5000
    assert "glide_checkout: PASS" in out.stdout
    run_dir = next((tmp_path / "runs").iterdir())
    assert (run_dir / "flight.tlog").stat().st_size > 0


@pytest.mark.timeout(200)
def test_a_failing_check_exits_nonzero(tmp_path):
    seq = write(tmp_path, """\
        name: failing
        scenario: interactive
        duration_s: 300
        steps:
          - name: bad loss probability
            link: {loss_good: 7}
            on_fail: continue
          - wait_until: {altitude_m: {gt: 100}}
            timeout_s: 30
          - name: impossible altitude
            check: {truth.altitude_m: {gt: 10000}}
          - wait: 1
        """)
    out = sailplane_run(str(seq), "--report", str(tmp_path / "report"), "--runs-dir", str(tmp_path / "runs"),
                        cwd=tmp_path)
    assert out.returncode == 1, out.stdout[-3000:] + out.stderr[-3000:]
    data = json.loads((tmp_path / "report" / "report.json").read_text())
    assert [s["status"] for s in data["steps"]] == ["fail", "pass", "fail", "skipped"]
    assert data["steps"][0]["detail"] == ("loss_good=7: rejected by the plant: "
                                          "link/set: link.loss_good: must be <= 1, got 7")
    assert "impossible altitude" in out.stdout and "FAIL" in out.stdout


def test_a_bad_sequence_file_exits_2_naming_step_and_field(tmp_path):
    seq = write(tmp_path, "steps:\n  - wait: 1\n  - wait: 1\n  - wait_until: {mode: GLIDE}\n    timeout_s: 0\n")
    out = sailplane_run(str(seq), cwd=tmp_path, timeout_s=60)
    assert out.returncode == 2
    assert "sequence.yaml: step 3 (wait_until): field 'timeout_s': must be > 0" in out.stderr


# ------------------------------------------------------------------------------------------
# issue 9: a test instrument that cannot lie
# ------------------------------------------------------------------------------------------
if TYPE_CHECKING:  # mypy checks that the fake implements the station interface the runner uses
    _fake_is_a_station: GroundStation = FakeStation()


def test_the_fake_implements_the_station_protocol():
    from gcs.station import Station

    assert isinstance(FakeStation(), GroundStation)
    station = Station("tcp/127.0.0.1:9")  # never started
    try:
        assert isinstance(station, GroundStation)
        assert isinstance(station.state(), GroundState) and station.state().altitude_m is None
    finally:
        station.close()
    assert not isinstance(object(), GroundStation)


@pytest.mark.parametrize("steps, message", [
    ("- check_never: {altitud_m: {lt: 100}}\n  window_s: 5",
     r"^sequence.yaml: step 1 \(check_never\): field 'check_never.altitud_m': unknown key"),
    ("- wait: 1\n- name: low\n  check: {any: [{mode: GLIDE}, {not: {airspeed: {gt: 3}}}]}",
     r"^sequence.yaml: step 2 \(low\): field 'check.any\[1\].not.airspeed': unknown key"),
    ("- wait_until: {link.incontact: true}\n  timeout_s: 5",
     r"step 1 \(wait_until\): field 'wait_until.link.incontact': unknown link key \(use one of .*link.in_contact"),
    ("- check_always: {truth.roll: {abs_le: 5}}\n  window_s: 5",
     r"field 'check_always.truth.roll': unknown truth key"),
    ("- check: {command.loiter: executed}",
     r"step 1 \(check\): field 'check.command.loiter': no earlier command step has id 'loiter' \(ids so far: none\)"),
    ("- check: {command.loiter: executed}\n- command: SAILPLANE_SET_MODE\n  params: [LOITER]\n  id: loiter",
     r"step 1 \(check\): field 'check.command.loiter': no earlier command step has id 'loiter'"),
    ("- command: SAILPLANE_SET_MODE\n  id: a\n- command: SAILPLANE_SET_MODE\n  id: a",
     r"step 2 \(command\): field 'id': 'a' is already the id of step 1"),
    ("- check: {mode: {lt: [1]}}", r"field 'check.mode.lt': must be a number"),
    ("- check: {mode: {eq: {a: 1}}}", r"field 'check.mode.eq': must be a value"),
    ("- link: {loss_good: 0.1}\n  timeout_s: -1", r"step 1 \(link\): field 'timeout_s': must be > 0"),
    ("- command: SAILPLANE_SET_MODE\n  wait: 'yes'", r"field 'wait': must be true or false"),
    ("- wait: true", r"step 1 \(wait\): field 'wait': must be > 0"),
    ("- wait_until: {mode: GLIDE}\n  timeout: 5", r"field 'timeout': unknown field for a wait_until step"),
])
def test_every_key_and_field_is_declared(tmp_path, steps, message):
    assert_load_error(tmp_path, steps, message)


def test_an_earlier_command_id_is_accepted(tmp_path):
    seq = Sequence.from_yaml(write(tmp_path, """\
        steps:
          - command: SAILPLANE_SET_MODE
            params: [LOITER]
            id: loiter
            wait: false
          - wait_until: {any: [{command.loiter: executed}, {not: {command.loiter: queued}}]}
            timeout_s: 5
        """))
    assert [s.kind for s in seq.steps] == ["command", "wait_until"]


def _run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", "run", *args], capture_output=True, text=True, timeout=60,
                          cwd=cwd)


def test_run_schema_prints_the_json_schema_of_every_step_kind():
    out = _run("--schema")
    assert out.returncode == 0, out.stderr
    schema = json.loads(out.stdout)
    steps = {ref["$ref"].rsplit("/", 1)[1] for ref in schema["properties"]["steps"]["items"]["anyOf"]}
    assert steps == {"CommandStep", "WaitStep", "WaitUntilStep", "CheckStep", "CheckAlwaysStep", "CheckNeverStep",
                     "SetParamStep", "UploadMissionStep", "LinkStep", "SensorFaultStep", "RestartStep"}
    for name in steps:
        assert schema["$defs"][name]["additionalProperties"] is False, name
    pred = schema["$defs"]["Predicate"]
    assert pred["additionalProperties"] is False and "altitude_m" in pred["properties"]
    assert "truth.roll_deg" in pred["properties"] and "altitud_m" not in pred["properties"]
    assert schema["$defs"]["WaitUntilStep"]["properties"]["wait_until"] == {"$ref": "#/$defs/Predicate"}


def test_run_check_validates_without_running(tmp_path):
    good = write(tmp_path, "steps:\n  - wait: 1\n", "good.yaml")
    out = _run("--check", str(good))
    assert out.returncode == 0 and "good.yaml: valid (1 steps)" in out.stdout
    bad = write(tmp_path, "steps:\n  - check_never: {altitud_m: {lt: 100}}\n    window_s: 5\n", "bad.yaml")
    out = _run("--check", str(bad))
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.strip().splitlines() == [
        "sailplane run: bad.yaml: step 1 (check_never): field 'check_never.altitud_m': unknown key "
        + out.stderr.split("unknown key ", 1)[1].strip()]


@pytest.mark.parametrize("make, message", [
    (lambda d: (d / "latin1.yaml").write_bytes(b"name: caf\xe9\nsteps: [{wait: 1}]\n") and d / "latin1.yaml",
     "latin1.yaml: not UTF-8 text: byte 0xe9 at offset 9"),
    (lambda d: (d / "seqdir").mkdir() or d / "seqdir", "seqdir: is a directory, not a file"),
    (lambda d: d / "missing.yaml", "missing.yaml: file not found"),
    (lambda d: (d / "broken.yaml").write_text("steps:\n  - wait: 1\n   - check: {mode: GLIDE\n") and d / "broken.yaml",
     "broken.yaml: not valid YAML: line 3 column 4: "),
    (lambda d: (d / "tab.yaml").write_text("steps:\n\t- wait: 1\n") and d / "tab.yaml",
     "tab.yaml: not valid YAML: line 2 column 1: "),
])
def test_file_errors_are_one_line_exit_2_never_a_traceback(tmp_path, make, message):
    path = make(tmp_path)
    with pytest.raises(SequenceError) as err:
        Sequence.from_yaml(path)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)
    out = _run("--check", str(path))
    assert out.returncode == 2
    assert out.stderr.startswith(f"sailplane run: {message}") and len(out.stderr.strip().splitlines()) == 1
    assert "Traceback" not in out.stderr


# -- a value that never arrived is unknown, never false --------------------------------------------------
def no_airspeed(t: float) -> dict:
    return {k: v for k, v in glide(t).items() if k != "airspeed_m_s"}


@pytest.mark.parametrize("spec", [
    {"airspeed_m_s": {"lt": 100}},
    {"not": {"airspeed_m_s": {"gt": 100}}},
    {"all": [{"mode": "GLIDE"}, {"airspeed_m_s": {"gt": 0}}]},
    {"any": [{"mode": "LOITER"}, {"airspeed_m_s": {"gt": 0}}]},
    {"truth.altitude_m": {"gt": 0}},  # no sim/truth
])
def test_a_check_over_a_value_that_never_arrived_fails_saying_so(spec):
    st = FakeStation(telemetry=no_airspeed, sim_time_us=20_000_000)
    for result in (check(st, spec), check_always(st, spec, window_s=5), check_never(st, {"not": spec}, window_s=5)):
        assert not result.passed, result
        assert "no value for" in result.detail and ("airspeed_m_s" in result.detail
                                                    or "truth.altitude_m" in result.detail), result.detail
    r = wait_until(st, spec, timeout_s=5)
    assert not r.passed and "never arrived" in r.detail and "no value for" in r.detail


def test_check_never_over_a_value_that_never_arrived_fails_instead_of_passing_vacuously():
    st = FakeStation(telemetry=no_airspeed, sim_time_us=20_000_000)
    r = check_never(st, {"airspeed_m_s": {"lt": 10}}, window_s=5)
    assert not r.passed and r.detail.startswith("unknown: no value for airspeed_m_s at t=20.0 s")


def test_any_with_a_true_branch_is_true_even_if_another_is_unknown():
    st = FakeStation(telemetry=no_airspeed, sim_time_us=20_000_000)
    assert check(st, {"any": [{"mode": "GLIDE"}, {"airspeed_m_s": {"gt": 0}}]}).passed
    assert not check(st, {"all": [{"mode": "LOITER"}, {"airspeed_m_s": {"gt": 0}}]}).passed  # false, not unknown
    assert Predicate({"not": {"airspeed_m_s": {"gt": 0}}}).evaluate(environment(st)) is None


def test_wait_until_waits_through_unknown_until_the_value_arrives():
    st = FakeStation(telemetry=lambda t: glide(t) if t >= 3 else {})
    r = wait_until(st, {"altitude_m": {"gt": 100}}, timeout_s=10)
    assert r.passed and r.ended_s == pytest.approx(3.0, abs=0.03)


def test_a_window_without_a_single_fresh_sample_fails():
    st = FakeStation(telemetry=glide, sim_time_us=20_000_000, frozen_after_s=15.0)  # blackout from 15 s
    for fn in (check_always, check_never):
        spec = {"airspeed_m_s": {"between": [38, 50]}}
        r = fn(st, spec if fn is check_always else {"not": spec}, window_s=10)
        assert not r.passed and "no sample in 10 s sim" in r.detail and "newest from t=15.0 s" in r.detail, r.detail
    st = FakeStation(telemetry=glide, sim_time_us=20_000_000)
    assert check_always(st, {"airspeed_m_s": {"between": [38, 50]}}, window_s=10).passed


# -- the link step waits for the plant's acknowledgement ------------------------------------------------------
def test_a_rejected_link_change_fails_the_step_quoting_the_plant():
    reason = "link/set: link.loss_good: must be <= 1, got 7"
    st = FakeStation(telemetry=glide, link_rejection=reason)
    report = run_sequence(Sequence(steps=[{"link": {"loss_good": 7}}, {"wait": 1}]), st)
    assert [s.status for s in report.steps] == ["fail", "skipped"]
    assert report.steps[0].detail == f"loss_good=7: rejected by the plant: {reason}"


def test_a_link_change_without_acknowledgement_fails_after_its_timeout():
    st = FakeStation(telemetry=glide, link_acks=False)
    r = run_sequence(Sequence(steps=[{"link": {"loss_good": 0.1}, "timeout_s": 3}]), st).steps[0]
    assert r.status == "fail" and "no acknowledgement from the plant within 3 s sim" in r.detail
    assert r.ended_s - r.started_s == pytest.approx(3.0, abs=0.03)
    ok = run_sequence(Sequence(steps=[{"link": {"loss_good": 0.1}}]), FakeStation(telemetry=glide)).steps[0]
    assert ok.status == "pass" and ok.detail == "loss_good=0.1: applied by the plant"


# -- command records belong to the run ---------------------------------------------------------------------
def test_a_new_run_never_sees_another_runs_commands():
    first = Sequence(steps=[{"command": "SAILPLANE_SET_MODE", "params": ["LOITER"], "id": "loiter",
                             "expect": "executed", "timeout_s": 10},
                            {"check": {"command.loiter": "executed"}}])
    st = FakeStation(telemetry=glide)
    assert run_sequence(first, st).passed
    # the same station, a second run (and a second station): no command.loiter of its own
    for station in (st, FakeStation(telemetry=glide)):
        r = check(station, {"command.loiter": "executed"})
        assert not r.passed and "no value for command.loiter" in r.detail
    records: dict = {}
    r = command(st, "SAILPLANE_SET_MODE", ["GLIDE"], expect="executed", command_id="loiter", commands=records)
    assert r.passed and check(st, {"command.loiter": "executed"}, commands=records).passed


# -- generated documents: loads, or one-line SequenceError; never another exception ---------------------------
def _documents():
    from hypothesis import strategies as hs

    keys = hs.sampled_from(["mode", "altitude_m", "altitud_m", "truth.roll_deg", "truth.x", "link.in_contact",
                            "link.nope", "command.loiter", "command.", "any", "all", "not", "x.y.z", "", "bank_deg"])
    scalars = (hs.none() | hs.booleans() | hs.integers(-10**20, 10**20) | hs.floats(allow_nan=True)
               | hs.text(max_size=8) | hs.sampled_from(["GLIDE", "LOITER", "executed", ".nan", "7"]))
    ops = hs.sampled_from(["eq", "ne", "lt", "le", "gt", "ge", "between", "outside", "abs_lt", "in", "about"])
    junk = hs.recursive(scalars, lambda inner: hs.lists(inner, max_size=3)
                        | hs.dictionaries(hs.text(max_size=6) | ops | keys, inner, max_size=3), max_leaves=8)
    conditions = scalars | hs.dictionaries(ops, junk, min_size=0, max_size=3) | junk
    predicates = hs.recursive(hs.dictionaries(keys, conditions, max_size=3),
                              lambda inner: hs.dictionaries(keys, inner | hs.lists(inner, max_size=2) | conditions,
                                                            max_size=3), max_leaves=6)
    kinds = hs.sampled_from(["command", "wait", "wait_until", "check", "check_always", "check_never", "set_param",
                             "upload_mission", "link", "hover"])
    fields = hs.sampled_from(["name", "on_fail", "timeout_s", "window_s", "params", "at", "after", "expect", "wait",
                              "id", "colour", "wait_until"])
    values = junk | predicates | hs.sampled_from([5, 0, -1, 1e309, "stop", "continue", "loiter", [1, "LOITER"],
                                                  {"name": "GD_LOIT_RAD", "value": 1200},
                                                  [{"lat": 0, "lon": 0, "alt": 1}], "m.waypoints"])
    steps = hs.builds(lambda kind, v, extra: {kind: v, **extra}, kinds, values | predicates,
                      hs.dictionaries(fields, values, max_size=3)) | junk
    heads = hs.dictionaries(hs.sampled_from(["name", "scenario", "duration_s", "on_fail", "wall_guard_s",
                                             "description", "colour"]), junk, max_size=3)
    docs = hs.builds(lambda head, st: {**head, "steps": st}, heads, hs.lists(steps, max_size=5)) | junk
    return docs


def test_generated_sequence_documents_load_or_give_a_one_line_error(tmp_path_factory):
    import yaml
    from hypothesis import given, settings
    from hypothesis import strategies as hs

    folder = tmp_path_factory.mktemp("generated")
    seen = {"ok": 0, "error": 0}

    @settings(max_examples=300, deadline=None, database=None)
    @given(doc=_documents(), raw=hs.none() | hs.binary(max_size=40) | hs.text(max_size=40))
    def loads_or_one_line_error(doc, raw):
        path = folder / "generated.yaml"
        if raw is None:
            try:
                text = yaml.safe_dump(doc, allow_unicode=True)
            except yaml.YAMLError:
                return
            path.write_text(text, encoding="utf-8")
        elif isinstance(raw, bytes):
            path.write_bytes(raw)
        else:
            path.write_text(raw, encoding="utf-8", errors="surrogatepass")
        try:
            Sequence.from_yaml(path)
            seen["ok"] += 1
        except SequenceError as exc:
            assert "\n" not in str(exc) and str(exc).startswith("generated.yaml: "), str(exc)
            seen["error"] += 1

    loads_or_one_line_error()
    assert seen["ok"] + seen["error"] >= 300 and seen["error"] > 0


def test_a_shipped_sequence_is_found_by_name_and_an_unknown_name_lists_them():
    out = _run("--check", "glide_checkout")
    assert out.returncode == 0 and out.stdout.strip() == "glide_checkout: valid (10 steps)", out.stderr
    out = _run("--check", "glide_chekout")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "glide_chekout: no shipped sequence of that name" in out.stderr and "relay_latency" in out.stderr
