"""The ground station core on the real stack (plant + link emulator, bridge, flight software)."""

from __future__ import annotations

import asyncio
import math

import pytest

from gcs.ground import GroundState
from gcs.interactive import InteractiveClient, free_udp_port, set_param as mavsdk_set_param
from gcs.station import Station, StationError
from gcs.up import Stack
from protocols.mavlink import dialect
from protocols.zenoh_net import free_tcp_endpoint

#: one xdist worker runs this file: its module fixtures (recorded flights, stacks) are built once
pytestmark = pytest.mark.xdist_group(__name__)

d = dialect()
WALL = 60.0  # wall guard of every wait: only a dead stack hits it


def launch(tmp_path, scenario: str, extra_endpoints=()):
    zep = free_tcp_endpoint()
    station = Station(zep)
    stack = Stack(tmp_path, scenario, None, False,
                  [f"udp:127.0.0.1:{station.port}", *extra_endpoints])
    stack.zenoh = zep  # the station connects to the plant's Zenoh endpoint
    try:
        station.start()
        stack.start()
        station.use_bridge(stack)
    except BaseException:
        stack.stop()
        station.close()
        raise
    return station, stack


@pytest.fixture(scope="module")
def interactive(tmp_path_factory):
    mavsdk_port = free_udp_port()
    station, stack = launch(tmp_path_factory.mktemp("interactive"), "interactive",
                            [f"udp:127.0.0.1:{mavsdk_port}"])
    station.mavsdk_port = mavsdk_port
    try:
        # deployment ends with the flight software in GLIDE: commands work from then on
        assert station.wait_until(lambda s: s.state().value("mode") == "GLIDE", 120, wall_guard_s=WALL)
        yield station
    finally:
        stack.stop()
        station.close()


def test_telemetry_and_state(interactive):
    s = interactive
    for name in ("HEARTBEAT", "VFR_HUD", "ATTITUDE", "GLOBAL_POSITION_INT", "SOARING_STATUS"):
        assert s.latest(name) is not None, name
    st = s.state()
    assert isinstance(st, GroundState) and st.sim_time_s > 0
    assert st.mode.value == "GLIDE" and st.mode.source in ("HEARTBEAT", "SOARING_STATUS", "HIGH_LATENCY2")
    assert 500 < st.altitude_m.value < 2500 and 0 < st.altitude_m.received_s <= st.sim_time_s
    assert st.altitude_m.age_s(st.sim_time_s) < 5.0  # zero latency: fresh
    assert 10 < st.airspeed_m_s.value < 120
    assert st.total_energy_j.value > 0 and st.bank_rad is not None
    assert st.bank_deg.value == pytest.approx(math.degrees(st.bank_rad.value))
    assert st.in_contact.value is True and st.one_way_latency_s.value == 0.0
    assert st.link.value.profile == "interactive" and st.link.source == "link/stats"
    assert st.truth is not None and st.truth.source == "sim/truth"  # ground truth (oracles only)
    assert st.value("mission_seq") is None or isinstance(st.value("mission_seq"), int)
    assert s.interactive is True
    s.require_interactive("a parameter read")  # does not raise
    assert s.sim_time_us > 0 and s.truth is not None  # ground truth (oracles only)
    assert len(s.history) > 5 and set(s.history.columns()) >= {"t_s", "altitude_m", "in_contact"}


def test_set_mode_command_goes_through_every_state(interactive):
    s = interactive
    rec = s.send_command("MAV_CMD_SAILPLANE_SET_MODE", [d.SAILPLANE_MODE_LOITER])
    assert s.wait_until(lambda _: rec.done, 30, wall_guard_s=WALL)
    assert rec.state == "executed" and rec.result_name == "ACCEPTED", rec
    t = rec.times
    assert list(t) == ["queued", "radiated", "received", "executed"]
    assert t["queued"] <= t["radiated"] <= t["received"] <= t["executed"]
    # zero latency: the same station clock tick is possible (sim/clock resolution); the vehicle's
    # own receipt time is never before the station queued the command
    assert rec.vehicle_received_us >= t["queued"] and rec.vehicle_time_us >= rec.vehicle_received_us
    assert s.wait_until(lambda st: st.latest("HEARTBEAT").custom_mode == d.SAILPLANE_MODE_LOITER, 10,
                        wall_guard_s=WALL)
    assert s.state().value("mode") == "LOITER"
    # by name, without the prefix, and a mode name as the parameter
    back = s.send_command("SAILPLANE_SET_MODE", ["GLIDE"])
    assert back.seq == rec.seq + 1
    assert s.wait_until(lambda _: back.done, 30, wall_guard_s=WALL) and back.state == "executed"


