"""A metric grid over the arena: exact clearance per cell and grid geodesic distances.

Used by the arena (is the goal reachable? how long is the shortest path?) and by the
privileged expert (its cost field). Cell (i, j) is row i along y and column j along x;
its centre is `origin + (j, i) * cell_m`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.sim.layout import Layout, clearance_at

_SQRT2 = math.sqrt(2.0)
# 8-connected moves (di, dj, length in cells); diagonals may not cut a blocked corner.
MOVES = ((-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
         (-1, -1, _SQRT2), (-1, 1, _SQRT2), (1, -1, _SQRT2), (1, 1, _SQRT2))


@dataclass(frozen=True)
class ClearanceGrid:
    cell_m: float
    origin: tuple[float, float]   # world (x, y) of the centre of cell (0, 0)
    clearance: np.ndarray         # (rows, cols) float32 metres to the nearest surface, < 0 inside

    @classmethod
    def from_layout(cls, layout: Layout, arena_size_m: float, cell_m: float) -> "ClearanceGrid":
        n = max(2, int(round(arena_size_m / cell_m)))
        cell = arena_size_m / n
        centres = -0.5 * arena_size_m + cell * (np.arange(n) + 0.5)
        xs, ys = np.meshgrid(centres, centres)           # rows follow y, columns follow x
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1)
        clr = clearance_at(layout, arena_size_m, pts).reshape(n, n).astype(np.float32)
        return cls(cell, (float(centres[0]), float(centres[0])), clr)

    @property
    def shape(self) -> tuple[int, int]:
        return self.clearance.shape

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        rows, cols = self.shape
        j = int(round((x - self.origin[0]) / self.cell_m))
        i = int(round((y - self.origin[1]) / self.cell_m))
        return min(max(i, 0), rows - 1), min(max(j, 0), cols - 1)

    def centre_of(self, i: int, j: int) -> tuple[float, float]:
        return self.origin[0] + j * self.cell_m, self.origin[1] + i * self.cell_m

    def occupied(self, inflate_m: float = 0.0) -> np.ndarray:
        """Cells closer than inflate_m to a surface (an occupancy grid inflated by inflate_m)."""
        return self.clearance <= inflate_m


def edge_weights(passable: np.ndarray, cell_cost: np.ndarray | None = None) -> list[np.ndarray]:
    """Per-move arrays w[k][i, j]: cost of entering (i, j) from (i + di, j + dj), inf if not allowed.

    A step costs its length times the mean of the two cells' costs (1 when cell_cost is None).
    """
    rows, cols = passable.shape
    cost = np.ones(passable.shape) if cell_cost is None else np.asarray(cell_cost, np.float64)
    cost = np.where(passable, cost, np.inf)
    pad = np.full((rows + 2, cols + 2), np.inf)
    pad[1:-1, 1:-1] = cost
    out = []
    for di, dj, length in MOVES:
        nb = pad[1 + di:rows + 1 + di, 1 + dj:cols + 1 + dj]
        w = length * 0.5 * (cost + nb)
        if di and dj:  # a diagonal needs both orthogonal cells it passes between
            corner = np.maximum(pad[1 + di:rows + 1 + di, 1:-1], pad[1:-1, 1 + dj:cols + 1 + dj])
            w = np.where(np.isfinite(corner), w, np.inf)
        out.append(w)
    return out


def geodesic_field(weights: list[np.ndarray], source: tuple[int, int]) -> np.ndarray:
    """Shortest-path cost (cells x cost) from `source` to every cell under `edge_weights`; inf if unreachable.

    Bellman-Ford sweeps vectorised over the grid: each sweep relaxes all 8 moves of every
    cell at once, and after k sweeps every path of k steps is exact, so it converges in as
    many sweeps as the longest shortest path has steps (50-200 here, a few ms), with no
    Python loop over cells.
    """
    rows, cols = weights[0].shape
    dist = np.full((rows + 2, cols + 2), np.inf)
    core = dist[1:-1, 1:-1]
    core[source] = 0.0  # a blocked source spreads nothing: every step out of it costs inf
    best = np.empty_like(core)
    cand = np.empty_like(core)
    for _ in range(rows * cols):
        np.copyto(best, core)
        for (di, dj, _), w in zip(MOVES, weights):
            np.add(dist[1 + di:rows + 1 + di, 1 + dj:cols + 1 + dj], w, out=cand)
            np.minimum(best, cand, out=best)
        if np.array_equal(best, core):
            break
        np.copyto(core, best)
    return core.copy()


def descent_moves(field: np.ndarray, weights: list[np.ndarray]) -> np.ndarray:
    """For every cell, the index into MOVES of its next cell on a shortest path to the field's
    source (the neighbour minimising field + step cost), -1 at the source or where unreachable."""
    rows, cols = field.shape
    pad = np.full((rows + 2, cols + 2), np.inf)
    pad[1:-1, 1:-1] = field
    nbs = np.stack([pad[1 + di:rows + 1 + di, 1 + dj:cols + 1 + dj] for di, dj, _ in MOVES])
    best = (nbs + np.stack(weights)).argmin(axis=0)
    downhill = np.take_along_axis(nbs, best[None], axis=0)[0] < field
    return np.where(downhill & np.isfinite(field), best, -1)


def follow(moves: np.ndarray, cell: tuple[int, int], limit: int | None = None) -> list[tuple[int, int]]:
    """The cells visited by following `moves` from `cell` until a cell with no move (the source)."""
    i, j = cell
    out = [(i, j)]
    for _ in range(limit or moves.size):
        k = moves[i, j]
        if k < 0:
            break
        i, j = i + MOVES[k][0], j + MOVES[k][1]
        out.append((i, j))
    return out


def pulled_length(grid: ClearanceGrid, passable: np.ndarray, points: np.ndarray) -> float:
    """Length of a grid path (N, 2 world points) after string pulling: every vertex that can
    see a later one across passable cells is skipped. Removes the 8-connected zig-zag, so the
    length approaches the any-angle shortest path (a grid path alone is up to 8 % longer)."""

    def visible(a: np.ndarray, b: np.ndarray) -> bool:
        n = max(2, int(np.ceil(np.hypot(*(b - a)) / (0.5 * grid.cell_m))) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts = a + t * (b - a)
        j = np.clip(np.rint((pts[:, 0] - grid.origin[0]) / grid.cell_m).astype(int), 0, passable.shape[1] - 1)
        i = np.clip(np.rint((pts[:, 1] - grid.origin[1]) / grid.cell_m).astype(int), 0, passable.shape[0] - 1)
        return bool(passable[i, j].all())

    total, anchor, k = 0.0, 0, 1
    while k < len(points):
        while k + 1 < len(points) and visible(points[anchor], points[k + 1]):
            k += 1
        total += float(np.hypot(*(points[k] - points[anchor])))
        anchor, k = k, k + 1
    return total
