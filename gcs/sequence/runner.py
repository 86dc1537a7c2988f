"""Running a sequence against a station, in sim time: the step helpers, the runner, the report."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from gcs.ground import GroundStation
from gcs.sequence.predicates import Env, Predicate, _state_name, environment
from gcs.sequence.schema import (COMMAND_STATES, DEFAULT_COMMAND_TIMEOUT_S, DEFAULT_FAULT_TIMEOUT_S,
                                 DEFAULT_LINK_TIMEOUT_S, FINAL_STATES, CheckAlwaysStep, CheckNeverStep, CheckStep,
                                 CommandStep, LinkStep, RestartStep, SensorFaultStep, Sequence, SetParamStep, Step,
                                 UploadMissionStep, WaitStep, WaitUntilStep)

__all__ = ["Report", "StepResult", "check", "check_always", "check_never", "command", "command_record_dict",
           "mission_items", "resolve_param", "restart", "run_sequence", "sensor_fault", "set_link", "wait_until"]


@dataclass
class StepResult:
    """One row of the report's step table (sim times in seconds)."""

    step: int
    name: str
    kind: str
    started_s: float | None
    ended_s: float | None
    status: str  # pass | fail | skipped
    detail: str = ""

    @property
    def passed(self) -> bool:
        return self.status == "pass"


def _now_s(station: Any) -> float:
    return station.sim_time_us * 1e-6


def _pred_callable(fn: Callable[[], bool]) -> Callable[..., bool]:
    """Stations may call a predicate with or without an argument."""
    return lambda *_a, **_k: fn()


def _result(station, step_no, name, kind, t0, ok, detail) -> StepResult:
    return StepResult(step_no, name, kind, t0, _now_s(station), "pass" if ok else "fail", detail)


def _fmt(values: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in values.items())


def _as_predicate(predicate: Predicate | Mapping[str, Any]) -> Predicate:
    return predicate if isinstance(predicate, Predicate) else Predicate(predicate)


def _no_value(pred: Predicate, env: Env) -> str:
    return f"no value for {', '.join(pred.missing(env))}"


def wait_until(station: GroundStation, predicate, timeout_s: float, *, wall_guard_s: float | None = None,
               commands: Mapping[str, Any] | None = None, step: int = 0, name: str = "wait_until") -> StepResult:
    """Wait (sim time) until ``predicate`` holds; fail after ``timeout_s`` sim seconds, saying
    which values never arrived if it was still unknown."""
    pred = _as_predicate(predicate)
    t0 = _now_s(station)
    last: dict = {}

    def test() -> bool:
        env = environment(station, commands)
        last["env"] = env
        return pred.evaluate(env) is True

    ok = test() or bool(station.wait_until(_pred_callable(test), timeout_s, wall_guard_s=wall_guard_s))
    env = last.get("env") or environment(station, commands)
    vals = _fmt(pred.values(env))
    t1 = _now_s(station)
    if ok:
        detail = f"held at t={t1:.1f} s ({vals})"
    elif pred.evaluate(env) is None:
        detail = f"not within {timeout_s:g} s sim: {_no_value(pred, env)} (never arrived; last: {vals})"
    else:
        detail = f"not within {timeout_s:g} s sim (last: {vals})"
    return _result(station, step, name, "wait_until", t0, ok, detail)


def check(station: GroundStation, predicate, *, commands: Mapping[str, Any] | None = None, step: int = 0,
          name: str = "check") -> StepResult:
    """The predicate, now; a value it reads that has not arrived fails it."""
    pred = _as_predicate(predicate)
    t0 = _now_s(station)
    env = environment(station, commands)
    verdict = pred.evaluate(env)
    if verdict is None:
        return _result(station, step, name, "check", t0, False,
                       f"unknown: {_no_value(pred, env)} (never arrived; {_fmt(pred.values(env))})")
    return _result(station, step, name, "check", t0, verdict,
                   ("holds: " if verdict else "false: ") + _fmt(pred.values(env)))


