"""The rollout worker: envs -> depth -> frame stacks -> policy -> seq-numbered transition chunks.

Transport-free: it is handed a depth source, a transition writer and a weights listener, so
the same class runs inside a Ray actor, in the single-process benchmark loop and in tests.

Rows follow the wire `transitions` layout (common/wire.py): row t holds the depth map the
policy saw at t, P_t, the action taken and its reward and flags; an episode ends with a LAST
row holding the final observation. Chunks go out per env, at most `actor.chunk_rows` rows,
and at the end of every episode; no more than `actor.ack_window` chunks are ever unacknowledged,
and those stay in the writer's outbox until stored (resent after a replay server restart).
"""

from __future__ import annotations

import csv
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from common import metrics as M
from common.config import Config
from common.networks import make_policy
from common.sim.env import NavEnv
from common.sim.wrappers import DepthSource
from common.spec import DEPTH, POS, RGB, make_spec, quantize_depth
from common.wire import STEP_FIRST, STEP_LAST, STEP_MID
from services.actor.reactive import Shield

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
    stack: np.ndarray                 # (K, H, W) float32 metres, oldest first
    pos: np.ndarray                   # (4,) P_t
    frame_mm: np.ndarray              # (H, W) uint16: the newest map, as stored
    step_type: int = STEP_FIRST
    rows: list = field(default_factory=list)
    ep_return: float = 0.0
    ep_len: int = 0
    episode: int = 0
    shield: Shield | None = None      # actor.shield: this episode's safety layer


