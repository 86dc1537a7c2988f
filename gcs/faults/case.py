"""One fault case: a seeded, supervised stack of its own, its sequence, and the figures behind its verdict.

:func:`run_case` (a :class:`gcs.faults.schema.CaseSpec` as a dict, a run folder) writes the
case's derived scenario (``scenario.toml``: the case's seed, duration and table overrides over
its scenario), starts :class:`gcs.up.Stack` with a :class:`gcs.station.Station` on it (own
ports, own Zenoh endpoint), runs the faults and steps as one sequence
(:func:`gcs.sequence.runner.run_sequence`), lets the plant run to the case's end in sim time
(so that every counter is read at the same sim time), stops the stack and returns a plain,
JSON-able dict (:func:`figures` explains each figure). It never raises for a failing case.

``python -m gcs.faults.case CASE.json RUN_DIR`` runs one case in a process of its own and
prints the result as the last JSON line of stdout: what the executors call, so that each
case's stack is started from a fresh main thread (children die with the thread that forked
them, see :class:`gcs.up.Child`) on whichever machine runs it.
"""

from __future__ import annotations

import inspect
import json
import math
import struct
import sys
import threading
import time
import tomllib
import traceback
from pathlib import Path
from typing import Any

__all__ = ["figures", "read_tlog", "run_case", "scenario_toml", "sequence_steps", "verdict"]

#: sim seconds between the points of a plotted series (at most MAX_POINTS points per series)
SERIES_PERIOD_S = 1.0
MAX_POINTS = 2000
#: wall seconds the sim clock may stand still after the sequence before the case is given up
END_STALL_WALL_S = 60.0
UNAVAILABLE = "unavailable"
#: the plant's sim/clock rate when a scenario does not set [hil] clock_rate_hz (sitl.scenario's default)
DEFAULT_CLOCK_RATE_HZ = 50.0
#: truth extremes count from this plant sample time (µs) on: our sim/truth subscriber attaches
#: while the first steps run, so samples before it would depend on the wall timing of start-up
#: (the plant's own max load factor covers every step)
TRUTH_FROM_US = 2_000_000


# -- the derived scenario ----------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise ValueError(f"cannot write {type(v).__name__} {v!r} to TOML")


def _toml(doc: dict, prefix: str = "") -> list[str]:
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            name = f"{prefix}{json.dumps(k)}"
            lines += ["", f"[{name}]", *_toml(v, name + ".")]
    return lines


def _merge(base: Any, top: Any) -> Any:
    if isinstance(base, dict) and isinstance(top, dict):
        out = dict(base)
        for k, v in top.items():
            out[k] = _merge(base[k], v) if k in base else v
        return out
    return top


def scenario_toml(case: dict) -> str:
    """The case's scenario: its file with ``seed``, ``duration_s``, the override tables and the
    flight-software parameters laid over it, the airframe path made absolute (the file is
    written into the run folder). The plant validates it, naming the file and field."""
    from protocols.data import read_text, resolve_scenario

    source = resolve_scenario(case["scenario"])
    doc = tomllib.loads(read_text(source))
    if isinstance(doc.get("airframe"), str):
        doc["airframe"] = str((Path(source).resolve().parent / doc["airframe"]).resolve())
    doc["name"] = f"{doc.get('name', Path(source).stem)}/{case['name']}"
    if case.get("seed") is not None:
        doc["seed"] = int(case["seed"])
    if case.get("duration_s") is not None:
        doc["duration_s"] = float(case["duration_s"])
    for table, values in (case.get("overrides") or {}).items():
        doc[table] = _merge(doc.get(table, {}), values)
    if case.get("ground_sync_s"):
        hil = doc.setdefault("hil", {})
        hil["ground_sync"] = True  # the station's grants pace the plant
        rate = hil.get("clock_rate_hz", DEFAULT_CLOCK_RATE_HZ)
        if not isinstance(rate, (int, float)) or rate <= 0 or case["ground_sync_s"] < 1.0 / rate:
            raise ValueError(f"ground_sync_s {case['ground_sync_s']:g} s must be at least the plant's sim/clock "
                             f"period (hil.clock_rate_hz {rate!r}): the station grants on its clock samples")
    if case.get("fsw_params"):
        fsw = doc.setdefault("flight_software", {})
        fsw["params"] = _merge(fsw.get("params", {}), dict(case["fsw_params"]))
    head = f"# {case['name']}: derived by sailplane faults from {source}\n"
    return head + "\n".join(_toml(doc)) + "\n"


