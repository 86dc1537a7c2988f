"""Quaternion/Euler conversion, written once in protocols.attitude and used by all three packages."""

import math

import pytest

from protocols.attitude import euler_from_quat, quat_from_euler


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.3, -0.2, 2.5), (-1.2, 1.1, -3.0), (0.1, 0.0, math.pi / 2)])
def test_round_trip(angles):
    q = quat_from_euler(*angles)
    assert math.fsum(c * c for c in q) == pytest.approx(1.0, abs=1e-15)
    assert euler_from_quat(*q) == pytest.approx(angles, abs=1e-12)


def test_known_rotations():
    assert quat_from_euler(0.0, 0.0, math.pi / 2) == pytest.approx((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)))
    # a quaternion slightly longer than 1 at pitch 90 degrees still converts (asin argument clamped)
    assert euler_from_quat(math.sqrt(0.5) * 1.0001, 0.0, math.sqrt(0.5) * 1.0001, 0.0)[1] == pytest.approx(math.pi / 2)


def test_every_package_uses_the_one_implementation():
    import flight_sw.estimator
    import gcs.sequence
    import sitl.dynamics

    assert sitl.dynamics.euler_from_quat is euler_from_quat and sitl.dynamics.quat_from_euler is quat_from_euler
    assert flight_sw.estimator.euler_from_quat is euler_from_quat
    assert flight_sw.estimator.quat_from_euler is quat_from_euler
    assert not hasattr(gcs.sequence, "_euler")
