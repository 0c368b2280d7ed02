"""The rollout worker's episode outcomes: counted in its stats and in sesa_episodes_total from the start."""

from common import metrics as M
from common.config import load_config
from common.sim.wrappers import OracleDepth
from services.actor.rollout import RolloutWorker
from tests.services.actor.test_rollout_shield import _Writer


def _count(worker: RolloutWorker, outcome: str) -> float | None:
    return worker.metrics.registry.get_sample_value(
        "sesa_episodes_total", {"run": "tiny", "service": "actor", "instance": "actor-0", "outcome": outcome})


def test_timeouts_are_in_the_stats_and_every_outcome_series_starts_at_zero():
    cfg = load_config("tiny", ["sim.depth_source=oracle", "sim.max_episode_steps=3", "actor.envs_per_actor=1"])
    worker = RolloutWorker(cfg, "actor-0", 0, OracleDepth(), _Writer(), metrics=M.Metrics("actor", "actor-0", run="tiny"))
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
