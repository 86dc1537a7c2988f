# One soaring flight twice, with the same seed: a controller redesign (PARAM_SET of
# CTL_SCH_N_SPD), the first soaring plan and a re-plan at the first cycle's end, all computed
# in the flight software's worker process off the step path and taken at their due sim times.
# The two cases must fly byte-identical HIL streams: their figures' streams.hil_sha256 are
# equal (tests/gcs/test_faults_determinism.py; docs/faults.md). Run:
#   sailplane faults examples/faults/determinism.yaml --jobs 2
name: determinism
seed: 3
defaults:
  scenario: soar_shear
  seed: 5                        # the plant's seed (noise, gusts): the same for both cases
  duration_s: 230
  wall_guard_s: 600
  limits: {min_altitude_m: 5, max_load_factor: 2.5, max_bank_deg: 75}
  steps: &soar
    - {name: GLIDE, wait_until: {mode: GLIDE}, timeout_s: 60}
    - {name: controller redesign, set_param: {name: CTL_SCH_N_SPD, value: 9}, timeout_s: 30}
    - {name: soaring command, command: MAV_CMD_SAILPLANE_DYNAMIC_SOARING, params: [1, 0.01, 30, 8000, .nan, 0],
       expect: executed, timeout_s: 30}
    - {name: SOAR, wait_until: {mode: SOAR}, timeout_s: 150}
    - {name: soaring past the first re-plan, wait_until: {mode: SOAR, sim_time_s: {ge: 225}}, timeout_s: 200}
cases:
  - name: first
  - name: second
