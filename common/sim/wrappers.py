"""The policy's view of the env: S_t (a stack of K depth maps) and P_t, with a depth-source seam.

`DepthSource.predict_mm(rgb, true_depth)` turns camera frames into depth maps in uint16
millimetres, the unit the depth service replies in and the replay stores; `predict` is the same
maps in float metres, what a policy reads. Every source rounds to the millimetre, so an actor acts
on exactly the values the learner later samples. The wrapper always hands a source both the RGB
batch and the renderer's ground truth; `OracleDepth` returns the ground truth (the ablation and
the expert-data path), a model-based source (the depth server's client) ignores it and predicts
from RGB. Swapping one for the other changes nothing else.

`DepthStack` keeps the K most recent maps, oldest first, in a `common.framestack.FrameStack`
(the one the rollout worker, the evaluator and the replay's padding share): at reset the first
map fills all K slots. Its observation is {stack: (K, H, W) float32 m, pos: (4 + sim.memory_bins,)
float32: P_t and its scan memory, common/sim/memory.py}: the policy never reads RGB or
ground-truth depth directly.
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from common.config import ReactiveConfig, SimConfig
from common.framestack import FrameStack
from common.sim.env import NavEnv
from common.sim.memory import MemoryRing
from common.spec import DEPTH, VECTOR, RGB, STACK, dequantize_depth, make_spec, quantize_depth


class DepthSource(abc.ABC):
    @abc.abstractmethod
    def predict_mm(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> np.ndarray:
        """rgb (N, H, W, 3) uint8 [, true_depth (N, H, W) float32 m] -> depth (N, H, W) uint16 mm.

        `true_depth` is the renderer's ground truth; only an oracle may read it.
        """

    def predict(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> np.ndarray:
        """The same maps in float32 metres (`spec.dequantize_depth`)."""
        return dequantize_depth(self.predict_mm(rgb, true_depth))

    def submit(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> Callable[[], np.ndarray]:
        """`predict_mm` without the wait: the call returned gives the maps. A source that answers in this
        process (this default) has them at once; a served one's request is in flight meanwhile."""
        out = self.predict_mm(rgb, true_depth)
        return lambda: out


class OracleDepth(DepthSource):
    """The renderer's depth to the millimetre: the upper bound a depth model can reach."""

    def predict_mm(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> np.ndarray:
        if true_depth is None:
            raise ValueError("OracleDepth needs the ground-truth depth batch (true_depth)")
        if true_depth.shape != rgb.shape[:3]:
            raise ValueError(f"true_depth {true_depth.shape} does not match rgb {rgb.shape}")
        return quantize_depth(true_depth)


class DepthStack(gym.Wrapper):
    def __init__(self, env: gym.Env, depth_source: DepthSource, sim: SimConfig, reactive: ReactiveConfig | None = None):
        """`reactive`: the scan the memory of P_t is made with (needed when sim.memory_bins > 0)."""
        super().__init__(env)
        spec = make_spec(sim)
        self.depth_source = depth_source
        self._memory = MemoryRing(sim, reactive) if reactive is not None else MemoryRing.bare(sim)
        self.observation_space = gym.spaces.Dict({
            key: gym.spaces.Box(spec[key].low, spec[key].high, spec[key].shape, spec[key].dtype)
            for key in spec.policy_obs})
        self._frames = FrameStack(1, spec.frame_stack, spec[DEPTH].shape, spec[STACK].dtype)

    def _depth(self, obs: dict) -> np.ndarray:
        """(1, H, W): the depth source's map of this observation."""
        depth = self.depth_source.predict(obs[RGB][None], obs[DEPTH][None])
        want = (1, *self._frames.stack.shape[2:])
        if depth.shape != want:
            raise ValueError(f"depth source returned {depth.shape}, expected {want}")
        return depth

    def _policy_obs(self, pos: np.ndarray) -> dict:
        return {STACK: self._frames.stack[0].copy(), VECTOR: pos}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._frames.reset(0, self._depth(obs)[0])
        memory = self._memory.reset(0, self._frames.newest[0], obs[VECTOR], kwargs.get("seed"))
        return self._policy_obs(memory), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._frames.push(self._depth(obs))
        pos = self._memory.step(0, self._frames.newest[0], obs[VECTOR])
        return self._policy_obs(pos), reward, terminated, truncated, info


def make_env(sim: SimConfig, depth_source: DepthSource | None = None, reactive: ReactiveConfig | None = None,
             **env_kwargs) -> DepthStack:
    """The policy env: NavEnv + DepthStack. Without a depth source, sim.depth_source decides
    ("oracle" -> OracleDepth; "model" needs the depth service's client passed in)."""
    if depth_source is None:
        if sim.depth_source != "oracle":
            raise ValueError(f"sim.depth_source={sim.depth_source!r} needs a DepthSource instance "
                             "(the depth service client); only 'oracle' is built in")
        depth_source = OracleDepth()
    return DepthStack(NavEnv(sim, **env_kwargs), depth_source, sim, reactive)