def _window(station: GroundStation, predicate, window_s: float, *, never: bool, wall_guard_s, commands,
            step, name) -> StepResult:
    pred = _as_predicate(predicate)
    kind = "check_never" if never else "check_always"
    t0 = _now_s(station)
    end_us = station.sim_time_us + round(window_s * 1e6)
    seen: dict[str, Any] = {"n": 0, "bad": None}

    def violated() -> bool:
        if station.sim_time_us > end_us:
            return False
        env = environment(station, commands)
        verdict = pred.evaluate(env)
        if verdict is None:
            seen["bad"] = (_now_s(station), f"unknown: {_no_value(pred, env)}", pred.values(env))
            return True
        newest = pred.newest_s(env)
        if newest is not None and newest >= t0:  # a value that arrived within the window
            seen["n"] += 1
        if verdict == never:
            seen["bad"] = (_now_s(station), "became true" if never else "violated", pred.values(env))
            return True
        return False

    if not violated():
        station.wait_until(_pred_callable(violated), window_s, wall_guard_s=wall_guard_s)
    if seen["bad"] is not None:
        t_bad, what, vals = seen["bad"]
        return _result(station, step, name, kind, t0, False,
                       f"{what} at t={t_bad:.1f} s after {t_bad - t0:.1f} s of {window_s:g} s ({_fmt(vals)})")
    span = _now_s(station) - t0
    if span < window_s * 0.999:
        return _result(station, step, name, kind, t0, False,
                       f"window cut short: {span:.1f} of {window_s:g} s sim (wall guard or end of run)")
    if seen["n"] == 0:
        env = environment(station, commands)
        newest = pred.newest_s(env)
        return _result(station, step, name, kind, t0, False,
                       f"no sample in {window_s:g} s sim: none of {', '.join(pred.keys())} arrived in the window "
                       f"(newest from t={newest:.1f} s): nothing was checked")
    return _result(station, step, name, kind, t0, True, f"held over {window_s:g} s sim, {seen['n']} samples")


def check_always(station: GroundStation, predicate, window_s: float, *, wall_guard_s: float | None = None,
                 commands: Mapping[str, Any] | None = None, step: int = 0, name: str = "check_always") -> StepResult:
    """The predicate holds at every station update during ``window_s`` sim seconds."""
    return _window(station, predicate, window_s, never=False, wall_guard_s=wall_guard_s, commands=commands,
                   step=step, name=name)


def check_never(station: GroundStation, predicate, window_s: float, *, wall_guard_s: float | None = None,
                commands: Mapping[str, Any] | None = None, step: int = 0, name: str = "check_never") -> StepResult:
    """The predicate is false (known false) at every station update during ``window_s`` sim seconds."""
    return _window(station, predicate, window_s, never=True, wall_guard_s=wall_guard_s, commands=commands,
                   step=step, name=name)


def resolve_param(p: Any) -> float:
    """A command parameter: numbers as they are; names from the dialect's enums
    (``LOITER`` → SAILPLANE_MODE_LOITER, or a full entry name such as ``MAV_MODE_FLAG_...``)."""
    if not isinstance(p, str):
        return float(p)
    from protocols.mavlink import dialect

    d = dialect()
    for candidate in (p, f"SAILPLANE_MODE_{p.upper()}", p.upper()):
        for enum in d.enums.values():
            for value, entry in enum.items():
                if entry.name == candidate:
                    return float(value)
    raise ValueError(f"unknown enum name {p!r} (a SAILPLANE_MODE such as LOITER, or a dialect enum entry)")


