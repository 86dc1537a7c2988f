# The demo: release at 100 m/s and 1.8 km, deployment, pull-out (a zoom climb to ~2.3 km),
# then the glide checkout: best-L/D airspeed wings level, a parameter change, a LOITER
# command and the turn into the circle. Run: make demo (or sailplane run this file).
name: deploy_checkout
scenario: deploy
duration_s: 900
wall_guard_s: 300          # wall seconds per wait: only a guard against a dead stack
steps:
  - name: telemetry
    wait_until: {altitude_m: {gt: 100}, in_contact: true}
    timeout_s: 30
  - name: reach GLIDE
    wait_until: {mode: GLIDE}
    timeout_s: 120
  - name: settle
    wait: 20
  - name: airspeed band, wings level
    check_always:
      airspeed_m_s: {between: [38, 50]}
      bank_deg: {abs_le: 5}
      truth.roll_deg: {abs_le: 5}
      truth.load_factor: {between: [0.7, 1.3]}
    window_s: 60
  - name: altitude sane
    check: {truth.altitude_m: {between: [500, 3000]}, altitude_m: {gt: 500}}
  - name: loiter radius 1200 m
    set_param: {name: GD_LOIT_RAD, value: 1200}
    timeout_s: 10
  - name: LOITER command
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [LOITER]
    expect: executed
    timeout_s: 20
  - name: in LOITER
    wait_until: {mode: LOITER}
    timeout_s: 20
  - name: banking into the circle
    wait_until: {truth.roll_deg: {gt: 10}}    # clockwise circle: right wing down
    timeout_s: 60
  - name: still LOITER
    check: {mode: LOITER}
