# A flight-software reboot in flight (kill -9) on the interactive link: a mission, a parameter,
# an immediate and a time-tagged deep-space command go up; the plant holds its lockstep at
# 50 s of sim time, the flight-software process is killed and started again, and resumes
# from its persisted state: still LOITER on the same circle, the GLIDE command accepted
# before the kill executes after it, at its time, once; the mission is still there.
# Run: sailplane run examples/sequences/fsw_restart.yaml --report out/
name: fsw_restart
scenario: interactive
duration_s: 150
wall_guard_s: 120          # wall seconds per wait: only a guard against a dead stack
steps:
  - name: reach GLIDE
    wait_until: {mode: GLIDE, in_contact: true}
    timeout_s: 60
  - name: upload 2 waypoints
    upload_mission:
      - {lat: -5.35, lon: 137.800, alt: 1500, acceptance_m: 200}
      - {lat: -5.30, lon: 137.820, alt: 1450, acceptance_m: 200}
    timeout_s: 60
  - name: loiter radius 900 m
    set_param: {name: GD_LOIT_RAD, value: 900}
    timeout_s: 10
  - name: LOITER now
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [LOITER]
    expect: executed
    timeout_s: 20
    id: loiter
  - name: GLIDE at 75 s (due after the kill)
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [GLIDE]
    at: 75
    expect: received
    timeout_s: 20
    id: glide
  - name: in LOITER
    wait_until: {mode: LOITER}
    timeout_s: 20
  - name: kill -9 the flight software at 50 s
    restart: flight_sw
    at: 50
    signal: KILL
  - name: still LOITER after the reboot
    check_always: {mode: LOITER}
    window_s: 20
  - name: the GLIDE command executes after the reboot
    wait_until: {command.glide: executed, mode: GLIDE}
    timeout_s: 30
  - name: MISSION_START (the mission survived)
    command: MAV_CMD_MISSION_START
    params: [0, 1]
    expect: executed
    timeout_s: 20
    id: mission
  - name: MISSION mode
    wait_until: {mode: MISSION}
    timeout_s: 20
