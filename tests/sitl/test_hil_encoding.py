"""The plant's struct-packed HIL frames are byte for byte pymavlink's, sequence numbers included."""

import dataclasses
import io

import pytest

from protocols.mavlink import FrameParser, new_mav
from protocols.signing import sign_outgoing
from sitl.hil import FIELDS_UPDATED, _encode_sensor_frame_pymavlink, _gps_fields, encode_sensor_frame
from sitl.plant import ControlInput, Plant
from sitl.scenario import load_scenario


def _sent_by_pymavlink(ref, plant, f) -> bytes:
    """What pymavlink's own ``mav.send`` writes for one sample (it advances ``mav.seq``)."""
    ref.file = io.BytesIO()
    if f.nav is not None:
        (t, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix, sats, gps_id, yaw) = _gps_fields(plant, f)
        ref.send(ref.hil_gps_encode(t, fix, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, sats, gps_id, yaw))
    ref.send(ref.hil_sensor_encode(
        f.time_us, *f.accel_body_m_s2, *f.gyro_body_rad_s, 0.0, 0.0, 0.0,
        f.abs_pressure_pa / 100.0, f.diff_pressure_pa / 100.0, f.pressure_alt_m,
        f.temperature_k - 273.15, FIELDS_UPDATED, 0))
    return ref.file.getvalue()


@pytest.mark.parametrize("seq", [0, 17, 255])
def test_frames_match_pymavlink(seq):
    plant = Plant(load_scenario("deploy"))
    mav, ref, fallback = new_mav(1, 51), new_mav(1, 51), new_mav(1, 51)
    mav.seq = ref.seq = fallback.seq = seq
    fixes = 0
    for k in range(400):
        plant.set_controls(ControlInput(roll=0.1, pitch=0.05))
        frame = plant.sample_sensors()
        if k == 7:  # negative zero, huge and tiny values through the float32 fields
            frame = dataclasses.replace(frame, accel_body_m_s2=(-0.0, 1e30, 1e-40))
        fixes += frame.nav is not None
        expected = _sent_by_pymavlink(ref, plant, frame)
        assert encode_sensor_frame(mav, plant, frame) == expected
        assert _encode_sensor_frame_pymavlink(fallback, plant, frame) == expected
        assert mav.seq == ref.seq == fallback.seq
        plant.step()
    assert fixes >= 8


@pytest.mark.parametrize("signed", [False, True])
def test_sequence_numbers_advance_mod_256_on_the_wire(signed):
    """Every frame carries the next seq, wrapping at 256, GPS frames included (it was always 0)."""
    plant = Plant(load_scenario("deploy"))
    mav = new_mav(1, 51)
    if signed:
        sign_outgoing(mav, bytes(32))
    parser = FrameParser(new_mav(1, 1))
    msgs = []
    for _ in range(300):
        msgs += parser.feed(encode_sensor_frame(mav, plant, plant.sample_sensors()))
        plant.step()
    assert len(msgs) == 306  # 300 HIL_SENSOR + 6 HIL_GPS
    assert [m.get_seq() for m in msgs] == [k % 256 for k in range(306)]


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
