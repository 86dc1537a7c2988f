# The default fault campaign: latency, bursty loss, bit errors, the relay pass schedule over a
# sol, a link lost for hours, every device failure, flight-software restarts, and Monte Carlo
# draws of airframe and wind. Run: sailplane faults --jobs 2   (the shipped "default")
# Format: gcs/faults/__init__.py; docs/faults.md.
name: default
seed: 1                          # campaign seed: the Monte Carlo draws (--seed overrides)
defaults:
  scenario: interactive          # the cruise glide, deployed, 1.8 km over Gale crater
  seed: 5
  limits: {min_altitude_m: 300, max_load_factor: 3.0, max_bank_deg: 60}

# steps shared by several cases (YAML anchors)
x-loiter-60: &loiter60           # a LOITER time-tagged at 70 s over a 60 s light time
  - name: LOITER at 70 s                 # sent at once: it reaches the vehicle after 60 s
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [LOITER]
    at: 70
    id: loiter
    wait: false
  - name: telemetry after a light time
    wait_until: {altitude_m: {gt: 1000}}
    timeout_s: 90
  - name: nothing back before two light times
    check_never: {command.loiter: executed}
    window_s: 55
  - name: executed, acknowledged in telemetry
    wait_until: {command.loiter: executed}
    timeout_s: 120
  - name: LOITER seen on the ground
    wait_until: {mode: LOITER}
    timeout_s: 30
x-sensor: &sensor                # a device fails at 30 s in the glide; the flight must go on
  duration_s: 150
  steps:
    - name: GLIDE
      wait_until: {mode: GLIDE}
      timeout_s: 30
    - name: through the failure
      wait: 100
    - name: still flying a mode
      check: {mode: {in: [GLIDE, LOITER, SAFE]}}