def test_repeated_command_executes_once(interactive):
    s = interactive
    rec = s.send_command("SAILPLANE_SET_MODE", ["GLIDE"])
    for _ in range(3):
        s.resend(rec)  # same seq, same content, as the lossy-link resends do
    assert s.wait_until(lambda _: rec.done, 30, wall_guard_s=WALL)
    for _ in range(3):
        s.resend(rec)
    n = rec.statuses
    assert s.wait_until(lambda _: rec.statuses >= n + 3, 10, wall_guard_s=WALL)  # each repeat re-reported
    assert rec.sends >= 7
    assert rec.state == "executed" and len(rec.executed_times) == 1  # one execution, one execution time
    assert rec.last_executed_seq == rec.seq
    executed = [c for c in s.commands if c.seq == rec.seq]
    assert len(executed) == 1


def test_time_tagged_command_executes_after_delay(interactive):
    s = interactive
    rec = s.send_command("SAILPLANE_SET_MODE", ["GLIDE"], after_s=20)
    assert s.wait_until(lambda _: rec.state == "received", 10, wall_guard_s=WALL)
    assert rec.state == "received"
    assert s.wait_until(lambda _: rec.done, 40, wall_guard_s=WALL)
    assert rec.state == "executed"
    # on the station's clock the RECEIVED status may arrive late (load), so measure from the
    # send: execution cannot come back sooner than 20 s after the command went up
    assert rec.times["executed"] - rec.times["radiated"] >= 20e6 - 50_000  # station clock resolution
    assert rec.vehicle_time_us - rec.vehicle_received_us >= 20_000_000


def test_absolute_time_in_the_past_expires(interactive):
    s = interactive
    rec = s.send_command("SAILPLANE_SET_MODE", ["GLIDE"], at_s=1.0)
    assert s.wait_until(lambda _: rec.done, 20, wall_guard_s=WALL)
    assert rec.state == "expired" and rec.reason_name == "LATE"


def test_set_param_accepted_and_refused(interactive):
    s = interactive
    ok = s.set_param("CMDQ_SIZE", 16)
    assert s.wait_until(lambda _: ok.done, 10, wall_guard_s=WALL)
    assert ok.state == "accepted" and ok.echoed == 16
    bad = s.set_param("CMDQ_SIZE", 1e6)  # range 1..1024
    assert s.wait_until(lambda _: bad.done, 10, wall_guard_s=WALL)
    assert bad.state == "refused" and bad.echoed == 16


def test_mavsdk_helper_sets_a_parameter_on_the_interactive_link(interactive):
    value = asyncio.run(asyncio.wait_for(
        mavsdk_set_param(interactive, interactive.mavsdk_port, "GD_LOIT_RAD", 1500.0), 90))
    assert value == 1500.0


def test_set_link_changes_link_stats(interactive):
    s = interactive
    rec = s.set_link(light_time_s=3.0)
    try:
        assert s.wait_until(lambda _: rec.done, 10, wall_guard_s=WALL)
        assert rec.state == "applied" and rec.reason is None and rec.ack_time_us >= rec.sent_us
        assert s.wait_until(lambda st: (st.link_stats or {}).get("light_time_s") == 3.0, 10, wall_guard_s=WALL)
        assert s.one_way_latency_s == 3.0 and s.interactive is False
        with pytest.raises(StationError, match="one-way latency is 3 s"):
            s.require_interactive("a mission upload")
    finally:
        s.set_link(light_time_s=0.0)
        assert s.wait_until(lambda st: st.interactive, 10, wall_guard_s=WALL)


def test_a_rejected_link_change_is_acknowledged_with_the_plants_reason(interactive):
    s = interactive
    before = (s.link_stats or {}).get("changes", {}).get("rejected", 0)
    bad = s.set_link(loss_good=7)
    good = s.set_link(down={"bit_error_rate": 0.0})
    assert s.wait_until(lambda _: bad.done and good.done, 10, wall_guard_s=WALL)
    assert bad.state == "rejected" and bad.reason == "link/set: link.loss_good: must be <= 1, got 7", bad
    assert good.state == "applied" and good.request_id != bad.request_id
    assert s.wait_until(lambda st: (st.link_stats or {}).get("changes", {}).get("rejected", 0) == before + 1, 10,
                        wall_guard_s=WALL)


def test_a_link_step_fails_on_the_plants_rejection(interactive):
    from gcs.sequence import Sequence, run_sequence

    report = run_sequence(Sequence(steps=[{"name": "bad loss", "link": {"loss_good": 7}, "on_fail": "continue"},
                                          {"link": {"loss_good": 0.0}}]), interactive, wall_guard_s=WALL)
    bad, good = report.steps
    assert bad.status == "fail" and bad.detail == ("loss_good=7: rejected by the plant: "
                                                   "link/set: link.loss_good: must be <= 1, got 7")
    assert good.status == "pass" and good.detail == "loss_good=0.0: applied by the plant"


