"""The frame stack S_t: the K most recent depth maps of each env, oldest first, and its padding rule.

One rule, two forms. At an episode's start there are fewer than K maps: the first map fills the
slots before it (frame stacking as in DQN's Atari wrappers), so a stack t steps into an episode
holds maps max(0, t - K + 1) ... t.

- `FrameStack(n, k, shape)` holds it live for n envs at once, (n, K, H, W): `reset(i, frame)`
  repeats env i's first map K times, `push(frames)` appends one map per env. The env wrapper
  (common/sim/wrappers.py), the rollout worker, the evaluator (and with it `sesa eval --policy`,
  the exported policy as a robot runs it) all keep their stacks in one.
- `pad_history(prev, ids, k)` is the same rule over stored rows linked to their predecessors: the
  replay assembles stacks at sample time from frames it stores once, so it walks links instead of
  pushing (services/replay/table.py). tests/common/test_framestack.py checks that both give the
  same stacks, on episodes shorter than K too.

No gymnasium here: the replay server imports this without the simulator.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class FrameStack:
    """The frame stacks of `n` envs, (n, k, *shape), oldest first.

    `stack` (and `np.asarray(fs)`) is the live buffer, not a copy: read it before the next
    `push`/`reset`, or copy it to keep it (a view is what the policy forward needs).
    """

    def __init__(self, n: int, k: int, shape: tuple[int, ...], dtype=np.float32):
        if n < 1 or k < 1:
            raise ValueError(f"FrameStack needs n >= 1 envs and k >= 1 frames, not n={n}, k={k}")
        self._buf = np.zeros((n, k, *shape), dtype)

    @classmethod
    def of(cls, frames: np.ndarray, k: int, dtype=np.float32) -> "FrameStack":
        """A stack started from each env's first map: frames (n, *shape)."""
        frames = np.asarray(frames)
        fs = cls(len(frames), k, frames.shape[1:], dtype)
        fs._buf[...] = frames[:, None]
        return fs

    @property
    def stack(self) -> np.ndarray:
        return self._buf

    @property
    def newest(self) -> np.ndarray:
        """(n, *shape): each env's most recent map."""
        return self._buf[:, -1]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self._buf if dtype is None else self._buf.astype(dtype, copy=False)
        return out.copy() if copy else out

    def __len__(self) -> int:
        return len(self._buf)

    def reset(self, i: int, frame: np.ndarray) -> None:
        """Env i starts an episode: its first map fills all k slots."""
        if not 0 <= i < len(self._buf):
            raise ValueError(f"FrameStack.reset: env {i} is not one of the {len(self._buf)} envs")
        self._check(np.shape(frame), self._buf.shape[2:], "reset")
        self._buf[i] = frame  # broadcast over the k slots

    def push(self, frames: np.ndarray, envs: slice = slice(None)) -> None:
        """One new map per env of `envs` (default all), (n, *shape): the oldest of each stack drops out."""
        buf = self._buf[envs]
        self._check(np.shape(frames), (len(buf), *buf.shape[2:]), "push")
        buf[:, :-1] = buf[:, 1:]  # overlapping copy: numpy buffers it
        buf[:, -1] = frames

    @staticmethod
    def _check(got: tuple, want: tuple, what: str) -> None:
        if tuple(got) != tuple(want):
            raise ValueError(f"FrameStack.{what}: frames of shape {tuple(got)}, expected {tuple(want)}")


def pad_history(prev: Callable[[np.ndarray], np.ndarray], ids: np.ndarray, k: int) -> list[np.ndarray]:
    """[h_0 = ids, h_1 = their predecessors, ...], k deep, newest first; `prev(h)` gives each row's
    predecessor, -1 at an episode's first row, where the row stands in for the missing ones
    (FrameStack's reset: the first map repeated). Stack i is then frames[h_{k-1}[i]] ... frames[h_0[i]]."""
    out = [np.asarray(ids, np.int64)]
    for _ in range(k - 1):
        p = np.asarray(prev(out[-1]))
        out.append(np.where(p >= 0, p, out[-1]))
    return out