# -- faults as sequence steps ------------------------------------------------------------------

def sequence_steps(case: dict) -> tuple[list, list[dict], list[str]]:
    """The case's faults as sequence steps placed before its steps, the link faults the case
    schedules at the plant itself, and what this stack lacks to run them (empty: nothing).

    Device failures are ``sensor_fault`` steps with ``at`` and ``wait: false`` (they pass once
    the plant has scheduled them; they take effect at their sim time); restarts are
    ``restart`` steps in the order of their ``at`` (each waits for its sim time). A link step
    with ``at`` waits until it is applied, which would hold the case's own steps back, so link
    faults are sent with ``station.set_link(at_s=...)`` before the steps run and their
    acknowledgements are checked at the end."""
    from gcs.sequence import schema

    missing: list[str] = []
    steps: list = []
    links: list[dict] = []
    for f in case.get("faults", []):
        at = f["at"]
        name = f.get("name")
        if "link" in f:
            if "at" not in schema.LinkStep.model_fields:
                missing.append("link changes with 'at' (C1)")
            links.append(f)
            continue
        if "sensor_fault" in f:
            if "sensor_fault" not in schema.STEP_KINDS:
                missing.append("sensor_fault steps (C5)")
            sf = f["sensor_fault"]
            step: dict = {"sensor_fault": {"unit": sf["unit"], "type": sf["type"], "at": at,
                                           **({"params": sf["params"]} if sf.get("params") else {})},
                          "wait": False}
        else:
            if "restart" not in schema.STEP_KINDS:
                missing.append("restart steps (C4)")
            step = {"restart": "flight_sw", "at": at, **({"signal": f["signal"]} if f.get("signal") else {})}
        if name:
            step["name"] = name
        steps.append(step)
    # scheduled faults first (they do not block), restarts in the order of their sim times
    steps.sort(key=lambda s: ("restart" in s, s.get("at") or s.get("sensor_fault", {}).get("at", 0.0)))
    return steps + list(case["steps"]), links, missing


# -- the tlog ----------------------------------------------------------------------------------

def read_tlog(path: Path) -> list[tuple[int, int, Any]]:
    """``(stamp_us, direction, message)`` of every decodable frame of a bridge tlog
    (direction 0: downlink, 1: uplink; the stamp's two low bits, see gcs.bridge)."""
    from protocols.mavlink import new_mav

    try:
        data = Path(path).read_bytes()
    except OSError:
        return []
    mav = new_mav(255, 0)
    out = []
    i, n = 0, len(data)
    while i + 8 + 8 <= n:
        (stamp,) = struct.unpack(">Q", data[i:i + 8])
        j = i + 8
        stx = data[j]
        if stx == 0xFD:
            length = data[j + 1] + 12 + (13 if data[j + 2] & 1 else 0)
        elif stx == 0xFE:
            length = data[j + 1] + 8
        else:
            break  # not a frame: the log is out of step from here on
        frame = data[j:j + length]
        i = j + length
        try:
            msg = mav.decode(bytearray(frame))
        except Exception:
            continue
        out.append((stamp & ~3, stamp & 3, msg))
    return out


# -- running -----------------------------------------------------------------------------------

