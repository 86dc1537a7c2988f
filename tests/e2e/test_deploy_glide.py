"""End to end in lockstep: release, deployment, pull-out and a stable glide.

Plant and flight software are separate processes on loopback; the test reads ground truth
from Zenoh and the flight software's telemetry from its radio port (what crossed the wire).
"""

import math

import numpy as np

from protocols.mavlink import dialect

DURATION_S = 200.0


def collect_radio(stack, until_exit=True):
    """Everything the radio sent until the flight software exits."""
    mod = dialect()
    msgs = []
    while True:
        got = stack.ground.recv(0.5)
        msgs += got
        if not got and stack.fsw.poll() is not None:
            break
        if got and len(msgs) % 200 < len(got):
            stack.heartbeat()
    return mod, msgs


def test_deploys_pulls_out_and_glides_stably(stack):
    st = stack("deploy", DURATION_S)
    mod, msgs = collect_radio(st)
    plant, fsw = st.finish()
    assert plant["ended"] is None, plant["ended"]  # still flying at the end
    assert fsw["mode"] == "GLIDE", fsw

    modes = [m.custom_mode for m in msgs if m.get_msgId() == mod.MAVLINK_MSG_ID_HEARTBEAT]
    assert modes[0] == mod.SAILPLANE_MODE_DEPLOY
    assert modes[-1] == mod.SAILPLANE_MODE_GLIDE
    assert sorted(set(modes)) == [mod.SAILPLANE_MODE_DEPLOY, mod.SAILPLANE_MODE_GLIDE]

    truth = st.truth
    assert truth[-1].time_s > DURATION_S - 1.0
    # the load limit (paper Table 4: n = 2) is never exceeded, from release to the end
    n_max = max(t.load_factor for t in truth)
    assert n_max <= 2.0, n_max

    # stable glide over the last 60 s: wings level within 5 deg, airspeed steady within
    # 3 m/s of its mean and near best L/D (40-48 m/s over 1.2-1.6 km of Glenn density)
    last = [t for t in truth if t.time_s > DURATION_S - 60.0]
    rolls = np.degrees([t.roll_rad for t in last])
    speeds = np.array([t.airspeed_m_s for t in last])
    assert np.abs(rolls).max() < 5.0
    assert np.ptp(speeds) < 6.0
    assert 38.0 < speeds.mean() < 50.0
    # a glider's flight path: steady descent
    alts = np.array([t.altitude_m for t in last])
    sink = (alts[0] - alts[-1]) / 60.0
    assert 0.5 < sink < 3.0

    # the attitude estimate that went down the radio agrees with truth
    att = [m for m in msgs if m.get_msgId() == mod.MAVLINK_MSG_ID_ATTITUDE and m.time_boot_ms > 30_000]
    assert len(att) > 100
    errors = []
    for m in att[::5]:
        t = st.truth_at(m.time_boot_ms * 1e-3)
        if abs(t.time_s - m.time_boot_ms * 1e-3) > 0.03:
            continue
        errors.append((math.degrees(m.roll - t.roll_rad), math.degrees(m.pitch - t.pitch_rad),
                       math.degrees((m.yaw - t.yaw_rad + math.pi) % (2 * math.pi) - math.pi)))
    errors = np.abs(np.array(errors))
    assert len(errors) > 20
    # bounds stated by the estimator (README): tilt 3 deg, heading 5 deg
    assert errors[:, 0].max() < 3.0 and errors[:, 1].max() < 3.0, errors.max(axis=0)
    assert errors[:, 2].max() < 5.0, errors.max(axis=0)
