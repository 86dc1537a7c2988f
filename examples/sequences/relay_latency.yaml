# Deep-space commanding over the orbiter relay at 12.5 min (750 s) one-way light time.
# Two time-tagged mode commands go up at once; the vehicle must execute each exactly once,
# LOITER at 780 s then GLIDE at 800 s of sim time; their acknowledgements come down in
# telemetry a light time (+ the orbiter's 60 s hold) later. Every wait is in sim time: the
# ~1650 s of flight take a few minutes of wall time.
#
# The relay scenario's 03:00 pass closes at 540 s sim, before an uplink sent at 0 s can reach
# the orbiter (750 s), and the 15:00 pass is half a sol away. The first step therefore adds
# a second orbiter pass centred at 800 s sim (03:08:07 local, e.g. TGO after MRO).
name: relay_latency
scenario: relay
duration_s: 2400
wall_guard_s: 900          # wall seconds per wait: only a guard against a dead stack
steps:
  - name: second orbiter pass
    link: {pass_centers_h: [3.0, 3.135157, 15.0]}
  - name: link stats
    wait_until: {one_way_latency_s: {ge: 749}}
    timeout_s: 30
  - name: LOITER at 780 s
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [LOITER]
    at: 780
    id: loiter
    wait: false
  - name: GLIDE at 800 s
    command: MAV_CMD_SAILPLANE_SET_MODE
    params: [GLIDE]
    at: 800
    id: glide
    wait: false
  - name: nothing back before two light times
    check_never: {any: [{command.loiter: executed}, {command.glide: executed}]}
    window_s: 1400
  - name: both executed
    wait_until: {command.loiter: executed, command.glide: executed}
    timeout_s: 600
  - name: GLIDE seen on the ground
    wait_until: {mode: GLIDE}
    timeout_s: 300
