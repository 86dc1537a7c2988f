"""Stack.restart_flight_software with a stand-in flight-software process: an intended kill is no
failure, the new process gets the same arguments, restarts are recorded; a new process that dies
before ready fails the run, named as a failed restart."""

from __future__ import annotations

import json
import signal
import sys

import pytest

from gcs.up import SETTLE_S, Child, ChildFailed, Stack

# Run n (counted in the file argv[1]) reports ready and waits, except run argv[2] which fails.
FAKE_FSW = """
import json, sys, time
path, fail_at = sys.argv[1], int(sys.argv[2])
n = len(open(path).read()) + 1 if __import__("os").path.exists(path) else 1
open(path, "a").write("x")
if n == fail_at:
    print("flight_sw: error: --state-dir: state.json: not JSON: corrupt", file=sys.stderr)
    sys.exit(2)
print(json.dumps({"event": "ready", "resuming": n > 1}), flush=True)
time.sleep(120)
"""


@pytest.fixture
def stack(tmp_path):
    s = Stack(tmp_path, "interactive", None, False, [], zenoh_endpoint="tcp/127.0.0.1:9")
    s._supervisor.start()
    yield s
    s.stop()


def _fsw(stack: Stack, tmp_path, fail_at: int) -> Child:
    child = stack._start("flight_sw", [sys.executable, "-c", FAKE_FSW, str(tmp_path / "runs.txt"), str(fail_at)])
    child.wait_event("ready")
    stack.fsw = child
    return child


def test_an_intended_kill_is_no_failure_and_the_new_process_runs_the_same_argv(stack, tmp_path):
    old = _fsw(stack, tmp_path, fail_at=0)
    rec = stack.restart_flight_software(signal.SIGKILL)
    assert rec["old_pid"] == old.pid and rec["old_signal"] == "SIGKILL" and rec["ready"] and rec["resuming"]
    assert stack.fsw is not old and stack.fsw.argv == old.argv and stack.fsw.pid == rec["pid"]
    assert stack.restart_flight_software("TERM")["old_signal"] == "SIGTERM"
    assert not stack.ended.wait(SETTLE_S + 1.0)  # the supervisor judged both exits: no failure
    table = json.loads((tmp_path / "processes.json").read_text())
    assert table["flight_sw"]["pid"] == stack.fsw.pid
    assert [r["old_pid"] for r in table["flight_sw"]["restarts"]] == [old.pid, rec["pid"]]
    summary = stack.stop()
    assert summary["verdict"] == "completed" and len(summary["restarts"]) == 2


def test_a_new_process_that_dies_before_ready_fails_the_run_as_a_failed_restart(stack, tmp_path):
    _fsw(stack, tmp_path, fail_at=2)
    with pytest.raises(ChildFailed, match=r"flight_sw restart 1 failed: flight_sw exited with status 2: "
                                          r"flight_sw: error: --state-dir: state.json: not JSON"):
        stack.restart_flight_software()
    summary = stack.stop()
    assert summary["verdict"] == "failed" and summary["failure"]["during"] == "restart"
    assert summary["restarts"][0]["ready"] is False
