"""The ``sailplane`` command: the operator's single entry point.

It runs the other packages' programs as processes (``python -m sitl ...``) and never
imports them (shared/DESIGN.md): the plant and the flight software stay separate
programs exactly as they are on a real bench.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, version

from protocols.prog import PROG_ENV

__all__ = ["main"]

# the commands of ``python -m flight_sw`` (flight_sw/__main__.py COMMANDS: this package may
# not import it; a test checks that the two agree); any other first argument means ``run``
FSW_COMMANDS = ("run", "design", "plan", "bench-plan", "params", "events")

BENCHMARKS = {
    # name -> the program that measures it
    "plant": ["-m", "sitl", "bench"],
    "lockstep": ["-m", "gcs.bench"],
    "link": ["-m", "gcs.bench_link"],
    "plan": ["-m", "flight_sw", "bench-plan"],
    "fuzz": ["-m", "gcs.bench_fuzz"],
    "realtime": ["-m", "gcs.bench_realtime"],
    "stack": ["-m", "gcs.bench_stack"],
}


def _exec(module_args: list[str], prog: str | None = None) -> int:
    """Replace this process by ``python <module_args>`` (signals go straight to it).

    ``prog``: the command the user typed, for the program's usage line (protocols.prog).
    """
    argv = [sys.executable, *module_args]
    env = dict(os.environ)
    env.pop(PROG_ENV, None)
    if prog is not None:
        env[PROG_ENV] = prog
    if os.name == "posix":
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, argv, env)
    return subprocess.call(argv, env=env)  # pragma: no cover (non-POSIX)


def _version() -> str:
    try:
        return version("sailplane")
    except PackageNotFoundError:  # pragma: no cover (run from a checkout that was never installed)
        return "unknown (not installed)"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="sailplane", description="Mars sailplane HIL/SITL stack",
        epilog="Run 'sailplane COMMAND --help' for a command's options.")
    parser.add_argument("--version", action="version", version=f"sailplane {_version()}")
    sub = parser.add_subparsers(dest="cmd", metavar="COMMAND")
    sub.add_parser("sitl", add_help=False,
                   help="run the plant (default: deploy scenario, lockstep HIL on tcp:127.0.0.1:4560)")
    b = sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHMARKS))
    b.add_argument("name", choices=sorted(BENCHMARKS))
    b.add_argument("--json", action="store_true", help="print one JSON report")
    b.add_argument("--steps", type=int, default=None, help="steps per measurement")
    b.add_argument("--profile", action="store_true", help="lockstep: add a profile summary")
    b.add_argument("--repeats", type=int, default=None, help="lockstep: runs to take the median of")
    b.add_argument("--port", action="append", default=None, choices=("hil", "radio", "bridge"),
                   help="fuzz: the port fed (repeatable; default all)")
    b.add_argument("--frames", type=int, default=None, help="fuzz: datagrams per port (default 100000)")
    b.add_argument("--seed", type=int, default=None, help="fuzz: the generator's seed")
    sub.add_parser("fsw", add_help=False,
                   help="run the flight software (connects to the plant's HIL port); "
                        "'fsw design --json': control design margins; 'fsw params': parameter table; "
                        "'fsw events': event catalogue; 'fsw plan': plan a soaring cycle; 'fsw bench-plan': planner solve times")
    sub.add_parser("up", add_help=False,
                   help="start plant, flight software and ground bridge; console; runs/<timestamp>/")
    sub.add_parser("demo", add_help=False,
                   help="plant + flight software fly the deployment, with a flight table (--open-loop: plant alone)")
    sub.add_parser("bridge", add_help=False,
                   help="ground bridge: Zenoh radio/down -> MAVLink UDP endpoints (default udp:127.0.0.1:14550), "
                        "their replies -> radio/up, every frame to a tlog")
    sub.add_parser("run", add_help=False,
                   help="run a command sequence (YAML) against the stack (launched, or --connect); "
                        "report with plots; exit 0 only if every check passed")
    sub.add_parser("faults", add_help=False,
                   help="run a fault matrix (YAML: cases of faults and checks, product and Monte Carlo "
                        "generators) on local processes (--jobs N) or a Dask cluster (--dask ADDRESS); "
                        "verdict table, faults.json, HTML report; exit 0 only if every verdict is as expected")
    sub.add_parser("plan", add_help=False,
                   help="plan a dynamic-soaring cycle with the onboard planner "
                        "(--gradient B | --min-gradient, --json, --plot DIR)")
    if argv and argv[0] == "plan":
        return _exec(["-m", "flight_sw", "plan", *argv[1:]], prog="sailplane plan")
    if argv and argv[0] == "run":
        return _exec(["-m", "gcs.sequence", *argv[1:]])
    if argv and argv[0] == "faults":
        return _exec(["-m", "gcs.faults", *argv[1:]])
    if argv and argv[0] == "sitl":
        return _exec(["-m", "sitl", "run", *argv[1:]], prog="sailplane sitl")
    if argv and argv[0] == "fsw":
        rest = argv[1:]
        if rest and rest[0] in FSW_COMMANDS:
            return _exec(["-m", "flight_sw", *rest], prog=f"sailplane fsw {rest[0]}")
        if rest and rest[0] in ("-h", "--help"):
            return _exec(["-m", "flight_sw", *rest], prog="sailplane fsw")
        return _exec(["-m", "flight_sw", "run", *rest], prog="sailplane fsw")
    if argv[:2] == ["bench", "link"]:  # its own options (--rate, --only, --in-process) pass through
        return _exec([*BENCHMARKS["link"], *argv[2:]], prog="sailplane bench link")
    if argv[:2] == ["bench", "realtime"]:  # its own options (--keep) pass through
        return _exec([*BENCHMARKS["realtime"], *argv[2:]], prog="sailplane bench realtime")
    if argv[:2] == ["bench", "stack"]:  # its own options (--repeats, --duration, --floor-steps) pass through
        return _exec([*BENCHMARKS["stack"], *argv[2:]], prog="sailplane bench stack")
    if argv and argv[0] == "bridge":
        return _exec(["-m", "gcs.bridge", *argv[1:]])
    if argv and argv[0] == "demo":
        return _exec(["-m", "gcs.demo", *argv[1:]])
    if argv and argv[0] == "up":
        return _exec(["-m", "gcs.up", *argv[1:]])
    args = parser.parse_args(argv)
    if args.cmd == "bench":
        extra = ["--json"] if args.json else []
        if args.profile:
            extra.append("--profile")
        if args.repeats is not None:
            extra += ["--repeats", str(args.repeats)]
        if args.steps is not None:
            if args.steps <= 0:
                parser.error(f"--steps must be > 0, got {args.steps}")
            extra += ["--steps", str(args.steps)]
        if args.name == "fuzz":
            if args.frames is not None and args.frames <= 0:
                parser.error(f"--frames must be > 0, got {args.frames}")
            for port in args.port or ():
                extra += ["--port", port]
            for opt, value in (("--frames", args.frames), ("--seed", args.seed)):
                if value is not None:
                    extra += [opt, str(value)]
        elif args.port or args.frames is not None or args.seed is not None:
            parser.error("--port, --frames and --seed are options of 'sailplane bench fuzz'")
        return _exec([*BENCHMARKS[args.name], *extra])
    parser.print_help()
    return 2
