"""``python -m flight_sw``: run the flight software, print its control design, parameters or events, plan a soaring cycle.

``run`` (the default) connects to the plant's HIL port, answers every HIL_SENSOR with
HIL_ACTUATOR_CONTROLS carrying the same stamp, and serves the ground on its radio port.
Machine-readable events go to stdout as JSON lines (``ready``, ``resumed``, ``finished``).
With ``--state-dir DIR`` it persists its state there and, started again with the same
directory, resumes from it (:mod:`flight_sw.persist`); a state file it cannot use is an
error (exit status 2).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from protocols import strict_json
from protocols.prog import typed_prog

DEFAULT_HIL = "tcp:127.0.0.1:4560"
COMMANDS = ("run", "design", "plan", "bench-plan", "params", "events")  # the first argument; run when it is none of these


def _overrides(pairs: list[str]) -> dict[str, float]:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"flight_sw: error: --param wants NAME=VALUE, got {pair!r}")
        try:
            out[name.strip().upper()] = float(value)
        except ValueError:
            raise SystemExit(f"flight_sw: error: --param {name}: not a number: {value!r}") from None
    return out


def cmd_run(args: argparse.Namespace) -> int:
    from flight_sw.app import ActuatorEncoder, FlightSoftware
    from flight_sw.offload import Worker
    from flight_sw.rate_groups import AnswerTimes, GcPauses
    from flight_sw.app import all_params
    from flight_sw.params import ParamError, ParamStore
    from protocols.link import open_link

    try:
        params = ParamStore(all_params(), _overrides(args.param))
    except ParamError as exc:
        print(f"flight_sw: error: {exc}", file=sys.stderr)
        return 2
    key = None
    if args.signing_key:
        from protocols.signing import SigningError, load_key

        try:
            key = load_key(args.signing_key)
        except SigningError as exc:
            print(f"flight_sw: error: {exc}", file=sys.stderr)
            return 2
    state_dir = state = None
    if args.state_dir:
        from flight_sw.persist import StateDir, StateError

        try:
            state_dir = StateDir(args.state_dir)
            state = state_dir.load()
        except (StateError, OSError) as exc:
            print(f"flight_sw: error: --state-dir: {exc} (remove the file to boot afresh)", file=sys.stderr)
            return 2
    radio = None
    if args.radio or args.radio_listen:
        radio = open_link(args.radio or args.radio_listen, listen=bool(args.radio_listen),
                          source_system=1, source_component=1)
    # soaring plans and controller redesigns run in a worker process, started at boot as the
    # flight software's other tasks (a first plan or redesign waits for no spawn)
    worker = Worker()
    worker.start()
    try:
        fsw = FlightSoftware(params, radio, signing_key=key, worker=worker)  # designs the controller: before the plant waits
    except (ValueError, ArithmeticError) as exc:  # in range, but no control design exists for them
        print(f"flight_sw: error: boot parameters: {type(exc).__name__}: {exc}", file=sys.stderr)
        worker.close()
        if radio is not None:
            radio.close()
        return 2
    persist = None
    if state_dir is not None:
        from flight_sw.persist import Persistence, StateError

        persist = Persistence(fsw, state_dir)
        if state is not None:
            try:
                persist.resume(state)
            except StateError as exc:
                print(f"flight_sw: error: --state-dir: {exc} (remove the file to boot afresh)", file=sys.stderr)
                worker.close()
                if radio is not None:
                    radio.close()
                return 2
        fsw.on_resumed = lambda info: print(strict_json.dumps({"event": "resumed", **info}), flush=True)
        if fsw.radio is not None:  # every telemetry record and event, kept until the ground has it
            fsw.radio.attach_records(state_dir.path / "records")
    hil = open_link(args.hil, listen=False, source_system=1, source_component=1,
                    connect_timeout_s=args.connect_timeout)
    hil.spin_s = max(0.0, args.spin_us) * 1e-6
    radio_addr: str | dict[str, object] | None = None  # a dict when the port was chosen by the OS
    if radio is not None:
        radio_addr = radio.address
        if radio.local_port is not None:
            radio_addr = {"address": radio.address, "local_port": radio.local_port}
    print(strict_json.dumps({"event": "ready", "hil": args.hil, "radio": radio_addr,
                      "params": len(params), "signed_commands": key is not None,
                      "signed_uplink": ("all" if int(params["RAD_SIGN_ALL"]) else "commands") if key else "none",
                      "state_dir": args.state_dir, "resuming": state is not None,
                      "restarts": persist.restarts if persist is not None else 0}), flush=True)
    encoder = ActuatorEncoder(hil.mav)
    answer_times = AnswerTimes()
    gc_pauses = GcPauses()
    gc_pauses.install()
    try:
        while True:
            msgs = hil.recv(None)
            if not msgs:
                if not hil.connected():
                    break  # the plant ended the run (TCP closed); a serial line just goes quiet
                continue
            t0 = time.perf_counter()
            out = encoder.encode(fsw.on_hil_messages(msgs))
            if out:
                hil.send_bytes(out)
                answer_times.add(time.perf_counter() - t0, fsw.last_stamp_us)
    finally:
        # shutting down already: a SIGTERM now (the launcher stops every process as the run
        # ends) must not cut the finished record short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        hil.close()
        if persist is not None:
            persist.close(fsw.last_stamp_us)
        records = fsw.radio.records if fsw.radio is not None else None
        if records is not None:
            records.shutdown()
        if radio is not None:
            radio.close()
        est = fsw.estimate
        cmdq = fsw.radio.cmdq if fsw.radio is not None else None
        frames = (persist.radio_frames_sent() if persist is not None else
                  sum(fsw.radio.stats.tx_by_type.values()) if fsw.radio is not None else 0)
        print(strict_json.dumps({
            "event": "finished", "steps": fsw.stats.steps, "mode": fsw.modes.mode.name,
            "mode_reason": fsw.modes.reason, "repeated_stamps": fsw.stats.repeated_stamps,
            "nav_fixes": fsw.stats.nav_fixes, "hil_bad_frames": hil.stats.rx_bad,
            "hil_seq_gaps": hil.stats.rx_seq_gaps, "hil_seq_lost": hil.stats.rx_seq_lost,
            "altitude_m": est.alt_m if est else None, "airspeed_m_s": est.airspeed_m_s if est else None,
            # cumulative over restarts with --state-dir
            "mode_time_s": {m.name: us * 1e-6 for m, us in fsw.mode_time_us().items()},
            "radio_frames_sent": frames,
            # polls that ran the radio's services (SCH_RADIO_HZ; this process)
            "radio_service_polls": fsw.radio.stats.service_polls if fsw.radio is not None else 0,
            # wall time from a sensor frame read to its answer sent (this process)
            "answer_wall_us": answer_times.summary(),
            # the garbage collector's pauses, per generation (this process)
            "gc": gc_pauses.summary(),
            # work off the step path (soaring plans): requests, lockstep waits for late results and
            # the wall time waited, real-time deadline misses, worker processes lost (this process)
            "offload": {**fsw.offload.stats.summary(), "by_what": fsw.offload.stats.by_what},
            "commands_executed": cmdq.stats.executed if cmdq is not None else 0,
            "commands_refused": (cmdq.stats.expired + sum(cmdq.stats.refused_by_reason.values())
                                 if cmdq is not None else 0),
            "restarts": persist.restarts if persist is not None else 0,
            # the uplink's signature check (this process): on (a key), and the frames it dropped
            "uplink_signing": ({"checked": fsw.radio.signing_state() is not None,
                                "dropped": {"unsigned": fsw.radio.stats.uplink_unsigned,
                                            "bad_signature": fsw.radio.stats.uplink_bad_signature,
                                            "replayed": fsw.radio.stats.uplink_replayed}}
                               if fsw.radio is not None else None),
            # the on-board record store (cumulative over restarts): records numbered, closed into segments,
            # confirmed by the ground, lost on board (dropped or refused when full)
            "records": ({"generated": records.store.stats.next_record, "closed": records.store.stats.closed_records,
                         "confirmed": records.store.stats.confirmed_records,
                         "lost_on_board": records.store.stats.dropped_records + records.store.stats.refused_records,
                         "pdus_sent": records.pdus_sent, "pdus_received": records.pdus_received}
                        if records is not None else None),
        }), flush=True)
        fsw.offload.close()  # last: it may wait for a worker mid-plan
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    from flight_sw.app import all_params

    table = all_params()
    if args.json:
        print(json.dumps([p.__dict__ for p in table], indent=1))
        return 0
    print("| name | default | unit | min | max | description |")
    print("| --- | --- | --- | --- | --- | --- |")
    for p in table:
        print(f"| `{p.name}` | {p.default:g} | {p.unit} | {p.min:g} | {p.max:g} | {p.description} |")
    return 0


def cmd_events(args: argparse.Namespace) -> int:
    """The event catalogue: markdown, or JSON (the ground's ``protocols/dialect/events.json``)."""
    from flight_sw.app import all_events
    from flight_sw.events import catalogue_entries

    entries = catalogue_entries(all_events())
    if args.json:
        print(json.dumps(entries, indent=1))
        return 0
    print("| id | name | severity | format | description |")
    print("| --- | --- | --- | --- | --- |")
    for e in entries:
        fmt = e["format"].replace("|", "\\|")
        print(f"| `{e['id_hex']}` | `{e['name']}` | {e['severity']} | `{fmt}` | {e['description']} |")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in {*COMMANDS, "-h", "--help"}:
        argv.insert(0, "run")
    # what the user typed for this command (``sailplane fsw design``), when run by the sailplane command
    prog = typed_prog() or ("python -m flight_sw" if argv[0] in ("-h", "--help") else f"python -m flight_sw {argv[0]}")
    if argv[0] == "design":
        from flight_sw.control import design_cli
        return design_cli(argv[1:], prog=prog)
    if argv[0] in ("plan", "bench-plan"):
        from flight_sw.soaring.cli import bench_cli, plan_cli
        return (plan_cli if argv[0] == "plan" else bench_cli)(argv[1:], prog=prog)
    parser = argparse.ArgumentParser(prog=prog if argv[0] in ("-h", "--help") else "python -m flight_sw",
                                     description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd")
    r = sub.add_parser("run", prog=prog if argv[0] == "run" else None,
                       help="run the flight software against a plant (default)")
    r.add_argument("--hil", default=DEFAULT_HIL, help=f"plant HIL address to connect to (default {DEFAULT_HIL}); "
                   "tcp:HOST:PORT, udp:HOST:PORT or serial:/dev/X:BAUD")
    r.add_argument("--radio", default=None, help="radio port: send to this ground address (udp:HOST:PORT, ...)")
    r.add_argument("--radio-listen", default=None, help="radio port: listen on this address instead")
    r.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter at boot (validated against its declared range)")
    r.add_argument("--signing-key", default=None, metavar="FILE",
                   help="accept uplink frames only with a valid, fresh MAVLink 2 signature by this key "
                        "(every frame, or with RAD_SIGN_ALL=0 only SAILPLANE_COMMAND; a key file of "
                        "protocols.signing: python -m protocols --new-key FILE)")
    r.add_argument("--state-dir", default=None, metavar="DIR",
                   help="persist parameters, mission, mode and the command queue in DIR and resume from "
                        "them when started again with it; DIR/commands.jsonl logs every command's outcome")
    r.add_argument("--spin-us", type=float, default=1000.0, help="busy-poll the HIL port this long (0 = never)")
    r.add_argument("--connect-timeout", type=float, default=30.0, help="wall seconds to wait for the plant")
    sub.add_parser("design", help="control design report per flight condition (--json)")
    sub.add_parser("plan", help="plan a dynamic-soaring cycle (--gradient B | --min-gradient, --json, --plot DIR)")
    sub.add_parser("bench-plan", help="planner solve times, cold and warm, N = 50/100/200 (--json)")
    p = sub.add_parser("params", prog=prog if argv[0] == "params" else None,
                       help="the parameter table (markdown, or --json)")
    p.add_argument("--json", action="store_true")
    e = sub.add_parser("events", prog=prog if argv[0] == "events" else None,
                       help="the event catalogue (markdown, or --json: protocols/dialect/events.json)")
    e.add_argument("--json", action="store_true")
    args, extra = parser.parse_known_args(argv)
    if extra:  # reported by the command's own parser: its usage line, its name
        sub.choices[args.cmd].error(f"unrecognized arguments: {' '.join(extra)}")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        if args.cmd == "run":
            return cmd_run(args)
        if args.cmd == "params":
            return cmd_params(args)
        if args.cmd == "events":
            return cmd_events(args)
    except (OSError, ConnectionError) as exc:
        print(f"flight_sw: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    parser.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