def command(station: GroundStation, cmd, params=(), *, at_s=None, after_s=None, expect: str | None = None,
            timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S, wall_guard_s: float | None = None,
            command_id: str | None = None, commands: dict[str, Any] | None = None, step: int = 0,
            name: str = "command") -> StepResult:
    """Send a deep-space command; with ``expect``, wait (sim time) for that state. With
    ``command_id``, its record is stored in ``commands`` (the run's records by id)."""
    t0 = _now_s(station)
    try:
        values = [resolve_param(p) for p in params]
    except ValueError as exc:
        return _result(station, step, name, "command", t0, False, str(exc))
    kw = {}
    if at_s is not None:
        kw["at_s"] = at_s
    if after_s is not None:
        kw["after_s"] = after_s
    rec = station.send_command(cmd, tuple(values), **kw)
    if command_id is not None:
        if commands is None:
            raise ValueError("command_id needs the run's commands dict to store the record in")
        commands[command_id] = rec
    seq = getattr(rec, "seq", "?")
    tag = f" at {at_s:g} s" if at_s is not None else f" {after_s:g} s after receipt" if after_s is not None else ""
    if expect is None:
        return _result(station, step, name, "command", t0, True, f"seq {seq} sent{tag} ({_state_name(rec.state)})")
    order = list(COMMAND_STATES)

    def reached() -> bool:
        s = _state_name(rec.state)
        if s in FINAL_STATES:
            return True
        return expect not in FINAL_STATES and s in order and order.index(s) >= order.index(expect)

    done = reached() or bool(station.wait_until(_pred_callable(reached), timeout_s, wall_guard_s=wall_guard_s))
    s = _state_name(rec.state)
    ok = s == expect or (expect not in FINAL_STATES and done and s in order
                         and order.index(s) >= order.index(expect) and s not in ("refused", "expired"))
    bits = [f"seq {seq}{tag}: {s}"]
    for attr in ("result", "reason"):
        v = getattr(rec, attr, None)
        if v not in (None, "", 0) or (attr == "result" and v is not None and s != "executed"):
            bits.append(f"{attr} {getattr(v, 'name', v)}")
    if not done:
        bits.append(f"no '{expect}' within {timeout_s:g} s sim")
    elif not ok:
        bits.append(f"expected {expect}")
    return _result(station, step, name, "command", t0, ok, ", ".join(bits))


def _ack_window_s(station: GroundStation, at_s: float | None, timeout_s: float) -> float:
    """Sim seconds to wait for an acknowledgement: ``timeout_s`` after ``at_s`` (or after now)."""
    return timeout_s + max(0.0, (at_s or 0.0) - _now_s(station))


def set_link(station: GroundStation, changes: Mapping[str, Any], timeout_s: float = DEFAULT_LINK_TIMEOUT_S, *,
             at_s: float | None = None, wall_guard_s: float | None = None, step: int = 0,
             name: str = "link") -> StepResult:
    """Request ``[link]`` changes of the plant, now or at sim time ``at_s``; pass when it
    acknowledges them applied (within ``timeout_s`` sim seconds of ``at_s`` or now)."""
    t0 = _now_s(station)
    rec = station.set_link(**changes) if at_s is None else station.set_link(at_s=at_s, **changes)
    if not rec.done:
        station.wait_until(_pred_callable(lambda: rec.done), _ack_window_s(station, at_s, timeout_s),
                           wall_guard_s=wall_guard_s)
    what = _fmt(dict(changes)) + ("" if at_s is None else f" at {at_s:g} s")
    if rec.state == "applied":
        when = getattr(rec, "ack_time_us", None) if at_s is not None else None
        return _result(station, step, name, "link", t0, True, f"{what}: applied by the plant"
                       + ("" if when is None else f" at t={when / 1e6:.3f} s"))
    if rec.state == "rejected":
        return _result(station, step, name, "link", t0, False, f"{what}: rejected by the plant: {rec.reason}")
    return _result(station, step, name, "link", t0, False,
                   f"{what}: no acknowledgement from the plant within {timeout_s:g} s sim"
                   + (f" ({rec.state})" if rec.state != "sent" else ""))


