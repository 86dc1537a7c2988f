"""Modes as a ground station learns and sets them, against the real flight software's radio.

A :class:`flight_sw.app.FlightSoftware` (the real Vehicle behind the radio) on a loopback UDP
link, polled on a sim clock the test advances; the ground is a second ``open_link``. Covers
AVAILABLE_MODES (MAV_CMD_REQUEST_MESSAGE 435), and the refusal of a mode or other integer
command parameter that is not finite, not integral or out of range, on the COMMAND_LONG and
the deep-space SAILPLANE_COMMAND paths. Everything asserted crossed the wire.
"""

from __future__ import annotations

import itertools
import math

import pytest

from flight_sw.app import FlightSoftware
from protocols.link import open_link
from protocols.mavlink import dialect

d = dialect()
DT_US = 4000
SEQ = itertools.count(1)  # deep-space command seqs, unique within the module's flight software


class Rig:
    def __init__(self) -> None:
        self.vlink = open_link("udp:127.0.0.1:0", listen=True, source_system=1, source_component=1)
        self.ground = open_link(f"udp:127.0.0.1:{self.vlink.local_port}", listen=False,
                                source_system=255, source_component=190)
        self.fsw = FlightSoftware(radio_link=self.vlink)
        assert self.fsw.radio is not None
        self.radio = self.fsw.radio
        self.now_us = 0
        self.ground.mav.heartbeat_send(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE)

    def close(self) -> None:
        self.ground.close()
        self.vlink.close()

    def step(self, n: int = 1) -> list:
        out = []
        for _ in range(n):
            self.radio.poll(self.now_us)
            self.now_us += DT_US
            out += self.ground.recv(0.0)
        return out

    def until(self, done, sim_s: float = 1.0) -> list:
        """Poll until ``done(messages so far)``; every message the ground received."""
        got: list = []
        for _ in range(int(sim_s * 1e6 / DT_US)):
            got += self.step()
            if done(got):
                return got + self.ground.recv(0.05)
        raise AssertionError(f"not done within {sim_s} s of sim time: {sorted({m.get_type() for m in got})}")


@pytest.fixture(scope="module")
def shared():
    r = Rig()  # the flight software takes ~1.5 s to build: one for the module
    yield r
    r.close()


@pytest.fixture
def rig(shared):
    shared.ground.recv(0.0)
    shared.bad_params_before = getattr(shared.radio.stats, "commands_bad_param", 0)
    shared.errors_before = shared.radio.stats.handler_errors
    return shared


def of_type(msgs, mtype: str) -> list:
    return [m for m in msgs if m.get_type() == mtype]


def texts(msgs) -> str:
    """Every STATUSTEXT, chunks joined."""
    return "".join(m.text if m.id == 0 else m._text_raw.rstrip(b"\0").decode() for m in of_type(msgs, "STATUSTEXT"))


def acked(command: int):
    return lambda msgs: any(m.command == command for m in of_type(msgs, "COMMAND_ACK"))


def request_available_modes(rig: Rig, index: float) -> list:
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_REQUEST_MESSAGE, 0, d.MAVLINK_MSG_ID_AVAILABLE_MODES, index,
                                     0, 0, 0, 0, 0)
    return rig.until(acked(d.MAV_CMD_REQUEST_MESSAGE))


def test_available_modes_lists_every_sailplane_mode_once(rig):
    msgs = request_available_modes(rig, 0)  # 0: all modes
    [ack] = [m for m in of_type(msgs, "COMMAND_ACK") if m.command == d.MAV_CMD_REQUEST_MESSAGE]
    assert ack.result == d.MAV_RESULT_ACCEPTED
    enum = {value: entry.name.removeprefix("SAILPLANE_MODE_") for value, entry in d.enums["SAILPLANE_MODE"].items()
            if not entry.name.endswith("_ENUM_END")}
    modes = of_type(msgs, "AVAILABLE_MODES")
    assert len(modes) == len(enum) == 6
    assert sorted(m.mode_index for m in modes) == list(range(1, len(enum) + 1))  # each once, indexed from 1
    assert all(m.number_modes == len(enum) for m in modes)
    assert {m.custom_mode: m.mode_name for m in modes} == enum
    standard = {enum[m.custom_mode]: m.standard_mode for m in modes}
    assert standard == {"DEPLOY": d.MAV_STANDARD_MODE_NON_STANDARD, "GLIDE": d.MAV_STANDARD_MODE_CRUISE,
                        "LOITER": d.MAV_STANDARD_MODE_ORBIT, "MISSION": d.MAV_STANDARD_MODE_MISSION,
                        "SOAR": d.MAV_STANDARD_MODE_NON_STANDARD, "SAFE": d.MAV_STANDARD_MODE_NON_STANDARD}
    not_selectable = {enum[m.custom_mode] for m in modes if m.properties & d.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE}
    assert not_selectable == {"DEPLOY", "SOAR"}


def test_available_modes_by_index_and_a_bad_index(rig):
    msgs = request_available_modes(rig, 3)
    [one] = of_type(msgs, "AVAILABLE_MODES")
    assert (one.mode_index, one.custom_mode, one.mode_name) == (3, d.SAILPLANE_MODE_LOITER, "LOITER")
    msgs = request_available_modes(rig, 7)
    [ack] = of_type(msgs, "COMMAND_ACK")
    assert ack.result == d.MAV_RESULT_DENIED and not of_type(msgs, "AVAILABLE_MODES")
    assert "mode index 7" in texts(msgs)


