"""Deep-space commanding through flight_sw.radio over a real loopback UDP link, on a simulated clock.

The vehicle side is a :class:`RadioLink` polled with a sim time the test advances (4 ms per
poll, the HIL step); the ground side is a second ``open_link`` sending SAILPLANE_COMMAND and
reading SAILPLANE_COMMAND_STATUS. Everything asserted crossed the wire.
"""

from __future__ import annotations

import math

import pytest

from flight_sw import command_queue as cq
from flight_sw import mission as mission_mod
from flight_sw import radio as radio_mod
from flight_sw.command_queue import State
from flight_sw.mission import MissionStore
from flight_sw.params import ParamStore
from flight_sw.radio import RadioLink
from flight_sw.types import Estimate, Mode, Telemetry
from protocols.link import open_link
from protocols.mavlink import dialect
from protocols.framing import pack
from protocols.mavlink import new_mav
from protocols.signing import sign_outgoing

d = dialect()
DT_US = 4000
GCS_SYS, GCS_COMP = 255, 190
ABS = d.SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME
REL = d.SAILPLANE_TIME_REFERENCE_RELATIVE_TO_RECEIPT


def estimate() -> Estimate:
    return Estimate(
        time_us=0, quat=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0), rates_body_rad_s=(0.0, 0.0, 0.0),
        pos_ned_m=(0.0, 0.0, -1800.0), vel_ned_m_s=(40.0, 0.0, 1.0), lat_rad=math.radians(18.4),
        lon_rad=math.radians(77.5), alt_m=1800.0, airspeed_m_s=41.0, density_kg_m3=0.0137,
        dynamic_pressure_pa=11.5, wind_ned_m_s=(0.0, 0.0, 0.0), wind_gradient_per_s=0.02,
        wind_gradient_sigma_per_s=0.002, load_factor=1.0, wind_sigma_m_s=0.5, total_energy_j=4e4,
        energy_rate_w=-10.0, aligned=True, nav_valid=True, position_sigma_m=5.0)


class StubVehicle:
    """Mode changes as FlightSoftware.command does them; everything else unsupported."""

    def __init__(self) -> None:
        self.mode = Mode.GLIDE
        self.calls: list[tuple[int, tuple[float, ...], int]] = []

    def telemetry(self) -> Telemetry:
        return Telemetry(time_us=0, mode=self.mode, estimate=estimate(), home_lat_rad=None, home_lon_rad=None,
                         home_alt_m=None, cycle_index=0, cycle_phase=0.0, planned_gain_j=0.0, measured_gain_j=0.0)

    def command(self, command: int, params: tuple[float, ...], time_us: int) -> tuple[int, str]:
        self.calls.append((command, params, time_us))
        if command == d.MAV_CMD_SAILPLANE_SET_MODE:
            self.mode = Mode(int(params[0]))
            return d.MAV_RESULT_ACCEPTED, ""
        if command == d.MAV_CMD_DO_SET_MODE and int(params[0]) & d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.mode = Mode(int(params[1]))
            return d.MAV_RESULT_ACCEPTED, ""
        return d.MAV_RESULT_UNSUPPORTED, f"command {command} not supported"


class Rig:
    def __init__(self, overrides: dict[str, float] | None = None, signing_key: bytes | None = None) -> None:
        self.params = ParamStore(radio_mod.PARAMS + mission_mod.PARAMS + cq.PARAMS, overrides)
        self.vehicle = StubVehicle()
        self.vlink = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
        self.ground = open_link(f"udp:127.0.0.1:{self.vlink.local_port}", listen=False,
                                source_system=GCS_SYS, source_component=GCS_COMP)
        self.radio = RadioLink(self.vlink, self.params, self.vehicle, MissionStore(self.params),
                               signing_key=signing_key)
        self.now_us = 0
        self.ground.mav.heartbeat_send(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE)

    def close(self) -> None:
        self.ground.close()
        self.vlink.close()

    def send(self, seq: int, command: int, *params: float, at_us: int = 0, ref: int = ABS, target=(1, 1)) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.ground.mav.sailplane_command_send(target[0], target[1], seq, at_us, ref, command, *p)

    def step(self, n: int = 1) -> list:
        out = []
        for _ in range(n):
            self.radio.poll(self.now_us)
            self.now_us += DT_US
            out += [(self.now_us - DT_US, m) for m in self.ground.recv(0.0)]
        return out

    def run(self, sim_s: float) -> list:
        out = self.step(int(round(sim_s * 1e6 / DT_US)))
        while got := self.ground.recv(0.05):
            out += [(self.now_us, m) for m in got]
        return out