def sensor_fault(station: GroundStation, unit: str, type: str, *, at_s: float | None = None,
                 params: Mapping[str, Any] | None = None, wait: bool = True,
                 timeout_s: float = DEFAULT_FAULT_TIMEOUT_S, wall_guard_s: float | None = None, step: int = 0,
                 name: str = "sensor_fault") -> StepResult:
    """Inject a device failure (``fault/set``), now or at sim time ``at_s``; pass when the plant
    acknowledges it applied (``wait=False``: scheduled or applied), within ``timeout_s`` sim
    seconds of ``at_s`` or now; a rejection fails, quoting the plant's reason."""
    t0 = _now_s(station)
    rec = station.set_fault(unit, type, at_s=at_s, params=None if params is None else dict(params))
    targets = ("applied", "rejected") if wait else ("scheduled", "applied", "rejected")
    if rec.state not in targets:
        station.wait_until(_pred_callable(lambda: rec.state in targets), _ack_window_s(station, at_s, timeout_s),
                           wall_guard_s=wall_guard_s)
    what = f"{rec.unit} {rec.type}" + ("" if not params else f" {_fmt(dict(params))}") \
        + ("" if at_s is None else f" at {at_s:g} s")
    when = getattr(rec, "ack_time_us", None)
    if rec.state == "applied":
        return _result(station, step, name, "sensor_fault", t0, True, f"{what}: applied by the plant"
                       + ("" if when is None else f" at t={when / 1e6:.3f} s"))
    if rec.state == "scheduled" and not wait:
        return _result(station, step, name, "sensor_fault", t0, True, f"{what}: scheduled by the plant")
    if rec.state == "rejected":
        return _result(station, step, name, "sensor_fault", t0, False, f"{what}: rejected by the plant: {rec.reason}")
    return _result(station, step, name, "sensor_fault", t0, False,
                   f"{what}: no acknowledgement from the plant within {timeout_s:g} s sim"
                   + (f" ({rec.state})" if rec.state != "sent" else ""))


class Harness(Protocol):
    """What a restart step needs of the launched stack (:class:`gcs.up.Stack` provides it)."""

    def restart_flight_software(self, sig: Any = ..., *, sim_time_s: float | None = None) -> dict:
        """Kill the flight software with ``sig``, start it again, wait until it is ready; its
        record (``old_pid``, ``pid``, ``old_signal`` ...). ``sim_time_s``: when it was killed."""
        ...


def restart(station: GroundStation, harness: Harness | None, process: str = "flight_sw", *,
            at_s: float | None = None, sig: str = "KILL", timeout_s: float = DEFAULT_LINK_TIMEOUT_S,
            wall_guard_s: float | None = None, step: int = 0, name: str = "restart") -> StepResult:
    """Hold the plant at sim time ``at_s`` (now if None), restart ``process`` through ``harness``
    with signal ``sig`` (KILL or TERM), resume the plant. Fails, saying why, without a harness,
    when the plant rejects or does not answer the hold (``timeout_s`` sim seconds after
    ``at_s``) or when the restart fails. A station without ``hold`` kills once its sim time
    reaches ``at_s`` (the plant still waits in its lockstep step while the process is down)."""
    t0 = _now_s(station)
    what = f"{process} SIG{sig}" + ("" if at_s is None else f" at {at_s:g} s")
    if harness is None:
        return _result(station, step, name, "restart", t0, False,
                       f"{what}: no launched stack to restart it in (sailplane run --connect attaches to a "
                       "running one: restart steps need sailplane run without --connect)")
    if process != "flight_sw":
        return _result(station, step, name, "restart", t0, False, f"{what}: only flight_sw can be restarted")
    hold = getattr(station, "hold", None)
    held = None
    if callable(hold):
        held = hold(at_s)
        window = _ack_window_s(station, at_s, timeout_s)
        if not held.done:
            station.wait_until(_pred_callable(lambda: held.done), window, wall_guard_s=wall_guard_s)
        if held.state != "held":
            if held.state == "rejected":
                return _result(station, step, name, "restart", t0, False,
                               f"{what}: hold rejected by the plant: {held.reason}")
            station.resume()  # cancel a hold that may still come due
            return _result(station, step, name, "restart", t0, False,
                           f"{what}: the plant did not hold within {window:g} s sim ({held.state})")
        kill_s = held.ack_time_us / 1e6 if getattr(held, "ack_time_us", None) is not None else _now_s(station)
    else:
        if at_s is not None and station.sim_time_us < at_s * 1e6:
            station.wait_until(_pred_callable(lambda: station.sim_time_us >= at_s * 1e6), at_s - _now_s(station)
                               + timeout_s, wall_guard_s=wall_guard_s)
        kill_s = _now_s(station)
    try:
        info = harness.restart_flight_software(sig, sim_time_s=kill_s)
        error = None
    except Exception as exc:  # the restart's failure is this step's (and, from the Stack, the run's)
        info, error = {}, f"{type(exc).__name__}: {exc}" if not str(exc).startswith(process) else str(exc)
    finally:
        if held is not None:
            station.resume(wait=True, wall_guard_s=wall_guard_s)
    plant = "plant held" if held is not None else "plant waiting in its step"
    if error is not None:
        return _result(station, step, name, "restart", t0, False, f"{what}: at t={kill_s:.3f} s ({plant}): {error}")
    rc = info.get("old_signal") or f"status {info.get('old_exit_status')}"
    return _result(station, step, name, "restart", t0, True,
                   f"pid {info.get('old_pid')} ended by {rc} at t={kill_s:.3f} s ({plant}); pid {info.get('pid')} "
                   f"ready ({'resuming its state' if info.get('resuming') else 'no state: booted afresh'})")


