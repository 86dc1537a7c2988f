# Deep-space commanding direct to Earth (the dte scenario: 2 kbps, 12.5 min one-way light time).
# The ground changes the vehicle's telemetry plan by a deep-space command and waits for its
# status: SET_MESSAGE_INTERVAL(HIGH_LATENCY2 = 235, every 5 s) as a SAILPLANE_COMMAND reaches
# the vehicle a light time after it is sent (~751 s), executes at once, and its status comes
# down another light time later (~1502 s). It arrives in time only because the vehicle's
# telemetry plan fits the link: the launcher sets RAD_DL_BPS from the scenario's 2 kbps, so
# the downlink queue stays short; without the plan the vehicle offers ~7.5 kbit/s and the
# status waits behind more than twenty minutes of queued frames, if the full queue takes it
# at all (docs/link.md, "The telemetry plan"). Every wait is in sim time: ~1510 s of flight.
name: dte_telemetry_plan
scenario: dte
duration_s: 1800
wall_guard_s: 1800         # wall seconds per wait: only a guard against a dead stack
steps:
  - name: link stats
    wait_until: {one_way_latency_s: {gt: 0}}
    timeout_s: 30
  - name: HIGH_LATENCY2 every 5 s, by deep-space command
    command: MAV_CMD_SET_MESSAGE_INTERVAL
    params: [235, 5000000]
    id: hl2
    expect: executed
    timeout_s: 1600          # two light times (1502 s) and a short queue
  - name: the vehicle told its new plan
    wait_until: {event.TLM_PLAN: {ge: 2}}
    timeout_s: 30