@pytest.fixture
def rig():
    r = Rig({"RAD_ATT_HZ": 0, "RAD_POS_HZ": 0, "RAD_VFR_HZ": 0})
    yield r
    r.close()


def statuses(msgs, seq=None):
    return [m for _, m in msgs if m.get_type() == "SAILPLANE_COMMAND_STATUS" and (seq is None or m.seq == seq)]


def wait_received(rig, n: int, sim_s: float = 1.0) -> list:
    """Step until the radio has taken in n SAILPLANE_COMMAND frames in total."""
    out = []
    for _ in range(int(sim_s * 1e6 / DT_US)):
        out += rig.step()
        if rig.radio.cmdq.stats.received >= n:
            return out
    raise AssertionError(f"only {rig.radio.cmdq.stats.received} of {n} SAILPLANE_COMMAND arrived")


def test_a_repeated_seq_executes_once_and_statuses_go_down_received_then_executed_and_repeat(rig):
    rig.send(41, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_LOITER)
    msgs = wait_received(rig, 1)
    rig.send(41, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_LOITER)  # the uplink repeats it
    msgs += wait_received(rig, 2)
    msgs += rig.run(20.0)  # CMDQ_STAT_HZ 0.5: ten repetition ticks
    calls = [c for c in rig.vehicle.calls if c[0] == d.MAV_CMD_SAILPLANE_SET_MODE]
    assert len(calls) == 1 and rig.vehicle.mode == Mode.LOITER
    got = statuses(msgs, 41)
    assert [s.state for s in got[:2]] == [State.RECEIVED, State.EXECUTED]
    assert got[1].result == d.MAV_RESULT_ACCEPTED and got[1].last_executed_seq == 41 and got[1].pending == 0
    assert got[1].command == d.MAV_CMD_SAILPLANE_SET_MODE
    # the repeat of the seq got its status again; the cycle keeps sending the latest state
    assert sum(s.state == State.EXECUTED for s in got) >= 2 + 9
    assert all(s.state == State.EXECUTED for s in got[2:])
    assert (got[-1].get_srcSystem(), got[-1].get_srcComponent()) == (1, 1)
    stats = rig.radio.cmdq.stats
    assert stats.received == 2 and stats.duplicates == 1 and stats.executed == 1
    assert rig.radio.stats.command_status_repeats >= 9
    assert not [m for _, m in msgs if m.get_type() == "COMMAND_ACK"]  # nothing waits for a reply


def test_a_time_tagged_command_executes_when_sim_time_reaches_the_tag(rig):
    rig.step(250)  # 1 s of sim time
    tag = 3_000_000
    rig.send(1, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_SOAR, at_us=tag, ref=ABS)
    rig.send(2, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_MISSION, at_us=500_000, ref=REL)
    msgs = wait_received(rig, 2)
    received_at = rig.radio.cmdq.status(2).received_us
    first = statuses(msgs)
    assert [(s.seq, s.state) for s in first[:2]] == [(1, State.RECEIVED), (2, State.RECEIVED)]
    assert first[0].execute_at_usec == tag and first[1].execute_at_usec == received_at + 500_000
    assert first[1].pending == 2 and rig.vehicle.mode == Mode.GLIDE
    msgs += rig.run(2.5)
    times = [t for _, _, t in rig.vehicle.calls]
    assert [c[1][0] for c in rig.vehicle.calls] == [d.SAILPLANE_MODE_MISSION, d.SAILPLANE_MODE_SOAR]
    assert received_at + 500_000 <= times[0] < received_at + 500_000 + DT_US
    assert tag <= times[1] < tag + DT_US
    executed = [s for s in statuses(msgs) if s.state == State.EXECUTED]
    assert [s.seq for s in executed[:2]] == [2, 1] and executed[0].time_usec == times[0]
    assert rig.vehicle.mode == Mode.SOAR


