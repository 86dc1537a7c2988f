"""The telemetry plan (flight_sw.tlm_plan): periodic rates that fit the downlink with margin.

The pure planner, then the radio using it over the real loopback UDP rig of test_radio
(everything asserted about what is sent crossed the wire), on a simulated clock.
"""

from __future__ import annotations

import pytest

from flight_sw import command_queue, tlm_plan
from flight_sw.tlm_plan import PRIORITY, Request, frame_bytes, make_plan
from protocols.mavlink import dialect

from test_radio import Rig, of_type, texts

d = dialect()
EXTRA = command_queue.PARAMS + tlm_plan.PARAMS
MARGIN = 0.25  # RAD_DL_MARGIN's default
#: messages the plan schedules (what the budget is about)
PERIODIC = set(PRIORITY)
DT_US = 20_000  # 50 Hz polls: every default stream is 10 Hz or slower


def budget_rig(budget_bps: float, overhead_bytes: int = 0, **more: float) -> Rig:
    return Rig({"RAD_DL_BPS": budget_bps, "RAD_DL_OVH_B": overhead_bytes, **more}, extra_params=EXTRA)


def air_bps(msgs, sim_s: float, overhead_bytes: int, names=None) -> float:
    """Bit/s the frames the ground received took on the air (their real, trimmed length + overhead)."""
    bits = sum((len(m.get_msgbuf()) + overhead_bytes) * 8 for _, m in msgs
               if names is None or m.get_type() in names)
    return bits / sim_s


# -- the planner ------------------------------------------------------------------------------

def test_frame_bytes_are_mavlink2_header_full_payload_crc_signature_and_overhead():
    assert frame_bytes(d.MAVLINK_MSG_ID_HEARTBEAT) == 10 + 9 + 2
    assert frame_bytes(d.MAVLINK_MSG_ID_HIGH_LATENCY2, signed=True, overhead_bytes=8) == 10 + 42 + 2 + 13 + 8
    # an upper bound: a packed frame (trailing zeros trimmed) is never longer
    msg = d.MAVLink_heartbeat_message(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3)
    assert len(msg.pack(d.MAVLink(None, 1, 1))) <= frame_bytes(d.MAVLINK_MSG_ID_HEARTBEAT)


def test_requests_are_served_lifelines_first_then_the_grounds_then_by_priority():
    reqs = [Request("ATTITUDE", 100_000, 40), Request("HIGH_LATENCY2", 10_000_000, 54),
            Request("VFR_HUD", 250_000, 32, ground=True), Request(tlm_plan.REPEAT_STATUS, 2_000_000, 43),
            Request("HEARTBEAT", 1_000_000, 21)]
    # 600 bit/s usable: status 172 + VFR_HUD 1024 do not both fit: VFR_HUD gets the rest, the others nothing
    plan = make_plan(reqs, 800.0, 0.25)
    assert [e.name for e in plan.entries] == [tlm_plan.REPEAT_STATUS, "VFR_HUD", "HIGH_LATENCY2", "HEARTBEAT",
                                              "ATTITUDE"]
    status, vfr, hl2, hb, att = plan.entries
    assert status.interval_us == 2_000_000 and not status.cut
    assert vfr.cut and vfr.interval_us > 250_000 and vfr.ground
    assert hl2.off and hb.off and att.off
    assert plan.bps <= plan.usable_bps + 1e-9 and plan.usable_bps == 600.0
    assert plan.summary() == {"bps": 600, "max": 600, "cut": 1, "off": 3}
    # no budget: everything as asked, nothing cut
    free = make_plan(reqs, 0.0, 0.25)
    assert all(e.interval_us == e.requested_us for e in free.entries) and free.usable_bps == 0.0
    # a stream that would get more than MESSAGE_INTERVAL's int32 of µs is off instead
    assert make_plan([Request("HEARTBEAT", 1_000_000, 21)], 1e-3, 0.0).entries[0].off


# -- the radio's plan for a link of rate R -------------------------------------------------------

@pytest.mark.parametrize("budget_bps, overhead_bytes", [(2000.0, 8), (32000.0, 16), (0.0, 0)],
                         ids=["dte-2kbps", "relay-32kbps", "interactive"])
