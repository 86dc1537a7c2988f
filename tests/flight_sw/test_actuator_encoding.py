"""The flight software's struct-packed HIL_ACTUATOR_CONTROLS frames are byte for byte pymavlink's."""

import math

import pytest

from flight_sw.app import ActuatorEncoder
from flight_sw.types import SurfaceCommand
from protocols.mavlink import FrameParser, dialect, new_mav

ANSWERS = [(4000, SurfaceCommand(0.1, -0.25, 1.0)), (8000, SurfaceCommand()),
           (2**40 + 12345, SurfaceCommand(-0.0, 1e-40, -1.0)), (12000, SurfaceCommand(math.nan, 0.5, -0.5))]


@pytest.mark.parametrize("seq", [0, 200])
def test_actuator_frames_match_pymavlink(seq):
    mav, ref = new_mav(1, 1), new_mav(1, 1)
    mav.seq = ref.seq = seq
    controls = [0.0] * 16
    expected = b""
    for stamp, cmd in ANSWERS:
        controls[0], controls[1], controls[2] = cmd.roll, cmd.pitch, cmd.yaw
        expected += ref.hil_actuator_controls_encode(stamp, controls, dialect().MAV_MODE_FLAG_SAFETY_ARMED,
                                                     1).pack(ref)
    assert ActuatorEncoder(mav).encode(ANSWERS) == expected
    assert ActuatorEncoder(mav).encode([]) == b""


def test_actuator_frames_parse_back():
    parser = FrameParser(new_mav(1, 51))
    msgs = parser.feed(ActuatorEncoder(new_mav(1, 1)).encode(ANSWERS[:2]))
    assert parser.bad == 0
    assert [(m.time_usec, m.controls[:3], m.flags) for m in msgs] == [
        (4000, [pytest.approx(0.1), -0.25, 1.0], 1), (8000, [0.0, 0.0, 0.0], 1)]
