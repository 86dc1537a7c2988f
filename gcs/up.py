"""``sailplane up``: the plant, the flight software and the ground bridge as three processes.

Starts ``python -m sitl run`` (lockstep HIL, the radio link emulator, a Zenoh peer),
``python -m flight_sw run`` (HIL client, radio to the emulator) and ``python -m
gcs.bridge`` (Zenoh radio ⇄ MAVLink UDP endpoints, tlog), waits until each reports itself
ready, streams a console line per interval of sim time, and stops all three cleanly on
Ctrl-C, SIGTERM or the end of the duration (terminate, then kill after a grace period;
no orphans). Each run gets ``runs/<UTC timestamp>/`` with per-process logs, the tlog and
``summary.json``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from protocols.signing import SigningError

__all__ = ["Stack", "main"]

GRACE_S = 10.0
_READY_TIMEOUT_S = 180.0  # an I/O guard: process start-up on a loaded 2-core machine can be slow


class ProcessError(RuntimeError):
    pass


class Child:
    """One child process: its stdout JSON events are parsed, everything is also logged."""

    def __init__(self, name: str, argv: list[str], log_path: Path) -> None:
        self.name = name
        self.log = log_path.open("w")
        self.events: list[dict] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self.log, text=True,
                                     start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.log.write(line)
            self.log.flush()
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if isinstance(event, dict):
                with self._cond:
                    self.events.append(event)
                    self._cond.notify_all()

    def wait_event(self, kind: str, timeout_s: float = _READY_TIMEOUT_S) -> dict:
        """The first stdout event of this kind; an I/O guard, not a model timer."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for e in self.events:
                    if e.get("event") == kind:
                        return e
                if self.proc.poll() is not None:
                    raise ProcessError(f"{self.name} exited ({self.proc.returncode}) before '{kind}': "
                                       f"see {self.log.name}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ProcessError(f"{self.name} did not report '{kind}' within {timeout_s:g} s")
                self._cond.wait(min(left, 0.2))

    def last_event(self, kind: str) -> dict | None:
        with self._cond:
            return next((e for e in reversed(self.events) if e.get("event") == kind), None)

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self._reader.join(5.0)
        self.log.close()
        return self.proc.returncode


_SCENARIO_DIR = Path(__file__).resolve().parent.parent / "examples" / "scenarios"


def scenario_fsw_params(scenario: str) -> list[str]:
    """``NAME=value`` boot parameters from the scenario's ``[flight_software.params]``.

    Scenario names resolve as the plant resolves them (a bare name is
    ``examples/scenarios/NAME.toml``); the plant validates the file, this only reads it.
    """
    import tomllib

    path = Path(scenario)
    if not path.suffix and path.parent == Path("."):
        path = _SCENARIO_DIR / f"{scenario}.toml"
    try:
        with path.open("rb") as fh:
            table = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError):
        return []  # the plant reports the problem with the file, naming it
    params = table.get("flight_software", {}).get("params", {})
    return [f"{name}={value}" for name, value in params.items()]


def _signing_key(path: str | None) -> bytes | None:
    """The key in ``path`` (SigningError if unusable), or None without one."""
    from protocols.signing import load_key

    return load_key(path) if path else None


class Stack:
    """The three processes of one run."""

    def __init__(self, run_dir: Path, scenario: str, duration_s: float | None, realtime: bool,
                 endpoints: list[str], vehicle_id: str = "sp1", zenoh_endpoint: str | None = None,
                 signing_key_file: str | None = None) -> None:
        from protocols.zenoh_net import free_tcp_endpoint

        self.run_dir = run_dir
        self.children: list[Child] = []
        self.zenoh = zenoh_endpoint or free_tcp_endpoint()
        self.vehicle_id = vehicle_id
        self.plant = self.bridge = self.fsw = None
        self.listening: dict = {}
        self._config = (scenario, duration_s, realtime, endpoints)
        self.signing_key_file = signing_key_file  # the flight software accepts commands signed with it

    def start(self) -> None:
        """Start the three in order, each once the previous one is ready."""
        scenario, duration_s, realtime, endpoints = self._config
        run_dir, vehicle_id = self.run_dir, self.vehicle_id
        py = sys.executable
        plant_args = [py, "-m", "sitl", "run", "--scenario", scenario, "--hil", "tcp:127.0.0.1:0",
                      "--radio", "udp:127.0.0.1:0", "--zenoh-listen", self.zenoh, "--vehicle-id", vehicle_id]
        if duration_s is not None:
            plant_args += ["--duration", str(duration_s)]
        if realtime:
            plant_args.append("--realtime")
        self.plant = self._start("sitl", plant_args)
        listening = self.plant.wait_event("listening")
        radio = listening.get("radio")
        if isinstance(radio, dict):
            radio = radio.get("address")
        if not radio:
            raise ProcessError("the plant reported no radio port")
        self.bridge = self._start("bridge", [py, "-m", "gcs.bridge", "--zenoh-connect", self.zenoh,
                                             "--vehicle-id", vehicle_id, "--tlog", str(run_dir / "flight.tlog"),
                                             *sum((["--endpoint", e] for e in endpoints), [])])
        self.bridge.wait_event("ready")
        boot = sum((["--param", p] for p in scenario_fsw_params(scenario)), [])
        if self.signing_key_file:
            boot += ["--signing-key", str(self.signing_key_file)]
        self.fsw = self._start("flight_sw", [py, "-m", "flight_sw", "run", "--hil", listening["hil"],
                                             "--radio", radio, *boot])
        self.fsw.wait_event("ready")
        self.listening = listening

    def _start(self, name: str, argv: list[str]) -> Child:
        child = Child(name, argv, self.run_dir / f"{name}.log")
        self.children.append(child)
        return child

    def stop(self) -> dict:
        # the plant first (it owns time); then the others
        codes = {c.name: c.stop() for c in self.children}
        return codes