class RolloutWorker:
    def __init__(self, cfg: Config, actor_id: str, index: int, depth: DepthSource, writer, weights=None,
                 metrics: M.Metrics | None = None, episode_log: str | Path | None = None):
        self.cfg, self.actor_id, self.depth, self.writer, self.weights = cfg, actor_id, depth, writer, weights
        self.metrics = metrics or M.Metrics("actor", actor_id, run=cfg.run.name)
        self.spec = make_spec(cfg.sim)
        torch.set_num_threads(1)  # one core per actor process: many small forwards
        self.policy = make_policy(self.spec, cfg.learner).eval()
        self.version, self.weights_at = -1, time.monotonic()
        epoch = writer.next_seq
        self.generator = torch.Generator().manual_seed(env_seeds(cfg.run.seed, "policy", index, 1, epoch)[0])
        self.env_steps = 0
        self.rows_sent = 0
        self.shield_overrides = 0
        self.outcomes = {"success": 0, "collision": 0, "timeout": 0}
        for outcome in self.outcomes:  # every series from 0, so rate() counts the first episode of each too
            self.metrics(M.EPISODES, outcome=outcome)
        seeds = env_seeds(cfg.run.seed, "train", index, cfg.actor.envs_per_actor, epoch)
        self.slots = [self._start(NavEnv(cfg.sim), seed) for seed in seeds]
        self.t0 = time.monotonic()
        self._log = None
        if episode_log is not None:
            new = not Path(episode_log).exists()
            self._log_file = open(episode_log, "a", newline="")
            self._log = csv.writer(self._log_file)
            if new:
                self._log.writerow(EPISODE_FIELDS)

    # ---- depth and stacks --------------------------------------------------------------
    def _depth(self, obs: list[dict]) -> np.ndarray:
        t0 = time.perf_counter()
        out = self.depth.predict(np.stack([o[RGB] for o in obs]), np.stack([o[DEPTH] for o in obs]))
        self.metrics(M.ACTOR_DEPTH_SECONDS).observe(time.perf_counter() - t0)
        return out

    def _start(self, env: NavEnv, seed: int | None) -> EnvSlot:
        obs, _ = env.reset(seed=seed)
        d = self._depth([obs])[0]
        return EnvSlot(env, np.repeat(d[None], self.spec.frame_stack, 0), obs[POS].copy(), quantize_depth(d),
                       shield=Shield(self.cfg.reactive, self.cfg.sim) if self.cfg.actor.shield else None)

    # ---- acting ------------------------------------------------------------------------
    def _refresh_weights(self) -> None:
        if self.weights is not None:
            version, at = self.weights.apply_newer(self.policy, self.version)
            if at is not None:
                self.version, self.weights_at = version, at
        self.metrics(M.ACTOR_WEIGHT_VERSION).set(self.version)
        self.metrics(M.ACTOR_WEIGHT_AGE).set(time.monotonic() - self.weights_at)

    def act(self) -> np.ndarray:
        stacks = torch.from_numpy(np.stack([s.stack for s in self.slots]))
        pos = torch.from_numpy(np.stack([s.pos for s in self.slots]))
        with torch.no_grad():
            return self.policy.act(stacks, pos, generator=self.generator).numpy()

    def step(self) -> None:
        """One step of every env: act, step, depth for all new frames at once, chunk rows."""
        self._refresh_weights()
        t0 = time.perf_counter()
        actions = self.act()
        if self.cfg.actor.shield:  # what is stored is what was executed: SAC learns off-policy from it
            before = self.shield_overrides
            for slot, a in zip(self.slots, actions):
                a[:] = slot.shield.filter(a, slot.stack[-1], slot.pos)
                self.shield_overrides += slot.shield.overrides
                slot.shield.overrides = 0
            self.metrics(M.ACTOR_SHIELD_OVERRIDES).inc(self.shield_overrides - before)
        results = [slot.env.step(a) for slot, a in zip(self.slots, actions)]
        frames = self._depth([r[0] for r in results])
        for i, (slot, a, (obs, reward, term, trunc, info), d) in enumerate(zip(self.slots, actions, results, frames)):
            slot.rows.append((slot.frame_mm, slot.pos, a, reward, term, trunc, slot.step_type))
            slot.ep_return += reward
            slot.ep_len += 1
            slot.stack = np.concatenate([slot.stack[1:], d[None]])
            slot.pos, slot.frame_mm, slot.step_type = obs[POS].copy(), quantize_depth(d), STEP_MID
            if term or trunc:
                slot.rows.append((slot.frame_mm, slot.pos, np.zeros(2, np.float32), 0.0, False, False, STEP_LAST))
                self._flush(i, slot)
                self._episode_done(i, slot, info, trunc)
                self.slots[i] = self._start(slot.env, None)
                self.slots[i].episode = slot.episode + 1
            elif len(slot.rows) >= self.cfg.actor.chunk_rows:
                self._flush(i, slot)
        self.env_steps += len(self.slots)
        self.metrics(M.ENV_STEPS).inc(len(self.slots))
        self.metrics(M.ENV_STEP_SECONDS).observe((time.perf_counter() - t0) / len(self.slots))

    def _flush(self, env_index: int, slot: EnvSlot) -> None:
        if not slot.rows:
            return
        frame, pos, action, reward, term, trunc, st = zip(*slot.rows)
        rows = {"depth_mm": np.stack(frame), "pos": np.stack(pos).astype(np.float32),
                "action": np.stack(action).astype(np.float32), "reward": np.array(reward, np.float32),
                "terminated": np.array(term, bool), "truncated": np.array(trunc, bool),
                "step_type": np.array(st, np.uint8)}
        self._wait_window()
        self.writer.send(env_index, rows)
        self.rows_sent += len(slot.rows)
        slot.rows = []

    def _wait_window(self) -> None:
        """Honour acknowledgements: at most `ack_window` chunks in flight (backpressure)."""
        t0 = time.perf_counter()
        need = self.writer.next_seq - self.cfg.actor.ack_window
        self.wait_acked(need, float("inf"))
        self.metrics(M.ACTOR_ACK_WAIT).observe(time.perf_counter() - t0)

    def wait_acked(self, seq: int, timeout_s: float) -> bool:
        """Until chunk `seq` is stored; every `actor.ack_timeout_s` without it, ask the server where
        it stands and resend what it lacks (a restarted or briefly unreachable server)."""
        deadline = time.monotonic() + timeout_s
        while True:
            resent = self.writer.resent
            ok = self.writer.wait_acked(seq, min(self.cfg.actor.ack_timeout_s, max(0.0, deadline - time.monotonic())))
            if not ok and time.monotonic() < deadline:
                state = self.writer.recover(self.cfg.actor.ack_timeout_s)
                log.warning("%s: chunk %d not acknowledged after %.0fs; replay server %s, %d chunks resent",
                            self.actor_id, seq, self.cfg.actor.ack_timeout_s, state, self.writer.resent - resent)
            self.metrics(M.ACTOR_RESENT).inc(self.writer.resent - resent)
            if ok or time.monotonic() >= deadline:
                return ok

    def _episode_done(self, env_index: int, slot: EnvSlot, info: dict, truncated: bool) -> None:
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
                "weight_version": self.version, "rows_sent": self.rows_sent,
                "next_seq": self.writer.next_seq, "acked": self.writer.acked, "resent": self.writer.resent,
                "weights_rejected": self.weights.rejects.total if self.weights is not None else 0,
                "weights_overflows": self.weights.overflows if self.weights is not None else 0,
                "shield_overrides": self.shield_overrides,
                "timeouts": self.outcomes["timeout"],  # episodes cut at sim.max_episode_steps: the learner cannot tell
                **{f"{k}_rate": v / max(1, episodes) for k, v in self.outcomes.items()}}

    def close(self) -> None:
        for slot in self.slots:
            slot.env.close()
        if self._log is not None:
            self._log_file.close()