cases:
  # -- one-way light time: a time-tagged command executes once at its time and is acknowledged
  #    two light times later (4.5 km start: the 22 min case flies 46 min)
  - name: light0
    duration_s: 60
    steps:
      - {name: GLIDE, wait_until: {mode: GLIDE}, timeout_s: 30}
      - {name: LOITER at 30 s, command: MAV_CMD_SAILPLANE_SET_MODE, params: [LOITER], at: 30, expect: executed,
         timeout_s: 25}
      - {name: in LOITER, wait_until: {mode: LOITER}, timeout_s: 5}
  - name: light3min
    duration_s: 450
    link: {light_time_s: 180}
    steps:
      - {name: LOITER at 190 s, command: MAV_CMD_SAILPLANE_SET_MODE, params: [LOITER], at: 190, id: loiter, wait: false}
      - {name: nothing back before two light times, check_never: {command.loiter: executed}, window_s: 360}
      - {name: executed, wait_until: {command.loiter: executed}, timeout_s: 60}
      - {name: LOITER on the ground, wait_until: {mode: LOITER}, timeout_s: 30}
  - name: light12.5min
    duration_s: 1620
    link: {light_time_s: 750}
    initial: {altitude_m: 4500}
    fsw_params: {CTL_SCH_ALT_MAX: 5000}
    steps:
      - {name: LOITER at 760 s, command: MAV_CMD_SAILPLANE_SET_MODE, params: [LOITER], at: 760, id: loiter, wait: false}
      - {name: nothing back before two light times, check_never: {command.loiter: executed}, window_s: 1500}
      - {name: executed, wait_until: {command.loiter: executed}, timeout_s: 60}
      - {name: LOITER on the ground, wait_until: {mode: LOITER}, timeout_s: 30}
  - name: light22min
    duration_s: 2740
    link: {light_time_s: 1320}
    initial: {altitude_m: 4500}
    fsw_params: {CTL_SCH_ALT_MAX: 5000}
    steps:
      - {name: LOITER at 1330 s, command: MAV_CMD_SAILPLANE_SET_MODE, params: [LOITER], at: 1330, id: loiter,
         wait: false}
      - {name: nothing back before two light times, check_never: {command.loiter: executed}, window_s: 2640}
      - {name: executed, wait_until: {command.loiter: executed}, timeout_s: 60}
      - {name: LOITER on the ground, wait_until: {mode: LOITER}, timeout_s: 30}

  # -- bursty loss (Gilbert-Elliott, half the frames in bursts of mean 3.3 frames; loss_bad
  #    0.2/0.6/1.0 in the bursts: 10/30/50 % overall), 60 s light time, one direction at a time
  - product:
      name: "down-loss{loss}"
      axes:
        loss: {field: link.down.loss_bad, values: [0.2, 0.6, 1.0], labels: [10, 30, 50]}
      case:
        duration_s: 200
        link: {light_time_s: 60, down: {p_good_bad: 0.3, p_bad_good: 0.3}}
        steps: *loiter60
  - product:
      name: "up-loss{loss}"
      axes:
        loss: {field: link.up.loss_bad, values: [0.2, 0.6, 1.0], labels: [10, 30, 50]}
      case:
        duration_s: 200
        link: {light_time_s: 60, up: {p_good_bad: 0.3, p_bad_good: 0.3}}
        steps: *loiter60
  - name: bit-errors
    description: 1e-4 bit error rate both ways (a 50-byte frame ~4 % corrupted; the CRC rejects it)
    duration_s: 200
    link: {light_time_s: 60, bit_error_rate: 1.0e-4}
    steps: *loiter60

  # -- the relay pass schedule over a whole sol (MRO passes at 03:00 and 15:00 local, 8 min each),
  #    soaring in the shear. Light time 1 s here (latency has its own cases above) so that the
  #    soaring command reaches the vehicle in the first pass; between passes the vehicle soars on
  #    alone: the contact plan the launcher derives from the link (MODE_LINK_GAP_S, 43,908 s
  #    between passes) keeps it out of SAFE. A command for the 15:00 pass executes once; the
  #    vehicle is still soaring at the end of the sol.
  - name: relay-sol
    scenario: soar_shear
    duration_s: 88775
    limits: {min_altitude_m: 5, max_load_factor: 2.5, max_bank_deg: 75}
    link:
      profile: relay
      start_local_time_h: 2.9
      light_time_s: 1
      store_forward_s: 60
      up: {store_forward_s: 0}
    steps:
      - {name: first pass, wait_until: {in_contact: true, mode: GLIDE}, timeout_s: 300}
      - {name: soaring command, command: MAV_CMD_SAILPLANE_DYNAMIC_SOARING, params: [1, 0.01, 30, 8000, .nan, 0],
         expect: executed, timeout_s: 300}
      - {name: SOAR at 45000 s, command: MAV_CMD_SAILPLANE_SET_MODE, params: [SOAR], at: 45000, id: soar,
         wait: false}
      - {name: out of contact after the first pass, wait_until: {in_contact: false}, timeout_s: 900}
      - {name: executed in the 15:00 pass, wait_until: {command.soar: executed}, timeout_s: 46000}
      - {name: still soaring at the end of the sol, wait_until: {mode: SOAR, sim_time_s: {ge: 88000}},
         timeout_s: 43000}

  # -- the link lost for 2 h (DTE windows 16:30-17:00 and 19:00-24:00 local, 60 s light time):
  #    the vehicle soars alone (the blackout is in the contact plan: MODE_LINK_GAP_S is the
  #    16.5 h overnight gap of these windows, so no SAFE); a command sent in the blackout
  #    executes when the link returns
  - name: blackout-2h
    scenario: soar_shear
    duration_s: 10500
    limits: {min_altitude_m: 5, max_load_factor: 2.5, max_bank_deg: 75}
    link: {profile: dte, start_local_time_h: 16.5, windows_h: [[16.5, 17.0], [19.0, 24.0]], light_time_s: 60}
    steps:
      - {name: telemetry, wait_until: {mode: GLIDE}, timeout_s: 120}
      - {name: soaring command, command: MAV_CMD_SAILPLANE_DYNAMIC_SOARING, params: [1, 0.01, 30, 8000, .nan, 0],
         expect: executed, timeout_s: 200}
      - {name: link lost at 17:00, wait_until: {in_contact: false}, timeout_s: 2000}
      - {name: SOAR sent in the blackout, command: MAV_CMD_SAILPLANE_SET_MODE, params: [SOAR], id: soar,
         wait: false}
      - {name: nothing executes in the blackout, check_never: {command.soar: executed}, window_s: 7000}
      - {name: executed when the link returns, wait_until: {command.soar: executed}, timeout_s: 900}

  # -- each device failure at 30 s: detected (EST_* event on the ground), survived
  # A dead gyro on the single IMU is not survivable (docs/faults.md): the flight software reports
  # it (EST_GYRO_FAULT, CRITICAL) and holds the glide trim, and the spiral mode builds up over
  # minutes (the bank passes the 60 deg limit); flown for 600 s to show it.
  - {<<: *sensor, name: gyro-off, expect: fail, duration_s: 600,
     description: 'the gyro dies at 30 s: detected and reported, but not survivable with one IMU',
     faults: [{at: 30, sensor_fault: {unit: gyro, type: off}}]}
  - {<<: *sensor, name: gyro-stuck, faults: [{at: 30, sensor_fault: {unit: gyro, type: stuck}}]}
  - {<<: *sensor, name: accel-garbage, faults: [{at: 30, sensor_fault: {unit: accel, type: garbage}}]}
  - {<<: *sensor, name: accel-stuck, faults: [{at: 30, sensor_fault: {unit: accel, type: stuck}}]}
  - {<<: *sensor, name: baro-off, faults: [{at: 30, sensor_fault: {unit: baro, type: off}}]}
  - {<<: *sensor, name: baro-stuck, faults: [{at: 30, sensor_fault: {unit: baro, type: stuck}}]}
  - {<<: *sensor, name: baro-wrong, faults: [{at: 30, sensor_fault: {unit: baro, type: wrong}}]}
  - {<<: *sensor, name: airspeed-off, faults: [{at: 30, sensor_fault: {unit: airspeed, type: off}}]}
  - {<<: *sensor, name: airspeed-stuck, faults: [{at: 30, sensor_fault: {unit: airspeed, type: stuck}}]}
  - {<<: *sensor, name: nav-off, faults: [{at: 30, sensor_fault: {unit: nav, type: off}}]}
  - {<<: *sensor, name: nav-wrong, faults: [{at: 30, sensor_fault: {unit: nav, type: wrong}}]}

  # -- flight-software restarts: a time-tagged command accepted before the kill executes once after it
  - name: restart-kill
    duration_s: 80
    faults: [{at: 30, restart: flight_sw, signal: KILL}]
    steps: &restartsteps
      - {name: LOITER at 45 s, command: MAV_CMD_SAILPLANE_SET_MODE, params: [LOITER], at: 45, id: loiter,
         expect: received, timeout_s: 10}
      - {name: executed once, wait_until: {command.loiter: executed}, timeout_s: 30}
      - {name: LOITER after the restart, wait_until: {mode: LOITER}, timeout_s: 10}
  - name: restart-term
    duration_s: 80
    faults: [{at: 30, restart: flight_sw, signal: TERM}]
    steps: *restartsteps

  # -- Monte Carlo: airframe mass and drag, wind, plant seed; the glide holds its airspeed band
  - monte_carlo:
      draws: 4
      vary:
        airframe_scale.mass_kg: {uniform: [0.9, 1.1]}
        airframe_scale.cd_min: {uniform: [0.9, 1.2]}
        wind.friction_velocity_m_s: {normal: [0.3, 0.05], clip: [0.15, 0.45]}
      case:
        name: mc-glide
        duration_s: 150
        steps:
          - {name: GLIDE, wait_until: {mode: GLIDE}, timeout_s: 30}
          - {name: settle, wait: 30}
          - {name: airspeed band, check_always: {airspeed_m_s: {between: [36, 52]}}, window_s: 60}