def _console(station, stop: threading.Event, interval_s: float, headless: bool) -> None:
    """The operator console from the station's telemetry: a line per ``interval_s`` of sim
    time (headless), or a live rich panel refreshed a few times a second; both with the sim
    speed (sim s per wall s) measured between two updates."""
    from gcs import console

    last = [time.monotonic(), station.sim_time_us * 1e-6]

    def speed() -> float | None:
        wall, sim = time.monotonic(), station.sim_time_us * 1e-6
        ratio = (sim - last[1]) / (wall - last[0]) if wall > last[0] and last[1] > 0 else None
        last[:] = [wall, sim]
        return ratio

    if headless:
        print(console.header(station), flush=True)
        next_t = 0.0
        while not stop.wait(0.1):
            t = station.sim_time_us * 1e-6
            if t >= next_t and station.latest("HEARTBEAT") is not None:
                print(console.line(station, sim_speed=speed()), flush=True)
                next_t = t + interval_s
        return
    from rich.live import Live

    with Live(console.panel(station), refresh_per_second=4) as live:
        while not stop.wait(0.25):
            live.update(console.panel(station, sim_speed=speed()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sailplane up", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="deploy")
    parser.add_argument("--duration", type=float, default=None, help="sim seconds (default: the scenario's)")
    parser.add_argument("--realtime", action="store_true", help="pace the plant to the wall clock")
    parser.add_argument("--headless", action="store_true", help="plain console lines (no live view)")
    parser.add_argument("--endpoint", action="append", default=None, metavar="udp:HOST:PORT",
                        help="where the bridge sends the downlink (default udp:127.0.0.1:14550)")
    parser.add_argument("--runs-dir", default="runs", help="parent folder of the run folders")
    parser.add_argument("--console-interval", type=float, default=10.0, help="sim seconds between console lines")
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="sign the station's commands and make the vehicle require it (hex key file)")
    args = parser.parse_args(argv)
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    run_dir = Path(args.runs_dir) / stamp
    run_dir.mkdir(parents=True, exist_ok=False)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    started = time.monotonic()
    stack = station = None
    summary: dict = {"run_dir": str(run_dir), "scenario": args.scenario}
    try:
        from gcs.station import Station
        from protocols.zenoh_net import free_tcp_endpoint

        zenoh_endpoint = free_tcp_endpoint()
        key = _signing_key(args.signing_key)
        station = Station(zenoh_endpoint, signing_key=key)  # the station's own connection: one more endpoint
        stack = Stack(run_dir, args.scenario, args.duration, args.realtime,
                      [*(args.endpoint or ["udp:127.0.0.1:14550"]), f"udp:127.0.0.1:{station.port}"],
                      zenoh_endpoint=zenoh_endpoint, signing_key_file=args.signing_key)
        stack.start()
        station.start()
        station.use_bridge(stack)
        print(f"run {run_dir}: plant {stack.listening['hil']}, zenoh {stack.zenoh}", flush=True)
        console = threading.Thread(target=_console, args=(station, stop, args.console_interval, args.headless),
                                   daemon=True)
        console.start()
        while not stop.is_set() and stack.plant.proc.poll() is None:
            stop.wait(0.2)
        summary["stopped_by"] = "signal" if stop.is_set() else "end of run"
    except (ProcessError, SigningError) as exc:
        print(f"sailplane up: error: {exc}", file=sys.stderr)
        summary["error"] = str(exc)
    finally:
        stop.set()
        if station is not None:
            summary["commands"] = [c.as_dict() for c in station.commands]
            station.close()
        if stack is not None:
            summary["exit_codes"] = stack.stop()
            for name in ("plant", "fsw", "bridge"):
                child = getattr(stack, name)
                summary[name] = child.last_event("finished") if child is not None else None
        summary["wall_s"] = time.monotonic() - started
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        print(f"summary: {run_dir / 'summary.json'}", flush=True)
    return 0 if "error" not in summary else 1


if __name__ == "__main__":
    sys.exit(main())
