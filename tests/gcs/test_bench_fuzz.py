"""``sailplane bench fuzz``: fuzz through real sockets into running processes (the plant's HIL
and radio sockets, the ground bridge's uplink). Each keeps running, answers a valid frame
after the fuzz, and counts every datagram: decoded (then judged by the receiver) or rejected."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.bench_fuzz import run_bridge, run_plant

SAILPLANE = shutil.which("sailplane", path=str(Path(sys.executable).parent)) or "sailplane"


def _check(r: dict, frames: int) -> None:
    assert r["crashes"] == 0, r.get("stderr_tail")
    assert r["answered_after_fuzz"]
    assert r["frames"] == frames
    assert r["unaccounted"] == 0, r
    assert r["rejections"]["parser_bad"] >= r["sent_by_kind"]["truncated"] + r["sent_by_kind"]["bitflip"]


def test_bench_fuzz_hil_port_through_the_command():
    run = subprocess.run([SAILPLANE, "bench", "fuzz", "--port", "hil", "--frames", "400", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["crashes"] == 0 and [p["port"] for p in report["ports"]] == ["hil"]
    r = report["ports"][0]
    _check(r, 400)
    rej = r["rejections"]
    assert rej["wrong_stamp"] + rej["other_messages"] > 0  # the valid frames were judged, and counted


ACCEPTED = ("valid", "nonfinite", "out_of_range")


def test_bench_fuzz_radio_port():
    r = run_plant("radio", 300, seed=1)
    _check(r, 300)
    accepted = sum(r["sent_by_kind"][k] for k in ACCEPTED)
    assert r["downlink_offered"] == accepted  # the radio is transparent: the ground judges the fields


def test_bench_fuzz_bridge_both_ways():
    r = run_bridge(300, seed=2)
    _check(r, 300)
    assert r["forwarded"] == r["forwarded_seen_on_zenoh"] == r["accepted_kinds_sent"]
    down = r["downlink"]
    assert down["frames"] == down["samples_seen"] == 300 and down["lost"] == 0
    assert down["received_bad"] == 0  # nothing corrupted reached the ground tool as a good frame
    assert down["received_good"] == down["forwarded"] >= sum(down["sent_by_kind"][k] for k in ACCEPTED)
    assert down["rejections"]["corrupted"] + down["rejections"]["malformed"] >= down["sent_by_kind"]["bitflip"]


def test_bench_fuzz_options_belong_to_fuzz():
    run = subprocess.run([SAILPLANE, "bench", "plant", "--frames", "10"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "bench fuzz" in run.stderr


@pytest.mark.parametrize("frames", ["0", "-5"])
def test_bench_fuzz_rejects_a_bad_frame_count(frames):
    run = subprocess.run([SAILPLANE, "bench", "fuzz", "--frames", frames], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--frames" in run.stderr
