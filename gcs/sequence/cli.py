"""``sailplane run``: run a sequence against a launched or attached stack; ``--check``, ``--schema``."""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
import threading
from pathlib import Path

from gcs.sequence.runner import Report, run_sequence
from gcs.sequence.schema import Sequence, SequenceError, UploadMissionStep, json_schema

__all__ = ["main"]


def _needs_mavsdk(seq: Sequence) -> bool:
    return any(isinstance(st.spec, UploadMissionStep) for st in seq.steps)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sailplane run",
                                     description="run a command sequence against the stack; exit 0 only if every step passed")
    parser.add_argument("sequence", nargs="?",
                        help="a sequence YAML file, or the name of a shipped one (e.g. glide_checkout)")
    parser.add_argument("--check", action="store_true",
                        help="validate the sequence file and exit (0 valid, 2 invalid with the error)")
    parser.add_argument("--schema", action="store_true", help="print the JSON Schema of sequence files and exit")
    parser.add_argument("--scenario", default=None, help="scenario name or path (default: the file's, else interactive)")
    parser.add_argument("--report", default=None, metavar="DIR", help="report folder (default: the run folder)")
    parser.add_argument("--connect", default=None, metavar="ZENOH_ENDPOINT",
                        help="attach to a running stack's Zenoh endpoint (e.g. tcp/127.0.0.1:7447) with a "
                             "bridge of our own serving the station")
    parser.add_argument("--vehicle-id", default="sp1")
    parser.add_argument("--duration", type=float, default=None, help="sim seconds for the launched plant")
    parser.add_argument("--realtime", action="store_true", help="pace the launched plant to the wall clock")
    parser.add_argument("--endpoint", action="append", default=[], metavar="udp:HOST:PORT",
                        help="extra bridge endpoints (QGroundControl, MAVProxy)")
    parser.add_argument("--runs-dir", default="runs", help="parent folder of the run folders")
    from gcs.up import _signing_args

    _signing_args(parser)  # --signing-key (default: the vehicle's provisioned key), --no-signing, --allow-unsigned
    parser.add_argument("--zenoh-auth", default=None, metavar="FILE",
                        help="Zenoh user/password credentials file (USER:PASSWORD lines): a launched plant "
                             "requires it (created with a random password if missing); with --connect, the "
                             "running stack's file")
    parser.add_argument("--wall-guard", type=float, default=None, metavar="S",
                        help="wall-clock guard per wait (default: the sequence's)")
    args = parser.parse_args(argv)
    if args.schema:
        print(json.dumps(json_schema(), indent=2))
        return 0
    if args.sequence is None:
        parser.error("the sequence file is required (or --schema)")
    from protocols.data import UnknownExample, resolve_example

    try:
        seq = Sequence.from_yaml(resolve_example("sequences", args.sequence))
    except (SequenceError, UnknownExample) as exc:
        print(f"sailplane run: {exc}", file=sys.stderr)
        return 2
    if args.check:
        print(f"{args.sequence}: valid ({len(seq.steps)} steps)")
        return 0
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    from gcs.station import Station, StationError
    from gcs.up import (OPERATOR_STOP, Child, ProcessError, Stack, provision_signing, record_file_limits,
                        scenario_fsw_params, zenoh_credentials)
    from protocols.signing import SigningError
    from protocols.zenoh_net import CredentialsError

    launched = None if args.connect else (args.scenario or seq.scenario or "interactive")
    if args.connect and args.allow_unsigned:
        parser.error("--allow-unsigned sets up a launched vehicle; with --connect the running one decides")
    try:
        key_file, key, signing_text = provision_signing(args.vehicle_id, args.signing_key, args.no_signing, launched)
        boot = scenario_fsw_params(launched, allow_unsigned=args.allow_unsigned) if launched else []
        credentials = zenoh_credentials(args.zenoh_auth, create=not args.connect)
    except (SigningError, ProcessError, CredentialsError) as exc:
        print(f"sailplane run: {exc}", file=sys.stderr)
        return 2
    if launched and key is not None and _needs_mavsdk(seq):
        sign_all = [p.partition("=")[2] for p in boot if p.startswith("RAD_SIGN_ALL=")]  # the last one counts
        if not sign_all or sign_all[-1] not in ("0", "0.0", "False"):
            print(f"sailplane run: {args.sequence} uploads a mission with MAVSDK, which cannot sign: the vehicle "
                  "would drop it; add --allow-unsigned (interactive links) or set RAD_SIGN_ALL = 0 in the "
                  "scenario's [flight_software.params]", file=sys.stderr)
            return 2

    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    run_dir = Path(args.runs_dir) / stamp
    run_dir.mkdir(parents=True, exist_ok=False)
    report_dir = Path(args.report) if args.report else run_dir
    scenario = launched
    stack = station = own_bridge = None
    bridge_failure: list[str] = []  # --connect: our own bridge died before we stopped it
    stopping = threading.Event()
    report: Report | None = None
    code = 1
    mission_port = None
    try:
        endpoints = list(args.endpoint)
        if _needs_mavsdk(seq):
            from gcs.interactive import free_udp_port

            mission_port = free_udp_port()
            endpoints.append(f"udp:127.0.0.1:{mission_port}")
        if args.connect:
            # Our own bridge on the running stack's Zenoh: it subscribes to the same radio/down
            # and publishes to the same radio/up, and sends to the station's port.
            station = Station(args.connect, vehicle_id=args.vehicle_id, signing_key=key, zenoh_credentials=credentials)

            def bridge_exited(child: Child, station: Station = station) -> None:
                if not stopping.is_set():  # supervised like a launched stack's: every wait ends at once
                    bridge_failure.append(child.describe_exit())
                    station.close()

            zenoh_auth = ["--zenoh-auth", credentials.path] if credentials else []
            own_bridge = Child("bridge", [sys.executable, "-m", "gcs.bridge", "--zenoh-connect", args.connect,
                                          *zenoh_auth,
                                          "--vehicle-id", args.vehicle_id, "--tlog", str(run_dir / "flight.tlog"),
                                          "--endpoint", f"udp:127.0.0.1:{station.port}",
                                          *sum((["--endpoint", e] for e in endpoints), [])],
                               run_dir / "bridge.log", on_exit=bridge_exited)
            own_bridge.wait_event("ready")
            station.start()
            station.use_bridge(type("_Attached", (), {"bridge": own_bridge})())
            print(f"attached to {args.connect}: run {run_dir}, station udp:127.0.0.1:{station.port}", flush=True)
            print(signing_text, flush=True)
        else:
            stack = Stack(run_dir, scenario or "interactive", args.duration or seq.duration_s, args.realtime, endpoints,
                          vehicle_id=args.vehicle_id, signing_key_file=key_file, allow_unsigned=args.allow_unsigned,
                          zenoh_auth_file=credentials.path if credentials else None)
            station = Station(stack.zenoh, vehicle_id=args.vehicle_id, signing_key=key, zenoh_credentials=credentials,
                              records_dir=run_dir / "records", file_limits=record_file_limits(scenario or "interactive"))
            endpoints.insert(0, f"udp:127.0.0.1:{station.port}")  # the Stack reads this very list at start
            # supervised: a child's failure closes the station, so every wait ends at once
            stack.start(sim_time_s=lambda: station.sim_time_s,
                        on_end=lambda failure: station.close() if failure else None)
            station.start()
            station.use_bridge(stack)  # commands can go up before the first downlink arrives
            print(f"run {run_dir}: scenario {scenario}, zenoh {stack.zenoh}, station udp:127.0.0.1:{station.port}",
                  flush=True)
            print(signing_text, flush=True)
        # the steps' sim times count from the station's first sim/clock sample (StationError if none comes)
        station.wait_until(lambda s: s.sim_time_us > 0, None, wall_guard_s=args.wall_guard or seq.wall_guard_s)
        report = run_sequence(seq, station, wall_guard_s=args.wall_guard, mission_port=mission_port,
                              log=lambda s: print(s, flush=True), harness=stack)  # --connect: None
        report.info.update({"scenario": scenario, "connect": args.connect, "run_dir": str(run_dir),
                            "source": str(args.sequence),
                            # the vehicle's records: generated on board vs received by file delivery
                            "records": station.records.summary().as_dict()})
        code = 0 if report.passed else 1
        if stack is not None and stack.failure is not None:
            report.info["failure"] = stack.failure
            print(f"sailplane run: error: {stack.failure['reason']} (log: {stack.failure['log']})", file=sys.stderr)
            code = 1
        if bridge_failure:
            report.info["failure"] = {"process": "bridge", "reason": bridge_failure[0]}
            print(f"sailplane run: error: {bridge_failure[0]} (log: {run_dir / 'bridge.log'})", file=sys.stderr)
            code = 1
    except (ProcessError, StationError) as exc:
        print(f"sailplane run: error: {exc}", file=sys.stderr)
    except KeyboardInterrupt:
        print("sailplane run: interrupted", file=sys.stderr)
        code = 130
    finally:
        stopping.set()
        if station is not None:
            try:
                station.close()
            except Exception as exc:  # pragma: no cover
                print(f"sailplane run: station close: {exc}", file=sys.stderr)
        if own_bridge is not None:
            own_bridge.stop()
        if stack is not None:
            stack.stop(OPERATOR_STOP if code == 130 else "end of sequence")
    if report is not None:
        path = report.write(report_dir)
        print(report.table(), flush=True)
        print(f"report: {path}" + (f" (+ {len(report.plots)} plots)" if report.plots else ""), flush=True)
    return code
