"""The launcher supervises: a child that dies ends the run as failed, named, and no child
outlives the launcher. ``sailplane up`` (and ``sailplane run``, which launches the same
stack) on the interactive scenario; the children found in /proc, and in the run's ``processes.json``."""

from __future__ import annotations

import json
import re
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from support import procs
from support.procs import alive, children_of

SAILPLANE = shutil.which("sailplane", path=str(Path(sys.executable).parent)) or "sailplane"
CHILDREN = ("sitl", "flight_sw", "bridge")
MODULES = {"sitl": "sitl", "flight_sw": "flight_sw", "gcs.bridge": "bridge"}  # python -m MODULE -> name
GONE_WITHIN_S = 10.0  # wall seconds for a child to be gone once it should be (a loaded 2-core machine)


def wait_gone(pids: list[int], within_s: float = GONE_WITHIN_S) -> list[int]:
    return procs.wait_gone(pids, within_s)


def children_by_name(pid: int) -> dict[str, int]:
    """The launcher's children from /proc, named by the module they run (``python -m MODULE``)."""
    out = {}
    for child in children_of(pid):
        try:
            argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"-m" in argv and (module := argv[argv.index(b"-m") + 1].decode()) in MODULES:
            out[MODULES[module]] = child
    return out


class Launched:
    """A ``sailplane`` launcher process whose stdout lines are collected by a thread."""

    def __init__(self, argv: list[str], runs_dir: Path) -> None:
        self.runs_dir = runs_dir
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self.lines.append("<eof>")
            self._cond.notify_all()

    def wait_line(self, prefix: str, timeout_s: float = 180.0) -> str:
        with self._cond:
            ok = self._cond.wait_for(lambda: any(l.startswith((prefix, "<eof>")) for l in self.lines), timeout_s)
            line = next((l for l in self.lines if l.startswith((prefix, "<eof>"))), None)
        assert ok and line is not None and line != "<eof>", (
            f"no line starting {prefix!r}: {self.lines[-20:]} {self.stderr_so_far()}")
        return line

    def wait_sim_time(self, min_s: float, timeout_s: float = 180.0) -> str:
        """The first console line ``t=   T s ...`` with T > min_s (the first one can be at 0.0 s:
        the plant's first clock sample is its step 0)."""
        def past(l: str) -> bool:
            return l.startswith("t=") and float(l[2:].split()[0]) > min_s

        with self._cond:
            ok = self._cond.wait_for(lambda: any(past(l) or l == "<eof>" for l in self.lines), timeout_s)
            line = next((l for l in self.lines if past(l) or l == "<eof>"), None)
        assert ok and line is not None and line != "<eof>", (
            f"no console line past {min_s} s: {self.lines[-20:]} {self.stderr_so_far()}")
        return line

    def stderr_so_far(self) -> str:
        return "" if self.proc.poll() is None else (self.proc.stderr.read() if self.proc.stderr else "")

    @property
    def run_dir(self) -> Path:
        (run_dir,) = list(self.runs_dir.iterdir())
        return run_dir

    def children(self) -> dict[str, int]:
        return children_by_name(self.proc.pid)

    def recorded_pids(self) -> dict[str, int]:
        """The pids the launcher wrote to the run's processes.json."""
        table = json.loads((self.run_dir / "processes.json").read_text())
        return {name: entry["pid"] for name, entry in table.items()}

    def finish(self, timeout_s: float = 120.0) -> tuple[int, str, dict]:
        """Exit status, stderr and summary.json once the launcher exits by itself."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the launcher did not end the run within {timeout_s:g} s: {self.lines[-5:]}")
        self._reader.join(10)
        err = self.proc.stderr.read() if self.proc.stderr else ""
        return self.proc.returncode, err, json.loads((self.run_dir / "summary.json").read_text())

    def cleanup(self, pids: list[int]) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for pid in pids:  # the children a broken launcher left behind, by their pids
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def launch_up(tmp_path: Path) -> Launched:
    """``sailplane up`` on the interactive scenario, running long enough never to end by itself."""
    runs = tmp_path / "runs"
    return Launched([SAILPLANE, "up", "--scenario", "interactive", "--duration", "900", "--headless",
                     "--console-interval", "1", "--runs-dir", str(runs), "--endpoint", "udp:127.0.0.1:9"], runs)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("victim", CHILDREN)
def test_a_child_killed_fails_the_run_naming_it_and_the_others_are_stopped(tmp_path, victim):
    up = launch_up(tmp_path)
    pids: dict[str, int] = {}
    try:
        up.wait_sim_time(0.0)  # all three ready and telemetry flowing: sim time has advanced
        pids = up.children()
        assert set(pids) == set(CHILDREN)
        os.kill(pids[victim], signal.SIGKILL)
        code, err, summary = up.finish()
    finally:
        up.cleanup(list(pids.values()))
    assert code == 1, err
    assert summary["verdict"] == "failed" and summary["stopped_by"] == "failure"
    failure = summary["failure"]
    assert failure["process"] == victim and failure["pid"] == pids[victim]
    assert failure["signal"] == "SIGKILL" and failure["exit_status"] is None and failure["during"] == "run"
    assert failure["sim_time_s"] > 0
    assert summary["error"] == failure["reason"]
    assert f"{victim} was killed by SIGKILL at sim time" in err
    assert summary["processes"][victim]["signal"] == "SIGKILL"
    assert wait_gone(list(pids.values())) == []
    assert up.recorded_pids() == pids
    # the survivors were stopped by the launcher, not left to fail on their own
    for name in set(CHILDREN) - {victim}:
        assert summary["processes"][name]["signal"] != "SIGKILL", summary["processes"]


@pytest.mark.timeout(300)
def test_no_child_outlives_a_killed_launcher(tmp_path):
    up = launch_up(tmp_path)
    pids: dict[str, int] = {}
    try:
        up.wait_line("run ")
        pids = up.children()
        assert set(pids) == set(CHILDREN) and all(alive(p) for p in pids.values())
        up.proc.send_signal(signal.SIGKILL)
        up.proc.wait(timeout=30)
        assert wait_gone(list(pids.values())) == [], {n: alive(p) for n, p in pids.items()}
        assert up.recorded_pids() == pids
    finally:
        up.cleanup(list(pids.values()))


LONG_WAIT = """\
name: long wait
duration_s: 900
wall_guard_s: 200
steps:
  - name: reach GLIDE
    wait_until: {mode: GLIDE}
    timeout_s: 120
  - name: wait
    wait: 800