def test_bad_arguments_are_clear(interactive):
    with pytest.raises(StationError, match="unknown command"):
        interactive.send_command("NO_SUCH_COMMAND")
    with pytest.raises(StationError, match="not both"):
        interactive.send_command("SAILPLANE_SET_MODE", [1], at_s=10, after_s=1)


def test_relay_is_not_interactive_and_mavsdk_refuses_at_once(tmp_path):
    station, stack = launch(tmp_path, "relay")
    try:
        assert station.wait_until(lambda s: s.link_stats is not None, 30, wall_guard_s=WALL)
        assert station.interactive is False
        assert station.one_way_latency_s >= 750
        with pytest.raises(StationError, match=r"needs the interactive link; one-way latency is \d+ s: "
                                               r"use the deep-space path"):
            station.require_interactive("mission upload")
        with pytest.raises(StationError, match="interactive link"):
            asyncio.run(mavsdk_set_param(station, free_udp_port(), "GD_LOIT_RAD", 1500.0))
        with pytest.raises(StationError, match="interactive link"):
            asyncio.run(InteractiveClient(station, free_udp_port()).connect())
        # the deep-space path still takes commands: radiated at once (the uplink port is known)
        rec = station.send_command("SAILPLANE_SET_MODE", ["LOITER"], after_s=5)
        assert rec.state == "radiated" and rec.times["radiated"] == rec.times["queued"]
    finally:
        stack.stop()
        station.close()


def test_airspeed_prefers_vfr_hud_over_the_saturating_high_latency_summary():
    d = dialect()
    st = Station("tcp/127.0.0.1:9")  # never started: frames are handed in directly
    try:
        def at(t_s: float, msg) -> None:
            st._sim_us = int(t_s * 1e6)
            st._handle(msg)

        hl2 = lambda speed: d.MAVLink_high_latency2_message(  # noqa: E731
            0, d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, 2, 0, 0, 900, 0, 0, 0, 0, 0, speed, 0, 0, 0, 0,
            0, 0, 0, 0, -1, 0, 0, 0, 0, 0)
        at(10.0, d.MAVLink_vfr_hud_message(97.3, 90.0, 0, 0, 900.0, 0.0))
        at(11.0, hl2(255))  # 97 m/s saturates the uint8 at 51 m/s
        assert st.state().airspeed_m_s.value == pytest.approx(97.3)
        at(12.0, hl2(240))  # a valid 48 m/s, but VFR_HUD is fresh: still VFR_HUD
        assert st.state().airspeed_m_s.source == "VFR_HUD"
        at(30.0, hl2(240))  # no VFR_HUD for 20 s (the deep-space link): the summary it is
        airspeed = st.state().airspeed_m_s
        assert airspeed.value == pytest.approx(48.0) and airspeed.source == "HIGH_LATENCY2"
        assert airspeed.received_s == 30.0 and airspeed.age_s(42.5) == 12.5
    finally:
        st.close()


def test_the_console_marks_stale_values_with_their_age_and_says_where_ground_stations_connect():
    from gcs import console

    d = dialect()
    st = Station("tcp/127.0.0.1:9")  # never started: frames are handed in directly
    try:
        st._sim_us = 10_000_000
        st._handle(d.MAVLink_heartbeat_message(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, 0,
                                               d.SAILPLANE_MODE_GLIDE, d.MAV_STATE_ACTIVE, 3))
        st._handle(d.MAVLink_vfr_hud_message(43.0, 43.0, 0, 0, 1810.0, -1.5))
        fresh = console.line(st, sim_speed=15.26)
        assert "x 15.3" in fresh and "GLIDE" in fresh and "alt    1810 m  " in fresh and "old" not in fresh
        st._sim_us = 100_000_000  # 90 s of sim without a new frame (a blackout, a dead bridge)
        stale = console.line(st)
        assert "GLIDE (90 s old)" in stale and "alt    1810 m (90 s old)" in stale and "Va  43.0 m/s (90 s old)" in stale
        assert "x" not in stale.split("GLIDE")[0]  # no speed given, none shown
        st._sim_us = 14_000_000  # 4 s: within the bound
        assert "old" not in console.line(st, stale_after_s=5.0)
        assert console.header(st) == "ground stations: no bridge endpoint besides this console's"
        st.bridge_endpoints = ["udp:127.0.0.1:14550", f"udp:127.0.0.1:{st.port}"]
        assert console.header(st).startswith("ground stations: listen on udp:127.0.0.1:14550 (")
    finally:
        st.close()


