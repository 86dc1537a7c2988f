"""Scripted command sequences: load, validate and run them against a ground station, in sim time.

A sequence reads like a flight (the ArduPilot/PX4 test-harness style): wait for a mode,
wait for an altitude band, hold a check over a window, send a time-tagged command and
wait for its outcome. Every wait and window is in **simulation time** (the plant's
``sim/clock`` as the :class:`gcs.station.Station` sees it), so a sequence over a 12.5 min
light time finishes in minutes of wall time. ``sailplane run SEQUENCE.yaml`` is
``python -m gcs.sequence SEQUENCE.yaml``; ``sailplane run --check SEQUENCE.yaml`` only
validates it (exit 0 valid, 2 invalid), ``sailplane run --schema`` prints the JSON Schema
of the file format (for editors: e.g. a ``# yaml-language-server: $schema=...`` line).

Sequence file (YAML)
--------------------
The format is declared once, as pydantic models (one per step kind, unknown fields
refused): :class:`SequenceFile` and the ``*Step`` classes. ::

    name: glide_checkout            # optional, default: the file's stem
    description: ...                # optional, free text
    scenario: interactive           # optional: the scenario `sailplane run` launches by default
    duration_s: 900                 # optional: sim seconds the launched plant may run
    on_fail: stop                   # optional: stop (default; later steps "skipped") or continue
    wall_guard_s: 600               # optional: wall-clock guard per wait (an I/O guard, not a model timer)
    steps:
      - wait_until: {mode: GLIDE}
        timeout_s: 200              # sim seconds (required)
      - check_always: {airspeed_m_s: {between: [38, 50]}, truth.roll_deg: {abs_le: 5}}
        window_s: 30                # sim seconds (required)
      - set_param: {name: GD_LOIT_RAD, value: 1200}
        timeout_s: 30               # optional (30): sim seconds to wait for the echo
      - command: MAV_CMD_SAILPLANE_SET_MODE
        params: [LOITER]            # up to 7: numbers, .nan, or enum names (LOITER, any dialect entry)
        at: 1100                    # absolute sim time (s), or after: 30 (s after receipt onboard)
        id: loiter                  # optional: command.loiter in later predicates
        expect: executed            # received | radiated | executed | refused | expired
        timeout_s: 60               # optional (120): sim seconds to wait for that state
        wait: true                  # optional (true with expect): false sends and moves on
      - wait: 10                    # sim seconds
      - check: {mode: LOITER}
      - check_never: {in_contact: false}
        window_s: 60
      - link: {down: {bit_error_rate: 1.0e-5}}   # [link] field changes, applied at the plant's sim time
        timeout_s: 10               # optional (10): sim seconds to wait for the plant's acknowledgement
      - upload_mission: [{lat: -5.4, lon: 137.8, alt: 1500}, ...]   # or a QGC WPL file path
        timeout_s: 60

Every step may have ``name`` (default: its kind) and ``on_fail``. Errors are one line and
name the file, the step (1-based index and name) and the field, e.g.
``sequence.yaml: step 3 (wait_until): field 'timeout_s': must be > 0, got 0``; an
unreadable, non-UTF-8 or non-YAML file is a one-line error too. A ``link`` step passes
only when the plant acknowledges the change on ``link/ack``; a rejection fails the step
with the plant's reason.

Predicates
----------
A predicate is a mapping ``{key: condition, ...}``; all entries must hold. The keys are
declared by :class:`gcs.ground.GroundState` (the station's typed state), checked when the
file is loaded (a misspelt key is a load error naming file, step and field):

- the vehicle's telemetry as the ground received it: ``mode``, ``altitude_m``,
  ``airspeed_m_s``, ``total_energy_j``, ``bank_rad``, ``bank_deg``, ``commands_pending``,
  ``last_executed_seq``, ``mission_seq`` (current mission item), ``mission_total``, and
  from SOARING_STATUS ``wind_gradient_per_s``, ``planned_gain_j``, ``measured_gain_j``,
  ``cycle_index``, ``cycle_phase``; the link as the ground sees it: ``in_contact``,
  ``one_way_latency_s``, ``interactive``, ``down_queue_frames``, ``up_queue_frames``;
  ``sim_time_s``;
- ``link.<field>``: the latest ``link/stats`` (:class:`gcs.ground.LinkState`: ``profile``,
  ``in_contact``, ``light_time_s``, ``down_dropped_frames``, ``changes_rejected``, ...);
- ``truth.<field>``: ground truth from the plant's ``HIL_STATE_QUATERNION`` (oracles only,
  never what the vehicle sees; :class:`gcs.ground.TruthState`): ``altitude_m``,
  ``airspeed_m_s``, ``load_factor`` (lift over Mars weight), ``roll_deg``, ``pitch_deg``,
  ``heading_deg``, ``climb_m_s``;
- ``command.<id>``: the state (``queued``, ``radiated``, ``received``, ``executed``,
  ``refused``, ``expired``, ``rejected_stale``) of this run's command step with that
  ``id``, which must be an earlier step of the sequence (so that several time-tagged
  commands can be sent with ``wait: false`` and awaited together).

A condition is a plain value (equality; strings case-insensitive, so ``mode: glide``
works) or a mapping of operators, all of which must hold: ``eq``, ``ne``, ``lt``, ``le``,
``gt``, ``ge``, ``between: [lo, hi]`` (inclusive), ``outside: [lo, hi]``, ``abs_lt``,
``abs_le``, ``abs_gt``, ``abs_ge``, ``in: [values]``. The combinators ``any: [predicate,
...]``, ``all: [...]`` and ``not: predicate`` nest.

**A value that has not arrived is unknown, never false.** A predicate is true, false or
unknown (three-valued logic: ``not`` of unknown is unknown; ``any`` is true if one branch
is true, else unknown if one is unknown; ``all`` and a mapping's entries are false if one
is false, else unknown if one is unknown). ``check`` fails on unknown, naming the keys
without a value; ``wait_until`` waits through unknown and, at its timeout, says which
values never arrived; ``check_always`` and ``check_never`` fail at the first unknown
sample. ``check_always`` holds its predicate over ``window_s`` of sim time, evaluated on
every station update; ``check_never`` is the same with the predicate negated; the first
violation ends the step as failed with the time and the values. A sample counts when at
least one value it read arrived within the window (command states are always current); a
window without a single sample (e.g. telemetry frozen by a blackout) fails: nothing was
checked.

Python API (pytest)
-------------------
``Sequence.from_yaml(path)``, ``Sequence(steps=[{...}, ...])`` (the same step mappings,
validated), ``run_sequence(seq, station) -> Report`` (``report.passed``,
``report.steps``, ``report.write(dir)``: ``report.json`` and PNG plots), and step helpers
that return a :class:`StepResult`: :func:`wait_until`, :func:`check`,
:func:`check_always`, :func:`check_never`, :func:`command`. ``station`` is anything
implementing :class:`gcs.ground.GroundStation`. ``run_sequence(..., harness=stack)`` gives
``restart`` steps the launched stack (anything with ``restart_flight_software(sig)``, as
:class:`gcs.up.Stack`); without one they fail, saying so. Command ids belong to one run: pass the
same ``commands`` dict to :func:`command` and to the checks that read ``command.<id>``.

Modules
-------
:mod:`gcs.sequence.predicates` (keys, conditions, three-valued evaluation),
:mod:`gcs.sequence.schema` (the file format as models, loading, JSON Schema),
:mod:`gcs.sequence.runner` (step helpers, :func:`run_sequence`, :class:`Report`) and
:mod:`gcs.sequence.cli` (``sailplane run``); everything public is importable from
``gcs.sequence``.

Attaching to a running stack (``--connect``)
--------------------------------------------
The station reads telemetry from a ground bridge over MAVLink UDP, so some bridge must send
to the station's (ephemeral) port. A running ``sailplane up`` bridge has fixed endpoints,
so ``sailplane run SEQ.yaml --connect tcp/127.0.0.1:PORT`` (the plant's Zenoh endpoint,
printed by ``sailplane up`` as ``zenoh ...``) starts a bridge of its own on that Zenoh
endpoint with the station's port (and a MAVSDK port for ``upload_mission``) as endpoints:
Zenoh delivers ``radio/down`` to both bridges, and both publish to ``radio/up``. That
bridge writes its own tlog into the run folder and is stopped at the end; the stack keeps
running.
"""

