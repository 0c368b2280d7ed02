"""The rollout worker: envs -> depth -> frame stacks -> policy -> env steps, written through adders.

Transport-free: it is handed a depth source, a transition writer and a weights listener, so
the same class runs inside a Ray actor, in the single-process benchmark loop and in tests.

The worker only acts and steps: its envs' stacks live in one batched `FrameStack` (the env
wrapper's, the evaluator's and the replay's padding rule), and each env's observations and
steps go to its `Adder` (services/actor/adder.py), which builds the rows of the spec's row
signature, the chunks (`actor.chunk_rows`, and one at every episode end with its LAST row) and
keeps the ack window and the recovery after an ack timeout, through the writer's outbox.
"""

from __future__ import annotations

import csv
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch

from common import metrics as M
from common.build import Built, build
from common.config import ActorConfig, Config, SimConfig
from common.framestack import FrameStack
from common.networks import Policy, make_policy
from common.sim.env import NavEnv
from common.sim.memory import MemoryRing
from common.sim.wrappers import DepthSource
from common.spec import (ACTION, DEPTH, DEPTH_MM, VECTOR, REWARD, RGB, STACK, TERMINATED, TRUNCATED, Spec,
                         dequantize_depth)
from services.actor.adder import Adder, AckWindow
from services.controllers.reactive import Shield

log = logging.getLogger("sesa.actor")
EPISODE_FIELDS = ("actor", "env", "episode", "env_steps", "return", "length", "success", "collision",
                  "weight_version", "wall_s")


def env_seeds(run_seed: int, stream: str, index: int, n: int, epoch: int = 0) -> list[int]:
    """Independent seeds per (run, purpose, index, epoch): training and evaluation never share one,
    and a restarted actor (a new epoch: its first sequence number) does not replay old episodes."""
    seq = np.random.SeedSequence([run_seed, int.from_bytes(stream.encode(), "little"), index, epoch])
    return [int(s) for s in seq.generate_state(n, dtype=np.uint32)]


@dataclass
class EnvSlot:
    env: NavEnv
    adder: Adder
    ep_return: float = 0.0
    ep_len: int = 0
    episode: int = 0
    shield: Shield | None = None      # actor.shield: this episode's safety layer


