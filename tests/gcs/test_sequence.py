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

import pytest

from gcs.sequence import (Predicate, Sequence, SequenceError, check, check_always, check_never, command,
                          environment, load_wpl, run_sequence, truth_values, wait_until)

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
class FakeStation:
    telemetry: callable = lambda t: {}
    step_us: int = 20_000
    sim_time_us: int = 0
    interactive: bool = True
    command_outcome: str = "executed"
    command_delay_s: float = 2.0
    commands: list = field(default_factory=list)
    links: list = field(default_factory=list)
    params: list = field(default_factory=list)
    truth: object = None
    link_stats: dict | None = None
    history: list = field(default_factory=list)
    updates: int = 0

    def state(self) -> dict:
        return dict(self.telemetry(self.sim_time_us * 1e-6))

    def _tick(self) -> None:
        self.sim_time_us += self.step_us
        self.updates += 1
        t = self.sim_time_us * 1e-6
        for r in self.commands:
            if r.state not in ("executed", "refused") and t >= r.outcome_at_s:
                r.state = r.outcome
        st = self.state()
        self.history.append({"t_s": t, "altitude_m": st.get("altitude_m"), "airspeed_m_s": st.get("airspeed_m_s"),
                             "total_energy_j": 1.0, "bank_rad": st.get("bank_rad", 0.0), "in_contact": True})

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

    def set_link(self, **changes):
        self.links.append(changes)

    def require_interactive(self, what):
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
@pytest.mark.parametrize("steps, message", [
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
])
def test_validation_errors_name_the_step_and_the_field(tmp_path, steps, message):
    path = write(tmp_path, "steps:\n" + textwrap.indent(steps, "  ") + "\n")
    with pytest.raises(SequenceError, match=message):
        Sequence.from_yaml(path)


def test_file_level_errors(tmp_path):
    with pytest.raises(SequenceError, match=r"bad.yaml: not valid YAML"):
        Sequence.from_yaml(write(tmp_path, "steps: [wait: 5", "bad.yaml"))
    with pytest.raises(SequenceError, match=r"field 'steps': must be a non-empty list"):
        Sequence.from_yaml(write(tmp_path, "name: x\nsteps: []\n"))
    with pytest.raises(SequenceError, match=r"field 'colour': unknown"):
        Sequence.from_yaml(write(tmp_path, "colour: red\nsteps: [{wait: 1}]\n"))
    with pytest.raises(SequenceError, match=r"missing.yaml: cannot read"):
        Sequence.from_yaml(tmp_path / "missing.yaml")


def test_python_steps_are_validated_the_same_way():
    with pytest.raises(SequenceError, match=r"<steps>: step 2 \(check_always\): field 'window_s': must be > 0"):
        Sequence(steps=[{"wait": 1}, {"check_always": {"mode": "GLIDE"}, "window_s": 0}])


@pytest.mark.parametrize("name", ["glide_checkout.yaml", "mission_upload.yaml", "relay_latency.yaml"])
def test_the_examples_load(name):
    seq = Sequence.from_yaml(EXAMPLES / name)
    assert seq.steps and seq.scenario


def test_wpl_file_is_read_without_its_home_row(tmp_path):
    p = tmp_path / "m.waypoints"
    p.write_text("QGC WPL 110\n"
                 "0\t1\t0\t16\t0\t0\t0\t0\t-5.4\t137.8\t0\t1\n"
                 "1\t0\t3\t16\t0\t150\t0\t0\t-5.35\t137.8\t1500\t1\n"
                 "2\t0\t3\t16\t0\t0\t0\t0\t-5.30\t137.82\t1400\t1\n")
    assert load_wpl(p) == [{"lat": -5.35, "lon": 137.8, "alt": 1500.0, "acceptance_m": 150.0},
                           {"lat": -5.30, "lon": 137.82, "alt": 1400.0}]
    seq = Sequence.from_yaml(write(tmp_path, "steps:\n  - upload_mission: m.waypoints\n"))
    assert len(seq.steps[0].args["items"]) == 2


# ------------------------------------------------------------------------------------------
# predicates
# ------------------------------------------------------------------------------------------
ENV = {"state": {"mode": "GLIDE", "altitude_m": 1450.0, "airspeed_m_s": 42.0, "bank_deg": -3.0,
                 "in_contact": True},
       "link": {"in_contact": True}, "truth": {"altitude_m": 1449.0, "roll_deg": 2.0}, "commands": {}}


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
    ({"truth.load_factor": {"lt": 2}}, False),      # no value yet: false
    ({"queue_frames": {"lt": 3}}, False),           # a key the station does not have: false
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
    v = truth_values(msg)
    assert v["altitude_m"] == pytest.approx(1500.0)
    assert v["airspeed_m_s"] == pytest.approx(43.0)
    assert v["roll_deg"] == pytest.approx(30.0, abs=1e-9)
    assert v["load_factor"] == pytest.approx(1.2, abs=1e-3)
    assert v["climb_m_s"] == pytest.approx(-1.5)
    station = FakeStation(telemetry=glide, truth=msg)
    assert Predicate({"truth.roll_deg": {"between": [29, 31]}}).holds(environment(station))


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
    assert st.links == [{"bit_error_rate": 1e-5}] and st.params[0].name == "GD_LOIT_RAD"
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
    assert [s["status"] for s in data["steps"]] == ["pass", "fail", "skipped"]
    assert "impossible altitude" in out.stdout and "FAIL" in out.stdout


def test_a_bad_sequence_file_exits_2_naming_step_and_field(tmp_path):
    seq = write(tmp_path, "steps:\n  - wait: 1\n  - wait: 1\n  - wait_until: {mode: GLIDE}\n    timeout_s: 0\n")
    out = sailplane_run(str(seq), cwd=tmp_path, timeout_s=60)
    assert out.returncode == 2
    assert "sequence.yaml: step 3 (wait_until): field 'timeout_s': must be > 0" in out.stderr
