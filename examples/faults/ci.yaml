# The fault campaign that `make test` runs (tests/gcs/test_faults_e2e.py): short cases of the
# default matrix (examples/faults/default.yaml). Run: sailplane faults ci --jobs 2
name: ci
seed: 1
defaults:
  scenario: interactive          # the cruise glide, deployed, 1.8 km over Gale crater
  wall_guard_s: 300              # wall seconds per wait: only a guard against a dead stack
  limits: {min_altitude_m: 500, max_load_factor: 3.0, max_bank_deg: 60}
cases:
  - name: baseline
    description: no latency, no loss; a time-tagged LOITER executes once at its sim time
    seed: 5
    duration_s: 40
    steps:
      - name: GLIDE
        wait_until: {mode: GLIDE}
        timeout_s: 15
      - name: LOITER at 20 s
        command: MAV_CMD_SAILPLANE_SET_MODE
        params: [LOITER]
        at: 20
        expect: executed
        timeout_s: 15
      - name: in LOITER
        wait_until: {mode: LOITER}
        timeout_s: 5
      - check_never: {in_contact: false}
        window_s: 10
  - name: light30-loss30
    description: 30 s of light time each way, 30 % bursty loss both ways (Gilbert-Elliott)
    seed: 5
    duration_s: 100
    link:
      light_time_s: 30
      p_good_bad: 0.3             # per frame: mean bad burst 1/0.3 = 3.3 frames
      p_bad_good: 0.3
      loss_bad: 0.6               # half the frames in bursts, 60 % of those lost: 30 %
    steps:
      - name: LOITER at 40 s                 # sent at once: it reaches the vehicle after 30 s
        command: MAV_CMD_SAILPLANE_SET_MODE
        params: [LOITER]
        at: 40
        id: loiter
        wait: false
      - name: telemetry after a light time
        wait_until: {altitude_m: {gt: 1000}}
        timeout_s: 40
      - name: nothing back before two light times
        check_never: {command.loiter: executed}
        window_s: 35
      - name: executed, acknowledged in telemetry
        wait_until: {command.loiter: executed}
        timeout_s: 40
      - name: LOITER seen on the ground
        wait_until: {mode: LOITER}
        timeout_s: 10
  - name: baro-stuck
    description: the barometer freezes at 15 s; the flight software must report it (EST_BARO_FAULT) and fly on
    seed: 5
    duration_s: 45
    faults: [{at: 15, sensor_fault: {unit: baro, type: stuck}}]
    steps:
      - name: GLIDE
        wait_until: {mode: GLIDE}
        timeout_s: 15
      - name: through the failure
        wait: 25
      - name: still gliding
        check: {mode: GLIDE}
  - name: restart-kill
    description: SIGKILL at 20 s; the LOITER accepted before it executes once, at 28 s, after the restart
    seed: 5
    duration_s: 45
    faults: [{at: 20, restart: flight_sw, signal: KILL}]
    steps:
      - name: LOITER at 28 s
        command: MAV_CMD_SAILPLANE_SET_MODE
        params: [LOITER]
        at: 28
        id: loiter
        expect: received
        timeout_s: 10
      - name: executed once
        wait_until: {command.loiter: executed}
        timeout_s: 20
      - name: LOITER after the restart
        wait_until: {mode: LOITER}
        timeout_s: 5