class RolloutWorker:
    def __init__(self, spec: Spec, sim: SimConfig, actor: ActorConfig, policy: Policy, seed: int, actor_id: str,
                 index: int, depth: DepthSource, writer, metrics: M.Metrics, weights=None,
                 episode_log: str | Path | None = None, shield: Callable[[], Shield] | None = None,
                 memory: MemoryRing | None = None):
        """Actor `index` of the run seeded `seed`; `policy` acts (kept current by `weights`), `shield`
        makes each episode's safety layer (actor.shield), `memory` appends the scan memory to P_t
        (sim.memory_bins). `worker_from` builds one from a config."""
        self.actor_id, self.depth, self.writer, self.weights = actor_id, depth, writer, weights
        self.spec, self.metrics, self.policy, self.new_shield = spec, metrics, policy.eval(), shield
        torch.set_num_threads(1)  # one core per actor process: many small forwards
        self.version, self.weights_at = -1, time.monotonic()
        epoch = writer.next_seq
        self.generator = torch.Generator().manual_seed(env_seeds(seed, "policy", index, 1, epoch)[0])
        self.env_steps = 0
        self.shield_overrides = 0
        self.outcomes = {"success": 0, "collision": 0, "timeout": 0}
        for outcome in self.outcomes:  # every series from 0, so rate() counts the first episode of each too
            self.metrics(M.EPISODES, outcome=outcome)
        n = actor.envs_per_actor
        self.memory = memory or MemoryRing.bare(sim, n)
        self.window = AckWindow(writer, actor, actor_id, self.metrics)
        self.frames = FrameStack(n, spec.frame_stack, spec[DEPTH].shape, spec[STACK].dtype)
        self.pos = np.zeros((n, *spec[VECTOR].shape), spec[VECTOR].dtype)  # P_t of each env
        self.slots = [EnvSlot(NavEnv(sim, collision_margin_m=actor.collision_margin_m),  # training's inflated footprint
                              Adder(self.window, i, spec.row_signature, actor.chunk_rows)) for i in range(n)]
        # actor.depth_pipeline: the envs in that many groups of consecutive envs, each with its step in flight
        self.groups = [slice(int(g[0]), int(g[-1]) + 1) for g in np.array_split(np.arange(n), actor.depth_pipeline)]
        self.in_flight: list[tuple | None] = [None] * len(self.groups)
        for i, env_seed in enumerate(env_seeds(seed, "train", index, n, epoch)):
            self._start(i, env_seed)
        self.t0 = time.monotonic()
        self._log = None
        if episode_log is not None:
            new = not Path(episode_log).exists()
            self._log_file = open(episode_log, "a", newline="")
            self._log = csv.writer(self._log_file)
            if new:
                self._log.writerow(EPISODE_FIELDS)

    # ---- depth and episodes ------------------------------------------------------------
    @staticmethod
    def _frames_of(obs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
        """What a depth request carries: the RGB frames and the renderer's depth (only an oracle reads it)."""
        return np.stack([o[RGB] for o in obs]), np.stack([o[DEPTH] for o in obs])

    def _depth(self, obs: list[dict]) -> np.ndarray:
        """(N, H, W) uint16 mm, as replied and as stored; the stacks get them in metres."""
        t0 = time.perf_counter()
        out = self.depth.predict_mm(*self._frames_of(obs))
        self.metrics(M.ACTOR_DEPTH_SECONDS).observe(time.perf_counter() - t0)
        return out

    def _start(self, i: int, seed: int | None) -> None:
        """Env i's next episode: reset, its first map fills the stack, the adder opens the episode."""
        slot = self.slots[i]
        obs, _ = slot.env.reset(seed=seed)
        d = self._depth([obs])[0]
        self.frames.reset(i, dequantize_depth(d))
        self.pos[i] = self.memory.reset(i, self.frames.newest[i], obs[VECTOR], seed)
        slot.adder.add_first({DEPTH_MM: d, VECTOR: self.pos[i]})
        slot.shield = self.new_shield() if self.new_shield is not None else None

    # ---- acting ------------------------------------------------------------------------
    def _refresh_weights(self) -> None:
        if self.weights is not None:
            version, at = self.weights.apply_newer(self.policy, self.version)
            if at is not None:
                self.version, self.weights_at = version, at
        self.metrics(M.ACTOR_WEIGHT_VERSION).set(self.version)
        self.metrics(M.ACTOR_WEIGHT_AGE).set(time.monotonic() - self.weights_at)

    def _sample_actions(self, envs: slice = slice(None), noise: torch.Tensor | None = None) -> np.ndarray:
        """The actions of `envs` drawn from the policy (exploration: not a `Driver`'s deterministic one), with
        `noise` as their normal draws (else drawn from the worker's generator)."""
        with torch.no_grad():  # the stacks are read here, before the next push
            return self.policy.act(torch.from_numpy(self.frames.stack[envs]), torch.from_numpy(self.pos[envs]),
                                   generator=self.generator, noise=noise).numpy()

    def _shield(self, actions: np.ndarray, first: int) -> None:
        """What is stored is what was executed: SAC learns off-policy from it. `actions`: envs first, first+1..."""
        if self.new_shield is None:
            return
        before = self.shield_overrides
        for i, a in enumerate(actions, first):
            slot = self.slots[i]
            a[:] = slot.shield.filter(a, self.frames.newest[i], self.pos[i])
            self.shield_overrides += slot.shield.overrides
            slot.shield.overrides = 0
        self.metrics(M.ACTOR_SHIELD_OVERRIDES).inc(self.shield_overrides - before)

    def _act_and_step(self, envs: slice, noise: torch.Tensor | None = None) -> tuple[np.ndarray, list]:
        actions = self._sample_actions(envs, noise)
        self._shield(actions, envs.start or 0)
        return actions, [self.slots[i].env.step(a) for i, a in enumerate(actions, envs.start or 0)]

    def step(self) -> None:
        """One step of every env: act, step, depth for all new frames at once, hand each env's step
        to its adder; an episode that ended starts the next. With actor.depth_pipeline > 1, in groups
        (`_step_pipelined`)."""
        self._refresh_weights()
        t0 = time.perf_counter()
        if len(self.groups) > 1:
            self._step_pipelined()
        else:
            actions, results = self._act_and_step(slice(None))
            self._record(0, actions, results, self._depth([r[0] for r in results]))
        self.metrics(M.ENV_STEP_SECONDS).observe((time.perf_counter() - t0) / len(self.slots))

    def _step_pipelined(self) -> None:
        """Group g's new frames go to the depth server, and while they are there the next groups take the
        depth that came back for theirs, act and step. Each env still acts on the depth of its newest frame,
        the noise is drawn for every env at once and the adders get the steps in env order, as in the blocking
        loop: the same rows (docs/DEPTH.md). A step's rows are handed over at the group's next turn (`flush`
        hands over what is in flight)."""
        noise = torch.randn((len(self.slots), *self.spec[ACTION].shape), generator=self.generator)
        for g, envs in enumerate(self.groups):
            self._finish(g)
            actions, results = self._act_and_step(envs, noise[envs])
            self.in_flight[g] = (actions, results, self.depth.submit(*self._frames_of([r[0] for r in results])))

    def _finish(self, g: int) -> None:
        """Group g's step in flight, if any: its depth waited for, its rows handed to the adders."""
        if self.in_flight[g] is None:
            return
        (actions, results, depth), self.in_flight[g] = self.in_flight[g], None
        t0 = time.perf_counter()
        frames = depth()
        self.metrics(M.ACTOR_DEPTH_SECONDS).observe(time.perf_counter() - t0)  # what is left of the round trip
        self._record(self.groups[g].start, actions, results, frames)

    def _record(self, first: int, actions: np.ndarray, results: list, frames: np.ndarray) -> None:
        """Envs first, first+1...: their new maps onto the stacks, each step to its adder; an episode that
        ended starts the next."""
        self.frames.push(dequantize_depth(frames), slice(first, first + len(frames)))
        for i, a, (obs, reward, term, trunc, info), d in zip(range(first, first + len(frames)), actions, results,
                                                             frames):
            slot = self.slots[i]
            slot.ep_return += reward
            slot.ep_len += 1
            self.pos[i] = self.memory.step(i, self.frames.newest[i], obs[VECTOR])
            step = {ACTION: a, REWARD: reward, TERMINATED: term, TRUNCATED: trunc}
            observation = {DEPTH_MM: d, VECTOR: self.pos[i]}
            if term or trunc:
                slot.adder.add_last(step, observation)
                self._episode_done(i, slot, info)
                self.slots[i] = EnvSlot(slot.env, slot.adder, episode=slot.episode + 1)
                self._start(i, None)
            else:
                slot.adder.add(step, observation)
        self.env_steps += len(frames)
        self.metrics(M.ENV_STEPS).inc(len(frames))

    def flush(self, timeout_s: float) -> bool:
        """The steps in flight (actor.depth_pipeline) handed to the adders, then until every chunk sent is
        stored (recovering on the way), at most `timeout_s` in all."""
        for g in range(len(self.groups)):
            self._finish(g)
        deadline = time.monotonic() + timeout_s
        return all([slot.adder.flush(max(0.0, deadline - time.monotonic())) for slot in self.slots])

    def _episode_done(self, env_index: int, slot: EnvSlot, info: dict) -> None:
        outcome = "success" if info["success"] else "collision" if info["collision"] else "timeout"
        self.outcomes[outcome] += 1
        self.metrics(M.EPISODES, outcome=outcome).inc()
        self.metrics(M.ACTOR_RETURN).set(slot.ep_return)
        if self._log is not None:
            self._log.writerow([self.actor_id, env_index, slot.episode, self.env_steps, slot.ep_return,
                                slot.ep_len, int(info["success"]), int(info["collision"]), self.version,
                                round(time.monotonic() - self.t0, 2)])
            self._log_file.flush()

    def stats(self) -> dict:
        episodes = sum(self.outcomes.values())
        return {"actor": self.actor_id, "env_steps": self.env_steps, "episodes": episodes,
                "weight_version": self.version, "rows_sent": self.window.rows_sent,
                "next_seq": self.writer.next_seq, "acked": self.writer.acked, "resent": self.writer.resent,
                "weights_rejected": self.weights.rejects.total if self.weights is not None else 0,
                "weights_overflows": self.weights.overflows if self.weights is not None else 0,
                "shield_overrides": self.shield_overrides,
                "timeouts": self.outcomes["timeout"],  # episodes cut at sim.max_episode_steps: the learner cannot tell
                **{f"{k}_rate": v / max(1, episodes) for k, v in self.outcomes.items()}}

    def close(self, timeout_s: float = 0.0) -> None:
        """Flush (wait up to `timeout_s` for the acks of what was sent: a stopping process drains
        first, with its own deadline), then close the envs and the episode log."""
        if not self.flush(timeout_s):
            log.warning("%s: closing with chunks up to %d not all acknowledged (acked %d)", self.actor_id,
                        self.writer.next_seq - 1, self.writer.acked)
        for slot in self.slots:
            slot.env.close()
        if self._log is not None:
            self._log_file.close()


def worker_from(cfg: Config, actor_id: str, index: int, depth: DepthSource, writer, weights=None,
                metrics: M.Metrics | None = None, episode_log: str | Path | None = None,
                built: Built | None = None) -> RolloutWorker:
    """The rollout worker of `cfg`: a fresh policy of the learner's shape, the run's seed, a shield
    per episode when actor.shield is on."""
    built = built or build(cfg)
    return RolloutWorker(built.spec, cfg.sim, cfg.actor, make_policy(built.spec, cfg.learner), cfg.run.seed,
                         actor_id, index, depth, writer, metrics or built.metrics("actor", actor_id), weights,
                         episode_log, partial(Shield, cfg.reactive, cfg.sim) if cfg.actor.shield else None,
                         MemoryRing(cfg.sim, cfg.reactive, cfg.actor.envs_per_actor))
