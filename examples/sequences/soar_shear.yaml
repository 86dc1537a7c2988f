# Dynamic soaring commanded from the ground (interactive-latency link inside the stack's
# own radio path): the vehicle glides, the ground sends MAV_CMD_SAILPLANE_DYNAMIC_SOARING
# (start, minimum gradient 0.01 1/s, altitude band 30..8000 m, no preferred heading, no
# imaging), the flight software estimates dW/dh, plans a cycle and enters it at its top;
# the sequence then holds the load factor and bank limits over two cycles (truth) and checks
# the vehicle's own SOARING_STATUS: cycles counted, planned and measured gains positive.
name: soar_shear
scenario: soar_shear
duration_s: 1200
wall_guard_s: 300
steps:
  - name: reach GLIDE
    wait_until: {mode: GLIDE}
    timeout_s: 60
  - name: soaring command
    command: MAV_CMD_SAILPLANE_DYNAMIC_SOARING
    params: [1, 0.01, 30, 8000, .nan, 0]
    expect: executed
    timeout_s: 20
  - name: engaged once dW/dh is known
    wait_until: {mode: SOAR, planned_gain_j: {gt: 0}}
    timeout_s: 400
  - name: two cycles within n and bank limits
    check_always: {mode: SOAR, truth.load_factor: {le: 2.0}, truth.roll_deg: {abs_le: 60}}
    window_s: 250
  - name: gaining, by the vehicle's account
    check: {cycle_index: {ge: 2}, measured_gain_j: {gt: 0}, wind_gradient_per_s: {between: [0.020, 0.026]}}
