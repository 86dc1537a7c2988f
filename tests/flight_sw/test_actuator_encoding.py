"""The flight software's struct-packed HIL_ACTUATOR_CONTROLS frames are byte for byte pymavlink's."""

import io
import math

import pytest

from flight_sw.app import ActuatorEncoder
from flight_sw.types import SurfaceCommand
from protocols.mavlink import FrameParser, dialect, new_mav
from protocols.signing import sign_outgoing

ANSWERS = [(4000, SurfaceCommand(0.1, -0.25, 1.0)), (8000, SurfaceCommand()),
           (2**40 + 12345, SurfaceCommand(-0.0, 1e-40, -1.0)), (12000, SurfaceCommand(math.nan, 0.5, -0.5))]


def _sent_by_pymavlink(ref, answers) -> bytes:
    """What pymavlink's own ``mav.send`` writes for the answers (it advances ``mav.seq``)."""
    ref.file = io.BytesIO()
    controls = [0.0] * 16
    for stamp, cmd in answers:
        controls[0], controls[1], controls[2] = cmd.roll, cmd.pitch, cmd.yaw
        ref.send(ref.hil_actuator_controls_encode(stamp, controls, dialect().MAV_MODE_FLAG_SAFETY_ARMED, 1))
    return ref.file.getvalue()


@pytest.mark.parametrize("seq", [0, 200, 254])
def test_actuator_frames_match_pymavlink(seq):
    mav, ref = new_mav(1, 1), new_mav(1, 1)
    mav.seq = ref.seq = seq
    assert ActuatorEncoder(mav).encode(ANSWERS) == _sent_by_pymavlink(ref, ANSWERS)
    assert mav.seq == ref.seq == (seq + len(ANSWERS)) % 256
    assert ActuatorEncoder(mav).encode([]) == b""


def test_actuator_frames_advance_the_sequence_number_mod_256():
    """Each frame carries the next seq, wrapping at 256 (it was 0 on every frame)."""
    mav = new_mav(1, 1)
    encoder = ActuatorEncoder(mav)
    parser = FrameParser(new_mav(1, 51))
    seqs = []
    for k in range(300):
        seqs += [m.get_seq() for m in parser.feed(encoder.encode([(4000 * k, SurfaceCommand())]))]
    assert seqs == [k % 256 for k in range(300)]


def test_signing_fallback_advances_the_sequence_number_too():
    mav = new_mav(1, 1)
    sign_outgoing(mav, bytes(32))
    parser = FrameParser(new_mav(1, 51))
    msgs = parser.feed(ActuatorEncoder(mav).encode(ANSWERS[:3]))
    assert [m.get_seq() for m in msgs] == [0, 1, 2]
    assert mav.seq == 3


def test_actuator_frames_parse_back():
    parser = FrameParser(new_mav(1, 51))
    msgs = parser.feed(ActuatorEncoder(new_mav(1, 1)).encode(ANSWERS[:2]))
    assert parser.bad == 0
    assert [(m.time_usec, m.controls[:3], m.flags) for m in msgs] == [
        (4000, [pytest.approx(0.1), -0.25, 1.0], 1), (8000, [0.0, 0.0, 0.0], 1)]
