"""The example sequences over the whole stack, launched by ``sailplane run`` or attached to a
running ``sailplane up`` with ``--connect``; checked on what crossed the ground bridge."""

from __future__ import annotations

import json
import math
import re
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from protocols.mavlink import dialect
from support.tlog import tlog_messages

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples" / "sequences"
SAILPLANE = shutil.which("sailplane", path=str(Path(sys.executable).parent)) or "sailplane"
MARS_RADIUS_M = 3_389_500.0


@dataclass
class SequenceRun:
    proc: subprocess.CompletedProcess
    report: dict | None  # report.json, if written
    msgs: list  # the frames in the run's tlog (its bridge's), decoded


def sailplane_run(tmp_path: Path, sequence: Path, *extra: str, name: str = "run",
                  timeout_s: float = 280.0) -> SequenceRun:
    """``sailplane run SEQUENCE`` with its report and run folder under ``tmp_path/name``."""
    report_dir, runs_dir = tmp_path / name / "report", tmp_path / name / "runs"
    proc = subprocess.run([sys.executable, "-m", "gcs", "run", str(sequence), *extra, "--report", str(report_dir),
                           "--runs-dir", str(runs_dir)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=timeout_s)
    report_file = report_dir / "report.json"
    report = json.loads(report_file.read_text()) if report_file.exists() else None
    run_dirs = list(runs_dir.iterdir()) if runs_dir.exists() else []
    return SequenceRun(proc, report, tlog_messages(run_dirs[0] / "flight.tlog") if run_dirs else [])


def start_up(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    """``sailplane up --headless`` on the interactive scenario; the process and its Zenoh endpoint."""
    up = subprocess.Popen([SAILPLANE, "up", "--scenario", "interactive", "--headless", *extra,
                           "--runs-dir", str(tmp_path / "up"), "--endpoint", "udp:127.0.0.1:9"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = up.stdout.readline()
    match = re.search(r"zenoh (tcp/127\.0\.0\.1:\d+)", line)
    if match is None:
        up.kill()
        up.wait()
        raise AssertionError(f"sailplane up printed {line!r}")
    return up, match.group(1)


def distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Local flat-Mars distance between two lat/lon points in degrees (a few km apart)."""
    dn = math.radians(lat2 - lat1) * MARS_RADIUS_M
    de = math.radians(lon2 - lon1) * MARS_RADIUS_M * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


@pytest.mark.timeout(300)
def test_mission_upload_sequence_flies_the_uploaded_legs(tmp_path):
    run = sailplane_run(tmp_path, EXAMPLES / "mission_upload.yaml")
    assert run.proc.returncode == 0, run.proc.stdout[-3000:] + run.proc.stderr[-3000:]
    assert run.report["passed"] and [s["status"] for s in run.report["steps"]] == ["pass"] * 7

    d = dialect()
    msgs = run.msgs
    # the ground's upload crossed the bridge: the four items, in order, as MISSION_ITEM_INT
    up = [m for m in msgs if m.get_type() == "MISSION_ITEM_INT" and m.get_srcSystem() != 1]
    by_seq = {m.seq: m for m in up}
    assert sorted(by_seq) == [0, 1, 2, 3]
    waypoints = [(by_seq[i].x * 1e-7, by_seq[i].y * 1e-7) for i in range(4)]
    assert waypoints[0] == pytest.approx((-5.35, 137.80), abs=1e-6)
    assert any(m.get_type() == "MISSION_ACK" and m.get_srcSystem() == 1
               and m.type == d.MAV_MISSION_ACCEPTED for m in msgs)
    # the vehicle's telemetry: when its current item advances past waypoint k it is within the
    # 200 m acceptance radius of waypoint k (plus what it flies between two position reports)
    position = None
    advanced = {}
    last_seq = None
    for m in msgs:
        if m.get_srcSystem() != 1:
            continue
        if m.get_type() == "GLOBAL_POSITION_INT":
            position = (m.lat * 1e-7, m.lon * 1e-7)
        elif m.get_type() == "MISSION_CURRENT":
            if last_seq is not None and m.seq > last_seq and position is not None:
                advanced[last_seq] = distance_m(*position, *waypoints[last_seq])
            last_seq = m.seq
    assert set(advanced) >= {0, 1}, advanced
    assert advanced[0] < 260 and advanced[1] < 260, advanced


SHORT_SEQUENCE = """\
name: attached
duration_s: 600
wall_guard_s: 120
steps:
  - name: reach GLIDE
    wait_until: {mode: GLIDE}
    timeout_s: 120
  - name: loiter radius
    set_param: {name: GD_LOIT_RAD, value: 1300}
    timeout_s: 10
  - name: LOITER
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [LOITER]
    expect: executed
    timeout_s: 20
  - name: in LOITER
    wait_until: {mode: LOITER}
    timeout_s: 20
"""


@pytest.mark.timeout(300)
def test_run_attaches_to_a_running_up_with_connect_and_leaves_it_running(tmp_path):
    seq = tmp_path / "attached.yaml"
    seq.write_text(SHORT_SEQUENCE)
    up, zenoh = start_up(tmp_path)
    try:
        run = sailplane_run(tmp_path, seq, "--connect", zenoh, timeout_s=240)
        assert run.proc.returncode == 0, run.proc.stdout[-3000:] + run.proc.stderr[-3000:]
        assert f"attached to {zenoh}" in run.proc.stdout
        assert up.poll() is None, "the attached run must leave the stack running"
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=60)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert up.returncode == 0
    report = run.report
    assert report["passed"] and report["connect"] == zenoh
    assert [c["state"] for c in report["commands"]] == ["executed"]

    # the run's own bridge logged its traffic into the run folder: the command went up there,
    # the vehicle's status for it and the new parameter value came back
    d = dialect()
    msgs = run.msgs
    seq_no = report["commands"][0]["seq"]
    assert any(m.get_type() == "SAILPLANE_COMMAND" and m.seq == seq_no for m in msgs)
    assert any(m.get_type() == "SAILPLANE_COMMAND_STATUS" and m.seq == seq_no
               and m.state == d.SAILPLANE_COMMAND_STATE_EXECUTED for m in msgs)
    assert any(m.get_type() == "PARAM_VALUE" and m.param_id.rstrip("\x00") == "GD_LOIT_RAD"
               and m.param_value == pytest.approx(1300) for m in msgs)
    # and the stack's own run folder is intact, stopped by the signal
    (up_dir,) = list((tmp_path / "up").iterdir())
    assert json.loads((up_dir / "summary.json").read_text())["stopped_by"] == "signal"


@pytest.mark.timeout(400)
def test_soaring_commanded_from_the_ground_engages_and_gains(tmp_path):
    run = sailplane_run(tmp_path, EXAMPLES / "soar_shear.yaml", timeout_s=380)
    assert run.proc.returncode == 0, run.proc.stdout[-3000:] + run.proc.stderr[-3000:]
    assert run.report["passed"] and [c["state"] for c in run.report["commands"]] == ["executed"]

    d = dialect()
    msgs = run.msgs
    # up: the deep-space soaring command with its parameters; down: executed, once
    (cmd,) = {m.seq: m for m in msgs if m.get_type() == "SAILPLANE_COMMAND"}.values()
    assert cmd.command == d.MAV_CMD_SAILPLANE_DYNAMIC_SOARING
    assert (cmd.param1, cmd.param2, cmd.param3, cmd.param4) == pytest.approx((1, 0.01, 30, 8000))
    assert math.isnan(cmd.param5)
    statuses = [m for m in msgs if m.get_type() == "SAILPLANE_COMMAND_STATUS" and m.seq == cmd.seq]
    assert any(m.state == d.SAILPLANE_COMMAND_STATE_EXECUTED and m.result == d.MAV_RESULT_ACCEPTED
               for m in statuses)
    # the vehicle said why it engaged, and its soaring summaries count cycles and gains
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any("soaring armed" in t for t in texts) and any("mode SOAR: planned gain" in t for t in texts)
    soar = [m for m in msgs if m.get_type() == "SOARING_STATUS" and m.mode == d.SAILPLANE_MODE_SOAR]
    assert soar and max(m.cycle_index for m in soar) >= 2
    assert all(m.planned_gain > 0 for m in soar)
    last = soar[-1]
    assert last.measured_gain > 0 and 0.0 <= last.cycle_phase < 1.0
    assert last.wind_gradient == pytest.approx(0.023, rel=0.1)
    # the plans ran in the flight software's worker process, off the step: the first and a
    # re-plan per cycle, each taken at its due time (lockstep: none late), none failed
    (run_dir,) = (tmp_path / "run" / "runs").iterdir()
    fsw_log = (run_dir / "flight_sw.log").read_text().splitlines()
    (finished,) = [json.loads(line) for line in fsw_log if line.startswith('{"event": "finished"')]
    off = finished["offload"]
    assert off["requested"] >= 1 + max(m.cycle_index for m in soar), off
    assert off["taken"] >= off["requested"] - 1 and off["by_what"]["soaring plan"] == 1, off
    assert (off["failed"], off["late"], off["worker_lost"]) == (0, 0, 0), off


COMMAND_SEQUENCE = """\
name: signed
duration_s: 600
wall_guard_s: 120
steps:
  - name: reach GLIDE
    wait_until: {mode: GLIDE}
    timeout_s: 120
  - name: LOITER
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [LOITER]
    expect: executed
    timeout_s: 15
"""


@pytest.mark.timeout(300)
def test_a_vehicle_with_a_signing_key_executes_signed_commands_only(tmp_path):
    key = tmp_path / "uplink.key"
    assert subprocess.run([sys.executable, "-m", "protocols", "--new-key", str(key)]).returncode == 0
    seq = tmp_path / "signed.yaml"
    seq.write_text(COMMAND_SEQUENCE)
    up, zenoh = start_up(tmp_path, "--signing-key", str(key))
    try:
        unsigned = sailplane_run(tmp_path, seq, "--connect", zenoh, "--no-signing", name="unsigned", timeout_s=200)
        signed = sailplane_run(tmp_path, seq, "--connect", zenoh, "--signing-key", str(key), name="signed",
                               timeout_s=200)
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=60)
    assert signed.proc.returncode == 0, signed.proc.stdout[-3000:] + signed.proc.stderr[-3000:]
    assert unsigned.proc.returncode == 1, unsigned.proc.stdout[-3000:]
    bad, good = unsigned.report, signed.report
    assert [s["status"] for s in bad["steps"]] == ["pass", "fail"]
    assert bad["commands"][0]["state"] == "radiated" and bad["commands"][0]["sends"] >= 2
    assert good["commands"][0]["state"] == "executed"
    # what crossed the bridges: the unsigned frames and the vehicle's complaint; signed ones
    unsigned_msgs = unsigned.msgs
    assert all(not m._signed and m.get_msgbuf()[2] & 1 == 0
               for m in unsigned_msgs if m.get_type() == "SAILPLANE_COMMAND")
    assert any(m.get_type() == "STATUSTEXT" and "uplink frames: unsigned" in m.text for m in unsigned_msgs)
    signed_msgs = signed.msgs
    cmds = [m for m in signed_msgs if m.get_type() == "SAILPLANE_COMMAND"]
    assert cmds and all(m.get_msgbuf()[2] & 1 for m in cmds)


DTE_LIGHT_TIME_S = 60.0


@pytest.mark.timeout(300)
def test_dte_sequence_status_comes_back_in_two_light_times_on_a_plan_that_fits(tmp_path):
    """examples/sequences/dte_telemetry_plan.yaml on the shipped dte scenario with its light time
    cut from 750 s to 60 s (the suite's time budget; the shipped one passes the same way,
    docs/link.md): the deep-space command's status arrives two light times after it was sent,
    plus seconds, because the telemetry plan fits the 2 kbps downlink; no frame is dropped from
    a full queue."""
    shipped = ROOT / "examples" / "scenarios" / "dte.toml"
    text = shipped.read_text()
    assert "light_time_s = 750.0" in text and 'airframe = "../airframes/' in text
    text = text.replace("light_time_s = 750.0", f"light_time_s = {DTE_LIGHT_TIME_S}")
    text = text.replace('airframe = "../airframes/', f'airframe = "{shipped.parent.parent / "airframes"}/')
    scenario = tmp_path / "dte_60s.toml"
    scenario.write_text(text)
    # 200 s of sim: two light times and a short queue fit; a vehicle whose telemetry floods
    # the 2 kbps link (RAD_DL_BPS = 0) has its status still queued then, and the run fails
    run = sailplane_run(tmp_path, EXAMPLES / "dte_telemetry_plan.yaml", "--scenario", str(scenario),
                        "--duration", "200")
    assert run.proc.returncode == 0, run.proc.stdout[-3000:] + run.proc.stderr[-3000:]
    (cmd,) = run.report["commands"]
    assert cmd["state"] == "executed"
    round_trip_s = cmd["times_s"]["executed"] - cmd["times_s"]["radiated"]
    assert round_trip_s < 2 * (DTE_LIGHT_TIME_S + 1.0) + 10.0, cmd["times_s"]
    (run_dir,) = list((tmp_path / "run" / "runs").iterdir())
    down = json.loads((run_dir / "summary.json").read_text())["plant"]["radio"]["down"]
    assert down["dropped"]["queue_full"] == 0, down
    # the plan was told at boot and again when the command changed it (TLM_PLAN, 0x0110)
    plan_events = [m for m in run.msgs if m.get_type() == "SAILPLANE_EVENT" and m.event_id == 0x0110]
    assert len({m.sequence for m in plan_events}) >= 2
