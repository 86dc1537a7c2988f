"""``sailplane bench lockstep`` watches both processes: a flight software that dies stops the
plant, which would otherwise wait for its answer until the run's 30 min bound."""

import subprocess
import sys

from gcs.bench import _stop_when_dead


def test_a_failed_process_stops_the_one_waiting_for_it():
    waiting = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    dying = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    try:
        _stop_when_dead(dying, waiting)
        assert waiting.wait(timeout=30) != 0  # killed, not finished
        assert dying.returncode == 3
    finally:
        waiting.kill()
        waiting.wait()


def test_a_process_that_ends_well_leaves_the_other_running():
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    done = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        _stop_when_dead(done, other)
        assert other.poll() is None
    finally:
        other.kill()
        other.wait()
