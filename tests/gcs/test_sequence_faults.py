"""Device failures and holds from the ground: the sensor_fault step and link's ``at`` (schema and
runner on a fake station), and Station.set_fault / hold / resume against the real plant process."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from types import SimpleNamespace

import pytest

from gcs.sequence import Sequence, SequenceError, json_schema, run_sequence, sensor_fault
from gcs.station import Station
from protocols.zenoh_net import SimHeld, encode_sim_held, free_tcp_endpoint
from sitl.minimal_client import run_minimal_client

WALL = 30.0  # wall guard of every wait on the real plant: only a dead plant hits it


# -- schema -------------------------------------------------------------------------------------

def test_a_sensor_fault_step_validates_and_takes_mavlink_names():
    seq = Sequence(steps=[
        {"sensor_fault": {"unit": "FAILURE_UNIT_SENSOR_GPS", "type": "FAILURE_TYPE_OFF", "at": 30}, "wait": False},
        {"sensor_fault": {"unit": "airspeed", "type": "wrong", "params": {"scale": 0.7, "bias": [1]}},
         "timeout_s": 5},
        {"link": {"light_time_s": 3}, "at": 12.5},
    ])
    a, b, c = (st.spec for st in seq.steps)
    assert [st.kind for st in seq.steps] == ["sensor_fault", "sensor_fault", "link"]
    assert (a.sensor_fault.unit, a.sensor_fault.type, a.sensor_fault.at, a.waits) == ("nav", "off", 30.0, False)
    assert b.sensor_fault.params == {"scale": 0.7, "bias": [1]} and b.waits and b.timeout_s == 5.0
    assert c.at == 12.5


@pytest.mark.parametrize("step, error", [
    ({"sensor_fault": {"unit": "mag", "type": "off"}},
     "step 1 (sensor_fault): field 'sensor_fault.unit': must be one of gyro, accel, baro, airspeed, nav"),
    ({"sensor_fault": {"unit": "gyro", "type": "broken"}},
     "step 1 (sensor_fault): field 'sensor_fault.type': must be one of ok, off, stuck"),
    ({"sensor_fault": {"type": "off"}}, "step 1 (sensor_fault): field 'sensor_fault.unit': is required"),
    ({"sensor_fault": {"unit": "gyro", "type": "off", "at": -2}},
     "field 'sensor_fault.at': must be a sim time >= 0 s, got -2"),
    ({"sensor_fault": {"unit": "gyro", "type": "wrong", "params": {"bias": "big"}}},
     "field 'sensor_fault.params.bias': must be a finite number or a list of them"),
    ({"sensor_fault": {"unit": "gyro", "type": "off", "when": 3}},
     "field 'sensor_fault.when': unknown field for 'sensor_fault' (allowed: at, params, type, unit)"),
    ({"sensor_fault": "gyro off"}, "field 'sensor_fault': must be {unit: UNIT, type: TYPE"),
    ({"sensor_fault": {"unit": "gyro", "type": "off"}, "wait": "yes"}, "field 'wait': must be true or false"),
    ({"link": {"light_time_s": 3}, "at": "later"}, "step 1 (link): field 'at': must be a sim time >= 0 s"),
])
def test_a_bad_sensor_fault_or_link_step_is_a_one_line_error(step, error):
    with pytest.raises(SequenceError) as err:
        Sequence(steps=[step])
    assert error in str(err.value), str(err.value)


def test_the_json_schema_has_the_sensor_fault_step_and_links_at():
    schema = json_schema()
    defs = schema["$defs"]
    fault = defs["SensorFault"]
    assert fault["additionalProperties"] is False and set(fault["required"]) == {"unit", "type"}
    assert {"nav", "FAILURE_UNIT_SENSOR_GPS"} <= set(fault["properties"]["unit"]["enum"])
    assert {"intermittent", "FAILURE_TYPE_OK"} <= set(fault["properties"]["type"]["enum"])
    assert set(defs["SensorFaultStep"]["properties"]) == {"name", "on_fail", "sensor_fault", "wait", "timeout_s"}
    assert "at" in defs["LinkStep"]["properties"]


# -- runner on a fake station -----------------------------------------------------------------------

@dataclass
class FakeFault:
    unit: str
    type: str
    at_s: float | None
    state: str = "sent"
    reason: str | None = None
    ack_time_us: int | None = None

    @property
    def done(self) -> bool:
        return self.state in ("applied", "rejected")


@dataclass
class FaultStation:
    """Sim time in 20 ms ticks; the 'plant' schedules at once and applies at ``at_s``."""

    rejection: str | None = None
    sim_time_us: int = 0
    fault_requests: list = field(default_factory=list)

    def set_fault(self, unit, type, at_s=None, params=None):
        rec = FakeFault(unit, type, at_s)
        self.fault_requests.append(rec)
        return rec

    def _tick(self) -> None:
        self.sim_time_us += 20_000
        for r in self.fault_requests:
            if r.state == "sent":
                r.state, r.reason = ("rejected", self.rejection) if self.rejection else ("scheduled", None)
            if r.state == "scheduled" and self.sim_time_us >= (r.at_s or 0) * 1e6:
                r.state, r.ack_time_us = "applied", self.sim_time_us

    def wait_until(self, predicate, timeout_sim_s, *, wall_guard_s=None) -> bool:
        end = None if timeout_sim_s is None else self.sim_time_us + int(timeout_sim_s * 1e6)
        while not predicate(self):
            if end is not None and self.sim_time_us >= end:
                return False
            self._tick()
        return True


def test_the_step_passes_when_applied_and_its_timeout_counts_from_at():
    st = FaultStation()
    res = sensor_fault(st, "nav", "off", at_s=100.0, timeout_s=1.0)
    assert res.passed and res.detail == "nav off at 100 s: applied by the plant at t=100.000 s"
    assert res.ended_s == pytest.approx(100.0)
    early = sensor_fault(st, "gyro", "stuck", at_s=200.0, wait=False)
    assert early.passed and early.detail == "gyro stuck at 200 s: scheduled by the plant" and early.ended_s < 101


def test_the_step_fails_quoting_the_plants_reason_and_the_report_lists_the_faults():
    st = FaultStation(rejection="fault/set: param 'delay_s': must be > 0 and <= 60, got 100")
    seq = Sequence(steps=[{"sensor_fault": {"unit": "gyro", "type": "delayed", "params": {"delay_s": 100}}}])
    report = run_sequence(seq, st)
    step = report.steps[0]
    assert not report.passed and step.kind == "sensor_fault"
    assert step.detail == ("gyro delayed delay_s=100: rejected by the plant: "
                           "fault/set: param 'delay_s': must be > 0 and <= 60, got 100")


# -- the station against the real plant --------------------------------------------------------------

def test_a_held_plant_keeps_the_stations_dead_stack_guard_quiet():
    station = Station(free_tcp_endpoint())  # not started: only its bookkeeping is used
    try:
        station._clock_wall = 0.0
        station._on_sim_held(SimpleNamespace(payload=encode_sim_held(SimHeld("h9", "held", None, 5))))
        assert station.held and station._clock_wall > 0.0
        station._on_sim_held(SimpleNamespace(payload=encode_sim_held(SimHeld("r9", "resumed", None, 5))))
        assert not station.held
    finally:
        station.close()


def test_faults_holds_and_timed_link_changes_through_the_station(tmp_path):
    endpoint = free_tcp_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "sitl", "run", "--hil", "tcp:127.0.0.1:0", "--radio",
                             "tcp:127.0.0.1:0", "--zenoh-listen", endpoint, "--duration", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    station = Station(endpoint, resend_s=0.1)
    gate = threading.Event()  # until the first answer, the client paces the plant (~100 steps per wall s)

    def pace(stamp: int) -> tuple[float, float, float]:
        if not gate.is_set():
            gate.wait(0.01)
        return (0.0, 0.0, 0.0)

    client = None
    try:
        hil = json.loads(proc.stdout.readline())["hil"]
        station.start()
        client = threading.Thread(target=run_minimal_client, args=(hil, 10**9), kwargs={"script": pace},
                                  daemon=True)
        client.start()
        hold = station.hold(1.0)
        assert station.wait_until(lambda s: hold.state != "sent", None, wall_guard_s=WALL)
        gate.set()
        assert station.wait_until(lambda s: hold.done, None, wall_guard_s=WALL)
        assert (hold.state, hold.ack_time_us) == ("held", 1_000_000) and station.held
        assert station.wait_until(lambda s: s.sim_time_us == 1_000_000, None, wall_guard_s=WALL)
        off = station.set_fault("FAILURE_UNIT_SENSOR_BARO", "off")  # handled at the held step
        bad = station.set_fault("gyro", "slow", params={"divisor": 1})
        assert station.wait_until(lambda s: off.done and bad.done, None, wall_guard_s=WALL)
        assert (off.unit, off.state, off.ack_time_us) == ("baro", "applied", 1_000_000)
        assert bad.state == "rejected" and bad.reason == \
            "fault/set: param 'divisor': must be an integer in [2, 10000], got 1"
        resumed = station.resume(wait=True, wall_guard_s=WALL)
        assert resumed.state == "resumed" and not station.held
        seq = Sequence(steps=[
            {"sensor_fault": {"unit": "airspeed", "type": "wrong", "at": 2.0}},
            {"link": {"light_time_s": 0.5}, "at": 3.0},
            {"sensor_fault": {"unit": "nav", "type": "off", "at": 3.5}, "wait": False},
        ])
        report = run_sequence(seq, station, wall_guard_s=WALL)
        assert report.passed, report.table()
        assert [s.detail for s in report.steps] == [
            "airspeed wrong at 2 s: applied by the plant at t=2.000 s",
            "light_time_s=0.5 at 3 s: applied by the plant at t=3.000 s",
            "nav off at 3.5 s: scheduled by the plant"]
        assert [f["applied_s"] for f in report.info["faults"]] == [1.0, None, 2.0, None]
        out, err = proc.communicate(timeout=WALL)
        assert proc.returncode == 0, err
    finally:
        station.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    summary = json.loads(out.strip().splitlines()[-1])
    faults = summary["faults"]
    assert (faults["applied"], faults["rejected"]) == (3, 1)
    assert [(f["unit"], f["type"], f["since_s"]) for f in faults["active"]] == [
        ("baro", "off", 1.0), ("airspeed", "wrong", 2.0), ("nav", "off", 3.5)]
    assert summary["radio"]["changes"]["last"]["time_us"] == 3_000_000
    assert summary["stats"]["holds"] == 1
