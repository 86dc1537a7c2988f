"""Where cases run: parallel local processes (``--jobs N``) or a Dask cluster (``--dask ADDRESS``).

Both executors call the same function, :func:`run_case_process`, which runs one case as
``python -m gcs.faults.case`` in a process of its own (its stack's processes are its
children) and returns its result dict. Cases start longest first (by ``duration_s``: a
campaign's wall time is then close to the larger of its longest case and its total over the
workers, instead of a long case starting last); results come back ordered by case, not by
completion; ``on_result`` is called as each completes (the progress bar). A campaign
interrupted (Ctrl-C, SIGTERM: :func:`stop_running_cases`) starts no more cases and stops the
running ones; a case process dies with the campaign's thread that started it, and its stack
with it, so nothing is left running.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from gcs.up import _die_with

__all__ = ["failed_result", "run_case_process", "run_dask", "run_local", "stop_running_cases"]

CaseFn = Callable[[dict, str], dict]

# the case processes this process is running (stop_running_cases stops them), and whether it is stopping
_RUNNING: set[subprocess.Popen] = set()
_RUNNING_LOCK = threading.Lock()
_STOPPING = threading.Event()


def run_case_process(case: dict, run_dir: str) -> dict:
    """One case in its own ``python -m gcs.faults.case`` process; its result (never raises:
    a process that dies or prints no result gives a result whose ``error`` says so)."""
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", suffix=".json", dir=run_dir, delete=False) as f:
        json.dump(case, f)
        case_file = f.name
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    with open(Path(run_dir) / "case.log", "w") as log:
        # SIGKILLed if the thread that started it dies (the campaign killed); its stack's
        # processes die with it in turn (gcs.up)
        proc = subprocess.Popen([sys.executable, "-m", "gcs.faults.case", case_file, run_dir],
                                stdout=subprocess.PIPE, stderr=log, text=True, env=env,
                                preexec_fn=_die_with(os.getpid()))
        with _RUNNING_LOCK:
            _RUNNING.add(proc)
        try:
            stdout, _ = proc.communicate()
        finally:
            with _RUNNING_LOCK:
                _RUNNING.discard(proc)
    os.unlink(case_file)
    if _STOPPING.is_set():
        return failed_result(case, run_dir, "the campaign was interrupted: the case was stopped")
    for line in reversed(stdout.splitlines()):
        if line.startswith("{"):
            try:
                result = json.loads(line)
            except ValueError:
                continue
            if isinstance(result, dict) and result.get("case") == case["name"]:
                return result
    return failed_result(case, run_dir, f"the case process exited with status {proc.returncode} and no result "
                                        f"(log: {run_dir}/case.log)")


def stop_running_cases() -> int:
    """SIGTERM every case process this campaign is running (an interrupted campaign); how many.
    Each one's stack dies with it; results of cases stopped this way are failures."""
    _STOPPING.set()
    with _RUNNING_LOCK:
        procs = list(_RUNNING)
    for proc in procs:
        with contextlib.suppress(ProcessLookupError):
            proc.terminate()
    return len(procs)


def failed_result(case: dict, run_dir: str, reason: str) -> dict:
    """The result of a case that produced none (its process died, the executor lost it)."""
    return {"case": case["name"], "index": case["index"], "expect": case.get("expect", "pass"), "run_dir": run_dir,
            "drawn": case.get("drawn", {}), "faults": case.get("faults", []), "error": reason, "figures": {},
            "series": {}, "verdict": "fail", "reasons": [reason], "matches": case.get("expect", "pass") == "fail",
            "sim_s": None, "wall_s": None}


def _outcome(fut: Any, case: dict, run_dir: str) -> dict:
    try:
        return fut.result()
    except Exception as exc:  # an executor's failure is that case's, not the campaign's
        return failed_result(case, run_dir, f"the executor lost the case: {type(exc).__name__}: {exc}")


def _longest_first(cases: list[dict]) -> list[int]:
    """Case positions by decreasing sim duration (matrix order among equals)."""
    return sorted(range(len(cases)), key=lambda i: -(cases[i].get("duration_s") or 0.0))


def _dirs(cases: list[dict], runs_dir: Path) -> list[str]:
    width = len(str(len(cases)))
    return [str((runs_dir / f"{c['index']:0{width}d}-{c['name']}").resolve()) for c in cases]


def run_local(cases: list[dict], runs_dir: Path, jobs: int, on_result: Callable[[dict], None] | None = None,
              case_fn: CaseFn | None = None) -> list[dict]:
    """Up to ``jobs`` cases at a time on this machine (``case_fn``: :func:`run_case_process`)."""
    case_fn = case_fn or run_case_process
    dirs = _dirs(cases, runs_dir)
    results: dict[int, dict] = {}
    _STOPPING.clear()
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {pool.submit(case_fn, cases[i], dirs[i]): i for i in _longest_first(cases)}
        try:
            for fut in as_completed(futures):
                i = futures[fut]
                res = _outcome(fut, cases[i], dirs[i])
                results[i] = res
                if on_result is not None:
                    on_result(res)
        except BaseException:  # Ctrl-C, SIGTERM: no case starts, the running ones stop, then leave
            for fut in futures:
                fut.cancel()
            stop_running_cases()
            raise
    return [results[i] for i in range(len(cases))]


def run_dask(cases: list[dict], runs_dir: Path, address: Any, on_result: Callable[[dict], None] | None = None,
             case_fn: CaseFn | None = None) -> list[dict]:
    """Every case submitted to the Dask cluster at ``address`` (a scheduler address, or a
    ``distributed.Client``/``LocalCluster``); the workers need this package installed and the
    run folder writable (a shared file system for a cluster of several machines)."""
    from distributed import Client, as_completed as dask_completed

    case_fn = case_fn or run_case_process
    client = address if isinstance(address, Client) else Client(address)
    try:
        dirs = _dirs(cases, runs_dir)
        rank = {i: len(cases) - r for r, i in enumerate(_longest_first(cases))}  # Dask runs high priority first
        futures = [client.submit(case_fn, c, d, pure=False, priority=rank[i],
                                 key=f"sailplane-case-{c['index']}-{os.getpid()}-{id(c)}")
                   for i, (c, d) in enumerate(zip(cases, dirs))]
        index = {f.key: i for i, f in enumerate(futures)}
        results: dict[int, dict] = {}
        for fut in dask_completed(futures):
            i = index[fut.key]
            res = _outcome(fut, cases[i], dirs[i])
            results[i] = res
            if on_result is not None:
                on_result(res)
        return [results[i] for i in range(len(cases))]
    finally:
        if client is not address:
            client.close()
