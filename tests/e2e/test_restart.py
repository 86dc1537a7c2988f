"""kill -9 of the flight software mid-flight, over the whole stack (examples/sequences/fsw_restart.yaml).

On the interactive scenario a mission, a parameter, an immediate and a time-tagged deep-space
command go up; the ``restart: flight_sw`` step holds the plant at 50 s of sim time, SIGKILLs the
flight-software process and starts it again; it resumes from ``--state-dir``. Checked from the
vehicle's own SAILPLANE_COMMAND_STATUS frames in the bridge's tlog and from its command log
``commands.jsonl``: every accepted command executed exactly once, including the one accepted
before the kill and due after it; mode, mission and parameter are those of before the kill.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocols.mavlink import dialect
from support.tlog import tlog_messages

ROOT = Path(__file__).resolve().parents[2]
SEQUENCE = ROOT / "examples" / "sequences" / "fsw_restart.yaml"
KILL_S, GLIDE_AT_S = 50.0, 75.0


@pytest.mark.timeout(300)
def test_kill_9_of_the_flight_software_loses_no_command_and_executes_none_twice(tmp_path):
    d = dialect()
    wall0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "gcs", "run", str(SEQUENCE), "--report", str(tmp_path / "report"),
                          "--runs-dir", str(tmp_path / "runs")], cwd=tmp_path, capture_output=True, text=True,
                         timeout=280)
    wall_s = time.monotonic() - wall0
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-3000:]
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["passed"], out.stdout[-4000:]
    run_dir = next((tmp_path / "runs").iterdir())

    # the launcher: one intended SIGKILL at the held step, a new process that resumed, a completed run
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["verdict"] == "completed", summary["reason"]
    (restart,) = summary["restarts"]
    assert restart["signal"] == "SIGKILL" and restart["old_signal"] == "SIGKILL" and restart["resuming"]
    assert restart["sim_time_s"] == pytest.approx(KILL_S, abs=0.01) and restart["pid"] != restart["old_pid"]
    assert json.loads((run_dir / "processes.json").read_text())["flight_sw"]["pid"] == restart["pid"]
    resumed = [json.loads(line) for line in (run_dir / "flight_sw.restart1.log").read_text().splitlines()
               if line.startswith('{"event": "resumed"')]
    assert [(e["mode"], e["nav_valid"]) for e in resumed] == [("LOITER", True)]  # the mode of before the kill

    # the station: three commands, each executed once
    cmds = {c["seq"]: c for c in report["commands"]}
    loiter, glide, mission = sorted(cmds)
    assert [cmds[s]["state"] for s in (loiter, glide, mission)] == ["executed"] * 3
    assert [cmds[s]["executions"] for s in (loiter, glide, mission)] == [1, 1, 1]

    # the vehicle's statuses on the wire: one execution time per seq; GLIDE accepted before the
    # kill and executed after it, at its tag
    received: dict[int, list[int]] = {}
    executed: dict[int, set[int]] = {}
    for msg in tlog_messages(run_dir / "flight.tlog"):
        if msg.get_type() != "SAILPLANE_COMMAND_STATUS" or msg.get_srcSystem() != 1:
            continue
        if msg.state == d.SAILPLANE_COMMAND_STATE_RECEIVED:
            received.setdefault(msg.seq, []).append(msg.time_usec)
        elif msg.state == d.SAILPLANE_COMMAND_STATE_EXECUTED:
            executed.setdefault(msg.seq, set()).add(msg.time_usec)
        else:
            pytest.fail(f"seq {msg.seq}: state {msg.state} on the wire")
    assert set(executed) == {loiter, glide, mission}
    assert all(len(times) == 1 for times in executed.values()), executed  # exactly once
    assert min(received[glide]) < KILL_S * 1e6
    assert next(iter(executed[glide])) == pytest.approx(GLIDE_AT_S * 1e6, abs=4000)
    assert next(iter(executed[loiter])) < KILL_S * 1e6 < next(iter(executed[mission]))

    # the vehicle's log: each seq once, executed, at the times the statuses say
    log = [json.loads(line) for line in (run_dir / "fsw_state" / "commands.jsonl").read_text().splitlines()]
    assert [(e["seq"], e["state"]) for e in log] == [(loiter, "executed"), (glide, "executed"),
                                                      (mission, "executed")]
    assert all({e["time_us"]} == executed[e["seq"]] for e in log)

    # parameter and mission of before the kill; cumulative figures over both processes
    state = json.loads((run_dir / "fsw_state" / "state.json").read_text())
    assert state["params"] == {"GD_LOIT_RAD": 900.0} and len(state["mission"]["items"]) == 2
    assert state["restarts"] == 1
    fin = summary["fsw"]
    assert fin["commands_executed"] == 3 and fin["commands_refused"] == 0 and fin["restarts"] == 1
    sim_s = report["sim_end_s"]
    assert sum(fin["mode_time_s"].values()) == pytest.approx(sim_s, abs=1.0)
    assert fin["mode_time_s"]["LOITER"] == pytest.approx(GLIDE_AT_S - next(iter(executed[loiter])) / 1e6, abs=0.1)
    print(f"fsw restart e2e: {sim_s:.0f} s sim in {wall_s:.1f} s wall")
