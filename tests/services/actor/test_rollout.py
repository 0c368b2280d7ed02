"""The rollout worker: episode outcomes counted in its stats and in sesa_episodes_total from the start,
and the stacks it acts on are the ones the replay assembles from the rows it sent."""

import numpy as np

from common import metrics as M
from common.config import load_config
from common.framestack import pad_history
from common.sim.wrappers import OracleDepth
from common.spec import STEP_FIRST, STEP_LAST, quantize_depth
from services.actor.rollout import RolloutWorker, worker_from
from tests.services.actor.test_rollout_shield import _Writer


def _count(worker: RolloutWorker, outcome: str) -> float | None:
    return worker.metrics.registry.get_sample_value(
        "sesa_episodes_total", {"run": "tiny", "service": "actor", "instance": "actor-0", "outcome": outcome})


def test_timeouts_are_in_the_stats_and_every_outcome_series_starts_at_zero():
    cfg = load_config("tiny", ["sim.depth_source=oracle", "sim.max_episode_steps=3", "actor.envs_per_actor=1"])
    metrics = M.Metrics("actor", "actor-0", run="tiny")
    worker = worker_from(cfg, "actor-0", 0, OracleDepth(), _Writer(), metrics=metrics)
    try:
        # before any episode ends the series exist at 0: rate() then counts the first timeout too
        assert {o: _count(worker, o) for o in worker.outcomes} == {"success": 0.0, "collision": 0.0, "timeout": 0.0}
        assert worker.stats()["timeouts"] == 0
        for _ in range(12):  # 4 episodes of 3 steps at most
            worker.step()
        stats = worker.stats()
        assert stats["episodes"] >= 4 and stats["timeouts"] == worker.outcomes["timeout"] >= 1
        assert stats["timeout_rate"] == stats["timeouts"] / stats["episodes"]
        assert {o: _count(worker, o) for o in worker.outcomes} == {o: float(n) for o, n in worker.outcomes.items()}
    finally:
        worker.close()


def test_the_stacks_the_policy_acts_on_are_the_ones_the_replay_assembles_from_the_rows_sent():
    cfg = load_config("tiny", ["sim.depth_source=oracle", "sim.max_episode_steps=5", "actor.envs_per_actor=2",
                               "actor.chunk_rows=3"])
    writer = _Writer()
    worker = worker_from(cfg, "actor-0", 0, OracleDepth(), writer)
    seen, act = [], worker.policy.act
    worker.policy.act = lambda stacks, pos, **kw: (seen.append(quantize_depth(stacks.numpy())), act(stacks, pos, **kw))[1]
    try:
        for _ in range(20):  # 4 episodes of each env at least: resets and chunks cut mid-episode
            worker.step()
    finally:
        worker.close()
    for env in range(2):
        rows = [r for e, r in writer.chunks if e == env]
        depth, st = (np.concatenate([r[k] for r in rows]) for k in ("depth_mm", "step_type"))
        prev = np.where(st == STEP_FIRST, -1, np.arange(len(st)) - 1)
        acted = np.flatnonzero(st != STEP_LAST)  # a row per step: where the policy acted
        hist = pad_history(prev.__getitem__, acted, cfg.sim.frame_stack)
        stacks = np.stack([depth[h] for h in hist[::-1]], axis=1)
        assert (st == STEP_FIRST).sum() >= 4 and len(acted) >= 12
        assert np.array_equal(stacks, np.stack([s[env] for s in seen[:len(acted)]]))
