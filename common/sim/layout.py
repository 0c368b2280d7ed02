"""What an episode's world is: the obstacles, the start pose and the goal, as plain data.

A `Layout` is drawn by `common.sim.arena.draw_layout`, built into PyBullet by
`common.sim.scene`, and read by the privileged expert. The arena is the square
[-A/2, A/2]^2 (A = sim.arena_size_m) whose inner wall faces are at +-A/2; obstacles are
vertical prisms (boxes with a yaw, or cylinders) standing on the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MATTE, BLACK, MIRROR = "matte", "black", "mirror"
MATERIALS = (MATTE, BLACK, MIRROR)
NO_ECHO = (BLACK, MIRROR)  # what the cheap LiDAR cannot see
BOX, CYLINDER = "box", "cylinder"


@dataclass(frozen=True)
class Obstacle:
    shape: str                  # BOX or CYLINDER
    x: float
    y: float
    yaw: float                  # radians; irrelevant for a cylinder
    size: tuple[float, float]   # box: half extents (hx, hy) in its own frame; cylinder: (radius, radius)
    height: float
    material: str               # MATTE, BLACK or MIRROR
    rgba: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        if self.shape not in (BOX, CYLINDER):
            raise ValueError(f"obstacle shape {self.shape!r} is not {BOX!r} or {CYLINDER!r}")
        if self.material not in MATERIALS:
            raise ValueError(f"obstacle material {self.material!r} is not one of {MATERIALS}")
        if min(self.size) <= 0 or self.height <= 0:
            raise ValueError(f"obstacle size {self.size} and height {self.height} must be positive")


@dataclass(frozen=True)
class Layout:
    obstacles: tuple[Obstacle, ...]
    start: tuple[float, float, float]   # x, y, yaw of the robot
    goal: tuple[float, float]
    optimal_path_m: float = float("nan")  # shortest start->goal path with clearance (grid estimate)


def clearance_at(layout: Layout, arena_size_m: float, xy: np.ndarray) -> np.ndarray:
    """Distance (metres) from each point (N, 2) to the nearest obstacle or wall surface.

    Exact for the prisms' footprints (a signed distance: negative inside an obstacle), and
    vectorised over points x obstacles: every obstacle is a rounded rectangle with half
    extents h and corner radius r (a box has r = 0, a cylinder h = 0).
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    walls = 0.5 * arena_size_m - np.abs(xy).max(axis=1)
    if not layout.obstacles:
        return walls
    obs = layout.obstacles
    centre = np.array([(o.x, o.y) for o in obs])
    yaw = np.array([o.yaw if o.shape == BOX else 0.0 for o in obs])
    half = np.array([o.size if o.shape == BOX else (0.0, 0.0) for o in obs])
    radius = np.array([o.size[0] if o.shape == CYLINDER else 0.0 for o in obs])
    dx = xy[:, 0:1] - centre[None, :, 0]                   # (N, M)
    dy = xy[:, 1:2] - centre[None, :, 1]
    c, s = np.cos(yaw)[None], np.sin(yaw)[None]
    qx = np.abs(c * dx + s * dy) - half[None, :, 0]
    qy = np.abs(c * dy - s * dx) - half[None, :, 1]
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    sdf = outside + inside - radius[None]
    return np.minimum(walls, sdf.min(axis=1))
