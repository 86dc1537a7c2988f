"""Fault campaigns: ``sailplane faults [MATRIX.yaml] [--jobs N] [--dask ADDRESS] [--json] [--report DIR] [--seed S]``.

A **matrix** is a list of cases; each case is an independent, seeded, supervised stack (its own
run folder, ports and Zenoh endpoint) that flies a scenario under timed faults while a
sequence of commands and checks runs against it, and ends with a verdict compared to the
case's expectation. The command exits 0 only if every verdict is the expected one (1
otherwise, 2 for a matrix that does not validate: ``--check`` only validates, ``--schema``
prints the JSON Schema, ``--list`` lists the expanded cases).

Matrix file (YAML)
------------------
::

    name: ci                      # optional, default: the file's stem
    seed: 1                       # campaign seed: the Monte Carlo draws (--seed overrides)
    defaults:                     # optional: fields every case starts from (its own win)
      scenario: interactive
      limits: {min_altitude_m: 500, max_load_factor: 3.0, max_bank_deg: 60}
    cases:
      - name: lossy               # letters, digits, _.=+- ; unique after expansion
        scenario: interactive     # a shipped name or a path (relative to the matrix file)
        seed: 5                   # the plant's seed (default: the scenario's)
        duration_s: 150           # sim seconds: the plant ends the case there
        link: {light_time_s: 60, down: {loss_bad: 0.6}}   # [link] fields over the scenario's
        airframe_scale: {mass_kg: 1.1}                    # [airframe_scale] factors
        wind: {friction_velocity_m_s: 0.4}                # [wind], sensors:, initial: likewise
        fsw_params: {GD_LOIT_RAD: 1200}                   # [flight_software.params]
        faults:                   # each takes effect at plant sim time `at` (s)
          - {at: 40, link: {up: {loss_good: 1.0}}}                 # a link change
          - {at: 20, sensor_fault: {unit: baro, type: stuck}}      # a device failure (C1)
          - {at: 30, restart: flight_sw, signal: KILL}              # a flight-software restart (C4)
        steps: [...]              # sequence steps, exactly as in `sailplane run` files
        expect: pass              # pass (default) or fail
        limits: {...}             # survival limits (truth), see below
        wall_guard_s: 300         # optional: wall seconds per wait (default: none; a stalled clock ends a wait)
      - product:                  # a case per combination of the axes (the first varies slowest)
          name: "lt{lt}-loss{loss}"            # optional str.format template of the axis labels
          axes:
            lt: {field: link.light_time_s, values: [0, 180, 750]}
            loss: {field: link.loss_bad, values: [0.2, 0.6]}
          case: {...}             # the template: any case fields
      - monte_carlo:              # `draws` cases, each `vary` field drawn in declared order
          name: "mc-{i}"          # optional template ({i}: the draw, from 0)
          draws: 8
          vary:
            airframe_scale.mass_kg: {uniform: [0.9, 1.1]}
            wind.friction_velocity_m_s: {normal: [0.3, 0.05], clip: [0.1, 0.6]}
            sensors.baro.noise_pa: {choice: [1.0, 2.0]}       # or integers: [lo, hi]
          case: {...}

Top-level keys starting with ``x-`` are ignored: they hold YAML anchors that cases refer to
(``x-steps: &glide [...]`` then ``steps: *glide``, or ``{<<: *case, name: ...}``). Axis
``labels`` (one per value) name the cases instead of the values.

A field an axis or a draw sets is ``seed``, ``duration_s``, ``scenario``, ``expect`` or a
dotted path into ``link``, ``airframe_scale``, ``wind``, ``sensors``, ``initial`` or
``fsw_params``. Monte Carlo draws come from ``numpy.random.default_rng([campaign seed, entry
number])``: the same seed gives the same cases; unless ``seed`` is varied, each draw also gets
its own plant seed from that stream. Errors are one line naming file, case and field
(``ci.yaml: case 2 (lossy): field 'faults[0].at': must be a sim time >= 0 s, got -1``).

Each case's scenario is written into its run folder (``scenario.toml``: the file named by
``scenario`` with the case's seed, duration and tables laid over it); the plant validates it.
The faults become sequence steps placed before the case's steps: link changes and device
failures are scheduled at the plant ahead of time (they take effect at their exact sim
time whatever the wall timing), restarts run in the order of their ``at`` (the runner holds
the lockstep there). After the steps the plant runs on to ``duration_s``, so every counter
is read at the same sim time.

Verdict
-------
``pass`` when the sequence passed, the vehicle **survived** (truth: the plant reports no
ground contact or numerical failure, its max load factor over every step is within
``limits.max_load_factor``, and every ``sim/truth`` sample is above ``limits.min_altitude_m``
with |bank| within ``limits.max_bank_deg``), no command was executed twice (the station's
statuses, the tlog's SAILPLANE_COMMAND_STATUS and the vehicle's ``commands.jsonl``) and no
process failed; otherwise ``fail``, with the reasons. A figure that never arrived is shown as
``n/a``; a case whose steps need a stack feature this build lacks fails as ``unavailable``.

Modules
-------
:mod:`gcs.faults.schema` (the format, expansion), :mod:`gcs.faults.case` (one case, its
figures and verdict), :mod:`gcs.faults.executor` (local processes, Dask),
:mod:`gcs.faults.report` (table, ``faults.json``, HTML with plots), :mod:`gcs.faults.cli`.
"""

from __future__ import annotations

from gcs.faults.schema import CaseSpec, Matrix, MatrixError, json_schema, load_matrix

__all__ = ["CaseSpec", "Matrix", "MatrixError", "json_schema", "load_matrix"]
