"""The plant's struct-packed HIL frames are byte for byte pymavlink's."""

import dataclasses

import pytest

from protocols.mavlink import FrameParser, new_mav
from sitl.hil import _encode_sensor_frame_pymavlink, encode_sensor_frame
from sitl.plant import ControlInput, Plant
from sitl.scenario import load_scenario


@pytest.mark.parametrize("seq", [0, 17, 255])
def test_frames_match_pymavlink(seq):
    plant = Plant(load_scenario("deploy"))
    mav, ref = new_mav(1, 51), new_mav(1, 51)
    mav.seq = ref.seq = seq
    fixes = 0
    for k in range(400):
        plant.set_controls(ControlInput(roll=0.1, pitch=0.05))
        frame = plant.sample_sensors()
        if k == 7:  # negative zero, huge and tiny values through the float32 fields
            frame = dataclasses.replace(frame, accel_body_m_s2=(-0.0, 1e30, 1e-40))
        fixes += frame.nav is not None
        assert encode_sensor_frame(mav, plant, frame) == _encode_sensor_frame_pymavlink(ref, plant, frame)
        plant.step()
    assert fixes >= 8


def test_frames_parse_back():
    plant = Plant(load_scenario("deploy"))
    mav = new_mav(1, 51)
    parser = FrameParser(new_mav(1, 1))
    msgs = []
    for _ in range(60):
        frame = plant.sample_sensors()
        msgs += parser.feed(encode_sensor_frame(mav, plant, frame))
        plant.step()
    assert parser.bad == 0
    assert [m.get_type() for m in msgs].count("HIL_SENSOR") == 60
    assert "HIL_GPS" in {m.get_type() for m in msgs}
