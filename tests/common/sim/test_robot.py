"""The kinematic differential drive: wheel limits and exact integration."""

import math

import pytest

from common.sim.robot import WHEEL_LIMIT_RPS, body_twist, executed_twist, integrate, wheel_speeds
from common.spec import MAX_ANGULAR_RPS, MAX_LINEAR_MPS


def test_published_limits_are_reachable_one_at_a_time():
    assert executed_twist(MAX_LINEAR_MPS, 0.0) == pytest.approx((MAX_LINEAR_MPS, 0.0))
    assert executed_twist(0.0, MAX_ANGULAR_RPS) == pytest.approx((0.0, MAX_ANGULAR_RPS))


def test_wheel_clipping_keeps_the_curvature():
    v, w = executed_twist(MAX_LINEAR_MPS, MAX_ANGULAR_RPS)
    assert w / v == pytest.approx(MAX_ANGULAR_RPS / MAX_LINEAR_MPS)
    assert max(abs(s) for s in wheel_speeds(v, w)) == pytest.approx(WHEEL_LIMIT_RPS)
    assert v < MAX_LINEAR_MPS


def test_wheels_and_twist_are_inverse():
    assert body_twist(*wheel_speeds(0.1, -1.3)) == pytest.approx((0.1, -1.3))


def test_integration_is_exact_on_a_circle_and_a_line():
    x, y, yaw = integrate(0.0, 0.0, 0.0, 0.2, 1.0, math.pi)  # half a circle of radius 0.2
    assert (x, y) == pytest.approx((0.0, 0.4), abs=1e-9)
    assert abs(yaw) == pytest.approx(math.pi)
    assert integrate(1.0, 2.0, math.pi / 2, 0.1, 0.0, 2.0) == pytest.approx((1.0, 2.2, math.pi / 2))
