"""Persistent state across flight-software restarts: what a reboot in flight keeps.

``python -m flight_sw run --state-dir DIR`` keeps two files in ``DIR``:

``state.json``
    Written atomically (temporary file, ``fsync``, ``os.replace``) whenever something it
    holds changes, never per step: parameters changed from their boot values, the
    mission (items, current item, last item reached), the mode and what it needs to fly
    on (:meth:`flight_sw.modes.ModeManager.export_state`), home (the flight's first nav fix)
    and the origin of the navigation frame its positions are in,
    the mode the ground last commanded, each signing stream's newest accepted timestamp
    (:meth:`protocols.signing.UplinkVerifier.export_state`: after a restart older frames are
    replays), the deep-space command queue with its history
    (:meth:`flight_sw.command_queue.CommandQueue.export_state`: commands accepted and not
    yet executed, and every remembered seq's outcome, so that a seq sent again after a
    restart is answered from the history and never executed twice) and the cumulative
    figures of the ``finished`` event (time in each mode, radio frames sent, steps). The
    command queue saves it *before* a command's status goes out (receipt, execution,
    refusal); mode and mission changes save it after the step they happen in; the
    cumulative figures are also saved every ``APP_CKPT_S`` of sim time.
``commands.jsonl``
    The vehicle's log: one line per command that reached a final state (executed,
    refused, expired, rejected as stale) ``{"seq", "sender", "command", "state", "time_us"}``
    (``sender``: :func:`flight_sw.command_queue.sender_key` of the frame's source),
    appended and flushed after ``state.json`` and before the status is sent. On resume a
    final state that ``state.json`` holds and the log lacks (a kill between the two
    writes) is appended, and a torn last line is cut, so the log has each (sender, seq) once.

On start with a ``state.json`` the process resumes from it: parameters, mission, mode,
commands; the estimator starts afresh and initialises from the sensors (its first nav
fix). Until then (at most ``APP_REINIT_S`` of sim time) the surfaces are held neutral, the
mode logic waits and the command queue executes nothing (the radio serves the link and
answers receipts; what came due runs at the end of the wait); then the mode's positions
(circle centre, mission leg) are moved from the saved navigation frame into the new one,
so nothing is flown from an estimate that is not there yet, ``APP_RESUMED`` is emitted (a
STATUSTEXT) and it flies on.

Not kept: the estimator's state (re-initialised: attitude converges again from the nav fix
and the air data), the soaring plan and arming (a vehicle in SOAR resumes in GLIDE),
telemetry rates set by SET_MESSAGE_INTERVAL, an upload or download in progress, the
interactive COMMAND_LONG retransmission memory, and the radio counters since the last
save. A ``state.json`` that does not parse, is not this format or holds values the
flight software refuses is an error (:class:`StateError`): ``run`` says why on stderr and
exits with status 2 rather than fly from a state it cannot trust; remove the file to boot
afresh.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flight_sw.command_queue import CommandStatus, State
from flight_sw.events import EventDef, Severity
from flight_sw.mission import MissionItem
from flight_sw.params import Param, ParamError
from flight_sw.types import Mode

if TYPE_CHECKING:
    from flight_sw.app import FlightSoftware

__all__ = ["EVENTS", "FORMAT", "PARAMS", "VERSION", "Persistence", "StateDir", "StateError", "write_atomic"]

FORMAT = "sailplane-flight-sw-state"
VERSION = 2  # 2: command-queue windows per sender (i11)

PARAMS = (
    Param("APP_CKPT_S", 10.0, "s", 0.0, 86400.0,
          "With --state-dir: the cumulative figures (mode times, frames sent) are also saved this often "
          "in sim time (0: only with other changes). Commands, mode and mission are saved on every change."),
    Param("APP_REINIT_S", 5.0, "s", 0.1, 600.0,
          "After a restart: longest sim time the surfaces stay neutral waiting for the estimator's first "
          "nav fix; then the modes fly on whatever estimate there is."),
)

EVENTS = (
    EventDef(0x0701, "APP_RESUMED", Severity.NOTICE,
             "resumed ({restarts}): {mode}, {pending} cmds waiting",
             "The flight software restarted and resumed from its persisted state (mode, mission, "
             "parameters, command queue); the estimator re-initialised from the sensors."),
)

_FINAL_STATES = frozenset({State.EXECUTED, State.REFUSED, State.EXPIRED, State.REJECTED_STALE})


def _triple_or_none(v: tuple[float, float, float] | None) -> list[float] | None:
    return None if v is None else [float(v[0]), float(v[1]), float(v[2])]


def _triple(v: Any) -> tuple[float, float, float] | None:
    """A saved (lat rad, lon rad, alt m), None kept; TypeError/ValueError/IndexError otherwise."""
    if v is None:
        return None
    if len(v) != 3:
        raise ValueError(f"expected [lat, lon, alt], got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


class StateError(Exception):
    """A state file that cannot be resumed from, with the reason."""


def write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` by ``text`` so that a kill at any point leaves the old or the new file."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:  # pragma: no cover (a directory that cannot be opened: the rename is still done)
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class StateDir:
    """The files of ``--state-dir DIR``: ``state.json`` and the command log ``commands.jsonl``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.state_path = self.path / "state.json"
        self.log_path = self.path / "commands.jsonl"
        self._log: Any = None
        self.saves = 0

    def load(self) -> dict | None:
        """The saved state, None if there is none; StateError if it cannot be used."""
        try:
            text = self.state_path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as exc:
            raise StateError(f"{self.state_path}: unreadable: {exc}") from None
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise StateError(f"{self.state_path}: not JSON ({exc}): corrupt") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise StateError(f"{self.state_path}: not a flight-software state file (format "
                             f"{data.get('format') if isinstance(data, dict) else None!r}, expected {FORMAT!r})")
        if data.get("version") != VERSION:
            raise StateError(f"{self.state_path}: state version {data.get('version')!r}, this flight software "
                             f"reads version {VERSION}")
        return data

    def save(self, data: dict) -> None:
        write_atomic(self.state_path, json.dumps({"format": FORMAT, "version": VERSION, **data},
                                                 separators=(",", ":"), allow_nan=True))
        self.saves += 1

    def logged_seqs(self) -> set[tuple[int, int]]:
        """(sender, seq) in the command log; a torn last line (a kill mid-write) is cut off first."""
        try:
            raw = self.log_path.read_bytes()
        except FileNotFoundError:
            return set()
        if raw and not raw.endswith(b"\n"):
            keep = raw.rfind(b"\n") + 1
            with open(self.log_path, "r+b") as f:
                f.truncate(keep)
            raw = raw[:keep]
        seqs = set()
        for line in raw.splitlines():
            try:
                entry = json.loads(line)
                seqs.add((int(entry.get("sender", 0)), int(entry["seq"])))
            except (ValueError, KeyError, TypeError):
                continue
        return seqs

    def log(self, rec: CommandStatus) -> None:
        """Append one final command state and flush it to the file."""
        if self._log is None:
            self._log = open(self.log_path, "a", encoding="utf-8")
        self._log.write(json.dumps({"seq": rec.seq, "sender": rec.sender, "command": rec.command, "state": rec.state.name.lower(),
                                    "time_us": rec.changed_us}) + "\n")
        self._log.flush()

    def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


