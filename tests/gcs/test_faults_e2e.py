"""``sailplane faults examples/faults/ci.yaml``: passes under ``--jobs 2`` and gives the same
verdicts and figures on a local Dask cluster of two worker processes. ``--jobs 2`` runs the
whole matrix once and the cluster two of its cases (``DASK_CASES``: the suite's time budget),
in module fixtures; the tests read the reports."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.faults import cli as faults_cli
from gcs.faults.report import COLUMNS, deterministic_figures
from protocols.data import resolve_example

#: one xdist worker runs this file: its module fixtures (recorded flights, stacks) are built once
pytestmark = pytest.mark.xdist_group(__name__)

CI = resolve_example("faults", "ci")
#: the cases the Dask cluster runs: a time-tagged command over a lossy link both ways (what the
#: ground sends, and when, decides which frames the link loses), and a device failure with its
#: detection delay
DASK_CASES = ("light30-loss30", "baro-stuck")


def _run(tmp_path_factory, name: str, *extra: str) -> tuple[int, dict]:
    base = tmp_path_factory.mktemp(name)
    code = faults_cli.main([str(CI), "--runs-dir", str(base / "runs"), "--report", str(base / "report"), *extra])
    return code, json.loads((base / "report" / "faults.json").read_text())


@pytest.fixture(scope="module")
def jobs_run(tmp_path_factory):
    return _run(tmp_path_factory, "jobs", "--jobs", "2")


@pytest.fixture(scope="module")
def dask_run(tmp_path_factory):
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        return _run(tmp_path_factory, "dask", "--dask", cluster.scheduler_address,
                    *sum((["--case", c] for c in DASK_CASES), []))


def test_ci_matrix_passes_under_two_local_jobs(jobs_run):
    code, doc = jobs_run
    misses = {c["case"] for c in doc["cases"] if not c["matches"]}
    assert not misses, [(c["case"], c["reasons"]) for c in doc["cases"] if not c["matches"]]
    assert code == 0
    by = {c["case"]: c for c in doc["cases"]}
    assert [c["case"] for c in doc["cases"]] == ["baseline", "light30-loss30", "baro-stuck", "restart-kill"]
    # the figures behind the verdicts
    base = by["baseline"]["figures"]
    assert base["survived"]["survived"] and base["commands"]["executed"] == 1
    assert base["frames"]["delivered_by_radio"] == base["frames"]["received_by_station"] > 0
    lossy = by["light30-loss30"]["figures"]
    assert lossy["link_drops"]["down"]["loss"] > 0 and lossy["link_drops"]["up"]["loss"] > 0
    restart = by["restart-kill"]["figures"]["commands"]
    assert restart["executed"] == 1 and restart["executed_twice"] == 0
    assert restart["vehicle_log"] == {"executed": 1, "refused": 0}  # the vehicle's commands.jsonl
    assert set(by["restart-kill"]["figures"]["mode_time_s"]) >= {"GLIDE", "LOITER"}
    baro = by["baro-stuck"]["figures"]["sensor_faults"]
    assert [(r["unit"], r["type"], r["applied_s"]) for r in baro] == [("baro", "stuck", 15.0)]
    assert baro[0]["detected"] is True and 0 <= baro[0]["delay_s"] < 10.0
    assert doc["table"] and len(doc["table"][0]) == len(COLUMNS)
    # every case's stack signs its uplink as `sailplane up` does, and the vehicle checked it:
    # nothing the station sent was dropped
    for c in doc["cases"]:
        assert c["figures"]["uplink_signing"] == {"checked": True, "dropped": {"unsigned": 0, "bad_signature": 0,
                                                                             "replayed": 0}}, c["case"]


def test_a_dask_cluster_gives_the_same_verdicts_and_figures(jobs_run, dask_run):
    (code_a, a), (code_b, b) = jobs_run, dask_run
    assert code_a == code_b == 0
    assert [c["case"] for c in b["cases"]] == list(DASK_CASES)
    a_cases = [c for c in a["cases"] if c["case"] in DASK_CASES]
    for x, y in zip(a_cases, b["cases"], strict=True):
        fx, fy = deterministic_figures(x), deterministic_figures(y)
        assert fx["figures"]["ground_sync"]["exact"] is True, fx["figures"]["ground_sync"]
        # byte-identical flights: the plant's digest of every step's sensor frame and controls
        streams = fx["figures"]["streams"]
        assert len(streams["hil_sha256"]) == 64 and streams["hil_steps"] > 0, streams
        assert fx == fy, x["case"]
    # the same table, but for the case's number in the matrix
    keep = [i for i, c in enumerate(COLUMNS) if c != "#"]
    rows_a = [r for r, c in zip(a["table"], a["cases"]) if c["case"] in DASK_CASES]
    assert [[r[i] for i in keep] for r in rows_a] == [[r[i] for i in keep] for r in b["table"]]


def test_the_runs_leave_a_report_with_a_plot_per_case(jobs_run, tmp_path_factory):
    _code, doc = jobs_run
    report = Path(doc["runs_dir"]).parent.parent / "report"
    html = (report / "index.html").read_text()
    for c in doc["cases"]:
        assert (report / f"case-{c['index']}.png").is_file() and f"id='{c['case']}'" in html
        run = Path(c["run_dir"])
        assert (run / "scenario.toml").is_file() and (run / "summary.json").is_file()
