"""Sum and min segment trees over a fixed number of leaves, vectorised with numpy.

Batch updates and batch prefix-sum searches walk the tree level by level, so a batch of B
operations costs O(log N) numpy calls instead of O(B log N) Python steps.
"""

from __future__ import annotations

import numpy as np


class SumMinTree:
    """Leaf values >= 0; `total`, `min_positive` and proportional search in O(log N)."""

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"tree size must be >= 1, got {size}")
        self.size = size
        self.cap = 1 << max(0, int(size - 1).bit_length())
        self._sum = np.zeros(2 * self.cap, np.float64)
        self._min = np.full(2 * self.cap, np.inf, np.float64)  # min over positive leaves
        self.count = 0  # positive leaves

    @property
    def total(self) -> float:
        return float(self._sum[1])

    @property
    def min_positive(self) -> float:
        """Smallest positive leaf (inf when none): what max-weight normalisation needs."""
        return float(self._min[1])

    def count_positive(self, lo: int = 0, hi: int | None = None) -> int:
        """Positive leaves in [lo, hi)."""
        hi = self.size if hi is None else hi
        return int(np.count_nonzero(self._sum[self.cap + lo:self.cap + hi]))

    def get(self, idx: np.ndarray) -> np.ndarray:
        return self._sum[self.cap + np.asarray(idx, np.int64)]

    def set(self, idx: np.ndarray, values: np.ndarray) -> None:
        idx = np.asarray(idx, np.int64).ravel()
        values = np.broadcast_to(np.asarray(values, np.float64), idx.shape)
        if idx.size == 0:
            return
        if idx.min() < 0 or idx.max() >= self.size:
            raise IndexError(f"leaf index out of range [0, {self.size})")
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ValueError("tree values must be finite and >= 0")
        # Last write wins for repeated indices, as with sequential updates.
        idx_rev, first = np.unique(idx[::-1], return_index=True)
        values = values[::-1][first]
        node = idx_rev + self.cap
        self.count += int(np.count_nonzero(values > 0)) - int(np.count_nonzero(self._sum[node] > 0))
        self._sum[node] = values
        self._min[node] = np.where(values > 0, values, np.inf)
        while node[0] > 1:
            node = np.unique(node >> 1)
            left, right = 2 * node, 2 * node + 1
            self._sum[node] = self._sum[left] + self._sum[right]
            self._min[node] = np.minimum(self._min[left], self._min[right])

    def find(self, mass: np.ndarray) -> np.ndarray:
        """Leaves whose cumulative-sum interval contains each `mass` in [0, total)."""
        mass = np.array(mass, np.float64)
        node = np.ones(mass.shape, np.int64)
        tree = self._sum
        for _ in range(self.cap.bit_length() - 1):  # every node descends one level per pass
            node <<= 1
            left_sum = tree[node]
            go_right = mass >= left_sum
            mass -= left_sum * go_right
            node += go_right
        leaf = node - self.cap
        # Float round-off can land on an empty leaf at the right edge; step back to a live one.
        bad = self._sum[node] <= 0
        if bad.any():
            leaf[bad] = self._last_positive_before(leaf[bad])
        return leaf

    def _last_positive_before(self, leaves: np.ndarray) -> np.ndarray:
        live = np.flatnonzero(self._sum[self.cap:self.cap + self.size] > 0)
        if live.size == 0:
            raise ValueError("cannot sample from an empty tree")
        pos = np.searchsorted(live, leaves, side="right") - 1
        return live[np.clip(pos, 0, live.size - 1)]
