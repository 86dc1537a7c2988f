"""The per-step messages: frozen dataclasses with the dataclass's own signature and behaviour."""

from __future__ import annotations

import dataclasses
import inspect
import pickle

import pytest

from flight_sw import types
from flight_sw.types import AttitudeSetpoint, Estimate, SensorFault, SurfaceCommand, step_message

STEP_MESSAGES = (types.ImuSample, types.AirData, types.NavFix, types.SensorSample, Estimate, AttitudeSetpoint,
                 SurfaceCommand)


def _estimate(**changes) -> Estimate:
    kw = dict(time_us=4000, quat=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.1, 0.2, 0.3), rates_body_rad_s=(0.0, 0.0, 0.0),
              pos_ned_m=(1.0, 2.0, -500.0), vel_ned_m_s=(50.0, 0.0, 1.0), lat_rad=0.1, lon_rad=0.2, alt_m=500.0,
              airspeed_m_s=50.0, density_kg_m3=0.015, dynamic_pressure_pa=18.75, wind_ned_m_s=(5.0, 0.0, 0.0),
              wind_gradient_per_s=0.02, wind_gradient_sigma_per_s=0.001, load_factor=1.0)
    kw.update(changes)
    return Estimate(**kw)


@pytest.mark.parametrize("cls", STEP_MESSAGES, ids=lambda c: c.__name__)
def test_the_signature_is_the_one_the_dataclass_generates(cls):
    plain = dataclasses.dataclass(frozen=True)(type(cls.__name__, (), {"__annotations__": dict(cls.__annotations__),
                                                                         **{f.name: f.default for f in
                                                                            dataclasses.fields(cls)
                                                                            if f.default is not dataclasses.MISSING}}))
    assert str(inspect.signature(cls)) == str(inspect.signature(plain))


def test_a_step_message_is_frozen_comparable_hashable_replaceable_and_pickles():
    e = _estimate()
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.alt_m = 0.0  # type: ignore[misc]
    assert e == _estimate() and hash(e) == hash(_estimate()) and e != _estimate(alt_m=501.0)
    assert (e.position_sigma_m, e.aligned, e.sensor_faults) == (0.0, False, SensorFault.NONE)  # the defaults
    moved = dataclasses.replace(e, alt_m=400.0, sensor_faults=SensorFault.GYRO)
    assert (moved.alt_m, moved.sensor_faults, moved.time_us, e.alt_m) == (400.0, SensorFault.GYRO, 4000, 500.0)
    assert pickle.loads(pickle.dumps(e)) == e
    assert dataclasses.asdict(SurfaceCommand(0.5)) == {"roll": 0.5, "pitch": 0.0, "yaw": 0.0}
    assert repr(AttitudeSetpoint(0.1, cl=0.8)) == "AttitudeSetpoint(roll_rad=0.1, airspeed_m_s=None, cl=0.8)"
    with pytest.raises(TypeError):
        SurfaceCommand(0.0, 0.0, 0.0, 0.0)  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        AttitudeSetpoint()  # type: ignore[call-arg]


def test_a_default_factory_and_a_class_that_is_not_a_frozen_dataclass_are_refused():
    with pytest.raises(TypeError, match="plain defaults"):
        @step_message
        @dataclasses.dataclass(frozen=True)
        class Bad:
            xs: list = dataclasses.field(default_factory=list)
    with pytest.raises(TypeError, match="frozen"):
        @step_message
        @dataclasses.dataclass
        class Thawed:
            x: float = 0.0
