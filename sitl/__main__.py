"""``python -m sitl``: run the plant, its benchmark or the open-loop demo.

Machine-readable events (``listening``, ``finished``) go to stdout as one JSON object per
line so launchers and tests can read the bound ports; logs go to stderr.
"""

from __future__ import annotations

import argparse
import signal
import sys

from protocols import strict_json
from protocols.prog import typed_prog
from sitl.config import ConfigError


def _scenario_names() -> str:
    from protocols.data import example_names

    return ", ".join(example_names("scenarios"))


def _add_run(sub: argparse._SubParsersAction, prog: str | None) -> None:
    p = sub.add_parser("run", prog=prog, help="run the plant as a lockstep HIL server (default)")
    p.add_argument("--scenario", default="deploy",
                   help=f"a .toml path or a shipped scenario: {_scenario_names()} (default: deploy)")
    p.add_argument("--hil", default=None,
                   help="HIL address the plant listens on: tcp:HOST:PORT, udp:HOST:PORT or "
                        "serial:/dev/X:BAUD (default tcp:127.0.0.1:4560; port 0 = any free)")
    p.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7447)")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to")
    p.add_argument("--zenoh-auth", default=None, metavar="FILE",
                   help="require Zenoh user/password authentication: a USER:PASSWORD credentials file "
                        "(protocols.zenoh_net.load_credentials; default: no authentication)")
    p.add_argument("--no-zenoh", action="store_true", help="do not open a Zenoh session")
    p.add_argument("--vehicle-id", default="sp1", help="vehicle id in Zenoh key expressions")
    p.add_argument("--duration", type=float, default=None, help="sim seconds (default: scenario)")
    p.add_argument("--steps", type=int, default=None, help="stop after this many HIL steps")
    p.add_argument("--realtime", action="store_true", help="pace to the wall clock (no lockstep)")
    p.add_argument("--radio", default=None, metavar="ADDR",
                   help="run the link emulator: listen for the flight software's radio on ADDR "
                        "(udp:HOST:PORT, tcp:HOST:PORT, serial:...; port 0 = any free); the link "
                        "comes from the scenario's [link] (interactive if absent)")
    p.add_argument("--spin-us", type=float, default=1000.0,
                   help="lockstep: busy-poll this long for the answer before sleeping (0 = never)")


def cmd_run(args: argparse.Namespace) -> int:
    from protocols.link import open_link
    from protocols.zenoh_net import (DEFAULT_HIL_ADDRESS, DEFAULT_ZENOH_ENDPOINT, CredentialsError, load_credentials,
                                     session_config)
    from sitl.hil import HIL_COMPONENT_ID, HIL_SYSTEM_ID, HilServer
    from sitl.plant import Plant
    from sitl.scenario import MAX_DURATION_S, load_scenario

    scenario = load_scenario(args.scenario)
    if args.duration is not None and not 0.0 < args.duration <= MAX_DURATION_S:
        raise ConfigError("--duration", "", f"must be in (0, {MAX_DURATION_S:g}] s, got {args.duration}")
    if not 0.0 <= args.spin_us <= 1e6:
        raise ConfigError("--spin-us", "", f"must be in [0, 1e6] us, got {args.spin_us}")
    if scenario.hil.ground_sync and (args.no_zenoh or not args.radio):
        raise ConfigError(scenario.source, "hil.ground_sync",
                          "ground sync needs Zenoh and the radio emulator (--radio): the grants arrive on radio/up")
    credentials = None
    if args.zenoh_auth is not None and not args.no_zenoh:
        try:
            credentials = load_credentials(args.zenoh_auth)
        except CredentialsError as exc:
            raise ConfigError("--zenoh-auth", "", str(exc)) from None
    plant = Plant(scenario)
    session = None
    zenoh_listen: list[str] = []
    if not args.no_zenoh:
        import zenoh
        zenoh_listen = args.zenoh_listen if args.zenoh_listen is not None else (
            [] if args.zenoh_connect else [DEFAULT_ZENOH_ENDPOINT])
        session = zenoh.open(session_config(listen=zenoh_listen, connect=args.zenoh_connect, credentials=credentials))
    link = open_link(args.hil or DEFAULT_HIL_ADDRESS, listen=True,
                     source_system=HIL_SYSTEM_ID, source_component=HIL_COMPONENT_ID)
    radio = radio_link = None
    if args.radio:
        from sitl.link_emulator import LinkParams
        from sitl.radio import RadioBridge
        radio_link = open_link(args.radio, listen=True, source_system=HIL_SYSTEM_ID,
                               source_component=HIL_COMPONENT_ID)
        radio = RadioBridge(scenario.link or LinkParams.defaults("interactive"), radio_link,
                            zenoh_session=session, vehicle_id=args.vehicle_id, seed=scenario.seed)
    server = HilServer(plant, link, zenoh_session=session, vehicle_id=args.vehicle_id,
                       realtime=args.realtime, spin_s=max(0.0, args.spin_us) * 1e-6, radio=radio)
    event = {"event": "listening", "hil": _bound(link), "zenoh": zenoh_listen, "zenoh_auth": credentials is not None,
             "scenario": scenario.name, "rate_hz": scenario.hil.rate_hz}
    if radio is not None:
        event["radio"] = _bound(radio_link)
        event["link_profile"] = radio.params.profile
    print(strict_json.dumps(event), flush=True)
    stopped = None
    try:
        summary = server.run(args.duration, args.steps)
    except (SystemExit, KeyboardInterrupt) as exc:  # SIGTERM / Ctrl-C: still report the run
        stopped = exc
        summary = server.summary()
        summary["stopped_by"] = "signal"
    finally:
        server.close()
        link.close()
        if radio is not None:
            radio.close()
        if radio_link is not None:
            radio_link.close()
        if session is not None:
            session.close()
    print(strict_json.dumps(summary), flush=True)
    if stopped is not None:
        raise stopped
    return 0


def _bound(link) -> str:
    """The link's address with the port actually bound (when it was opened on port 0)."""
    address = link.address
    if link.local_port is not None and address.rsplit(":", 1)[-1] == "0":
        address = f"{address.rsplit(':', 1)[0]}:{link.local_port}"
    return address


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    typed = typed_prog()  # "sailplane sitl": what the user typed for `run`, when run by the sailplane command
    parser = argparse.ArgumentParser(prog="python -m sitl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd")
    _add_run(sub, typed)
    b = sub.add_parser("bench", help="plant steps per second, alone and in lockstep")
    b.add_argument("--json", action="store_true")
    b.add_argument("--steps", type=int, default=20_000)
    b.add_argument("--scenario", default="deploy", help="scenario name or path (default: deploy)")
    d = sub.add_parser("demo", help="open-loop scripted flight of a scenario, with a summary")
    d.add_argument("--scenario", default="deploy", help="scenario name or path (default: deploy)")
    d.add_argument("--duration", type=float, default=300.0)
    if not argv or argv[0] not in {"run", "bench", "demo", "-h", "--help"}:
        argv.insert(0, "run")
    args, extra = parser.parse_known_args(argv)
    if extra:  # reported by the command's own parser: its usage line, its name
        sub.choices[args.cmd].error(f"unrecognized arguments: {' '.join(extra)}")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        if args.cmd == "run":
            return cmd_run(args)
        if args.cmd == "bench":
            from sitl.bench import main as bench_main
            return bench_main(args)
        if args.cmd == "demo":
            from sitl.demo import main as demo_main
            return demo_main(args)
    except ConfigError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    parser.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
