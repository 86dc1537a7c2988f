"""``sailplane up``: the plant, the flight software and the ground bridge as three supervised processes.

Starts ``python -m sitl run`` (lockstep HIL, the radio link emulator, a Zenoh peer),
``python -m flight_sw run`` (HIL client, radio to the emulator) and ``python -m
gcs.bridge`` (Zenoh radio ⇄ MAVLink UDP endpoints, tlog), waits until each reports itself
ready, and streams a console line per interval of sim time.

The launcher supervises: every child is watched (``waitpid`` in a thread per child), and
one that exits unexpectedly ends the run as failed, naming the process, its exit status
or signal and the sim time; the others are then stopped (SIGTERM to the process group,
SIGKILL after a grace period). Children never outlive the launcher: each runs in its own
process group and gets SIGKILL from the kernel when the launcher dies (Linux
``PR_SET_PDEATHSIG``). Ctrl-C and SIGTERM stop the run cleanly (verdict ``stopped``).
Each run gets ``runs/<UTC timestamp>/`` with per-process logs, ``processes.json`` (each
child's pid, written as it starts), the tlog and ``summary.json``: ``verdict``
(``completed``, ``stopped`` or ``failed``), ``reason``, ``stopped_by``, ``failure`` (the
process, its ``exit_status`` or ``signal``, ``sim_time_s``, its own ``error`` line),
``processes`` and each child's ``finished`` event. Exit status: 0 unless failed; 1, or 2
when a child rejected its input at start-up (a scenario that fails validation).

The flight software always runs with ``--state-dir RUN_DIR/fsw_state`` (its persisted
state and its command log ``commands.jsonl``). ``Stack.restart_flight_software(sig)``
kills it on purpose (SIGKILL by default: not a failure, the supervisor was told) and
starts it again with the same arguments; it resumes from that state. While it is down the
plant waits in its lockstep step (it re-sends the step's frame to the new HIL client),
and its radio port takes the new process as its peer at its first datagram. Each restart
is in ``processes.json`` and ``summary.json`` (``restarts``: sim time, signal, old and new
pid); a new process that dies or never reports ready fails the run, named as a failed
restart.

``--zenoh-auth FILE`` (``Stack(zenoh_auth_file=...)``): the plant's Zenoh peer admits only
processes presenting the credentials in FILE (:func:`protocols.zenoh_net.load_credentials`);
the bridge and the station present them. :func:`zenoh_credentials` creates FILE with a random
password when a launcher that starts the plant finds none.

Signing (:func:`provision_signing`, shared with ``sailplane run``): the uplink is signed
by default. The key is ``--signing-key FILE`` if given, else the vehicle's own key
(:func:`protocols.signing.provision_key`: ``$SAILPLANE_KEY_DIR``, ``$XDG_CONFIG_HOME`` or
``~/.config`` ``/sailplane/keys/<vehicle>.key``, mode 0600, created on first use); its path
is printed (``signing: vehicle sp1 key PATH (created)``). The station signs every frame
with it and the flight software gets ``--signing-key``; :func:`scenario_fsw_params` sets
``RAD_SIGN_ALL=1`` on dte/relay links (every uplink frame signed) and ``0`` on an
interactive link only when asked (``--allow-unsigned`` or the scenario's own
``RAD_SIGN_ALL = 0``: MAVSDK cannot sign). ``--no-signing`` runs without a key
(interactive links only). A ``Stack`` built without ``signing_key_file`` checks nothing.
"""

from __future__ import annotations

import argparse
import ctypes
import datetime as _dt
import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from protocols.file_delivery import CfdpLimits
from protocols.signing import SigningError

if TYPE_CHECKING:
    from protocols.zenoh_net import Credentials

__all__ = ["Child", "ChildFailed", "ProcessError", "Stack", "contact_plan_gap_s", "exit_text", "link_fsw_params",
           "main", "scenario_fsw_params", "shipped_scenarios", "zenoh_credentials"]
__all__ += ["SIGNED_PROFILES", "provision_signing", "scenario_link_profile"]  # signing

GRACE_S = 10.0  # wall seconds a child gets to stop on SIGTERM before SIGKILL (an I/O guard)
SETTLE_S = 0.5  # wall seconds after an unexpected exit to collect the exits it caused, so the first is named
_READY_TIMEOUT_S = 180.0  # an I/O guard: process start-up on a loaded 2-core machine can be slow

# summary.json "verdict" values
COMPLETED, STOPPED, FAILED = "completed", "stopped", "failed"
OPERATOR_STOP = "signal"  # the stopped_by of a run the operator stopped (Ctrl-C, SIGTERM)


class ProcessError(RuntimeError):
    pass


class ChildFailed(ProcessError):
    """A child ended the run: ``failure`` is the ``summary.json`` record, ``str()`` its reason."""

    def __init__(self, failure: dict) -> None:
        super().__init__(failure["reason"])
        self.failure = failure


# -- children die with the launcher --------------------------------------------------------------
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
try:
    _prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None
except (OSError, AttributeError):  # pragma: no cover (no libc prctl)
    _prctl = None


def _die_with(parent_pid: int) -> Callable[[], None] | None:
    """``preexec_fn`` for a child: SIGKILL when the forking thread of ``parent_pid`` dies.

    The kernel sends it when the *thread* that forked exits, so children are started from
    the main thread (or one that outlives them). Everything is resolved before the fork;
    the child only makes two system calls. If the launcher died between fork and prctl
    the child is already an orphan and kills itself.
    """
    if _prctl is None:
        return None
    prctl, sigkill = _prctl, int(signal.SIGKILL)

    def setup() -> None:
        prctl(_PR_SET_PDEATHSIG, sigkill, 0, 0, 0)
        if os.getppid() != parent_pid:
            os.kill(os.getpid(), sigkill)

    return setup