def mission_items(items: list[dict]) -> list:
    """MAVSDK ``mission_raw`` items (NAV_WAYPOINT, global frame) from ``{lat, lon, alt[, acceptance_m]}``."""
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    from protocols.mavlink import dialect

    d = dialect()
    return [RawItem(i, d.MAV_FRAME_GLOBAL_INT, d.MAV_CMD_NAV_WAYPOINT, int(i == 0), 1,
                    0.0, float(wp.get("acceptance_m", 0.0)), 0.0, float("nan"),
                    round(wp["lat"] * 1e7), round(wp["lon"] * 1e7), float(wp["alt"]), d.MAV_MISSION_TYPE_MISSION)
            for i, wp in enumerate(items)]


def _upload_mission(station, items: list[dict], timeout_s: float, step: int, name: str,
                    mission_port: int | None) -> StepResult:
    """Interactive path only (MAVSDK on its own bridge endpoint ``mission_port``)."""
    t0 = _now_s(station)
    station.require_interactive("mission upload")  # StationError on a deep-space profile
    if mission_port is None:
        return _result(station, step, name, "upload_mission", t0, False,
                       "no MAVSDK bridge endpoint: run_sequence(..., mission_port=PORT) with PORT one of "
                       "the bridge's endpoints (sailplane run adds one)")
    import asyncio

    from gcs import interactive

    down = asyncio.run(interactive.upload_mission(station, mission_port, mission_items(items)))
    ok = len(down) == len(items)
    return _result(station, step, name, "upload_mission", t0, ok,
                   f"{len(items)} items uploaded, {len(down)} read back")