def test_mode_change_by_do_set_mode_shows_in_the_heartbeat_and_high_latency2(rig):
    rig.send(5, d.MAV_CMD_DO_SET_MODE, d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, d.SAILPLANE_MODE_LOITER)
    msgs = wait_received(rig, 1)
    msgs += rig.run(10.5)
    assert rig.vehicle.mode == Mode.LOITER
    hb = [m for _, m in msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.custom_mode == Mode.LOITER
    hl2 = [m for _, m in msgs if m.get_type() == "HIGH_LATENCY2"][-1]
    assert hl2.custom_mode == Mode.LOITER
    assert (hl2.custom0, hl2.custom1, hl2.custom2) == (0, 5, 0)  # pending, last seq's low byte, refusals


def test_refusals_go_down_with_reason_and_text_and_are_counted(rig):
    rig.send(10, 4242)  # no such command
    rig.step(500)  # 2 s
    rig.send(12, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_SAFE, at_us=0, ref=7)  # bad time reference
    msgs = wait_received(rig, 2)
    msgs += rig.run(0.5)
    by_seq = {s.seq: s for s in statuses(msgs)}
    assert by_seq[10].state == State.REFUSED and by_seq[10].result == d.MAV_RESULT_UNSUPPORTED
    assert by_seq[10].reason == d.SAILPLANE_COMMAND_REASON_VEHICLE
    assert by_seq[12].reason == d.SAILPLANE_COMMAND_REASON_BAD_TIME_REFERENCE
    texts = [m.text for _, m in msgs if m.get_type() == "STATUSTEXT"]
    assert any("seq 12" in t for t in texts)
    assert rig.radio.events.counts["CMDQ_REFUSED"] == 2  # seq 10 and 12
    assert rig.radio.cmdq.stats.refused_by_reason["BAD_TIME_REFERENCE"] == 1


def test_expired_command_is_not_executed(rig):
    rig.step(2500)  # 10 s
    rig.send(3, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_SAFE, at_us=5_000_000, ref=ABS)
    msgs = wait_received(rig, 1) + rig.run(0.2)
    got = statuses(msgs, 3)
    assert got[0].state == State.EXPIRED and got[0].reason == d.SAILPLANE_COMMAND_REASON_LATE
    assert rig.vehicle.calls == [] and rig.vehicle.mode == Mode.GLIDE


def test_a_command_for_another_system_is_ignored(rig):
    rig.send(1, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_SAFE, target=(9, 1))
    for _ in range(100):
        rig.step()
        if rig.radio.stats.wrong_target:
            break
    assert rig.radio.stats.wrong_target == 1 and rig.radio.cmdq.stats.received == 0
    assert rig.vehicle.calls == []


def test_with_a_signing_key_only_signed_commands_reach_the_queue():
    key = bytes(range(32))
    rig = Rig({"RAD_ATT_HZ": 0, "RAD_POS_HZ": 0, "RAD_VFR_HZ": 0}, signing_key=key)
    forger = open_link(f"udp:127.0.0.1:{rig.vlink.local_port}", listen=False, source_system=GCS_SYS,
                       source_component=GCS_COMP)
    try:
        # unsigned, then signed with the wrong key: both dropped before the queue, counted,
        # and the seq they carried stays free for the station
        forger.mav.sailplane_command_send(1, 1, 50, 0, ABS, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_SAFE,
                                          0, 0, 0, 0, 0, 0)
        sign_outgoing(forger.mav, bytes(32))
        forger.mav.sailplane_command_send(1, 1, 50, 0, ABS, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_SAFE,
                                          0, 0, 0, 0, 0, 0)
        msgs = []
        for _ in range(250):
            msgs += rig.step()
            if rig.radio.stats.commands_unsigned >= 2:
                break
        msgs += rig.run(0.1)
        msgs += [(rig.now_us, m) for m in forger.recv(0.1)]  # the radio answers the last sender
        assert rig.radio.stats.commands_unsigned == 2 and rig.radio.cmdq.stats.received == 0
        assert not statuses(msgs) and rig.vehicle.mode == Mode.GLIDE
        assert any("uplink frames: unsigned" in m.text for _, m in msgs if m.get_type() == "STATUSTEXT")
        # the rig's unsigned HEARTBEAT was the first frame dropped (every frame needs a signature)
        assert rig.radio.stats.uplink_unsigned == 2 and rig.radio.stats.uplink_bad_signature == 1
        assert rig.radio.events.counts["UPLINK_DROPPED"] == 1  # the first, then every 100th
        # the station's signed command with that seq executes
        sign_outgoing(rig.ground.mav, key)
        rig.send(50, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_LOITER)
        msgs = wait_received(rig, 1) + rig.run(0.1)
        assert rig.vehicle.mode == Mode.LOITER
        assert [s.state for s in statuses(msgs, 50)][:2] == [State.RECEIVED, State.EXECUTED]
    finally:
        forger.close()
        rig.close()


def test_the_jamming_frame_of_issue_11_leaves_the_next_legitimate_command_executable(rig):
    # seq 0xFFFFFFFE, unsigned, then a few hundred others, from someone who is not the station:
    # on the old single window this pushed every station seq into REJECTED_STALE
    forger = open_link(f"udp:127.0.0.1:{rig.vlink.local_port}", listen=False, source_system=66, source_component=1)
    try:
        rig.send(1_766_620_000, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_LOITER)  # the station, before
        wait_received(rig, 1)
        for seq in [0xFFFFFFFE, *range(1, 301)]:
            forger.mav.sailplane_command_send(1, 1, seq, 0, ABS, d.MAV_CMD_DO_SET_MODE, 0, 0, 0, 0, 0, 0, 0)
            if seq % 50 == 0:
                wait_received(rig, 1 + seq)
        wait_received(rig, 302)
        rig.send(1_766_620_001, d.MAV_CMD_SAILPLANE_SET_MODE, d.SAILPLANE_MODE_MISSION)  # its next command
        msgs = wait_received(rig, 303) + rig.run(0.1)
        got = statuses(msgs, 1_766_620_001)
        assert [s.state for s in got[:2]] == [State.RECEIVED, State.EXECUTED], got
        assert (got[1].target_system, got[1].target_component) == (GCS_SYS, GCS_COMP)
        assert rig.vehicle.mode == Mode.MISSION and rig.radio.cmdq.stats.evicted > 0
    finally:
        forger.close()
# -- every uplink frame signed (dte/relay: RAD_SIGN_ALL=1, the default) ---------------------------

KEY = bytes(range(32))


def _sys_status(msgs):
    return [m for _, m in msgs if m.get_type() == "SYS_STATUS"]


def test_a_relay_configured_vehicle_drops_and_counts_unsigned_wrong_key_and_replayed_frames():
    """Real frames over UDP into a radio with a key and RAD_SIGN_ALL=1 (what the launcher sets on
    dte/relay): each kind of bad frame is dropped before any handler, counted by cause, in
    SYS_STATUS errors_count1..3 at the ground, and reported; the station's signed frames work."""
    rig = Rig({"RAD_ATT_HZ": 0, "RAD_POS_HZ": 0, "RAD_VFR_HZ": 0, "RAD_SIGN_ALL": 1, "RAD_EVT_HZ": 0},
              signing_key=KEY)
    try:
        station = new_mav(GCS_SYS, GCS_COMP)
        sign_outgoing(station, KEY)
        unsigned, forger = new_mav(GCS_SYS, GCS_COMP), new_mav(GCS_SYS, GCS_COMP)
        sign_outgoing(forger, bytes(32))
        msgs = []
        for _ in range(250):  # the rig's own unsigned HEARTBEAT: dropped, and the link stays down
            msgs += rig.step()
            if rig.radio.stats.uplink_unsigned:
                break
        assert rig.radio.stats.uplink_unsigned == 1 and rig.radio.stats.ground_heartbeats == 0
        hb = d.MAVLink_heartbeat_message(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE, 3)
        param_set = d.MAVLink_param_set_message(1, 1, b"RAD_HB_HZ", 2.0, d.MAV_PARAM_TYPE_REAL32)
        mode_cmd = d.MAVLink_command_long_message(1, 1, d.MAV_CMD_DO_SET_MODE, 0, d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                  d.SAILPLANE_MODE_SAFE, 0, 0, 0, 0, 0)
        good_cmd = d.MAVLink_sailplane_command_message(1, 1, 60, 0, ABS, d.MAV_CMD_SAILPLANE_SET_MODE,
                                                       d.SAILPLANE_MODE_LOITER, 0, 0, 0, 0, 0, 0)
        signed_hb, signed_param, signed_cmd = pack(station, hb), pack(station, param_set), pack(station, good_cmd)
        frames = [
            pack(unsigned, param_set), pack(unsigned, mode_cmd),  # unsigned
            pack(forger, param_set), pack(forger, mode_cmd), pack(forger, hb),  # wrong key
            signed_hb, signed_param, signed_cmd,  # the station's: accepted once each
            signed_param, signed_cmd, signed_hb,  # the same bytes again: replays
        ]
        for frame in frames:
            rig.ground.send_bytes(frame)
        for _ in range(250):
            msgs += rig.step()
            st = rig.radio.stats
            if st.uplink_unsigned + st.uplink_bad_signature + st.uplink_replayed >= 1 + 2 + 3 + 3:
                break
        msgs += rig.run(1.2)  # a SYS_STATUS (RAD_SYS_HZ 1) after all of them
        st = rig.radio.stats
        assert (st.uplink_unsigned, st.uplink_bad_signature, st.uplink_replayed) == (3, 3, 3)
        # accepted once each: the heartbeat, the parameter, the command; nothing forged or replayed acted
        assert st.ground_heartbeats == 1 and st.param_sets_ok == 1 and rig.params["RAD_HB_HZ"] == 2.0
        assert rig.radio.cmdq.stats.received == 1 and rig.vehicle.mode == Mode.LOITER
        assert not any(c[0] == d.MAV_CMD_DO_SET_MODE for c in rig.vehicle.calls)
        assert st.commands_unsigned == 0  # no SAILPLANE_COMMAND was unsigned or forged; its replay is a replay
        last = _sys_status(msgs)[-1]
        assert (last.errors_count1, last.errors_count2, last.errors_count3) == (3, 3, 3)
        texts = [m.text for _, m in msgs if m.get_type() == "STATUSTEXT"]
        assert rig.radio.events.counts["UPLINK_DROPPED"] == 1  # the first (the rig's heartbeat), then every 100th
        assert "dropped 1 uplink frames: unsigned" in texts  # reported down: STATUSTEXT and SAILPLANE_EVENT
        events = [m.event_id for _, m in msgs if m.get_type() == "SAILPLANE_EVENT"]
        assert events.count(radio_mod.UPLINK_DROPPED.id) == 1 and radio_mod.LINK_UP.id in events  # the station's HB
    finally:
        rig.close()


def test_the_interactive_setting_admits_unsigned_interactive_protocols_but_not_unsigned_commands():
    rig = Rig({"RAD_ATT_HZ": 0, "RAD_POS_HZ": 0, "RAD_VFR_HZ": 0, "RAD_SIGN_ALL": 0}, signing_key=KEY)
    try:
        station, unsigned = new_mav(GCS_SYS, GCS_COMP), new_mav(GCS_SYS, GCS_COMP)
        sign_outgoing(station, KEY)
        param_set = d.MAVLink_param_set_message(1, 1, b"RAD_HB_HZ", 3.0, d.MAV_PARAM_TYPE_REAL32)
        cmd = d.MAVLink_sailplane_command_message(1, 1, 70, 0, ABS, d.MAV_CMD_SAILPLANE_SET_MODE,
                                                  d.SAILPLANE_MODE_SAFE, 0, 0, 0, 0, 0, 0)
        signed = pack(station, d.MAVLink_param_set_message(1, 1, b"RAD_SYS_HZ", 2.0, d.MAV_PARAM_TYPE_REAL32))
        for frame in (pack(unsigned, param_set), pack(unsigned, cmd), signed, signed):
            rig.ground.send_bytes(frame)
        for _ in range(250):
            rig.step()
            if rig.radio.stats.uplink_replayed:
                break
        st = rig.radio.stats
        assert st.ground_heartbeats == 1 and rig.params["RAD_HB_HZ"] == 3.0  # unsigned: accepted (MAVSDK)
        assert st.uplink_unsigned == 1 and st.commands_unsigned == 1 and rig.radio.cmdq.stats.received == 0
        assert rig.params["RAD_SYS_HZ"] == 2.0 and st.uplink_replayed == 1 and st.param_sets_ok == 2
    finally:
        rig.close()
