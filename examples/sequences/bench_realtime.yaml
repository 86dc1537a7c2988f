# sailplane bench realtime: the flight software against the plant paced to the wall clock
# (as with real hardware), through the work that once ran inside a HIL step: a mission
# upload, a controller redesign (a CTL_SCH_* PARAM_SET), soaring's first plan and a re-plan
# at the first cycle's end. The benchmark reads the deadline misses from the plant and the
# answer times from the flight software; the steps here only drive the flight there.
name: bench_realtime
scenario: soar_shear
duration_s: 700
wall_guard_s: 900
steps:
  - name: reach GLIDE
    wait_until: {mode: GLIDE}
    timeout_s: 60
  - name: upload 3 waypoints
    upload_mission:
      - {lat: -5.35, lon: 137.800, alt: 1500, acceptance_m: 200}
      - {lat: -5.30, lon: 137.820, alt: 1450, acceptance_m: 200}
      - {lat: -5.27, lon: 137.780, alt: 1400, acceptance_m: 200}
    timeout_s: 60
  - name: controller redesign (9 airspeeds per density)
    set_param: {name: CTL_SCH_N_SPD, value: 9}
    timeout_s: 60
  - name: soaring command
    command: MAV_CMD_SAILPLANE_DYNAMIC_SOARING
    params: [1, 0.01, 30, 8000, .nan, 0]
    expect: executed
    timeout_s: 20
  - name: engaged (the first plan)
    wait_until: {mode: SOAR, planned_gain_j: {gt: 0}}
    timeout_s: 400
  - name: the first cycle's end (a re-plan)
    wait_until: {mode: SOAR, cycle_index: {ge: 1}}
    timeout_s: 200