class Persistence:
    """Saves a :class:`flight_sw.app.FlightSoftware`'s state on change and resumes it.

    ``FlightSoftware.step`` calls :meth:`after_step` (a tuple comparison when nothing
    changed); the command queue calls :meth:`_on_command` before each status goes out.
    """

    def __init__(self, fsw: FlightSoftware, state_dir: StateDir) -> None:
        self.fsw = fsw
        self.dir = state_dir
        self.boot_params = fsw.params.snapshot()  # the values of this boot (defaults and --param)
        self.restarts = 0
        self.resumed_from: dict | None = None
        self._frames_base = 0
        self._steps_base = 0
        self._key: tuple = ()
        self._next_ckpt_us: int | None = None
        fsw.persist = self
        if fsw.radio is not None:
            fsw.radio.cmdq.on_change = self._on_command

    # -- figures ------------------------------------------------------------------------
    def radio_frames_sent(self) -> int:
        radio = self.fsw.radio
        return self._frames_base + (sum(radio.stats.tx_by_type.values()) if radio is not None else 0)

    def steps(self) -> int:
        return self._steps_base + self.fsw.stats.steps

    # -- saving -------------------------------------------------------------------------
    def _change_key(self) -> tuple:
        fsw = self.fsw
        m = fsw.modes
        radio = fsw.radio
        return (fsw.params.version, fsw.mission.version, fsw.mission.current_seq, fsw.mission.reached_seq,
                m.transitions, m.mode, m._airspeed_override, getattr(radio, "intended_mode", 0))

    def after_step(self, now_us: int) -> None:
        """Save if a mode, the mission or a parameter changed in this step, or the checkpoint is due."""
        if self._change_key() != self._key:
            self.save(now_us)
            return
        due = self._next_ckpt_us
        if due is not None and now_us >= due:
            self.save(now_us)

    def snapshot(self, now_us: int) -> dict:
        fsw = self.fsw
        changed = {name: value for name, value in fsw.params.snapshot().items() if self.boot_params.get(name) != value}
        radio = fsw.radio
        home = fsw.home()
        return {
            "saved_us": now_us,
            "restarts": self.restarts,
            "params": changed,
            "mission": {"items": [asdict(it) for it in fsw.mission.items], "current_seq": fsw.mission.current_seq,
                        "reached_seq": fsw.mission.reached_seq},
            "modes": fsw.modes.export_state(),
            "home": list(home) if home is not None else None,
            "frame_origin": _triple_or_none(fsw.nav_frame_origin()),
            "intended_mode": getattr(radio, "intended_mode", 0),
            "cmdq": radio.cmdq.export_state() if radio is not None else None,
            "uplink_signing": radio.signing_state() if radio is not None else None,
            "figures": {"mode_time_us": {m.name: us for m, us in fsw.mode_time_us(now_us).items()},
                        "radio_frames_sent": self.radio_frames_sent(), "steps": self.steps()},
        }

    def save(self, now_us: int) -> None:
        self.dir.save(self.snapshot(now_us))
        self._key = self._change_key()
        ckpt = self.fsw.params["APP_CKPT_S"] if "APP_CKPT_S" in self.fsw.params else 0.0
        self._next_ckpt_us = now_us + int(ckpt * 1e6) if ckpt > 0 else None

    def _on_command(self, rec: CommandStatus) -> None:
        now_us = self.fsw.last_stamp_us
        self.save(now_us if now_us is not None else rec.changed_us)
        if rec.state in _FINAL_STATES and rec.finished:
            self.dir.log(rec)

    def close(self, now_us: int | None) -> None:
        """The last save (a clean exit), then close the log."""
        if now_us is not None:
            self.save(now_us)
        self.dir.close()

    # -- resuming -----------------------------------------------------------------------
    def resume(self, state: Mapping[str, Any]) -> None:
        """Take over a loaded state (before the first step); StateError if it cannot be used."""
        fsw = self.fsw
        where = self.dir.state_path
        try:
            for name, value in dict(state["params"]).items():
                fsw.params.set(str(name), float(value))
            mission = state["mission"]
            items = [MissionItem(**item) for item in mission["items"]]
            fsw.mission.set_items(items)
            if items:
                fsw.mission.set_current(int(mission["current_seq"]))
            fsw.mission.reached_seq = int(mission["reached_seq"])
            home, frame = _triple(state["home"]), _triple(state["frame_origin"])
            modes_state = dict(state["modes"])
            fig = state["figures"]
            mode_time = {Mode[str(k)]: int(v) for k, v in dict(fig["mode_time_us"]).items()}
            frames, steps = int(fig["radio_frames_sent"]), int(fig["steps"])
            restarts = int(state["restarts"]) + 1
            intended = int(state["intended_mode"])
            if fsw.radio is not None and state["cmdq"] is not None:
                fsw.radio.cmdq.restore_state(state["cmdq"])
            if fsw.radio is not None and state.get("uplink_signing"):  # absent in states saved before it
                fsw.radio.restore_signing_state(state["uplink_signing"])
            fsw.begin_resume(modes_state, home, frame, mode_time, int(state["saved_us"]))
        except ParamError as exc:
            raise StateError(f"{where}: parameter refused: {exc}") from None
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise StateError(f"{where}: {type(exc).__name__}: {exc}") from None
        if fsw.radio is not None:
            fsw.radio.intended_mode = intended
        self._frames_base, self._steps_base, self.restarts = frames, steps, restarts
        self.resumed_from = dict(state)
        if fsw.radio is not None:  # a final state saved but not logged (a kill between the two writes)
            logged = self.dir.logged_seqs()
            for rec in list(fsw.radio.cmdq._records.values()):
                if rec.state in _FINAL_STATES and rec.finished and rec.key not in logged:
                    self.dir.log(rec)
        self._key = self._change_key()

    def resumed_text(self) -> tuple[EventDef, dict]:
        fsw = self.fsw
        pending = fsw.radio.cmdq.pending if fsw.radio is not None else 0
        return EVENTS[0], {"restarts": self.restarts, "mode": fsw.modes.mode.name, "pending": pending}
