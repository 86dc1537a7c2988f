"""Deep-space commanding over the orbiter relay, the whole stack: 180 s one-way light time, passes.

The shipped relay scenario with its light time cut from 12.5 min to 3 min (the suite's time
budget; 12.5 min of light time is the ``light12.5min`` case of the default fault matrix,
``examples/faults/default.yaml``) and a sequence of the same shape as ``relay_latency.yaml``: two
time-tagged SET_MODE commands (LOITER at 240 s, GLIDE at 260 s of sim time) go up at once,
through the orbiter during its 03:00 pass; each must execute exactly once and in order —
from the station's CommandRecords and from the vehicle's own SAILPLANE_COMMAND_STATUS frames
in the bridge's tlog — nothing can come back before two light times, and the sequence's
waits run in sim time. After the pass (it closes at 540 s) the vehicle is out of contact and
must keep its mode past the link-loss margin: the launcher gives it the relay's contact plan
(``MODE_LINK_GAP_S``, 12 Mars hours less a pass), so SAFE waits for a pass that brings nothing.
The margin ``MODE_LOSS_S`` is cut from 300 s to 30 s here (the suite's time budget: the old rule,
SAFE ``MODE_LOSS_S`` after the last contact, then fires at ~575 s instead of ~845 s), and the
run goes on to 600 s of sim time to show it, from the flight software's own ``finished`` record
(the ground hears nothing between passes).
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
SCENARIO = ROOT / "examples" / "scenarios" / "relay.toml"
LIGHT_TIME_S = 180.0
PASS_END_S = 540.0  # the 03:00 pass: 60-540 s of sim time
LOSS_MARGIN_S = 30.0  # MODE_LOSS_S for this run (shipped: 300 s)
PAST_OLD_SAFE_S = PASS_END_S + 5.0 + LOSS_MARGIN_S + 25.0  # + RAD_LOSS_S + MODE_LOSS_S + a margin
SEQUENCE = f"""
name: relay_latency_3min
duration_s: 900
wall_guard_s: 600
steps:
  - name: link stats
    wait_until: {{one_way_latency_s: {{ge: {LIGHT_TIME_S - 1:g}}}}}
    timeout_s: 30
  - name: LOITER at 240 s
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [LOITER]
    at: 240
    id: loiter
    wait: false
  - name: GLIDE at 260 s
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [GLIDE]
    at: 260
    id: glide
    wait: false
  - name: nothing back before two light times
    check_never: {{any: [{{command.loiter: executed}}, {{command.glide: executed}}]}}
    window_s: {2 * LIGHT_TIME_S:g}
  - name: both executed
    wait_until: {{command.loiter: executed, command.glide: executed}}
    timeout_s: 400
  - name: GLIDE seen on the ground
    wait_until: {{mode: GLIDE}}
    timeout_s: 300
  - name: out of contact past the old link-loss limit
    wait_until: {{in_contact: false, sim_time_s: {{ge: {PAST_OLD_SAFE_S:g}}}}}
    timeout_s: 600
"""
WALL_BOUND_S = 300.0  # a guard; the real check is sim time running ahead of wall time


def _scenario(tmp_path: Path) -> Path:
    """relay.toml with a 3-min light time (its airframe path made absolute)."""
    text = SCENARIO.read_text()
    assert "light_time_s = 750.0" in text and 'airframe = "../airframes/' in text
    text = text.replace("light_time_s = 750.0", f"light_time_s = {LIGHT_TIME_S}")
    text = text.replace('airframe = "../airframes/', f'airframe = "{SCENARIO.parent.parent / "airframes"}/')
    assert "[flight_software.params]\n" in text
    text = text.replace("[flight_software.params]\n", f"[flight_software.params]\nMODE_LOSS_S = {LOSS_MARGIN_S}\n")
    path = tmp_path / "relay_3min.toml"
    path.write_text(text)
    return path


@pytest.mark.timeout(int(WALL_BOUND_S) + 60)
def test_relay_sequence_time_tagged_commands_execute_once_in_order_in_sim_time(tmp_path):
    d = dialect()
    wall0 = time.monotonic()
    sequence = tmp_path / "relay_3min.yaml"
    sequence.write_text(SEQUENCE)
    out = subprocess.run([sys.executable, "-m", "gcs", "run", str(sequence), "--scenario", str(_scenario(tmp_path)),
                          "--report", str(tmp_path / "report"), "--runs-dir", str(tmp_path / "runs")], cwd=tmp_path, capture_output=True, text=True,
                         timeout=WALL_BOUND_S + 30)
    wall_s = time.monotonic() - wall0
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-3000:]
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["passed"]

    # the station's records: both executed, once each, LOITER before GLIDE on the vehicle's clock
    cmds = report["commands"]
    assert [c["state"] for c in cmds] == ["executed", "executed"]
    assert [c["params"][0] for c in cmds] == [d.SAILPLANE_MODE_LOITER, d.SAILPLANE_MODE_GLIDE]
    assert [c["executions"] for c in cmds] == [1, 1]
    assert [c["vehicle_execute_at_s"] for c in cmds] == pytest.approx([240.0, 260.0], abs=0.05)
    for c in cmds:  # nothing can come back before a light time after execution
        assert c["times_s"]["executed"] > c["vehicle_execute_at_s"] + LIGHT_TIME_S

    # the vehicle's statuses as they crossed the bridge: one execution time per seq, in order
    run_dir = next((tmp_path / "runs").iterdir())
    executed: dict[int, set[int]] = {}
    last_executed = []
    for msg in tlog_messages(run_dir / "flight.tlog"):
        if msg.get_type() != "SAILPLANE_COMMAND_STATUS" or msg.get_srcSystem() != 1:
            continue
        if msg.state == d.SAILPLANE_COMMAND_STATE_EXECUTED:
            executed.setdefault(msg.seq, set()).add(msg.time_usec)
        last_executed.append(msg.last_executed_seq)
    seqs = [c["seq"] for c in cmds]
    assert set(executed) == set(seqs)
    assert all(len(times) == 1 for times in executed.values())  # executed exactly once
    t_loiter, t_glide = (next(iter(executed[s])) for s in seqs)
    assert t_loiter < t_glide  # in order, on the vehicle's clock
    assert seqs[1] in last_executed  # the vehicle's last executed seq ends on the GLIDE command

    # between passes the vehicle kept its mode (old rule: SAFE MODE_LOSS_S after the pass closed)
    argv = json.loads((run_dir / "processes.json").read_text())["flight_sw"]["argv"]
    assert "MODE_LINK_GAP_S=43908.0" in argv  # the contact plan, derived from the scenario's [link]
    finished = [json.loads(line) for line in (run_dir / "flight_sw.log").read_text().splitlines()
                if line.startswith("{") and '"finished"' in line]
    assert len(finished) == 1, finished
    assert report["sim_end_s"] >= PAST_OLD_SAFE_S
    assert finished[0]["mode"] == "GLIDE" and finished[0]["mode_time_s"].get("SAFE", 0.0) == 0.0, finished[0]

    # the waits ran in sim time: far more sim than wall time
    sim_s = report["sim_end_s"] - report["sim_start_s"]
    assert sim_s > 2 * LIGHT_TIME_S + 100.0
    assert wall_s < WALL_BOUND_S, f"{sim_s:.0f} s sim took {wall_s:.0f} s wall"
    # a wait on the wall clock would take at least its sim seconds of wall time (a speed figure
    # is the benchmark's job, not this test's: a loaded machine runs slower)
    assert report["wall_s"] < sim_s
