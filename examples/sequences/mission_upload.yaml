# Mission upload on the interactive link: four waypoints ~3-12 km north of the release
# point (1 deg of latitude on Mars is 59.2 km), MISSION_START, then the vehicle flies the
# legs: MISSION mode, wings level enough, and the first two waypoints reached.
name: mission_upload
scenario: interactive
duration_s: 900
wall_guard_s: 300
steps:
  - name: reach GLIDE
    wait_until: {mode: GLIDE}
    timeout_s: 120
  - name: upload 4 waypoints
    upload_mission:
      - {lat: -5.35, lon: 137.800, alt: 1500, acceptance_m: 200}
      - {lat: -5.30, lon: 137.820, alt: 1450, acceptance_m: 200}
      - {lat: -5.27, lon: 137.780, alt: 1400, acceptance_m: 200}
      - {lat: -5.23, lon: 137.800, alt: 1350, acceptance_m: 200}
    timeout_s: 60
  - name: MISSION_START
    command: MAV_CMD_MISSION_START
    params: [0, 3]
    expect: executed
    timeout_s: 20
  - name: MISSION mode
    wait_until: {mode: MISSION}
    timeout_s: 20
  - name: on the legs, wings within 40 deg
    check_always: {mode: MISSION, truth.roll_deg: {abs_le: 40}}
    window_s: 60
  - name: first waypoint reached (current item advances)
    wait_until: {mission_seq: {ge: 1}}
    timeout_s: 300
  - name: second waypoint reached
    wait_until: {mission_seq: {ge: 2}}
    timeout_s: 400