"""


@pytest.mark.timeout(300)
def test_sailplane_run_fails_at_once_when_the_flight_software_dies(tmp_path):
    seq = tmp_path / "long_wait.yaml"
    seq.write_text(LONG_WAIT)
    runs = tmp_path / "runs"
    run = Launched([SAILPLANE, "run", str(seq), "--runs-dir", str(runs)], runs)
    pids: dict[str, int] = {}
    try:
        run.wait_line("[t=")  # the first step passed: the stack is up and flying
        pids = run.children()
        os.kill(pids["flight_sw"], signal.SIGKILL)
        code, err, summary = run.finish()
    finally:
        run.cleanup(list(pids.values()))
    assert code == 1, err
    assert "flight_sw was killed by SIGKILL" in err
    assert summary["verdict"] == "failed" and summary["failure"]["process"] == "flight_sw"
    report = json.loads((run.run_dir / "report.json").read_text())
    assert not report["passed"] and report["failure"]["signal"] == "SIGKILL"
    # the launcher ended the wait (it closed the station), not the station's guard against a stalled clock
    (wait,) = [s for s in report["steps"] if s["name"] == "wait"]
    assert wait["status"] == "fail" and "station closed" in wait["detail"], wait
    assert wait_gone(list(pids.values())) == []


@pytest.mark.timeout(300)
def test_an_attached_run_fails_at_once_when_its_own_bridge_dies(tmp_path):
    """``sailplane run --connect`` starts one process of its own, the bridge: it is watched too."""
    seq = tmp_path / "long_wait.yaml"
    seq.write_text(LONG_WAIT)
    up = launch_up(tmp_path)
    pids: dict[str, int] = {}
    run = None
    try:
        zenoh = re.search(r"zenoh (tcp/127\.0\.0\.1:\d+)", up.wait_line("run ")).group(1)
        pids = up.children()
        runs = tmp_path / "attached"
        run = Launched([SAILPLANE, "run", str(seq), "--connect", zenoh, "--runs-dir", str(runs)], runs)
        run.wait_line("[t=")  # the first step passed: attached and receiving
        (bridge,) = [p for p in children_of(run.proc.pid) if b"gcs.bridge" in Path(f"/proc/{p}/cmdline").read_bytes()]
        pids["attached bridge"] = bridge
        os.kill(bridge, signal.SIGKILL)
        run.proc.wait(timeout=60)  # at once: not after the 800 s wait nor the 200 s wall guard
        err = run.proc.stderr.read() if run.proc.stderr else ""
        assert run.proc.returncode == 1, err
        assert "bridge was killed by SIGKILL" in err
        report = json.loads((run.run_dir / "report.json").read_text())
        assert not report["passed"] and report["failure"]["process"] == "bridge"
        (wait,) = [s for s in report["steps"] if s["name"] == "wait"]
        assert wait["status"] == "fail" and "station closed" in wait["detail"], wait
        assert up.proc.poll() is None, "the attached run's failure must leave the stack running"
    finally:
        if run is not None:
            run.cleanup([])
        up.cleanup(list(pids.values()))