def test_events_are_decoded_by_id_with_the_shipped_catalogue():
    """SAILPLANE_EVENT frames as the flight software's radio packs them: name from the id, the
    STATUSTEXT after it as the text, an unknown id kept and counted, a sequence gap counted lost."""
    from protocols.events import catalogue, encode_args
    from protocols.mavlink import FrameParser, new_mav

    vehicle, parser = new_mav(1, 1), FrameParser(new_mav(255, 190))
    mode_changed = catalogue().by_name["MODE_CHANGED"]
    st = Station("tcp/127.0.0.1:9")  # never started: frames are handed in directly
    try:
        def at(t_s: float, *msgs) -> None:
            st._sim_us = int(t_s * 1e6)
            for m in parser.feed(b"".join(m.pack(vehicle) for m in msgs)):
                st._handle(m)

        def event(seq: int, event_id: int, time_ms: int, severity: int, **args):
            return d.MAVLink_sailplane_event_message(time_ms, event_id, seq, severity, encode_args(args))

        at(1.0, d.MAVLink_heartbeat_message(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, 0, 1, 4, 3))
        before = st.state()
        assert before.value("event.MODE_CHANGED") == 0 and before.reading("event.MODE_CHANGED").received_s == 1.0
        at(2.0, event(1, mode_changed.id, 1500, d.MAV_SEVERITY_INFO, mode="LOITER", reason="commanded by ground"),
           d.MAVLink_statustext_message(d.MAV_SEVERITY_INFO, b"mode LOITER: commanded by ground", 0, 0))
        at(3.0, event(4, 0x7FFF, 2500, d.MAV_SEVERITY_WARNING, x=1),  # seq 2 and 3 lost, an id nobody declared
           d.MAVLink_statustext_message(d.MAV_SEVERITY_WARNING, b"u" * 50, 7, 0),  # its text in two chunks
           d.MAVLink_statustext_message(d.MAV_SEVERITY_WARNING, b"vw", 7, 1))
        first, unknown = st.events
        assert (first.name, first.id, first.seq, first.time_us, first.severity) == \
            ("MODE_CHANGED", mode_changed.id, 1, 1_500_000, "INFO")
        assert first.args == {"mode": "LOITER", "reason": "commanded ~"}  # cut to 40 bytes on the wire
        assert first.text == "mode LOITER: commanded by ground" and first.received_us == 2_000_000
        assert unknown.name == "UNKNOWN_0x7fff" and not unknown.known and unknown.args == {"x": 1}
        assert unknown.text == "u" * 50 + "vw"
        assert (st.events_unknown, st.events_lost) == (1, 2)
        at(4.0, event(1, mode_changed.id, 1500, d.MAV_SEVERITY_INFO, mode="LOITER"),  # a repeat: kept once
           event(3, mode_changed.id, 2000, d.MAV_SEVERITY_INFO, mode="GLIDE", reason="x"))  # a lost one, repeated
        assert len(st.events) == 3 and st.events[-1].seq == 3 and st.events[-1].text == "mode GLIDE: x"
        assert (st.events_repeated, st.events_lost) == (1, 1)
        assert st.events[0].text == "mode LOITER: commanded by ground"
        state = st.state()
        assert state.value("event.MODE_CHANGED") == 2 and state.value("event.LINK_LOST") == 0
        assert state.reading("event.MODE_CHANGED").received_s == 4.0
        assert st.event_counts() == {"MODE_CHANGED": 2, "UNKNOWN_0x7fff": 1}
        assert first.as_dict()["id_hex"] == f"0x{mode_changed.id:04x}"
    finally:
        st.close()


def test_event_keys_are_unknown_before_any_telemetry():
    st = Station("tcp/127.0.0.1:9")
    try:
        assert st.state().reading("event.MODE_CHANGED") is None
    finally:
        st.close()


def test_a_command_status_for_another_sender_is_not_taken_for_ours():
    """The vehicle's seqs are per sender: another sender's command may carry our seq, and its
    status (addressed to that sender) must not end our command's resends."""
    st = Station("tcp/127.0.0.1:9")  # never started: frames are handed in directly
    try:
        rec = st.send_command("SAILPLANE_SET_MODE", ["LOITER"])

        def status(target):
            return d.MAVLink_sailplane_command_status_message(
                5_000_000, rec.seq, rec.command, d.SAILPLANE_COMMAND_STATE_EXECUTED, d.MAV_RESULT_ACCEPTED,
                0, 5_000_000, rec.seq, 0, *target)

        st._handle(status((66, 1)))
        assert rec.state == "queued" and rec.statuses == 0 and st.status_for_others == 1
        st._handle(status((255, 190)))
        assert rec.state == "executed" and rec.statuses == 1
        st._handle(status((0, 0)))  # a vehicle that does not name the sender: taken
        assert rec.statuses == 2
    finally:
        st.close()