class _TruthRecorder:
    """``sim/truth`` on our own Zenoh session: extremes over every sample and a decimated
    series, by the plant's own sample time (HIL_STATE_QUATERNION time_usec)."""

    def __init__(self, endpoint: str, vehicle_id: str, period_s: float) -> None:
        import zenoh

        from protocols.zenoh_net import Keys, session_config

        self.period_us = max(1, round(period_s * 1e6))
        self.samples = 0
        self.gaps = 0  # samples whose time step was more than twice the previous one
        self.first_us: int | None = None
        self.last_us: int | None = None
        self._dt_us: int | None = None
        self.min_altitude_m = math.inf
        self.max_load_factor = -math.inf
        self.max_bank_deg = 0.0
        self.series: list[tuple[float, float, float, float]] = []  # t_s, altitude, airspeed, roll_deg
        self._next_us = 0
        self._lock = threading.Lock()
        self._session = zenoh.open(session_config(connect=[endpoint]))
        self._sub = self._session.declare_subscriber(Keys(vehicle_id).sim_truth, self._on)

    def _on(self, sample: Any) -> None:
        from gcs.ground import TruthState
        from protocols.zenoh_net import decode_truth

        try:
            msg = decode_truth(sample.payload)
            t = TruthState.from_message(msg)
        except (ValueError, TypeError):
            return
        t_us = int(msg.time_usec)
        with self._lock:
            if self.last_us is not None:
                dt = t_us - self.last_us
                if dt <= 0:
                    return
                if self._dt_us is not None and dt > 2 * self._dt_us:
                    self.gaps += 1
                self._dt_us = dt if self._dt_us is None else min(self._dt_us, dt)
            self.first_us = t_us if self.first_us is None else self.first_us
            self.last_us = t_us
            if t_us < TRUTH_FROM_US:
                return
            self.samples += 1
            self.min_altitude_m = min(self.min_altitude_m, t.altitude_m)
            self.max_load_factor = max(self.max_load_factor, t.load_factor)
            self.max_bank_deg = max(self.max_bank_deg, abs(t.roll_deg))
            if t_us >= self._next_us:
                self.series.append((t_us * 1e-6, t.altitude_m, t.airspeed_m_s, t.roll_deg))
                self._next_us = (t_us // self.period_us + 1) * self.period_us

    def close(self) -> None:
        from protocols.zenoh_net import close_quietly

        close_quietly(self._sub, self._session)


def _attr_list(obj: Any, *names: str) -> list | None:
    for n in names:
        v = getattr(obj, n, None)
        if v is not None:
            return list(v)
    return None


def _get(obj: Any, *names: str) -> Any:
    for n in names:
        if isinstance(obj, dict) and n in obj:
            return obj[n]
        if hasattr(obj, n):
            return getattr(obj, n)
    return None


def run_case(case: dict, run_dir: str | Path) -> dict:
    """Run one case in ``run_dir`` (created); the result dict (see :func:`figures`)."""
    from gcs.sequence.runner import run_sequence
    from gcs.sequence.schema import Sequence, SequenceError
    from gcs.station import Station, StationError
    from gcs.up import ProcessError, Stack, record_file_limits
    from protocols.signing import new_key_file

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    result: dict[str, Any] = {"case": case["name"], "index": case["index"], "expect": case.get("expect", "pass"),
                              "run_dir": str(run_dir), "drawn": case.get("drawn", {}), "faults": case.get("faults", []),
                              "require_detection": case.get("require_detection", True), "error": None}
    steps, link_faults, missing = sequence_steps(case)
    if missing:
        result["error"] = f"{UNAVAILABLE}: this stack has no {', '.join(dict.fromkeys(missing))}"
        return _finish(result, None, {}, case, wall0)
    try:
        seq = Sequence(steps=steps, name=case["name"])
    except SequenceError as exc:
        result["error"] = f"the case's steps do not validate on this stack: {exc}"
        return _finish(result, None, {}, case, wall0)
    try:
        scenario = run_dir / "scenario.toml"
        scenario.write_text(scenario_toml(case))
    except Exception as exc:  # an unknown scenario name, an unreadable or invalid file
        result["error"] = f"scenario: {exc}"
        return _finish(result, None, {}, case, wall0)
    stack = station = truth = None
    report = None
    link_records: list = []
    collected: dict[str, Any] = {}
    try:
        endpoints: list[str] = []
        # signed as `sailplane up` and `run` are (every uplink frame, on every link): a key of the
        # case's own, in its run folder (not the operator's vehicle key)
        key_file = run_dir / "signing.key"
        key = new_key_file(key_file)
        stack = Stack(run_dir, str(scenario), case.get("duration_s"), False, endpoints,
                      signing_key_file=str(key_file))
        sync_s = case.get("ground_sync_s")
        station = Station(stack.zenoh, ground_sync_s=sync_s, records_dir=run_dir / "records",
                          file_limits=record_file_limits(str(scenario)), signing_key=key)
        if not sync_s:  # under ground sync the station is on Zenoh itself
            endpoints.append(f"udp:127.0.0.1:{station.port}")  # the Stack reads this very list at start
        st = station
        # a failure, or the plant reaching the case's end, ends every wait of the sequence at once
        stack.start(sim_time_s=lambda: st.sim_time_s, on_end=lambda _failure: st.close())
        truth = _TruthRecorder(stack.zenoh, stack.vehicle_id, _period(case))
        # ground sync: from the first step to the last of the sequence this thread's waits pace
        # the station, and the station's grants the plant: what is sent, and when, is the seed's
        with station.consumer():
            station.start()
            station.use_bridge(stack)
            # wall seconds per wait: the case's, else none (a stalled sim clock still ends a wait,
            # gcs.station.STALL_WALL_S): a long case's waits take long in wall time when the plant is slow
            guard = case.get("wall_guard_s")
            station.wait_until(lambda s: s.sim_time_us > 0, None, wall_guard_s=guard)
            link_records = [(f, station.set_link(at_s=f["at"], **f["link"])) for f in link_faults]
            kwargs: dict[str, Any] = {"wall_guard_s": guard}
            if "harness" in inspect.signature(run_sequence).parameters:
                kwargs["harness"] = stack
            report = run_sequence(seq, station, **kwargs)
        if stack.end_of_run and not report.passed:
            result["ended_during_sequence"] = True  # the case's duration_s ended before its steps did
        # the counters are read at the case's end in sim time, whatever the wall timing of the steps
        _wait_end(stack, station)
        for f, rec in link_records:
            if rec.state != "applied":
                result["error"] = (f"link fault at {f['at']:g} s {f['link']}: {rec.state}"
                                   + (f": {rec.reason}" if rec.reason else " (no acknowledgement from the plant)"))
                break
        collected = _collect_station(station)
    except (ProcessError, StationError) as exc:
        result["error"] = str(exc)
    except Exception as exc:  # the case's failure, never the campaign's
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc(limit=5)
    finally:
        if station is not None:
            if not collected:
                try:
                    collected = _collect_station(station)
                except Exception:
                    collected = {}
            station.close()
        if truth is not None:
            truth.close()
        summary = stack.stop("end of case") if stack is not None else None
    collected["truth"] = truth
    collected["summary"] = summary
    if report is not None:
        result["sequence"] = {"passed": report.passed, "steps": [
            {"step": s.step, "name": s.name, "kind": s.kind, "status": s.status, "detail": s.detail,
             "started_s": s.started_s, "ended_s": s.ended_s} for s in report.steps],
            "sim_end_s": report.sim_end_s}
    return _finish(result, summary, collected, case, wall0)


def _period(case: dict) -> float:
    duration = case.get("duration_s") or 0.0
    return max(SERIES_PERIOD_S, duration / MAX_POINTS)


def _wait_end(stack: Any, station: Any) -> None:
    """Until the plant ends the run at its duration (or fails); a stalled clock gives up."""
    last_sim, last_wall = station.sim_time_us, time.monotonic()
    while not stack.ended.wait(0.2):
        now = station.sim_time_us
        if now != last_sim:
            last_sim, last_wall = now, time.monotonic()
        elif time.monotonic() - last_wall > END_STALL_WALL_S:
            raise RuntimeError(f"the plant did not reach the end of the case: sim time stood at "
                               f"{now * 1e-6:.1f} s for {END_STALL_WALL_S:g} s of wall time")


def _collect_station(station: Any) -> dict:
    out: dict[str, Any] = {"commands": [], "events": None, "faults": None, "rx_frames": station.rx_frames}
    records = getattr(station, "records", None)
    out["records"] = records.summary().as_dict() if records is not None else None
    sync = getattr(station, "sync_counters", None)
    out["ground_sync"] = sync() if callable(sync) else None
    for rec in list(station.commands):
        d = rec.as_dict()
        d["executions"] = len(getattr(rec, "executed_times", ()) or ())
        out["commands"].append(d)
    events = _attr_list(station, "events")  # C3: the station's received events (i10-events)
    if events is not None:
        out["events"] = [{"name": _get(e, "name"), "id": _get(e, "id"), "time_us": _get(e, "time_us"),
                          "args": _get(e, "args")}
                         for e in events]
    faults = _attr_list(station, "fault_requests")  # C5: FaultRecords
    if faults is not None:
        out["faults"] = [{"unit": _get(f, "unit"), "type": _get(f, "type"), "state": _get(f, "state"),
                          "ack_time_us": _get(f, "ack_time_us"), "at_s": _get(f, "at_s"), "reason": _get(f, "reason")}
                         for f in faults]
    hist = station.history.samples
    step = max(1, len(hist) // MAX_POINTS)
    out["history"] = hist[::step]
    return out


# -- figures and verdict ----------------------------------------------------------------------

def figures(case: dict, summary: dict | None, collected: dict, run_dir: Path) -> dict:
    """The figures of one case, each from the record that holds it:

    - ``survived``: truth: the plant's ``finished`` (``ended``: no ground contact, no
      numerical failure; ``max_load_factor`` over every step) and every ``sim/truth``
      sample (lowest altitude, largest |bank|) within the case's ``limits``;
    - ``mode_time_s``: the flight software's ``finished`` (C6);
    - ``frames``: telemetry generated on board (C6 ``radio_frames_sent``), offered to and
      delivered by the plant's radio (its ``finished`` radio snapshot), received by the bridge
      and by the station;
    - ``commands``: sent (station records), executed, executed twice (the station's
      statuses, the tlog's SAILPLANE_COMMAND_STATUS and the vehicle's ``commands.jsonl``),
      refused with reasons;
    - ``link_drops``: the plant's radio snapshot, per direction and cause;
    - ``sensor_faults``: per injected device failure, the first matching event (C3) after it
      took effect, and the delay in onboard time;
    - ``streams``: the plant's ``hil_sha256`` and ``hil_steps`` (:mod:`sitl.hil`).
    """
    plant = (summary or {}).get("plant") or {}
    fsw = (summary or {}).get("fsw") or {}
    bridge = ((summary or {}).get("bridge") or {}).get("stats") or {}
    limits = case.get("limits") or {}
    truth = collected.get("truth")
    out: dict[str, Any] = {}

    # survived
    ended = plant.get("ended") if plant else UNAVAILABLE
    sv: dict[str, Any] = {"ended": ended, "final_altitude_m": _round(plant.get("final_altitude_m"), 1),
                          "max_load_factor": _round(plant.get("max_load_factor"), 3)}
    if truth is not None and truth.samples:
        sv.update(min_altitude_m=_round(truth.min_altitude_m, 0), max_bank_deg=_round(truth.max_bank_deg, 0),
                  truth_samples=truth.samples, truth_gaps=truth.gaps)
    else:
        sv.update(min_altitude_m=UNAVAILABLE, max_bank_deg=UNAVAILABLE, truth_samples=0, truth_gaps=0)
    problems = []
    if not plant:
        problems.append("no finished report from the plant")
    elif ended:
        problems.append(str(ended))
    lf = plant.get("max_load_factor")
    if isinstance(lf, (int, float)) and lf > limits.get("max_load_factor", math.inf):
        problems.append(f"load factor {lf:.2f} > {limits['max_load_factor']:g}")
    if truth is None or not truth.samples:
        problems.append("no truth samples")
    elif truth.first_us is not None and truth.first_us > TRUTH_FROM_US:
        problems.append(f"truth recorded only from {truth.first_us * 1e-6:.1f} s sim on "
                        f"(the ground attached late): the extremes are not those of the whole flight")
    else:
        if truth.min_altitude_m < limits.get("min_altitude_m", -math.inf):
            problems.append(f"altitude {truth.min_altitude_m:.0f} m < {limits['min_altitude_m']:g} m")
        if truth.max_bank_deg > limits.get("max_bank_deg", math.inf):
            problems.append(f"|bank| {truth.max_bank_deg:.0f} deg > {limits['max_bank_deg']:g} deg")
    sv["survived"] = not problems
    sv["problems"] = problems
    out["survived"] = sv

    # time in each mode (C6)
    mt = fsw.get("mode_time_s")
    out["mode_time_s"] = {k: _round(v, 1) for k, v in mt.items()} if isinstance(mt, dict) else UNAVAILABLE

    # telemetry frames
    radio = plant.get("radio") or {}
    down = radio.get("down") or {}
    up = radio.get("up") or {}
    out["frames"] = {
        "generated_on_board": fsw.get("radio_frames_sent", UNAVAILABLE),
        # the kernel's drops at the plant's radio socket (receive buffer full): lost before the radio
        "dropped_at_plant_socket": (radio.get("io") or {}).get("radio_rx_socket_drops", UNAVAILABLE),
        "offered_to_radio": down.get("offered_frames", UNAVAILABLE),
        "delivered_by_radio": down.get("delivered_frames", UNAVAILABLE),
        "received_by_bridge": bridge.get("down_frames", UNAVAILABLE),
        # failing their CRC (the radio's bit errors): dropped by the bridge, as a receiver would
        "corrupted_at_bridge": bridge.get("down_corrupted", UNAVAILABLE),
        "received_by_station": collected.get("rx_frames", UNAVAILABLE),
    }
    # the on-board records (every telemetry record and event, numbered): generated vs received by file
    # delivery, from the record numbers (gcs.records); the flight software's own count beside it
    rec = collected.get("records") or {}
    fsw_rec = fsw.get("records") or {}
    out["records"] = {
        "generated_on_board": fsw_rec.get("generated", rec.get("generated", UNAVAILABLE)),
        "closed_on_board": rec.get("closed", UNAVAILABLE),
        "received_by_station": rec.get("received", UNAVAILABLE),
        "missing": rec.get("missing", UNAVAILABLE),
        "lost_on_board": rec.get("lost_on_board", UNAVAILABLE),
    }

    # ground sync: exact only if no plant sample was lost to the station and no ground item
    # reached the plant after its time (protocols.ground_sync)
    station_sync = collected.get("ground_sync")
    plant_sync = plant.get("ground_sync") if plant else None
    if case.get("ground_sync_s"):
        gaps = (station_sync or {}).get("gaps", UNAVAILABLE)
        late = (plant_sync or {}).get("late", UNAVAILABLE)
        out["ground_sync"] = {"turnaround_s": case["ground_sync_s"], "station_gaps": gaps, "plant_late": late,
                              "exact": gaps == 0 and late == 0}
    else:
        out["ground_sync"] = {"turnaround_s": None, "exact": False}

    # the HIL streams (the plant's hil_sha256: every step's sensor frame and the controls applied
    # to it): equal for two runs of one case and seed exactly when the flights are byte-identical
    out["streams"] = {"hil_sha256": plant.get("hil_sha256", UNAVAILABLE) if plant else UNAVAILABLE,
                      "hil_steps": plant.get("hil_steps", UNAVAILABLE) if plant else UNAVAILABLE}

    # commands
    cmds = collected.get("commands") or []
    tlog = read_tlog(run_dir / "flight.tlog")
    tlog_exec: dict[int, set] = {}
    d = None
    try:
        from protocols.mavlink import dialect

        d = dialect()
    except Exception:
        pass
    for _stamp, direction, msg in tlog:
        if direction == 0 and msg.get_type() == "SAILPLANE_COMMAND_STATUS" and d is not None \
                and msg.state == d.SAILPLANE_COMMAND_STATE_EXECUTED:
            tlog_exec.setdefault(int(msg.seq), set()).add(int(msg.time_usec))
    jsonl = _vehicle_command_log(run_dir)
    ours = {c["seq"] for c in cmds}
    veh_exec: dict[tuple[object, int], int] = {}  # (sender, seq): the vehicle's seqs are per sender
    if jsonl is not None:
        for row in jsonl:
            seq = row.get("seq")
            if isinstance(seq, int) and str(row.get("state", "")).lower() == "executed":
                key = (row.get("sender", 0), seq)
                veh_exec[key] = veh_exec.get(key, 0) + 1
    twice = sorted({c["seq"] for c in cmds if c.get("executions", 0) > 1}
                   | {s for s, t in tlog_exec.items() if len(t) > 1 and s in ours}
                   | {s for (_, s), k in veh_exec.items() if k > 1})
    refused = [{"command": c["command_name"], "state": c["state"], "reason": c.get("reason"),
                "text": c.get("text") or None}
               for c in cmds if c["state"] in ("refused", "expired", "rejected_stale")]
    out["commands"] = {
        "sent": len(cmds),
        "executed": sum(c["state"] == "executed" for c in cmds),
        "executed_twice": len(twice),
        "refused": len(refused),
        "refused_reasons": refused,
        "unanswered": sum(c["state"] in ("queued", "radiated", "received") for c in cmds),
        "vehicle_log": UNAVAILABLE if jsonl is None else {"executed": sum(veh_exec.values()),
                                                          "refused": sum(str(r.get("state", "")).lower() != "executed"
                                                                         for r in jsonl)},
        "tlog_executed": sum(1 for s in tlog_exec if s in ours),
    }

    # link drops by cause
    if radio:
        out["link_drops"] = {"down": dict(down.get("dropped") or {}), "up": dict(up.get("dropped") or {}),
                             "down_corrupted": down.get("corrupted_frames"),
                             "up_corrupted": up.get("corrupted_frames")}
    else:
        out["link_drops"] = UNAVAILABLE

    # the uplink's signature check on board: on, and what it dropped (the station signs every
    # frame: anything dropped came from elsewhere or was replayed)
    signing = fsw.get("uplink_signing")
    out["uplink_signing"] = signing if isinstance(signing, dict) else UNAVAILABLE

    # sensor faults and their detection
    out["sensor_faults"] = _detections(case, collected, fsw)
    out["process"] = _process(summary, case)
    return out


def _vehicle_command_log(run_dir: Path) -> list[dict] | None:
    path = run_dir / "fsw_state" / "commands.jsonl"
    if not path.is_file():
        return None
    rows = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows


def _detections(case: dict, collected: dict, fsw: dict) -> list[dict]:
    from gcs.faults.schema import DETECTION_EVENT

    injected = [f for f in case.get("faults", []) if "sensor_fault" in f and f["sensor_fault"]["type"] != "ok"]
    if not injected:
        return []
    events = collected.get("events")
    records = collected.get("faults") or []
    out = []
    for n, f in enumerate(injected):
        sf = f["sensor_fault"]
        want = DETECTION_EVENT[sf["unit"]]
        rec = next((r for r in records if r.get("unit") == sf["unit"] and r.get("type") == sf["type"]
                    and r.get("state") == "applied"), None) if records else None
        applied_us = rec.get("ack_time_us") if rec else None
        row: dict[str, Any] = {"unit": sf["unit"], "type": sf["type"], "at_s": f["at"], "event": want,
                               "applied_s": None if applied_us is None else round(applied_us * 1e-6, 6)}
        if events is None:
            row.update(detected=UNAVAILABLE, delay_s=UNAVAILABLE)
        else:
            t0 = applied_us if applied_us is not None else round(f["at"] * 1e6)
            hit = next((e for e in events if e.get("name") == want and isinstance(e.get("time_us"), int)
                        and e["time_us"] >= t0), None)
            row.update(detected=hit is not None, delay_s=None if hit is None else round((hit["time_us"] - t0) * 1e-6, 3),
                       kind=(hit.get("args") or {}).get("kind") if hit and isinstance(hit.get("args"), dict) else None)
        counts = fsw.get("events")
        row["onboard_count"] = counts.get(want, 0) if isinstance(counts, dict) else UNAVAILABLE
        out.append(row)
    return out


def _process(summary: dict | None, case: dict) -> dict:
    if summary is None:
        return {"failed": True, "reason": "the stack did not start"}
    failure = summary.get("failure")
    return {"failed": failure is not None, "reason": failure.get("reason") if failure else None,
            "verdict": summary.get("verdict")}


def verdict(result: dict) -> tuple[str, list[str]]:
    """``pass`` when the sequence passed, the vehicle survived, no command executed twice and no
    process failed; else ``fail`` with the reasons."""
    why: list[str] = []
    if result.get("error"):
        why.append(result["error"])
    seq = result.get("sequence")
    if seq is None:
        if not result.get("error"):
            why.append("the sequence did not run")
    elif not seq["passed"]:
        bad = next((s for s in seq["steps"] if s["status"] == "fail"), None)
        why.append(f"step {bad['step']} ({bad['name']}) failed: {bad['detail']}" if bad else "the sequence failed")
        ended = ((result.get("figures") or {}).get("survived") or {}).get("ended")
        if result.get("ended_during_sequence") and not ended:  # (a crash is said below, with its time)
            why.append("the plant reached the case's duration_s before the last step: lengthen duration_s")
    fig = result.get("figures") or {}
    sv = fig.get("survived") or {}
    if fig and not sv.get("survived"):
        why.append("not survived: " + "; ".join(sv.get("problems") or ["unknown"]))
    cm = fig.get("commands") or {}
    if cm.get("executed_twice"):
        why.append(f"{cm['executed_twice']} command(s) executed twice")
    if result.get("require_detection", True):
        for row in fig.get("sensor_faults") or []:
            if row.get("detected") is not True:
                what = "unavailable (no events on the ground)" if row.get("detected") == UNAVAILABLE else "missed"
                why.append(f"{row['unit']} {row['type']} at {row['at_s']:g} s: {row['event']} {what}")
    pr = fig.get("process") or {}
    if pr.get("failed"):
        why.append(f"process failure: {pr.get('reason')}")
    return ("fail" if why else "pass"), why


def _finish(result: dict, summary: dict | None, collected: dict, case: dict, wall0: float) -> dict:
    run_dir = Path(result["run_dir"])
    if summary is not None:
        result["figures"] = figures(case, summary, collected, run_dir)
        result["series"] = _series(collected, run_dir, case)
    else:
        result["figures"] = {}
        result["series"] = {}
    result["verdict"], result["reasons"] = verdict(result)
    result["matches"] = result["verdict"] == result["expect"]
    plant = (summary or {}).get("plant") or {}
    result["sim_s"] = plant.get("sim_time_s")
    result["wall_s"] = round(time.monotonic() - wall0, 2)
    (run_dir / "case.json").write_text(json.dumps(result, indent=1, default=str))
    return result


def _series(collected: dict, run_dir: Path, case: dict) -> dict:
    """Plot data: truth (plant sample time), telemetry (tlog: the ground's receive sim time)."""
    from gcs.station import mode_name

    truth = collected.get("truth")
    out: dict[str, Any] = {"truth": [list(map(lambda x: round(x, 3), p)) for p in (truth.series if truth else [])]}
    period_us = round(_period(case) * 1e6)
    tel: list[list] = []
    modes: list[list] = []
    next_us = 0
    last_mode = None
    alt = spd = None
    for stamp, direction, msg in read_tlog(run_dir / "flight.tlog"):
        if direction != 0:
            continue
        kind = msg.get_type()
        if kind == "VFR_HUD":
            alt, spd = float(msg.alt), float(msg.airspeed)
        elif kind == "HIGH_LATENCY2":
            alt, spd = float(msg.altitude), float(msg.airspeed) / 5.0  # HL2: airspeed in 0.2 m/s
        elif kind == "HEARTBEAT" and msg.type != 6:  # not a GCS heartbeat (MAV_TYPE_GCS)
            m = mode_name(msg.custom_mode)
            if m != last_mode:
                modes.append([round(stamp * 1e-6, 3), m])
                last_mode = m
        if alt is not None and stamp >= next_us:
            tel.append([round(stamp * 1e-6, 3), round(alt, 1), round(spd or 0.0, 2)])
            next_us = (stamp // period_us + 1) * period_us
    out["telemetry"] = tel
    out["modes"] = modes
    return out


def _round(v: Any, digits: int) -> Any:
    return round(float(v), digits) if isinstance(v, (int, float)) and math.isfinite(v) else v


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 2:
        print("usage: python -m gcs.faults.case CASE.json RUN_DIR", file=sys.stderr)
        return 2
    case = json.loads(Path(argv[0]).read_text())
    result = run_case(case, argv[1])
    print(json.dumps(result, default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