def _error_line(log_path: Path) -> str | None:
    """The child's own one-line error from its log: the last ``...: error: ...`` line, else
    the last line of a traceback, else the last line that is not a JSON event."""
    try:
        lines = [l.strip() for l in log_path.read_text(errors="replace").splitlines()[-200:]]
    except OSError:
        return None
    lines = [l for l in lines if l and not l.startswith("{")]
    for l in reversed(lines):
        if ": error: " in l or l.startswith("error: "):
            return l[:500]
    return lines[-1][:500] if lines else None


def _status(returncode: int | None) -> dict:
    """``exit_status`` (a number) or ``signal`` (a name) from a Popen return code."""
    if returncode is None:
        return {"exit_status": None, "signal": None}
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return {"exit_status": None, "signal": name}
    return {"exit_status": returncode, "signal": None}


def exit_text(returncode: int | None) -> str:
    """``exited with status 2`` or ``was killed by SIGKILL``: how a child ended, for messages."""
    st = _status(returncode)
    return f"was killed by {st['signal']}" if st["signal"] else f"exited with status {st['exit_status']}"


class Child:
    """One child process: its stdout JSON events are parsed, everything is also logged.

    It runs in its own process group (``stop`` signals the group) and dies with the thread
    that created it (see :func:`_die_with`): create children from the main thread.
    ``on_exit(child)`` is called from a watcher thread once the child has exited and its
    stdout is drained (``returncode`` and ``events`` are then final).
    """

    def __init__(self, name: str, argv: list[str], log_path: Path,
                 on_exit: Callable[[Child], None] | None = None) -> None:
        self.name = name
        self.argv = argv
        self.log_path = log_path
        self.log = log_path.open("w")
        self.events: list[dict] = []
        self.exited = threading.Event()
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self.log, text=True,
                                     start_new_session=True, preexec_fn=_die_with(os.getpid()))
        self.pid = self.proc.pid
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()
        self._watcher = threading.Thread(target=self._watch, args=(on_exit,), name=f"{name}-wait", daemon=True)
        self._watcher.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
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

    def _watch(self, on_exit: Callable[[Child], None] | None) -> None:
        self.proc.wait()
        self._reader.join(5.0)  # its last events (``finished``) before anyone judges the exit
        with self._cond:
            self.exited.set()
            self._cond.notify_all()
        if on_exit is not None:
            on_exit(self)

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode if self.exited.is_set() else None

    def describe_exit(self) -> str:
        """``exited with status 2: sitl: error: ...`` or ``was killed by SIGKILL``."""
        rc = self.proc.returncode
        error = _error_line(self.log_path) if rc is not None and rc > 0 else None
        return f"{self.name} {exit_text(rc)}" + (f": {error}" if error else "")

    def wait_event(self, kind: str, timeout_s: float = _READY_TIMEOUT_S,
                   abort: threading.Event | None = None) -> dict:
        """The first stdout event of this kind; an I/O guard, not a model timer. Raises
        ProcessError if the child exits first, the guard passes or ``abort`` is set."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for e in self.events:
                    if e.get("event") == kind:
                        return e
                if self.exited.is_set():
                    raise ProcessError(f"{self.describe_exit()} before '{kind}' (log: {self.log_path})")
                if abort is not None and abort.is_set():
                    raise ProcessError(f"the run ended while waiting for {self.name} '{kind}'")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ProcessError(f"{self.name} did not report '{kind}' within {timeout_s:g} s")
                self._cond.wait(min(left, 0.2))

    def last_event(self, kind: str) -> dict | None:
        with self._cond:
            return next((e for e in reversed(self.events) if e.get("event") == kind), None)

    def stop(self) -> int | None:
        """SIGTERM to the child's process group, SIGKILL after GRACE_S; its return code."""
        if not self.exited.is_set():
            self._signal_group(signal.SIGTERM)
            if not self.exited.wait(GRACE_S):
                self._signal_group(signal.SIGKILL)
                self.exited.wait(GRACE_S)
        self._signal_group(signal.SIGKILL)  # anything the child left in its group
        self._reader.join(5.0)
        self.log.close()
        return self.proc.returncode

    def _signal_group(self, sig: signal.Signals) -> None:
        try:
            os.killpg(self.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def shipped_scenarios() -> list[str]:
    """The names ``--scenario`` accepts without a path (the shipped ``scenarios/NAME.toml``)."""
    from protocols.data import example_names

    return example_names("scenarios")


def _scenario_table(scenario: str) -> dict | None:
    """The scenario file's TOML table, or None if it cannot be read (the plant reports that)."""
    import tomllib

    from protocols.data import UnknownExample, UnreadableFile, read_text, resolve_scenario

    try:
        return tomllib.loads(read_text(resolve_scenario(scenario)))
    except (UnknownExample, UnreadableFile, ValueError, RecursionError):
        return None


def scenario_link_profile(scenario: str) -> str:
    """The scenario's ``[link] profile`` (``interactive`` when absent, as the plant reads it)."""
    link = (_scenario_table(scenario) or {}).get("link", {})
    profile = link.get("profile", "interactive") if isinstance(link, dict) else "interactive"
    return profile if isinstance(profile, str) else "interactive"


#: Link profiles on which the vehicle must require a signature on every uplink frame.
SIGNED_PROFILES = ("dte", "relay")


def scenario_fsw_params(scenario: str, *, allow_unsigned: bool = False) -> list[str]:
    """``NAME=value`` boot parameters for the scenario's flight software.

    Derived from its ``[link]`` (:func:`link_fsw_params`: the contact plan), overridden by its
    ``[flight_software.params]``. Scenario names resolve as the plant resolves them
    (:func:`protocols.data.resolve_scenario`: a bare name is a shipped example); the plant
    validates the file, this only reads it: what it cannot read gives nothing (the plant
    reports the problem, naming the file and field).
    On ``dte`` and ``relay`` links ``RAD_DL_PAUSE=1`` (the periodic streams pause while the link
    is lost). Then the signing rule (later ``--param`` wins): ``RAD_SIGN_ALL=1`` on ``dte`` and ``relay`` links
    (every uplink frame signed); ``RAD_SIGN_ALL=0`` on an interactive link with
    ``allow_unsigned`` (MAVSDK cannot sign). A scenario or ``allow_unsigned`` that asks for
    unsigned frames on a dte/relay link is a ProcessError.
    """
    table = _scenario_table(scenario)
    if table is None:
        return []  # the plant reports the problem with the file, naming it
    link = table.get("link", {})
    derived = link_fsw_params(link) if isinstance(link, dict) else {}
    params = table.get("flight_software", {})
    params = params.get("params", {}) if isinstance(params, dict) else {}
    explicit = params if isinstance(params, dict) else {}
    merged: dict[str, Any] = {**{k: v for k, v in derived.items() if k not in explicit}, **explicit}
    out = [f"{name}={value}" for name, value in merged.items()]
    profile = scenario_link_profile(scenario)
    if profile in SIGNED_PROFILES and "RAD_DL_PAUSE" not in explicit:
        out.append("RAD_DL_PAUSE=1")  # deep-space links: no stale telemetry queued through an outage
    if profile in SIGNED_PROFILES:
        asked = explicit.get("RAD_SIGN_ALL", 1)
        if allow_unsigned or asked == 0:
            raise ProcessError(f"scenario {scenario}: unsigned uplink frames (RAD_SIGN_ALL = 0, --allow-unsigned) "
                               f"are allowed only on an interactive link, not on {profile!r}")
        out.append("RAD_SIGN_ALL=1")
    elif allow_unsigned:
        out.append("RAD_SIGN_ALL=0")
    return out


#: Each link profile's downlink rate the telemetry plan is sized for (bit/s; relay: the rate at
#: a pass's edge, its lowest) and its per-frame overhead (bytes): the same numbers as the
#: plant's profile defaults (sitl.link_emulator; a test checks they agree: gcs never imports sitl).
LINK_PROFILE_DOWNLINK = {"interactive": (0.0, 0), "dte": (2000.0, 8), "relay": (32000.0, 16)}


def link_budget_params(link: dict) -> dict[str, float | int]:
    """The telemetry plan's boot parameters for a scenario's ``[link]`` table: ``RAD_DL_BPS``
    (the downlink's rate, ``rate_min_bps`` on a relay; absent when 0, unlimited) and
    ``RAD_DL_OVH_B`` (its ``overhead_bytes``, absent when 0). ``[link.down]`` overrides ``[link]``, as in the plant; an unknown
    profile or a value of the wrong type gives nothing (the plant reports the file)."""
    profile = link.get("profile", "interactive")
    if profile not in LINK_PROFILE_DOWNLINK:
        return {}
    rate_bps, overhead = LINK_PROFILE_DOWNLINK[profile]
    down = link.get("down", {})
    merged = {**link, **(down if isinstance(down, dict) else {})}
    rate = merged.get("rate_min_bps" if profile == "relay" else "rate_bps", rate_bps)
    overhead = merged.get("overhead_bytes", overhead)
    out: dict[str, float | int] = {}
    # the parameters' defaults are 0 (unlimited, no overhead): only what differs is passed
    if isinstance(rate, (int, float)) and not isinstance(rate, bool) and rate > 0:
        out["RAD_DL_BPS"] = float(rate)
    if isinstance(overhead, int) and not isinstance(overhead, bool) and 0 < overhead <= 1024:
        out["RAD_DL_OVH_B"] = overhead
    return out


# The link emulator's profile defaults this derivation needs (sitl/link_emulator.py, which gcs
# may not import: tests/gcs/test_contact_plan.py checks these against it, and the derived gap against its
# ContactSchedule). A sol and a Mars local hour, in seconds.
_SOL_S = 88_775.0
_HOUR_S = _SOL_S / 24.0
_PROFILE_LIGHT_TIME_S = {"interactive": 0.0, "dte": 750.0, "relay": 750.0}
_PROFILE_UP_STORE_FORWARD_S = {"interactive": 0.0, "dte": 1.0, "relay": 0.0}
_PROFILE_DOWN_STORE_FORWARD_S = {"interactive": 0.0, "dte": 1.0, "relay": 3600.0}
_DEFAULT_START_LOCAL_TIME_H = 12.0
_DEFAULT_PASS_CENTERS_H = (3.0, 15.0)
_DEFAULT_PASS_DURATION_S = 480.0
_DEFAULT_WINDOWS_H = ((9.0, 17.0),)


def link_fsw_params(link: dict) -> dict[str, float | int]:
    """Flight-software parameters that describe a ``[link]`` table's contact plan:
    ``MODE_LINK_GAP_S`` (:func:`contact_plan_gap_s`, whole seconds rounded up) when the plan
    has gaps; nothing for continuous contact without delay, or for a table this cannot read
    (the plant rejects it, naming the field). Then the telemetry plan's budget
    (:func:`link_budget_params`)."""
    budget = link_budget_params(link)
    try:
        gap_s = contact_plan_gap_s(link)
        rtt_s = link_round_trip_s(link)
    except (TypeError, ValueError, KeyError, AttributeError):
        return budget
    out: dict[str, float | int] = {"MODE_LINK_GAP_S": float(math.ceil(gap_s))} if gap_s > 0 else {}
    if rtt_s > 0:
        out["REC_FD_RTT_S"] = float(math.ceil(rtt_s))  # the record files' CFDP timers (flight_sw.radio.records)
    return {**out, **budget}


def link_round_trip_s(link: dict) -> float:
    """The round trip of a ``[link]`` table (profile defaults for what it leaves out): the
    downlink's light time + store-and-forward + jitter, and the uplink's. ValueError on values
    this cannot use."""
    profile = str(link.get("profile", "interactive"))
    if profile not in _PROFILE_LIGHT_TIME_S:
        raise ValueError(f"unknown link profile {profile!r}")
    light_s = float(link.get("light_time_s", _PROFILE_LIGHT_TIME_S[profile]))
    total = 0.0
    for key, defaults in (("up", _PROFILE_UP_STORE_FORWARD_S), ("down", _PROFILE_DOWN_STORE_FORWARD_S)):
        table = link.get(key, {})
        if not isinstance(table, dict):
            raise ValueError(f"[link.{key}] is not a table")
        sf = float(table.get("store_forward_s", link.get("store_forward_s", defaults[profile])))
        jitter = float(table.get("jitter_s", link.get("jitter_s", 0.0)))
        if not all(math.isfinite(v) and v >= 0 for v in (light_s, sf, jitter)):
            raise ValueError(f"[link] light time, store_forward_s or jitter_s of {key} not a number >= 0")
        total += light_s + sf + jitter
    return total


def record_file_limits(scenario: str) -> CfdpLimits | None:
    """The ground's CFDP limits for the vehicle's record files under ``scenario``'s link (its round
    trip and longest gap, as the flight software gets them); None for a file this cannot read."""
    table = _scenario_table(scenario)
    link = table.get("link", {}) if table is not None else None
    if not isinstance(link, dict):
        return None
    try:
        return CfdpLimits.for_link(link_round_trip_s(link), contact_plan_gap_s(link))
    except (TypeError, ValueError, KeyError, AttributeError):
        return None


def contact_plan_gap_s(link: dict) -> float:
    """The longest time the vehicle can go without an uplink frame under ``link`` (a ``[link]``
    table, profile defaults for what it leaves out), the ground sending continuously from sim
    time 0.

    The larger of: the first contact (the uplink's delay, light time + store-and-forward +
    jitter, then the next contact window if that falls outside one) and the longest blackout
    between contact windows (relay passes, direct-to-Earth windows; windows repeat every sol,
    overlapping ones merged). ``interactive`` is always in contact: its delay only. The
    emulator queues the ground's frames at the far end until a window opens, so each window
    brings contact from its start. ValueError on values this cannot use.
    """
    profile = str(link.get("profile", "interactive"))
    if profile not in _PROFILE_LIGHT_TIME_S:
        raise ValueError(f"unknown link profile {profile!r}")
    up = link.get("up", {})
    if not isinstance(up, dict):
        raise ValueError("[link.up] is not a table")

    def up_field(key: str, default: float) -> float:  # [link.up] over [link] over the profile
        value = float(up.get(key, link.get(key, default)))
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{key} = {value!r}")
        return value

    light_s = float(link.get("light_time_s", _PROFILE_LIGHT_TIME_S[profile]))
    if not (math.isfinite(light_s) and light_s >= 0):
        raise ValueError(f"light_time_s = {light_s!r}")
    delay_s = (light_s + up_field("store_forward_s", _PROFILE_UP_STORE_FORWARD_S[profile])
               + up_field("jitter_s", 0.0))
    if profile == "interactive":
        return delay_s
    offset_s = float(link.get("start_local_time_h", _DEFAULT_START_LOCAL_TIME_H)) * _HOUR_S
    key = "pass_centers_h" if profile == "relay" else "windows_h"
    hours = link.get(key, _DEFAULT_PASS_CENTERS_H if profile == "relay" else _DEFAULT_WINDOWS_H)
    if not isinstance(hours, (list, tuple)):
        raise ValueError(f"{key} is not a list")
    if profile == "relay":
        half_s = float(link.get("pass_duration_s", _DEFAULT_PASS_DURATION_S)) / 2.0
        day = [(float(c) * _HOUR_S - half_s, float(c) * _HOUR_S + half_s) for c in hours]
    else:
        day = [(float(a) * _HOUR_S, (float(b) if float(b) > float(a) else float(b) + 24.0) * _HOUR_S)
               for a, b in hours]
    if not day or any(not (math.isfinite(a) and math.isfinite(b) and b > a) for a, b in day):
        raise ValueError("no usable contact windows")
    # windows in sim seconds from two sols before sim time 0 to two sols past the uplink delay
    sols = range(-2, int(delay_s // _SOL_S) + 3)
    merged: list[list[float]] = []
    for a, b in sorted((a - offset_s + k * _SOL_S, b - offset_s + k * _SOL_S) for k in sols for a, b in day):
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    first_s = next(max(a, delay_s) for a, b in merged if b > delay_s)
    blackout_s = max((a2 - b1 for (_, b1), (a2, _) in zip(merged, merged[1:])), default=0.0)
    return max(first_s, blackout_s)


def zenoh_credentials(path: str | None, *, create: bool) -> Credentials | None:
    """The Zenoh credentials in ``path`` (``--zenoh-auth``), or None without a path.

    ``create``: a launcher that starts its own plant writes a new file with a random
    password when there is none yet (and says so on stderr); a process that attaches to a
    running stack needs the stack's existing file. Raises
    :class:`protocols.zenoh_net.CredentialsError` (a ValueError) naming the file otherwise.
    """
    from protocols.zenoh_net import create_credentials, load_credentials

    if path is None:
        return None
    if create and not os.path.exists(path):
        credentials = create_credentials(path)
        print(f"zenoh credentials: created {credentials.path} (user {credentials.user!r}, mode 0600)",
              file=sys.stderr, flush=True)
        return credentials
    return load_credentials(path)


def provision_signing(vehicle_id: str, key_file: str | None, no_signing: bool,
                      scenario: str | None) -> tuple[str | None, bytes | None, str]:
    """The run's signing: ``(key file, key, message)``; both None with ``no_signing``.

    An explicit ``key_file`` wins; otherwise the vehicle's default key
    (:func:`protocols.signing.provision_key`, created on first use). ``message`` states the
    path for the operator. ``no_signing`` for a launched ``scenario`` on a dte/relay link is a
    SigningError (those links require signing); attached (``scenario`` None) it only makes
    the station send unsigned.
    """
    from protocols.signing import provision_key

    if no_signing:
        if key_file:
            raise SigningError("--no-signing and --signing-key exclude each other")
        if scenario is not None and scenario_link_profile(scenario) in SIGNED_PROFILES:
            raise SigningError(f"--no-signing: the {scenario_link_profile(scenario)} link requires signing")
        return None, None, "signing: off (--no-signing): the station signs nothing"
    path, key, created = provision_key(vehicle_id, key_file)
    how = "given" if key_file else ("created" if created else "provisioned")
    return str(path), key, f"signing: vehicle {vehicle_id} key {path} ({how})"


@dataclass(frozen=True)
class _Exit:
    child: Child
    returncode: int
    wall_s: float  # time.monotonic() when the launcher reaped it
    sim_time_s: float | None
    during: str  # "start-up" or "run"


_STOP_SUPERVISOR = object()


class Stack:
    """The three processes of one run, supervised.

    ``start()`` launches them in order; from then on a supervisor thread judges every exit:
    the plant's clean exit after its ``finished`` event is the end of the run; the flight
    software's clean exit is expected once the plant has ended (it leaves when the plant
    closes the HIL link); every other exit before ``stop()`` is a failure. The first
    failure is kept in ``failure`` (the ``summary.json`` record), ``ended`` is set and
    ``on_end(failure or None)`` is called, from the supervisor thread. The caller then calls
    ``stop()``, which stops every child and writes ``summary.json``.
    """

    def __init__(self, run_dir: Path, scenario: str, duration_s: float | None, realtime: bool,
                 endpoints: list[str], vehicle_id: str = "sp1", zenoh_endpoint: str | None = None,
                 signing_key_file: str | None = None, allow_unsigned: bool = False,
                 zenoh_auth_file: str | None = None) -> None:
        from protocols.zenoh_net import free_tcp_endpoint

        self.run_dir = run_dir
        self.children: list[Child] = []
        self.zenoh = zenoh_endpoint or free_tcp_endpoint()
        self.vehicle_id = vehicle_id
        self.plant: Child | None = None
        self.bridge: Child | None = None
        self.fsw: Child | None = None
        self.listening: dict = {}
        self._config = (scenario, duration_s, realtime, endpoints)
        self.signing_key_file = signing_key_file  # the flight software requires signatures by it (None: no checks)
        self.allow_unsigned = allow_unsigned  # interactive links: unsigned interactive protocols (RAD_SIGN_ALL=0)
        # plant and bridge: the plant's Zenoh peer requires these credentials, the bridge presents them
        self.zenoh_auth_file = zenoh_auth_file
        self.failure: dict | None = None
        self.end_of_run = False  # the plant ended the run at its duration
        self.ended = threading.Event()  # failure or end of run
        self.summary: dict | None = None
        self._lock = threading.Lock()
        self._starting = False
        self._stopping = False
        self._sim_time_s: Callable[[], float | None] = lambda: None
        self._on_end: Callable[[dict | None], Any] | None = None
        self._exits: queue.Queue = queue.Queue()
        self._supervisor = threading.Thread(target=self._supervise, name="supervisor", daemon=True)
        self.restarts: list[dict] = []  # restart_flight_software: one record each
        self._intended: list[Child] = []  # children stopped on purpose: their exit is no failure

    # -- start ------------------------------------------------------------------------------

    def start(self, sim_time_s: Callable[[], float | None] | None = None,
              on_end: Callable[[dict | None], Any] | None = None) -> None:
        """Start the three in order, each once the previous one is ready; raises ChildFailed
        if one exits (or never gets ready) first. Call from the main thread (see Child).

        ``sim_time_s()`` is the sim time a failure is stamped with (the station's clock).
        """
        if sim_time_s is not None:
            self._sim_time_s = sim_time_s
        self._on_end = on_end
        self._supervisor.start()
        self._starting = True
        try:
            self._start_all()
        except ProcessError as exc:
            raise self._start_failure(exc) from None
        finally:
            self._starting = False

    def _start_all(self) -> None:
        scenario, duration_s, realtime, endpoints = self._config
        run_dir, vehicle_id = self.run_dir, self.vehicle_id
        py = sys.executable
        plant_args = [py, "-m", "sitl", "run", "--scenario", scenario, "--hil", "tcp:127.0.0.1:0",
                      "--radio", "udp:127.0.0.1:0", "--zenoh-listen", self.zenoh, "--vehicle-id", vehicle_id]
        zenoh_auth = ["--zenoh-auth", str(self.zenoh_auth_file)] if self.zenoh_auth_file else []
        plant_args += zenoh_auth
        if duration_s is not None:
            plant_args += ["--duration", str(duration_s)]
        if realtime:
            plant_args.append("--realtime")
        self.plant = self._start("sitl", plant_args)
        listening = self.plant.wait_event("listening", abort=self.ended)
        radio = listening.get("radio")
        if isinstance(radio, dict):
            radio = radio.get("address")
        if not radio:
            raise ProcessError("the plant reported no radio port")
        self.bridge = self._start("bridge", [py, "-m", "gcs.bridge", "--zenoh-connect", self.zenoh, *zenoh_auth,
                                             "--vehicle-id", vehicle_id, "--tlog", str(run_dir / "flight.tlog"),
                                             *sum((["--endpoint", e] for e in endpoints), [])])
        self.bridge.wait_event("ready", abort=self.ended)
        boot = sum((["--param", p] for p in scenario_fsw_params(scenario, allow_unsigned=self.allow_unsigned)), [])
        if realtime:  # the plant does not wait: a plan late at its due time is a counted miss
            boot += ["--param", "SCH_LOCKSTEP=0"]
        if self.signing_key_file:
            boot += ["--signing-key", str(self.signing_key_file)]
        self.fsw = self._start("flight_sw", [py, "-m", "flight_sw", "run", "--hil", listening["hil"],
                                             "--radio", radio, "--state-dir", str(run_dir / "fsw_state"), *boot])
        self.fsw.wait_event("ready", abort=self.ended)
        self.listening = listening

    def _start(self, name: str, argv: list[str], log_name: str | None = None) -> Child:
        child = Child(name, argv, self.run_dir / (log_name or f"{name}.log"), on_exit=self._on_exit)
        self.children.append(child)
        self._write_processes()
        return child

    def _write_processes(self) -> None:
        """``processes.json``: each child's pid, argv and log, as soon as it runs (for tools
        that watch or fault the run from outside)."""
        table: dict[str, dict] = {c.name: {"pid": c.pid, "argv": c.argv, "log": str(c.log_path)}
                                  for c in self.children}
        if self.restarts and "flight_sw" in table:
            table["flight_sw"]["restarts"] = [dict(r) for r in self.restarts]
        tmp = self.run_dir / "processes.json.tmp"
        tmp.write_text(json.dumps(table, indent=2))
        tmp.replace(self.run_dir / "processes.json")

    def _start_failure(self, exc: ProcessError) -> ChildFailed:
        """The failure that ended the start-up: a child's exit (as the supervisor judged it)
        or the launcher's own finding (no ready event in time)."""
        if any(c.exited.is_set() for c in self.children):
            self.ended.wait(GRACE_S + SETTLE_S + 1.0)  # the supervisor's judgement of that exit
        with self._lock:
            if self.failure is None:
                name = self.children[-1].name if self.children else "sitl"
                self._record_failure({"process": name, "pid": self.children[-1].pid if self.children else None,
                                      "returncode": None, "exit_status": None, "signal": None,
                                      "sim_time_s": None, "during": "start-up", "error": str(exc),
                                      "log": str(self.run_dir / f"{name}.log"),
                                      "reason": f"{exc} (during start-up)"})
            failure = self.failure
        assert failure is not None
        return ChildFailed(failure)

    # -- supervision ------------------------------------------------------------------------

    def _on_exit(self, child: Child) -> None:
        """From the child's watcher thread: stamp the exit and hand it to the supervisor."""
        try:
            sim = None if self._starting else self._sim_time_s()
        except Exception:  # the clock is the caller's; a broken one must not hide the exit
            sim = None
        self._exits.put(_Exit(child, child.proc.returncode, time.monotonic(), sim,
                              "start-up" if self._starting else "run"))

    def _finished_normally(self, child: Child) -> bool:
        fin = child.last_event("finished")
        return child is self.plant and child.proc.returncode == 0 and fin is not None \
            and fin.get("stopped_by") != "signal"

    def _judge_at(self, ex: _Exit) -> float:
        # the flight software leaves cleanly when the plant closes the link at the end of the
        # run: its clean exit waits for the plant's; any other exit waits only for the exits it causes
        clean = ex.returncode == 0 and ex.child is not self.plant
        return ex.wall_s + (GRACE_S if clean else SETTLE_S)

    def _supervise(self) -> None:
        pending: list[_Exit] = []
        while True:
            due_at = min((self._judge_at(e) for e in pending), default=None)
            try:
                item = self._exits.get(timeout=None if due_at is None else max(0.0, due_at - time.monotonic()))
            except queue.Empty:
                item = None
            if item is _STOP_SUPERVISOR:
                return
            ended: tuple[dict | None] | None = None
            with self._lock:
                if self._stopping or self.failure is not None:
                    pending.clear()
                    continue
                if isinstance(item, _Exit) and item.child in self._intended:
                    pass  # restart_flight_software stopped it
                elif isinstance(item, _Exit):
                    if self._finished_normally(item.child):
                        self.end_of_run = True
                        pending = [e for e in pending if e.returncode != 0]
                        if not self.ended.is_set():
                            self.ended.set()
                            ended = (None,)
                    elif not (self.end_of_run and item.returncode == 0):
                        pending.append(item)
                now = time.monotonic()
                due = [e for e in pending if self._judge_at(e) <= now]
                if due:
                    # the plant owns time: when it went, the others' exits are its consequences
                    root = next((e for e in due if e.child is self.plant), min(due, key=lambda e: e.wall_s))
                    self._record_failure(self._failure_record(root))
                    pending.clear()
                    ended = (self.failure,)
            if ended is not None and self._on_end is not None:
                self._on_end(ended[0])

    def _failure_record(self, ex: _Exit) -> dict:
        st = _status(ex.returncode)
        error = _error_line(ex.child.log_path) if st["exit_status"] else None
        when = "during start-up" if ex.during == "start-up" else (
            f"at sim time {ex.sim_time_s:.1f} s" if ex.sim_time_s is not None else "at an unknown sim time")
        what = exit_text(ex.returncode)
        if ex.returncode == 0 and ex.child is self.fsw:
            what += " while the plant was running"
        return {"process": ex.child.name, "pid": ex.child.pid, "returncode": ex.returncode, **st,
                "sim_time_s": ex.sim_time_s, "during": ex.during, "error": error, "log": str(ex.child.log_path),
                "reason": f"{ex.child.name} {what} {when}" + (f": {error}" if error else "")}

    def _record_failure(self, failure: dict) -> None:
        """Keep the first failure (caller holds the lock)."""
        if self.failure is None and not self._stopping:
            self.failure = failure
            self.ended.set()

    # -- restarts -----------------------------------------------------------------------------

    def restart_flight_software(self, sig: signal.Signals | int | str = signal.SIGKILL, *,
                                sim_time_s: float | None = None) -> dict:
        """Stop the flight software with ``sig`` (SIGKILL, or SIGTERM: it saves and exits) as an
        intended stop, start it again with the same arguments and wait for its ``ready``.

        Returns the restart's record (also in ``restarts``, ``processes.json`` and
        ``summary.json``): ``sim_time_s`` of the kill (the caller's, e.g. the plant's held step,
        else the station's clock, which lags the plant by up to a ``sim/clock`` period), ``signal``,
        ``old_pid``, ``pid``, ``old_returncode``, ``resuming`` (the new process found a state).
        A new process that exits or never reports ready fails the run (ChildFailed, reason
        ``flight_sw restart N failed: ...``); ProcessError if there is no running flight
        software to restart. Call from the main thread (see Child).
        """
        sig = _signal_of(sig)
        with self._lock:
            old = self.fsw
            if old is None or self._stopping or self.failure is not None or self.end_of_run:
                raise ProcessError("restart_flight_software: no running flight software "
                                   f"({'the run has ended' if self.ended.is_set() else 'not started'})")
            if old.exited.is_set():
                raise ProcessError(f"restart_flight_software: {old.describe_exit()} already")
            self._intended.append(old)
        sim = sim_time_s
        if sim is None:
            try:
                sim = self._sim_time_s()
            except Exception:
                sim = None
        old._signal_group(sig)
        if not old.exited.wait(GRACE_S):  # an I/O guard: SIGTERM not honoured
            old._signal_group(signal.SIGKILL)
            old.exited.wait(GRACE_S)
        old_rc = old.stop()
        n = len(self.restarts) + 1
        record: dict[str, Any] = {"n": n, "sim_time_s": sim, "signal": sig.name, "old_pid": old.pid,
                                  "old_returncode": old_rc, **{f"old_{k}": v for k, v in _status(old_rc).items()},
                                  "pid": None, "ready": False, "resuming": None, "log": None}
        with self._lock:
            if self._stopping or self.failure is not None:
                raise ProcessError("restart_flight_software: the run ended during the restart")
            new = Child("flight_sw", old.argv, self.run_dir / f"flight_sw.restart{n}.log", on_exit=self._on_exit)
            self.children[self.children.index(old)] = new
            self.fsw = new
            record.update(pid=new.pid, log=str(new.log_path))
            self.restarts.append(record)
        self._write_processes()
        try:
            ready = new.wait_event("ready", abort=self.ended)
        except ProcessError as exc:
            with self._lock:
                self._record_failure({"process": "flight_sw", "pid": new.pid, "returncode": new.returncode,
                                      **_status(new.returncode), "sim_time_s": sim, "during": "restart",
                                      "error": str(exc), "log": str(new.log_path),
                                      "reason": f"flight_sw restart {n} failed: {exc}"})
                failure = self.failure
            assert failure is not None
            raise ChildFailed(failure) from None
        record.update(ready=True, resuming=ready.get("resuming"))
        self._write_processes()
        return dict(record)

    # -- stop ---------------------------------------------------------------------------------

    def stop(self, stopped_by: str = "stopped by the launcher", **extra: Any) -> dict:
        """Stop every child (the plant first: it owns time), write ``summary.json`` with
        ``extra`` fields, and return it. ``stopped_by`` is the caller's reason, used unless a
        failure or the plant's end of run decided: OPERATOR_STOP gives the verdict ``stopped``.
        Idempotent: a second call returns the first summary."""
        with self._lock:
            if self.summary is not None:
                return self.summary
            self._stopping = True
        for child in self.children:
            if child is self.fsw and self.end_of_run:
                child.exited.wait(GRACE_S)  # it leaves by itself once the plant closed the HIL link
        codes = {c.name: c.stop() for c in self.children}
        self._exits.put(_STOP_SUPERVISOR)
        if self._supervisor.is_alive():
            self._supervisor.join(5.0)
        self.summary = {**self._verdict(stopped_by), **extra,
                        "processes": {c.name: {"pid": c.pid, "returncode": c.proc.returncode,
                                               **_status(c.proc.returncode), "log": str(c.log_path)}
                                      for c in self.children},
                        "exit_codes": codes, "restarts": [dict(r) for r in self.restarts]}
        for key, role in (("plant", self.plant), ("fsw", self.fsw), ("bridge", self.bridge)):
            self.summary[key] = role.last_event("finished") if role is not None else None
        (self.run_dir / "summary.json").write_text(json.dumps(self.summary, indent=2, default=str))
        return self.summary

    def _verdict(self, stopped_by: str) -> dict:
        fin = self.plant.last_event("finished") if self.plant is not None else None
        sim = fin.get("sim_time_s") if fin else None
        if sim is None:
            try:
                sim = self._sim_time_s()
            except Exception:
                sim = None
        at = f" at sim time {sim:.1f} s" if isinstance(sim, (int, float)) else ""
        if self.failure is not None:
            return {"verdict": FAILED, "reason": self.failure["reason"], "stopped_by": "failure",
                    "failure": self.failure, "error": self.failure["reason"], "sim_time_s": sim}
        if self.end_of_run:
            return {"verdict": COMPLETED, "reason": f"end of run{at}", "stopped_by": "end of run",
                    "failure": None, "error": None, "sim_time_s": sim}
        verdict = STOPPED if stopped_by == OPERATOR_STOP else COMPLETED
        reason = f"stopped by the operator{at}" if verdict == STOPPED else f"{stopped_by}{at}"
        return {"verdict": verdict, "reason": reason, "stopped_by": stopped_by, "failure": None, "error": None,
                "sim_time_s": sim}


def _signal_of(sig: signal.Signals | int | str) -> signal.Signals:
    """A signal from itself, its number or its name (``KILL``, ``SIGTERM``); ValueError otherwise."""
    if isinstance(sig, str):
        name = sig.upper()
        try:
            return signal.Signals[name if name.startswith("SIG") else f"SIG{name}"]
        except KeyError:
            raise ValueError(f"unknown signal {sig!r} (KILL or TERM)") from None
    return signal.Signals(sig)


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


def _scenario_arg(value: str) -> str:
    """A path to a scenario file, or one of the shipped names (an unknown name lists them)."""
    from protocols.data import UnknownExample, resolve_scenario

    try:
        resolve_scenario(value)
    except UnknownExample:
        raise argparse.ArgumentTypeError(f"unknown scenario {value!r}: shipped are {', '.join(shipped_scenarios())} "
                                         "(or give a path to a .toml file)") from None
    return value


VEHICLE_ID = "sp1"  # the launcher's vehicle (Stack's default)


def _signing_args(parser: argparse.ArgumentParser) -> None:
    """``--signing-key``, ``--no-signing``, ``--allow-unsigned`` (``sailplane up`` and ``run``)."""
    from protocols.signing import key_dir

    where = str(key_dir()).replace("%", "%%")  # argparse formats help with %
    parser.add_argument("--signing-key", default=None, metavar="FILE",
                        help="the uplink signing key (hex, raw or 'passphrase WORD'); default: the vehicle's "
                             f"own key, created on first use in {where} (or $SAILPLANE_KEY_DIR)")
    parser.add_argument("--no-signing", action="store_true",
                        help="no key: the station signs nothing (a launched vehicle then checks nothing; "
                             "refused on dte/relay links)")
    parser.add_argument("--allow-unsigned", action="store_true",
                        help="interactive links only: the vehicle accepts unsigned interactive protocols "
                             "(MAVSDK cannot sign; RAD_SIGN_ALL=0); SAILPLANE_COMMAND still needs a signature")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sailplane up", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="deploy", type=_scenario_arg, metavar="NAME|FILE",
                        help=f"a shipped scenario ({', '.join(shipped_scenarios())}) or a path to a .toml "
                             "file (default: deploy)")
    parser.add_argument("--duration", type=float, default=None, help="sim seconds (default: the scenario's)")
    parser.add_argument("--realtime", action="store_true", help="pace the plant to the wall clock")
    parser.add_argument("--headless", action="store_true", help="plain console lines (no live view)")
    parser.add_argument("--endpoint", action="append", default=None, metavar="udp:HOST:PORT",
                        help="where the bridge sends the downlink (default udp:127.0.0.1:14550)")
    parser.add_argument("--runs-dir", default="runs", help="parent folder of the run folders")
    parser.add_argument("--console-interval", type=float, default=10.0, help="sim seconds between console lines")
    _signing_args(parser)
    parser.add_argument("--zenoh-auth", default=None, metavar="FILE",
                        help="make the plant's Zenoh peer require user/password authentication with this "
                             "credentials file (USER:PASSWORD lines; created with a random password if missing)")
    args = parser.parse_args(argv)
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    run_dir = Path(args.runs_dir) / stamp
    run_dir.mkdir(parents=True, exist_ok=False)
    stop = threading.Event()
    operator_signal: list[str] = []

    def on_signal(signum: int, _frame: Any) -> None:
        operator_signal.append(signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    started = time.monotonic()
    stack: Stack | None = None
    station: Any = None
    summary: dict = {"run_dir": str(run_dir), "scenario": args.scenario}
    error: str | None = None
    from gcs.station import Station, StationError
    from protocols.zenoh_net import CredentialsError, free_tcp_endpoint

    try:
        scenario_fsw_params(args.scenario, allow_unsigned=args.allow_unsigned)  # refused combinations, before any start
        zenoh_endpoint = free_tcp_endpoint()
        key_file, key, signing_text = provision_signing(VEHICLE_ID, args.signing_key, args.no_signing, args.scenario)
        credentials = zenoh_credentials(args.zenoh_auth, create=True)
        station = Station(zenoh_endpoint, signing_key=key,  # the station's own connection: one more endpoint
                          zenoh_credentials=credentials, records_dir=run_dir / "records",
                          file_limits=record_file_limits(args.scenario))
        stack = Stack(run_dir, args.scenario, args.duration, args.realtime,
                      [*(args.endpoint or ["udp:127.0.0.1:14550"]), f"udp:127.0.0.1:{station.port}"],
                      zenoh_endpoint=zenoh_endpoint, signing_key_file=key_file,
                      allow_unsigned=args.allow_unsigned, zenoh_auth_file=credentials.path if credentials else None)
        # failures are stamped with the plant's sim/clock as the station receives it
        stack.start(sim_time_s=lambda: station.sim_time_s, on_end=lambda _failure: stop.set())
        station.start()
        station.use_bridge(stack)
        print(f"run {run_dir}: plant {stack.listening['hil']}, zenoh {stack.zenoh}", flush=True)
        print(signing_text, flush=True)
        console = threading.Thread(target=_console, args=(station, stop, args.console_interval, args.headless),
                                   daemon=True)
        console.start()
        while not stop.is_set():
            stop.wait(0.2)
    except (ProcessError, SigningError, StationError, CredentialsError) as exc:
        error = str(exc)
    finally:
        stop.set()
        if station is not None:
            summary["commands"] = [c.as_dict() for c in station.commands]
            station.close()
        if operator_signal:
            summary["operator_signal"] = operator_signal[0]
        summary["wall_s"] = time.monotonic() - started
        if stack is not None:
            summary = stack.stop(OPERATOR_STOP if operator_signal else "stopped by the launcher", **summary)
        else:
            summary.update(verdict=FAILED, reason=error, stopped_by="error", failure=None, error=error,
                           sim_time_s=None, processes={})
            (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        if summary["verdict"] == FAILED:
            failure = summary.get("failure") or {}
            where = f" (log: {failure['log']})" if failure.get("log") else ""
            print(f"sailplane up: failed: {summary['reason']}{where}", file=sys.stderr, flush=True)
        else:
            print(f"sailplane up: {summary['verdict']}: {summary['reason']}", flush=True)
        print(f"summary: {run_dir / 'summary.json'}", flush=True)
    if summary["verdict"] != FAILED:
        return 0
    failure = summary.get("failure") or {}
    return 2 if failure.get("during") == "start-up" and failure.get("exit_status") == 2 else 1


if __name__ == "__main__":
    sys.exit(main())
