"""An interrupted campaign leaves nothing running: SIGTERM to ``sailplane faults`` stops its
running case and that case's stack (plant, bridge, flight software), and says so.

Before, SIGTERM killed only the campaign's own process: its case processes ran their stacks to
the end unwatched (and Ctrl-C waited for every running case to finish)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

MATRIX = """
name: interrupt
seed: 1
defaults: {scenario: interactive, wall_guard_s: 300}
cases:
  - name: long
    duration_s: 3000
    steps:
      - {name: never, wait_until: {mode: SAFE}, timeout_s: 2900}
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != "Z"


def _wait_for(predicate, wall_s: float) -> bool:
    """Poll a condition of the outside world (files, processes) until it holds or ``wall_s`` passes."""
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.2)
    return predicate()


def test_sigterm_stops_the_campaign_its_running_case_and_the_cases_stack(tmp_path):
    (tmp_path / "m.yaml").write_text(MATRIX)
    campaign = subprocess.Popen([sys.executable, "-m", "gcs", "faults", str(tmp_path / "m.yaml"), "--jobs", "1",
                                 "--runs-dir", str(tmp_path / "runs")], cwd=tmp_path,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        procs = lambda: list((tmp_path / "runs").glob("*/*/processes.json"))  # noqa: E731
        assert _wait_for(lambda: bool(procs()) and "flight_sw" in procs()[0].read_text(), 120), "no stack started"
        pids = {name: p["pid"] for name, p in json.loads(procs()[0].read_text()).items() if isinstance(p, dict)}
        assert {"sitl", "bridge", "flight_sw"} <= set(pids) and all(_alive(p) for p in pids.values())
        campaign.send_signal(signal.SIGTERM)
        out, err = campaign.communicate(timeout=60)
        assert campaign.returncode == 130, (out[-2000:], err[-2000:])
        assert "interrupted" in err
        assert _wait_for(lambda: not any(_alive(p) for p in pids.values()), 20), \
            {n: p for n, p in pids.items() if _alive(p)}
    finally:
        if campaign.poll() is None:
            campaign.kill()
            campaign.wait()
