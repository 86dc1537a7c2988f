"""``sailplane faults``: run a fault matrix; the verdict table; exit 0 only if every case's verdict is its expectation."""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import shlex
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["main"]

#: exit status: every verdict as expected / some differ / the matrix does not validate
OK, UNEXPECTED, INVALID = 0, 1, 2


def _progress(total: int) -> tuple[Any, Any]:
    """(on_result callback, closer): a rich progress bar on a terminal, plain lines otherwise."""
    lock = threading.Lock()
    done = [0]
    if sys.stdout.isatty():
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        bar = Progress(TextColumn("cases"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                       TextColumn("{task.description}"))
        bar.start()
        task = bar.add_task("", total=total)

        def on_result(r: dict) -> None:
            with lock:
                bar.update(task, advance=1, description=f"{r['case']}: {r['verdict']}")

        return on_result, bar.stop

    def line(r: dict) -> None:
        with lock:
            done[0] += 1
            wall = r.get("wall_s")
            print(f"[{done[0]}/{total}] {r['case']}: {r['verdict']}"
                  f"{'' if r.get('matches') else ' (expected ' + r['expect'] + ')'}"
                  f"{'' if wall is None else f', {wall:.1f} s wall'}", flush=True)

    return line, lambda: None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="sailplane faults",
        description="run a fault matrix (each case an independent, seeded, supervised stack); "
                    "exit 0 only if every case's verdict is its expectation, 2 for an invalid matrix")
    from protocols.data import example_names

    parser.add_argument("matrix", nargs="?", default="default",
                        help="a matrix YAML file, or the name of a shipped one "
                             f"({', '.join(example_names('faults'))}; default: default)")
    parser.add_argument("--jobs", type=int, default=1, metavar="N", help="cases run in parallel on this machine")
    parser.add_argument("--dask", default=None, metavar="ADDRESS",
                        help="submit the cases to this Dask scheduler (e.g. tcp://10.0.0.5:8786) instead")
    parser.add_argument("--json", action="store_true", help="print faults.json's content instead of the table")
    parser.add_argument("--report", default=None, metavar="DIR",
                        help="faults.json, index.html and the plots here (default: the campaign's run folder)")
    parser.add_argument("--seed", type=int, default=None, metavar="S",
                        help="campaign seed for the Monte Carlo draws (default: the matrix's seed)")
    parser.add_argument("--runs-dir", default="runs", help="parent folder of the campaign's run folder")
    parser.add_argument("--case", action="append", default=[], metavar="NAME",
                        help="run only this case (repeatable)")
    parser.add_argument("--list", action="store_true", help="list the expanded cases and exit")
    parser.add_argument("--check", action="store_true",
                        help="validate and expand the matrix and exit (0 valid, 2 invalid with the error)")
    parser.add_argument("--schema", action="store_true", help="print the JSON Schema of matrix files and exit")
    args = parser.parse_args(argv)
    from gcs.faults.schema import MatrixError, json_schema, load_matrix
    from protocols.data import UnknownExample, resolve_example

    if args.schema:
        print(json.dumps(json_schema(), indent=2))
        return OK
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.seed is not None and not 0 <= args.seed < 2**63:
        parser.error(f"--seed must be in [0, 2**63), got {args.seed}")
    try:
        source = resolve_example("faults", args.matrix)
        matrix = load_matrix(source)
        cases = matrix.expand(args.seed)
    except (MatrixError, UnknownExample) as exc:
        print(f"sailplane faults: {exc}", file=sys.stderr)
        return INVALID
    if args.case:
        unknown = [n for n in args.case if n not in {c.name for c in cases}]
        if unknown:
            print(f"sailplane faults: no case named {unknown[0]!r} in {source} (cases: "
                  f"{', '.join(c.name for c in cases)})", file=sys.stderr)
            return INVALID
        cases = [c for c in cases if c.name in args.case]
    if args.check or args.list:
        if args.list:
            for c in cases:
                print(f"{c.index:>4}  {c.name}  ({c.scenario}, expect {c.expect}"
                      + (f", {c.duration_s:g} s" if c.duration_s else "") + ")")
        print(f"{args.matrix}: valid ({len(cases)} cases)")
        return OK
    from gcs.faults.executor import run_dask, run_local
    from gcs.faults.report import print_table, write_html, write_json, write_markdown

    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    runs_dir = Path(args.runs_dir) / f"faults-{stamp}"
    runs_dir.mkdir(parents=True, exist_ok=False)
    report_dir = Path(args.report) if args.report else runs_dir
    executor = f"dask {args.dask}" if args.dask else f"{args.jobs} local job{'s' if args.jobs > 1 else ''}"
    if not args.json:
        print(f"sailplane faults: {len(cases)} cases of {matrix.name} on {executor}; runs in {runs_dir}", flush=True)
    on_result, close = _progress(len(cases)) if not args.json else (None, lambda: None)
    wall0 = time.monotonic()
    dicts = [c.as_dict() for c in cases]
    def on_term(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt  # SIGTERM stops the campaign as Ctrl-C does: the running cases too

    main_thread = threading.current_thread() is threading.main_thread()  # signal handlers only there
    previous = signal.signal(signal.SIGTERM, on_term) if main_thread else None
    try:
        if args.dask:
            results = run_dask(dicts, runs_dir, args.dask, on_result)
        else:
            results = run_local(dicts, runs_dir, args.jobs, on_result)
    except KeyboardInterrupt:
        close()
        print("sailplane faults: interrupted: the running cases were stopped", file=sys.stderr)
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
        close()
    wall = time.monotonic() - wall0
    unexpected = [r for r in results if not r.get("matches")]
    summary = (f"{len(results)} cases, {len(results) - len(unexpected)} as expected, {len(unexpected)} not; "
               f"{sum(r.get('sim_s') or 0 for r in results):.0f} s sim in {wall:.1f} s wall on {executor}")
    info = {"matrix": matrix.name, "source": str(source), "seed": matrix.seed if args.seed is None else args.seed,
            "executor": executor, "command": "sailplane faults " + shlex.join(argv),
            "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), "wall_s": round(wall, 1),
            "summary": summary, "runs_dir": str(runs_dir), "passed": not unexpected}
    path = write_json(results, report_dir, info)
    html = write_html(results, report_dir, info)
    write_markdown(results, report_dir, info)  # the table for the docs
    if args.json:
        print(path.read_text())
    else:
        print_table(results, summary)
        print(f"report: {path} and {html}", flush=True)
    return OK if not unexpected else UNEXPECTED


if __name__ == "__main__":
    sys.exit(main())
