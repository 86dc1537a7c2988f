"""Same seed and same inputs give byte-identical sensor and truth streams."""

import dataclasses
import math

from protocols.mavlink import new_mav
from sitl.hil import encode_sensor_frame, encode_truth_frame
from sitl.plant import ControlInput, Plant
from sitl.scenario import load_scenario


def streams(seed: int | None = None, steps: int = 3000) -> tuple[bytes, bytes]:
    sc = load_scenario("deploy")
    if seed is not None:
        sc = dataclasses.replace(sc, seed=seed)
    plant = Plant(sc)
    mav_s, mav_t = new_mav(1, 51), new_mav(1, 51)
    sensors, truth = bytearray(), bytearray()
    for k in range(steps):
        t = k * plant.dt_s
        plant.set_controls(ControlInput(roll=0.2 * math.sin(t), pitch=0.1, yaw=0.0))
        sensors += encode_sensor_frame(mav_s, plant, plant.sample_sensors())
        truth += encode_truth_frame(mav_t, plant, plant.truth())
        plant.step()
    return bytes(sensors), bytes(truth)


def test_same_seed_same_inputs_byte_identical_sensor_and_truth_streams():
    assert load_scenario("deploy").wind.turbulence.intensity_m_s > 0  # randomness in the truth too
    a, b = streams(), streams()
    assert a[0] == b[0]
    assert a[1] == b[1]


def test_another_seed_changes_the_streams():
    a, c = streams(), streams(seed=12345)
    assert a[0] != c[0]
    assert a[1] != c[1]  # turbulence is seeded too
