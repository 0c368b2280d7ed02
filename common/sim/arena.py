"""Drawing an episode: random obstacles in a walled square, a start pose and a reachable goal.

Everything is drawn from the generator the env passes in (its `np_random`), so a seed fixes
the episode. Per episode: 4-8 (sim.obstacles_min..max) boxes and cylinders with random
size, pose and colour; each is matte black with probability sim.black_fraction, mirror-like
(silver, specular) with sim.mirror_fraction, else matte coloured. The start is collision-free
with room to turn; the goal is at least sim.min_start_goal_m away (straight line) and
reachable: a path with REACH_MARGIN_M of spare room on each side of the robot exists. An
obstacle set that leaves no such goal is thrown away and drawn again.
"""

from __future__ import annotations

import math

import numpy as np

from common.config import SimConfig
from common.sim.grid import ClearanceGrid, descent_moves, edge_weights, follow, geodesic_field, pulled_length
from common.sim.layout import BLACK, BOX, CYLINDER, MATTE, MIRROR, Layout, Obstacle
from common.spec import ROBOT_RADIUS_M

CELL_M = 0.10             # grid for reachability and the optimal path length (coarse: resets stay cheap)
REACH_MARGIN_M = 0.05     # spare room (per side, beyond the robot radius) a path must have
START_MARGIN_M = 0.10     # room around the robot at the start
BOX_HALF_M = (0.10, 0.30)
CYLINDER_RADIUS_M = (0.10, 0.25)
HEIGHT_M = (0.30, 0.70)
EDGE_M = 0.30             # obstacle centres stay this far inside the walls
MAX_DRAWS = 200

BLACK_RGBA = (0.02, 0.02, 0.02, 1.0)
MIRROR_RGBA = (0.78, 0.79, 0.82, 1.0)


def draw_obstacles(rng: np.random.Generator, sim: SimConfig) -> tuple[Obstacle, ...]:
    lim = 0.5 * sim.arena_size_m - EDGE_M
    out = []
    for _ in range(int(rng.integers(sim.obstacles_min, sim.obstacles_max + 1))):
        x, y = rng.uniform(-lim, lim, 2)
        if rng.random() < 0.5:
            shape, size, yaw = BOX, tuple(rng.uniform(*BOX_HALF_M, 2)), rng.uniform(-math.pi, math.pi)
        else:
            r = rng.uniform(*CYLINDER_RADIUS_M)
            shape, size, yaw = CYLINDER, (r, r), 0.0
        height = rng.uniform(*HEIGHT_M)
        colour = tuple(rng.uniform(0.25, 0.95, 3)) + (1.0,)
        u = rng.random()
        if u < sim.black_fraction:
            material, rgba = BLACK, BLACK_RGBA
        elif u < sim.black_fraction + sim.mirror_fraction:
            material, rgba = MIRROR, MIRROR_RGBA
        else:
            material, rgba = MATTE, colour
        out.append(Obstacle(shape, float(x), float(y), float(yaw), (float(size[0]), float(size[1])),
                            float(height), material, tuple(float(c) for c in rgba)))
    return tuple(out)


def _pick(rng: np.random.Generator, grid: ClearanceGrid, mask: np.ndarray) -> tuple[int, int, float, float]:
    """A random cell of `mask` and a point jittered uniformly inside it."""
    cells = np.flatnonzero(mask)
    i, j = np.unravel_index(cells[int(rng.integers(len(cells)))], mask.shape)
    cx, cy = grid.centre_of(int(i), int(j))
    jx, jy = rng.uniform(-0.5, 0.5, 2) * grid.cell_m
    return int(i), int(j), float(cx + jx), float(cy + jy)


def _passable(grid: ClearanceGrid) -> np.ndarray:
    """Cells a path may use. Clearance is exact at cell centres and 1-Lipschitz, so a chain of
    such cells keeps at least REACH_MARGIN_M of spare room on the segments between centres too."""
    return grid.clearance > ROBOT_RADIUS_M + REACH_MARGIN_M + grid.cell_m / math.sqrt(2.0)


def place_start_goal(rng: np.random.Generator, sim: SimConfig,
                     obstacles: tuple[Obstacle, ...]) -> Layout | None:
    """Start and goal for these obstacles, or None when no reachable goal is far enough away."""
    grid = ClearanceGrid.from_layout(Layout(obstacles, (0.0, 0.0, 0.0), (0.0, 0.0)), sim.arena_size_m, CELL_M)
    jitter = grid.cell_m / math.sqrt(2.0)  # clearance is 1-Lipschitz: bound the in-cell jitter
    start_ok = grid.clearance >= ROBOT_RADIUS_M + START_MARGIN_M + jitter
    if not start_ok.any():
        return None
    si, sj, sx, sy = _pick(rng, grid, start_ok)
    passable = _passable(grid)
    weights = edge_weights(passable)
    field = geodesic_field(weights, (si, sj))
    rows, cols = np.indices(grid.shape)
    gx, gy = grid.centre_of(rows, cols)
    far = np.hypot(gx - sx, gy - sy) >= sim.min_start_goal_m + jitter
    goal_ok = np.isfinite(field) & far & (grid.clearance >= ROBOT_RADIUS_M + REACH_MARGIN_M + jitter)
    if not goal_ok.any():
        return None
    gi, gj, gx, gy = _pick(rng, grid, goal_ok)
    yaw = float(rng.uniform(-math.pi, math.pi))
    optimal = _path_length(grid, passable, field, weights, (gi, gj), (sx, sy), (gx, gy))
    return Layout(obstacles, (sx, sy, yaw), (gx, gy), optimal)


def _path_length(grid: ClearanceGrid, passable: np.ndarray, field: np.ndarray, weights: list,
                 goal_cell: tuple[int, int], start: tuple[float, float], goal: tuple[float, float]) -> float:
    """Shortest start->goal length keeping REACH_MARGIN_M of room: the grid path, string-pulled."""
    if not np.isfinite(field[goal_cell]):
        return math.inf
    cells = follow(descent_moves(field, weights), goal_cell)  # the field grows from the start
    centres = [grid.centre_of(i, j) for i, j in cells[1:-1]]
    points = np.array([goal, *centres, start], dtype=np.float64)
    return pulled_length(grid, passable, points)


def draw_layout(rng: np.random.Generator, sim: SimConfig) -> Layout:
    for _ in range(MAX_DRAWS):
        layout = place_start_goal(rng, sim, draw_obstacles(rng, sim))
        if layout is not None:
            return layout
    raise RuntimeError(f"no reachable start/goal in {MAX_DRAWS} obstacle draws: the arena "
                       f"({sim.arena_size_m} m, up to {sim.obstacles_max} obstacles) is too crowded")


def shortest_path_m(layout: Layout, sim: SimConfig) -> float:
    """Grid estimate of the start->goal path length for a given layout (inf if unreachable)."""
    grid = ClearanceGrid.from_layout(layout, sim.arena_size_m, CELL_M)
    passable = _passable(grid)
    weights = edge_weights(passable)
    field = geodesic_field(weights, grid.cell_of(*layout.start[:2]))
    return _path_length(grid, passable, field, weights, grid.cell_of(*layout.goal),
                        layout.start[:2], layout.goal)