def test_the_plan_fits_the_link_with_margin_and_so_does_what_goes_down(budget_bps, overhead_bytes):
    rig = budget_rig(budget_bps, overhead_bytes)
    try:
        plan = rig.radio.plan
        sim_s = 60.0
        msgs = rig.run(sim_s, DT_US)
    finally:
        rig.close()
    periodic = air_bps(msgs, sim_s, overhead_bytes, PERIODIC)
    if budget_bps == 0:  # interactive: every stream at its default rate
        assert all(e.interval_us == e.requested_us for e in plan.entries)
        assert len(of_type(msgs, "ATTITUDE")) >= 10 * sim_s - 2
        return
    usable = budget_bps * (1 - MARGIN)
    assert plan.usable_bps == usable and plan.bps <= usable * (1 + 1e-9)
    assert periodic <= usable  # what was sent, at its real size
    assert air_bps(msgs, sim_s, overhead_bytes) <= budget_bps  # with events, STATUSTEXT, everything
    if budget_bps >= 32000:  # the relay's worst rate carries the whole default set
        assert plan.cut == plan.off == 0
        assert len(of_type(msgs, "ATTITUDE")) >= 10 * sim_s - 2
    else:
        assert plan.off > 0


def test_on_a_slow_link_the_summary_and_the_lifelines_come_first():
    rig = budget_rig(2000.0, 8)
    try:
        plan = rig.radio.plan
        msgs = rig.run(60.0, DT_US)
    finally:
        rig.close()
    by_name = {e.name: e for e in plan.entries}
    for name in (tlm_plan.REPEAT_STATUS, tlm_plan.REPEAT_EVENT, "HIGH_LATENCY2", "HEARTBEAT"):
        assert by_name[name].interval_us == by_name[name].requested_us, name
    assert by_name["ATTITUDE"].off and by_name["GLOBAL_POSITION_INT"].off
    # strict priority: after the first message that did not fit in full, nothing more is sent
    served = [e for e in plan.entries if e.requested_us > 0]
    first_short = next(i for i, e in enumerate(served) if e.cut or e.off)
    assert all(e.off for e in served[first_short + 1:])
    assert [e.name for e in served] == [n for n in PRIORITY if n in by_name]
    assert len(of_type(msgs, "HIGH_LATENCY2")) >= 6 and not of_type(msgs, "ATTITUDE")
    # the plan is told: TLM_PLAN with its rate, limit, cut and off counts
    told = [m for m in of_type(msgs, "SAILPLANE_EVENT") if m.event_id == tlm_plan.TLM_PLAN.id]
    assert told and f"tlm plan {plan.summary()['bps']}/1500 bit/s" in " ".join(texts(msgs))


def test_no_plan_event_without_a_budget():
    rig = Rig(extra_params=EXTRA)
    try:
        msgs = rig.run(2.0, DT_US)
    finally:
        rig.close()
    assert not [m for m in of_type(msgs, "SAILPLANE_EVENT") if m.event_id == tlm_plan.TLM_PLAN.id]


# -- the ground changes the plan ------------------------------------------------------------------

def test_set_message_interval_puts_the_grounds_stream_first_within_the_budget():
    rig = budget_rig(2000.0, 8)
    try:
        rig.run(1.0, DT_US)
        assert rig.radio.interval_us(d.MAVLINK_MSG_ID_ATTITUDE) == -1
        ack = rig.command(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_ATTITUDE, 1_000_000)
        assert ack.result == d.MAV_RESULT_ACCEPTED
        plan = rig.radio.plan
        att = next(e for e in plan.entries if e.name == "ATTITUDE")
        assert att.ground and att.interval_us == 1_000_000
        assert plan.bps <= 1500 * (1 + 1e-9)
        # GET_MESSAGE_INTERVAL says what the plan gives
        rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_GET_MESSAGE_INTERVAL, 0, d.MAVLINK_MSG_ID_ATTITUDE,
                                         0, 0, 0, 0, 0, 0)
        iv = rig.wait("MESSAGE_INTERVAL", lambda m: m.message_id == d.MAVLINK_MSG_ID_ATTITUDE)
        assert iv.interval_us == 1_000_000
        msgs = rig.run(20.0, DT_US)
        # asking for more than the budget holds is cut to what fits, not sent at 10 Hz
        rig.command(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_ATTITUDE, 100_000)
        more = rig.run(20.0, DT_US)
    finally:
        rig.close()
    assert 19 <= len(of_type(msgs, "ATTITUDE")) <= 21
    assert 0 < len(of_type(more, "ATTITUDE")) < 10 * 20 / 2
    told = [m for m in of_type(msgs + more, "SAILPLANE_EVENT") if m.event_id == tlm_plan.TLM_PLAN.id]
    assert len({m.sequence for m in told}) >= 2  # each change of the plan told