def _run_step(st: Step, station: GroundStation, guard: float | None, commands: dict[str, Any],
              mission_port: int | None = None, harness: Harness | None = None) -> StepResult:
    a, n, i = st.spec, st.name, st.index
    if isinstance(a, WaitStep):
        t0 = _now_s(station)
        station.wait_sim(a.wait, wall_guard_s=guard)
        span = _now_s(station) - t0
        ok = span >= a.wait * 0.999
        return _result(station, i, n, "wait", t0, ok, f"{span:.1f} s sim" + ("" if ok else f" of {a.wait:g}"))
    if isinstance(a, WaitUntilStep):
        return wait_until(station, a.wait_until, a.timeout_s, wall_guard_s=guard, commands=commands, step=i, name=n)
    if isinstance(a, CheckStep):
        return check(station, a.check, commands=commands, step=i, name=n)
    if isinstance(a, CheckAlwaysStep):
        return check_always(station, a.check_always, a.window_s, wall_guard_s=guard, commands=commands,
                            step=i, name=n)
    if isinstance(a, CheckNeverStep):
        return check_never(station, a.check_never, a.window_s, wall_guard_s=guard, commands=commands,
                           step=i, name=n)
    if isinstance(a, CommandStep):
        return command(station, a.command, a.params, at_s=a.at, after_s=a.after, expect=a.expected,
                       timeout_s=a.timeout_s, wall_guard_s=guard, command_id=a.id, commands=commands, step=i, name=n)
    if isinstance(a, SetParamStep):
        t0 = _now_s(station)
        p = a.set_param
        rec = station.set_param(p.name, p.value)
        if hasattr(rec, "done") and not rec.done:
            station.wait_until(_pred_callable(lambda: rec.done), a.timeout_s, wall_guard_s=guard)
        state = getattr(rec, "state", "accepted")
        ok = state == "accepted"
        echo = getattr(rec, "echoed", None)
        detail = f"{p.name} = {p.value:g}: {state}" + ("" if echo is None else f" (vehicle echoes {echo:g})")
        if state == "sent":
            detail += f", no echo within {a.timeout_s:g} s sim"
        return _result(station, i, n, "set_param", t0, ok, detail)
    if isinstance(a, UploadMissionStep):
        return _upload_mission(station, [wp.as_dict() for wp in a.upload_mission], a.timeout_s, i, n, mission_port)
    if isinstance(a, LinkStep):
        return set_link(station, a.link, a.timeout_s, at_s=a.at, wall_guard_s=guard, step=i, name=n)
    if isinstance(a, RestartStep):
        return restart(station, harness, a.restart, at_s=a.at, sig=a.signal, timeout_s=a.timeout_s,
                       wall_guard_s=guard, step=i, name=n)
    if isinstance(a, SensorFaultStep):
        f = a.sensor_fault
        return sensor_fault(station, f.unit, f.type, at_s=f.at, params=f.params, wait=a.waits,
                            timeout_s=a.timeout_s, wall_guard_s=guard, step=i, name=n)
    raise AssertionError(st.kind)  # pragma: no cover


@dataclass
class Report:
    """Outcome of one sequence run: the step table, command records, events received, timings."""

    sequence: str
    steps: list[StepResult] = field(default_factory=list)
    commands: list[dict] = field(default_factory=list)
    #: flight-software events the station received (name, id, time_s onboard, severity, args, text)
    events: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    sim_start_s: float | None = None
    sim_end_s: float | None = None
    plots: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)
    history: Any = None

    @property
    def passed(self) -> bool:
        return bool(self.steps) and all(s.passed for s in self.steps)

    def table(self) -> str:
        head = f"{'step':>4}  {'name':<24} {'kind':<14} {'start s':>9} {'end s':>9}  {'status':<7} detail"
        rows = [head, "-" * len(head)]
        for s in self.steps:
            t0 = "" if s.started_s is None else f"{s.started_s:9.1f}"
            t1 = "" if s.ended_s is None else f"{s.ended_s:9.1f}"
            rows.append(f"{s.step:>4}  {s.name[:24]:<24} {s.kind:<14} {t0:>9} {t1:>9}  {s.status:<7} {s.detail}")
        sim = ""
        if self.sim_start_s is not None and self.sim_end_s is not None:
            sim = f", {self.sim_end_s - self.sim_start_s:.0f} s sim"
        rec = self.info.get("records")
        if isinstance(rec, dict) and rec.get("generated") is not None:
            rows.append(f"records: {rec['generated']} generated on board, {rec['closed']} closed, "
                        f"{rec['received']} received, {rec['missing']} missing, {rec['lost_on_board']} lost on board")
        rows.append(f"{self.sequence}: {'PASS' if self.passed else 'FAIL'} "
                    f"({sum(s.passed for s in self.steps)}/{len(self.steps)} steps{sim}, {self.wall_s:.1f} s wall)")
        return "\n".join(rows)

    def to_dict(self) -> dict:
        return {"sequence": self.sequence, "passed": self.passed, "wall_s": self.wall_s,
                "sim_start_s": self.sim_start_s, "sim_end_s": self.sim_end_s,
                "steps": [asdict(s) for s in self.steps], "commands": self.commands,
                "events": self.events, "plots": self.plots, **self.info}

    def write(self, directory: str | Path, history: Any = None) -> Path:
        """``report.json`` and the PNG plots into ``directory``; returns the JSON path."""
        from gcs.report import write_plots

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        hist = history if history is not None else self.history
        try:
            self.plots = [p.name for p in write_plots(hist, directory, self)] if hist is not None else []
        except Exception as exc:  # plots are a by-product: never lose the table for them
            self.info["plot_error"] = f"{type(exc).__name__}: {exc}"
        path = directory / "report.json"
        path.write_text(json.dumps(self.to_dict(), indent=2, default=str))
        return path


