"""The robot model: a kinematic differential drive with the TurtleBot3 Burger's limits.

Why kinematic: the policy commands a body twist (v, w) every control period, as the real
robot's velocity controller does, and what the task depends on is where the robot goes and
whether it touches something, not wheel slip or motor torque. Integrating the twist exactly
(an arc per control period) and placing the robot there is deterministic, cheap (a few
microseconds), and free of the contact-solver artefacts (jitter, tunnelling through thin
walls, seed-dependent drift) that a dynamic simulation would bring. PyBullet is used for
what it is good at here: rendering, collision queries and ray casts.

The twist passes through the wheels: (v, w) -> wheel angular speeds, clipped to the wheel
limit with the curvature kept, -> the twist the robot really executes. That is the twist
reported as (v_{t-1}, w_{t-1}) in the observation.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

from common.spec import MAX_ANGULAR_RPS, MAX_LINEAR_MPS, WHEEL_RADIUS_M, WHEEL_SEPARATION_M

URDF_PATH = Path(__file__).resolve().parent / "assets" / "burger.urdf"


def _joint_xyz(name: str) -> tuple[float, float, float]:
    joint = ET.parse(URDF_PATH).getroot().find(f"joint[@name='{name}']")
    if joint is None:
        raise RuntimeError(f"{URDF_PATH} has no joint {name!r}")
    x, y, z = (float(v) for v in joint.find("origin").get("xyz").split())
    return x, y, z


# Sensor mounts, read from the URDF so the asset is the one source.
CAMERA_X_M = _joint_xyz("camera_joint")[0]     # camera eye ahead of the axle centre
LIDAR_XYZ_M = _joint_xyz("lidar_joint")        # LiDAR centre in the base frame

# The wheel speed that lets the robot reach both published limits: full forward speed, and
# full turn rate in place (2.84 rad/s * 0.08 m = 0.227 m/s at the wheel rim).
WHEEL_LIMIT_RPS = max(MAX_LINEAR_MPS, MAX_ANGULAR_RPS * WHEEL_SEPARATION_M / 2) / WHEEL_RADIUS_M


def wheel_speeds(v: float, w: float) -> tuple[float, float]:
    """Body twist -> (left, right) wheel angular speeds in rad/s."""
    half = 0.5 * WHEEL_SEPARATION_M * w
    return (v - half) / WHEEL_RADIUS_M, (v + half) / WHEEL_RADIUS_M


def body_twist(left: float, right: float) -> tuple[float, float]:
    """(left, right) wheel angular speeds -> body twist (v m/s, w rad/s)."""
    return (0.5 * WHEEL_RADIUS_M * (left + right),
            WHEEL_RADIUS_M * (right - left) / WHEEL_SEPARATION_M)


def executed_twist(v: float, w: float) -> tuple[float, float]:
    """The twist the robot executes for a commanded one: wheels clipped, curvature kept.

    Scaling both wheels by the same factor (rather than clipping each) keeps the turning
    radius, so a path follower's arc is followed, only slower.
    """
    left, right = wheel_speeds(v, w)
    peak = max(abs(left), abs(right))
    if peak > WHEEL_LIMIT_RPS:
        s = WHEEL_LIMIT_RPS / peak
        left, right = left * s, right * s
    return body_twist(left, right)


def integrate(x: float, y: float, yaw: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
    """Exact pose after driving a constant twist for dt seconds (an arc, or a line if w ~ 0)."""
    if abs(w) < 1e-9:
        return x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), yaw
    yaw2 = yaw + w * dt
    r = v / w
    x2 = x + r * (math.sin(yaw2) - math.sin(yaw))
    y2 = y - r * (math.cos(yaw2) - math.cos(yaw))
    return x2, y2, math.atan2(math.sin(yaw2), math.cos(yaw2))
