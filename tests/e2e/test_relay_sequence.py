"""The relay-latency sequence over the whole stack: 750 s one-way light time with passes.

Two time-tagged SET_MODE commands (LOITER at 780 s, GLIDE at 800 s of sim time) go up at
once; each must execute exactly once and in order — from the station's CommandRecords and
from the vehicle's own SAILPLANE_COMMAND_STATUS frames in the bridge's tlog — and the
sequence's waits run in sim time: ~1650 s of flight in a few minutes of wall time.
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
SEQUENCE = ROOT / "examples" / "sequences" / "relay_latency.yaml"
WALL_BOUND_S = 480.0  # a guard; the real check is sim time running ahead of wall time


@pytest.mark.timeout(int(WALL_BOUND_S) + 60)
def test_relay_sequence_time_tagged_commands_execute_once_in_order_in_sim_time(tmp_path):
    d = dialect()
    wall0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "gcs", "run", str(SEQUENCE), "--report", str(tmp_path / "report"),
                          "--runs-dir", str(tmp_path / "runs")], cwd=tmp_path, capture_output=True, text=True,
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
    assert [c["vehicle_execute_at_s"] for c in cmds] == pytest.approx([780.0, 800.0], abs=0.05)
    for c in cmds:  # nothing can come back before two light times (750 s each way)
        assert c["times_s"]["executed"] > c["vehicle_execute_at_s"] + 750.0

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

    # the waits ran in sim time: far more sim than wall time
    sim_s = report["sim_end_s"] - report["sim_start_s"]
    assert sim_s > 1550.0
    assert wall_s < WALL_BOUND_S, f"{sim_s:.0f} s sim took {wall_s:.0f} s wall"
    assert report["wall_s"] < sim_s / 3