def command_record_dict(rec: Any) -> dict:
    if callable(getattr(rec, "as_dict", None)):
        out = rec.as_dict()
        if hasattr(rec, "executed_times"):
            out["executions"] = len(rec.executed_times)
        return json.loads(json.dumps(out, default=str))
    out = {}
    for k in ("seq", "command", "params", "state", "result", "reason", "at_s", "after_s", "times", "transitions"):
        if hasattr(rec, k):
            v = getattr(rec, k)
            if k == "state":
                v = _state_name(v)
            elif hasattr(v, "name") and not isinstance(v, (str, int, float)):
                v = v.name
            out[k] = v
    if not out:
        try:
            out = asdict(rec)
        except TypeError:
            out = {"repr": repr(rec)}
    return json.loads(json.dumps(out, default=lambda o: getattr(o, "name", str(o))))


def event_record_dict(rec: Any) -> dict:
    """An :class:`gcs.station.EventRecord` (or a fake's) as JSON-ready data."""
    out = rec.as_dict() if callable(getattr(rec, "as_dict", None)) else dict(getattr(rec, "__dict__", {}))
    return json.loads(json.dumps(out, default=str))


def run_sequence(seq: Sequence, station: GroundStation, *, wall_guard_s: float | None = None,
                 mission_port: int | None = None, log: Callable[[str], None] | None = None,
                 harness: Harness | None = None) -> Report:
    """Run every step against ``station`` (started, telemetry flowing); never raises for a
    failing step: the report says what failed and why. Command ids (``command.<id>``) are
    this run's: a new run starts with none."""
    guard = wall_guard_s if wall_guard_s is not None else seq.wall_guard_s
    commands: dict[str, Any] = {}  # command step id -> its record, for this run only
    report = Report(sequence=seq.name)
    wall0 = time.monotonic()
    report.sim_start_s = _now_s(station)
    stop = False
    for st in seq.steps:
        if stop:
            report.steps.append(StepResult(st.index, st.name, st.kind, None, None, "skipped",
                                           "after an earlier failure (on_fail: stop)"))
            continue
        t0 = _now_s(station)
        try:
            res = _run_step(st, station, guard, commands, mission_port, harness)
        except Exception as exc:  # a step's error is that step's failure, not the runner's
            res = StepResult(st.index, st.name, st.kind, t0, _now_s(station), "fail",
                             f"{type(exc).__name__}: {exc}")
        report.steps.append(res)
        if log is not None:
            log(f"[t={res.ended_s or 0:8.1f} s] step {res.step} ({res.name}): {res.status} {res.detail}")
        if not res.passed and (st.on_fail or seq.on_fail) == "stop":
            stop = True
    report.sim_end_s = _now_s(station)
    report.wall_s = time.monotonic() - wall0
    report.commands = [command_record_dict(r) for r in list(getattr(station, "commands", []) or [])]
    faults = [r.as_dict() for r in list(getattr(station, "fault_requests", []) or []) if hasattr(r, "as_dict")]
    if faults:
        report.info["faults"] = faults
    report.events = [event_record_dict(e) for e in list(getattr(station, "events", []) or [])]
    report.history = getattr(station, "history", None)
    return report