def test_the_budget_is_a_parameter_the_ground_sets_by_param_set():
    rig = budget_rig(2000.0, 8)
    try:
        rig.run(1.0, DT_US)
        rig.ground.mav.param_set_send(1, 1, b"RAD_DL_BPS", 0.0, d.MAV_PARAM_TYPE_REAL32)
        msgs = rig.run(10.0, DT_US)
    finally:
        rig.close()
    assert [m.param_value for m in of_type(msgs, "PARAM_VALUE") if m.param_id == "RAD_DL_BPS"] == [0.0]
    assert len(of_type(msgs, "ATTITUDE")) >= 95  # unlimited: the default 10 Hz again
    assert "tlm plan" in " ".join(texts(msgs)) and "/0 bit/s" in " ".join(texts(msgs))


def test_the_deep_space_path_changes_the_plan_and_its_status_comes_down():
    rig = budget_rig(2000.0, 8)
    try:
        rig.run(1.0, DT_US)
        rig.ground.mav.sailplane_command_send(1, 1, 7, 0, d.SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME,
                                              d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_HIGH_LATENCY2,
                                              2_000_000, 0, 0, 0, 0, 0)
        msgs = rig.run(20.0, DT_US)
    finally:
        rig.close()
    (status,) = [m for m in of_type(msgs, "SAILPLANE_COMMAND_STATUS") if m.seq == 7
                 and m.state == d.SAILPLANE_COMMAND_STATE_EXECUTED and m.result == d.MAV_RESULT_ACCEPTED][:1]
    # told, though the totals stay (HIGH_LATENCY2 takes from the stream that was cut already)
    told = [m for m in of_type(msgs, "SAILPLANE_EVENT") if m.event_id == tlm_plan.TLM_PLAN.id]
    assert any(m.time_boot_ms >= status.time_usec // 1000 for m in told)
    assert 9 <= len(of_type(msgs, "HIGH_LATENCY2")) <= 11  # every 2 s instead of 10 s
    assert rig.radio.plan.bps <= 1500 * (1 + 1e-9)
    # the status repetition is in the plan, first: it keeps its CMDQ_STAT_HZ
    assert rig.radio.plan.interval_us(tlm_plan.REPEAT_STATUS) == 2_000_000
    assert len([m for m in of_type(msgs, "SAILPLANE_COMMAND_STATUS") if m.seq == 7]) >= 9


def test_do_set_parameter_by_deep_space_command_sets_the_budget_and_a_bad_one_is_refused():
    rig = budget_rig(2000.0, 8)
    try:
        rig.run(1.0, DT_US)
        index = rig.params.index("RAD_DL_BPS")
        ref = d.SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME
        rig.ground.mav.sailplane_command_send(1, 1, 8, 0, ref, d.MAV_CMD_DO_SET_PARAMETER, index, 32000.0,
                                              0, 0, 0, 0, 0)
        rig.ground.mav.sailplane_command_send(1, 1, 9, 0, ref, d.MAV_CMD_DO_SET_PARAMETER, index, -5.0,
                                              0, 0, 0, 0, 0)
        rig.ground.mav.sailplane_command_send(1, 1, 10, 0, ref, d.MAV_CMD_DO_SET_PARAMETER, len(rig.params), 1.0,
                                              0, 0, 0, 0, 0)
        msgs = rig.run(5.0, DT_US)
    finally:
        rig.close()
    final = {m.seq: m for m in of_type(msgs, "SAILPLANE_COMMAND_STATUS")
             if m.state in (d.SAILPLANE_COMMAND_STATE_EXECUTED, d.SAILPLANE_COMMAND_STATE_REFUSED)}
    assert final[8].state == d.SAILPLANE_COMMAND_STATE_EXECUTED and final[8].result == d.MAV_RESULT_ACCEPTED
    assert final[9].result == final[10].result == d.MAV_RESULT_DENIED
    assert rig.params["RAD_DL_BPS"] == 32000.0 and rig.radio.plan.off == 0
    assert [m.param_value for m in of_type(msgs, "PARAM_VALUE") if m.param_id == "RAD_DL_BPS"] == [32000.0]
    assert any("outside" in t for t in texts(msgs)) and any("unknown" in t for t in texts(msgs))
    assert len(of_type(msgs, "ATTITUDE")) >= 45  # 10 Hz now that it fits
