"""The flight software's radio port under fuzz, through a real UDP socket: uplink datagrams
(random bytes, truncations, bit flips, and well-formed commands, parameter sets and mission
items with NaN, inf and extreme fields). No handler raises (a caught exception would count
in ``handler_errors``), every rejected datagram is counted, and the radio still answers a
valid command afterwards."""

from __future__ import annotations

from test_radio import Rig, d

from protocols.fuzz import ACCEPTED_KINDS, FrameFuzzer

UPLINK = ("COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "PARAM_REQUEST_READ", "MISSION_COUNT", "MISSION_ITEM_INT",
          "MISSION_REQUEST_LIST", "SET_MODE", "HEARTBEAT", "PING", "SAILPLANE_COMMAND")


def test_the_radio_port_survives_fuzz_counts_it_and_answers_afterwards():
    rig = Rig()
    try:
        fuzz = FrameFuzzer(UPLINK, seed=11, source=(255, 190))
        # aim the well-formed frames at this vehicle half of the time (others are for someone else)
        addr = ("127.0.0.1", rig.vlink.local_port)
        sock = rig.ground._sock
        sent = {"accepted": 0, "rejected": 0}
        for i in range(1500):
            fuzz.fields = {"target_system": 1, "target_component": 1} if i % 2 else {}
            kind, data = fuzz.next()
            sock.sendto(data, addr)
            sent["accepted" if kind in ACCEPTED_KINDS else "rejected"] += 1
            if i % 50 == 49:
                rig.step(2)
        rig.step(5)
        st = rig.radio.stats
        assert st.handler_errors == 0, st
        assert rig.vlink.stats.rx_bad >= sent["rejected"] * 0.99  # a CRC-16 collision may pass one
        assert rig.vlink.stats.rx_frames >= sent["accepted"]
        ack = rig.command(d.MAV_CMD_SAILPLANE_SET_MODE, 2.0)  # still answers a valid command
        assert ack.command == d.MAV_CMD_SAILPLANE_SET_MODE
    finally:
        rig.close()


COMMANDS = tuple(getattr(d, n) for n in (
    "MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_DO_CHANGE_SPEED", "MAV_CMD_DO_REPOSITION", "MAV_CMD_DO_SET_MISSION_CURRENT",
    "MAV_CMD_DO_SET_MODE", "MAV_CMD_GET_HOME_POSITION", "MAV_CMD_GET_MESSAGE_INTERVAL", "MAV_CMD_MISSION_START",
    "MAV_CMD_NAV_LOITER_UNLIM", "MAV_CMD_NAV_RETURN_TO_LAUNCH", "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES",
    "MAV_CMD_REQUEST_MESSAGE", "MAV_CMD_SAILPLANE_DYNAMIC_SOARING", "MAV_CMD_SAILPLANE_SET_MODE",
    "MAV_CMD_SET_MESSAGE_INTERVAL"))


def test_the_flight_softwares_commands_and_parameters_take_nan_inf_and_extremes():
    """Well-formed uplink frames with real command ids and parameter names and fuzzed values,
    into the real flight software (its command handling, modes, parameter table) through its
    radio socket: nothing raises, and it still flies its steps."""
    from flight_sw.app import FlightSoftware
    from protocols.link import open_link

    vlink = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
    ground = open_link(f"udp:127.0.0.1:{vlink.local_port}", listen=False, source_system=255, source_component=190)
    try:
        fsw = FlightSoftware(radio_link=vlink)
        names = [p.name for p in fsw.params.declarations()]
        fuzz = FrameFuzzer(("COMMAND_LONG", "COMMAND_INT", "PARAM_SET"), seed=5, source=(255, 190),
                           weights={"valid": 1, "nonfinite": 2, "out_of_range": 2, "random": 0, "truncated": 0,
                                    "bitflip": 0})
        ground.mav.heartbeat_send(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE)
        now_us = 0
        for i in range(600):
            fuzz.fields = {"target_system": 1, "target_component": 1, "command": COMMANDS[i % len(COMMANDS)],
                           "param_id": names[i % len(names)].encode()}
            ground.send_bytes(fuzz.next()[1])
            if i % 20 == 19:
                now_us += 4000
                fsw.radio.poll(now_us)
        now_us += 4000
        fsw.radio.poll(now_us)
        st = fsw.radio.stats
        assert st.handler_errors == 0, st
        assert sum(st.commands_by_result.values()) > 0 and st.param_sets_refused > 0, st
    finally:
        ground.close()
        vlink.close()