def test_current_mode_on_request(rig):
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_REQUEST_MESSAGE, 0, d.MAVLINK_MSG_ID_CURRENT_MODE, 0,
                                     0, 0, 0, 0, 0)
    msgs = rig.until(lambda got: bool(of_type(got, "CURRENT_MODE")))
    current = of_type(msgs, "CURRENT_MODE")[0]
    assert (current.custom_mode, current.standard_mode, current.intended_custom_mode) == (d.SAILPLANE_MODE_DEPLOY,
                                                                                          0, 0)


#: Every command parameter some handler reads as an integer: (command, 0-based param index).
INTEGER_PARAMS = (
    (d.MAV_CMD_DO_SET_MODE, 0), (d.MAV_CMD_DO_SET_MODE, 1),  # base_mode, custom_mode
    (d.MAV_CMD_SAILPLANE_SET_MODE, 0), (d.MAV_CMD_DO_SET_STANDARD_MODE, 0),
    (d.MAV_CMD_MISSION_START, 0), (d.MAV_CMD_MISSION_START, 1), (d.MAV_CMD_DO_SET_MISSION_CURRENT, 0),
    (d.MAV_CMD_SET_MESSAGE_INTERVAL, 0), (d.MAV_CMD_SET_MESSAGE_INTERVAL, 1), (d.MAV_CMD_GET_MESSAGE_INTERVAL, 0),
    (d.MAV_CMD_REQUEST_MESSAGE, 0), (d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0),
)
BAD_VALUES = (math.nan, math.inf, -math.inf, 2.5, 1e12)


def valid_params(command: int) -> list[float]:
    p = [0.0] * 7
    if command == d.MAV_CMD_DO_SET_MODE:
        p[0] = float(d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if command == d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        p[0] = 1.0
    return p


@pytest.mark.parametrize("value", BAD_VALUES, ids=repr)
@pytest.mark.parametrize("command,index", INTEGER_PARAMS)
def test_a_bad_integer_parameter_is_denied_with_a_reason_on_command_long(rig, command, index, value):
    p = valid_params(command)
    p[index] = value
    rig.ground.mav.command_long_send(1, 1, command, 0, *p)
    msgs = rig.until(acked(command))
    [ack] = [m for m in of_type(msgs, "COMMAND_ACK") if m.command == command]
    assert ack.result == d.MAV_RESULT_DENIED
    reason = texts(msgs)
    assert f"param{index + 1}" in reason and "must be an integer" in reason, reason
    assert rig.radio.stats.commands_bad_param == rig.bad_params_before + 1
    assert rig.radio.stats.handler_errors == rig.errors_before


@pytest.mark.parametrize("command", [d.MAV_CMD_DO_SET_MODE, d.MAV_CMD_SAILPLANE_SET_MODE])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_a_non_finite_mode_is_refused_on_the_deep_space_path(rig, command, value):
    p = valid_params(command)
    p[1 if command == d.MAV_CMD_DO_SET_MODE else 0] = value
    seq = next(SEQ)
    rig.ground.mav.sailplane_command_send(1, 1, seq, 0, d.SAILPLANE_TIME_REFERENCE_ABSOLUTE_SIM_TIME, command, *p)
    msgs = rig.until(lambda got: any(m.seq == seq and m.state == d.SAILPLANE_COMMAND_STATE_REFUSED
                                     for m in of_type(got, "SAILPLANE_COMMAND_STATUS")))
    status = next(m for m in of_type(msgs, "SAILPLANE_COMMAND_STATUS")
                  if m.seq == seq and m.state == d.SAILPLANE_COMMAND_STATE_REFUSED)
    assert (status.result, status.reason) == (d.MAV_RESULT_DENIED, d.SAILPLANE_COMMAND_REASON_VEHICLE)
    assert "must be an integer" in texts(msgs)
    assert rig.radio.stats.commands_bad_param == rig.bad_params_before + 1
    assert rig.radio.stats.handler_errors == rig.errors_before


def test_do_set_mode_with_a_custom_sub_mode_is_denied(rig):
    """PX4 numbering, as MAVSDK's Action.hold() sends it to a generic autopilot: main mode 4
    (AUTO) and sub mode 3 (LOITER); without the check it would select SAILPLANE_MODE 4 (SOAR)."""
    rig.ground.mav.command_long_send(1, 1, d.MAV_CMD_DO_SET_MODE, 0, d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3,
                                     0, 0, 0, 0)
    msgs = rig.until(acked(d.MAV_CMD_DO_SET_MODE))
    [ack] = of_type(msgs, "COMMAND_ACK")
    assert ack.result == d.MAV_RESULT_DENIED and "custom sub mode 3" in texts(msgs)
    assert rig.radio.stats.commands_bad_param == rig.bad_params_before + 1


def test_the_mode_manager_refuses_a_non_finite_or_fractional_mode(shared):
    for value in (math.nan, math.inf, 2.5):
        result, text = shared.fsw.modes.request(value, 0)
        assert result == d.MAV_RESULT_DENIED and "no such mode" in text
