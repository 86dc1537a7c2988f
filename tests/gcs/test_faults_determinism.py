"""``sailplane faults determinism``: one soaring flight twice with the same seed, with a
controller redesign, the first plan and a re-plan computed in the flight software's worker
process, flies byte-identical HIL streams (the plant's ``hil_sha256``) and gives the same
figures. Slow (two 230 s soaring stacks): ``make test-all``; make test holds the same property
for the ci matrix's cases (tests/gcs/test_faults_e2e.py) and, in one process, for the worker's
plans and redesign (tests/flight_sw/test_offload.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.faults import cli as faults_cli
from gcs.faults.report import deterministic_figures
from protocols.data import resolve_example


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_a_soaring_flight_with_a_redesign_and_replans_flies_byte_identical_twice(tmp_path):
    code = faults_cli.main([str(resolve_example("faults", "determinism")), "--jobs", "2",
                            "--runs-dir", str(tmp_path / "runs"), "--report", str(tmp_path / "report")])
    doc = json.loads((tmp_path / "report" / "faults.json").read_text())
    assert code == 0, [(c["case"], c["reasons"]) for c in doc["cases"]]
    first, second = doc["cases"]
    for case in (first, second):
        assert case["figures"]["ground_sync"]["exact"] is True, case["figures"]["ground_sync"]
        fsw = json.loads((Path(case["run_dir"]) / "summary.json").read_text())["fsw"]
        offload = fsw["offload"]
        # the work the flight is about was asked of the worker and taken: the redesign, the plan, a re-plan
        by_what = offload["by_what"]
        assert by_what.get("controller redesign") == 1 and by_what.get("soaring plan", 0) >= 1 \
            and by_what.get("soaring re-plan", 0) >= 1, offload
        assert offload["taken"] >= 3 and offload["failed"] == 0 and offload["worker_lost"] == 0, offload
    streams = first["figures"]["streams"]
    assert len(streams["hil_sha256"]) == 64 and streams["hil_steps"] >= 225 * 250, streams
    a, b = deterministic_figures(first), deterministic_figures(second)
    a.pop("case"), b.pop("case")
    assert a == b
