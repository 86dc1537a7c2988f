"""flight_sw.radio's service contract: a new service plugs in, over the real loopback rig of test_radio.

What a file-delivery (or any other) service relies on: its handlers get their messages, its
local command answers on COMMAND_LONG and SAILPLANE_COMMAND alike, its plan entry is planned,
its poll runs every radio poll, what it sends and reports goes down; a message or command
claimed twice is refused at wiring; a service that raises is counted and the others run on.
"""

from __future__ import annotations

import pytest

from flight_sw import command_queue as cq
from flight_sw import radio as radio_mod
from flight_sw.events import EventDef, Severity
from flight_sw.radio import RadioPort, Service
from flight_sw.radio.interface import LocalCommand, Periodic
from flight_sw.types import Mode
from protocols.mavlink import dialect

from test_radio import Rig

d = dialect()
PDU_SEEN = EventDef(0x01F0, "TEST_PDU_SEEN", Severity.INFO, "pdu {length} bytes", "test only")


class FakeFileService(Service):
    """Answers SAILPLANE_CFDP_PDU with one of its own, counts its polls, owns one command and one plan entry."""

    def __init__(self, port: RadioPort) -> None:
        self.port = port
        self.polls: list[int] = []
        self.pdus = 0
        self.handlers = {"SAILPLANE_CFDP_PDU": self._on_pdu}
        self.local_commands = {d.MAV_CMD_DO_SET_SERVO: LocalCommand(self._cmd, self._after)}
        self.periodic = (Periodic("TEST_FILE", d.MAVLINK_MSG_ID_SAILPLANE_CFDP_PDU, lambda: 500_000),)

    def _on_pdu(self, msg) -> None:
        self.pdus += 1
        self.port.report(PDU_SEEN, length=msg.length)
        self.port.send(d.MAVLink_sailplane_cfdp_pdu_message(msg.get_srcSystem(), msg.get_srcComponent(), 3,
                                                            [7, 8, 9] + [0] * 249))

    def _cmd(self, params: tuple[float, ...]) -> tuple[int, str]:
        return (d.MAV_RESULT_ACCEPTED, "") if params[0] == 1 else (d.MAV_RESULT_DENIED, "servo 1 only")

    def _after(self, params: tuple[float, ...]) -> None:
        self.port.status_text(d.MAV_SEVERITY_INFO, "file service: servo done")

    def poll(self, now_us: int) -> None:
        self.polls.append(now_us)


@pytest.fixture
def rig():
    r = Rig({"RAD_ATT_HZ": 0, "RAD_POS_HZ": 0, "RAD_VFR_HZ": 0}, extra_params=cq.PARAMS)
    yield r
    r.close()


def _texts(msgs) -> list[str]:
    return [m.text for _, m in msgs if m.get_type() == "STATUSTEXT"]


def test_a_new_service_gets_its_messages_commands_plan_and_polls(rig):
    svc = rig.radio.add_service(FakeFileService)
    rig.ground.mav.sailplane_cfdp_pdu_send(1, 1, 2, [1, 2] + [0] * 250)
    msgs = rig.run(0.1)
    pdus = [m for _, m in msgs if m.get_type() == "SAILPLANE_CFDP_PDU"]
    assert [list(m.data[:m.length]) for m in pdus] == [[7, 8, 9]] and svc.pdus == 1
    assert "pdu 2 bytes" in _texts(msgs)
    assert rig.radio.stats.unhandled == 0 and rig.radio.events.counts["TEST_PDU_SEEN"] == 1
    assert rig.radio.plan.interval_us("TEST_FILE") == 500_000
    assert len(svc.polls) >= 20 and svc.polls == sorted(svc.polls)

    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0)
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_DO_SET_SERVO, 0, 2, 1500, 0, 0, 0, 0, 0)
    rig.ground.mav.sailplane_command_send(1, 1, 1, 0, cq.TimeReference.ABSOLUTE_SIM_TIME, d.MAV_CMD_DO_SET_SERVO,
                                          1, 1500, 0, 0, 0, 0, 0)
    msgs = rig.run(0.1)
    acks = [m.result for _, m in msgs if m.get_type() == "COMMAND_ACK" and m.command == d.MAV_CMD_DO_SET_SERVO]
    assert acks == [d.MAV_RESULT_ACCEPTED, d.MAV_RESULT_DENIED]
    status = [m for _, m in msgs if m.get_type() == "SAILPLANE_COMMAND_STATUS" and m.seq == 1]
    assert [(s.state, s.result) for s in status] == [(cq.State.RECEIVED, 0), (cq.State.EXECUTED, d.MAV_RESULT_ACCEPTED)]
    assert _texts(msgs).count("file service: servo done") == 2  # after the ACK and after the status
    assert "servo 1 only" in _texts(msgs)
    assert rig.vehicle.calls == []  # a local command never reaches the vehicle


def test_a_message_or_command_claimed_twice_is_refused(rig):
    class Heartbeats(Service):
        def __init__(self, port):
            self.handlers = {"HEARTBEAT": lambda msg: None}

    class ModeCommand(Service):
        def __init__(self, port):
            self.local_commands = {d.MAV_CMD_SET_MESSAGE_INTERVAL: LocalCommand(lambda p: (0, ""))}

    with pytest.raises(ValueError, match=r"Heartbeats: messages already handled: \['HEARTBEAT'\]"):
        rig.radio.add_service(Heartbeats)
    with pytest.raises(ValueError, match=r"local commands declared twice: \[511\]"):
        rig.radio.add_service(ModeCommand)


def test_a_service_that_raises_is_counted_and_the_others_run_on(rig):
    class Broken(Service):
        def __init__(self, port):
            pass

        def poll(self, now_us):
            raise RuntimeError("disk full")

    rig.radio.add_service(Broken)
    text = rig.wait("STATUSTEXT", lambda m: "disk full" in m.text)
    assert text.text == "radio: RuntimeError: disk full"
    rig.wait("HEARTBEAT")  # the streams still go
    rig.vehicle.mode = Mode.LOITER
    rig.wait("CURRENT_MODE", lambda m: m.custom_mode == Mode.LOITER)
    assert rig.radio.stats.handler_errors >= 2


def test_the_radio_tables_keep_their_order():
    """Parameter indices and event ids are the protocol: the split did not move any."""
    assert [p.name for p in radio_mod.PARAMS] == [
        "RAD_LOSS_S", "RAD_HB_HZ", "RAD_SYS_HZ", "RAD_ATT_HZ", "RAD_POS_HZ", "RAD_VFR_HZ", "RAD_WIND_HZ",
        "RAD_HOME_HZ", "RAD_HL2_HZ", "RAD_SOAR_HZ", "RAD_MCUR_HZ", "RAD_CMODE_HZ", "RAD_EVT_N", "RAD_EVT_HZ",
        "RAD_SIGN_ALL"]
    assert [(e.id, e.name) for e in radio_mod.EVENTS] == [
        (0x0101, "CMD_REFUSED"), (0x0102, "CMDQ_REFUSED"), (0x0103, "UPLINK_DROPPED"), (0x0104, "RADIO_ERROR"),
        (0x0105, "LINK_LOST"), (0x0106, "LINK_UP")]