from __future__ import annotations

from gcs.sequence.predicates import Env, Predicate, environment
from gcs.sequence.runner import (Report, StepResult, check, check_always, check_never, command,
                                 command_record_dict, mission_items, resolve_param, restart, run_sequence,
                                 sensor_fault, set_link, wait_until)
from gcs.sequence.schema import (STEP_KINDS, STEP_MODELS, CheckAlwaysStep, CheckNeverStep, CheckStep, CommandStep,
                                 LinkStep, ParamSet, RestartStep, SensorFault, SensorFaultStep, Sequence, SequenceError,
                                 SequenceFile, SetParamStep, Step, UploadMissionStep, WaitStep, WaitUntilStep,
                                 Waypoint, json_schema, load_wpl)
from gcs.sequence.cli import main

__all__ = [
    "check",
    "check_always",
    "check_never",
    "CheckAlwaysStep",
    "CheckNeverStep",
    "CheckStep",
    "command",
    "command_record_dict",
    "CommandStep",
    "Env",
    "environment",
    "json_schema",
    "LinkStep",
    "load_wpl",
    "main",
    "mission_items",
    "ParamSet",
    "Predicate",
    "Report",
    "resolve_param",
    "restart",
    "RestartStep",
    "run_sequence",
    "sensor_fault",
    "SensorFault",
    "SensorFaultStep",
    "Sequence",
    "SequenceError",
    "SequenceFile",
    "set_link",
    "SetParamStep",
    "Step",
    "STEP_KINDS",
    "STEP_MODELS",
    "StepResult",
    "UploadMissionStep",
    "wait_until",
    "WaitStep",
    "WaitUntilStep",
    "Waypoint",
]
