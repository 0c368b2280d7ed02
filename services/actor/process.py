"""What one rollout or evaluator process holds: its Zenoh session, its /metrics, the wired worker.

The same startup serves the Ray actors (services/run/ray_actors.py) and the plain processes of
`python -m services.actor` (docker compose), so both run the very same wiring.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

from common.build import build
from common.config import Config
from common.health import declare_stats
from common.transport import Keys, close_session, open_session, weights_key
from services.policy.load import AVERAGE, LAST, load_deployed, policy_weights
from services.evaluation.evaluator import evaluator_from
from services.actor.worker import worker_from
from services.actor.weights import WeightsListener
from services.depth.client import make_depth_source
from services.replay.client import ReplayClient, TransitionWriter
from services.replay.shards import shard_of

log = logging.getLogger("sesa.actor")


def actor_id(index: int) -> str:
    return f"actor-{index}"


def depth_server(cfg: Config, index: int) -> int:
    """The depth server rollout actor `index` asks: round robin over depth.servers."""
    return index % cfg.depth.servers


class RolloutProcess:
    """A `RolloutWorker` that sends to the replay server and acts with the broadcast weights."""

    def __init__(self, cfg: Config, index: int, episode_log: str | Path | None = None):
        self.actor_id = actor_id(index)
        built = build(cfg)
        spec = built.spec
        # this actor's stream goes to one replay shard (stable by its id; shards == 1: the one server)
        keys = Keys(cfg.run.name).for_shard(shard_of(self.actor_id, cfg.replay.shards), cfg.replay.shards)
        self.session = open_session(cfg.transport)
        # Continue after what the replay server already stored: no duplicate, no skipped seq.
        next_seq = ReplayClient(self.session, keys, spec).watermark(self.actor_id) + 1
        writer = TransitionWriter(self.session, keys, spec, self.actor_id, next_seq=next_seq)
        metrics = built.metrics("actor", self.actor_id)
        self.http = metrics.serve(cfg.metrics)
        if episode_log:
            Path(episode_log).parent.mkdir(parents=True, exist_ok=True)
        depth = make_depth_source(cfg, self.session, server=depth_server(cfg, index))[0]
        self.worker = worker_from(cfg, self.actor_id, index, depth, writer, None, metrics, episode_log, built)
        self.worker.weights = WeightsListener(self.session, keys, spec, self.worker.policy, cfg.learner.variant,
                                              cfg.transport.max_message_bytes, metrics, weights_key(cfg.transport))
        self.health = declare_stats(self.session, keys, self.actor_id, self.worker.stats)
        log.info("%s: metrics at %s, continuing at seq %d", self.actor_id, self.http.url, next_seq)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.worker.step()

    def drain(self, timeout_s: float) -> bool:
        """Wait until everything sent has been acknowledged (call after `run` returned)."""
        return self.worker.flush(timeout_s)

    def close(self) -> None:
        self.health.undeclare()
        self.worker.weights.close()
        self.worker.close()
        self.http.close()
        close_session(self.session)


class EvaluatorProcess:
    """An `Evaluator` acting with the broadcast weights (the policy average's with learner.policy_ema_decay),
    its values on /metrics."""

    def __init__(self, cfg: Config, csv_path: str | Path | None):
        self.cfg = cfg
        self.session = open_session(cfg.transport)
        self.built = built = build(cfg)
        metrics = built.metrics("evaluator")
        self.http = metrics.serve(cfg.metrics)
        self.evaluator = evaluator_from(cfg, make_depth_source(cfg, self.session)[0], None, csv_path, metrics,
                                        built=built)
        self.evaluator.weights = WeightsListener(self.session, built.keys, built.spec,
                                                 self.evaluator.policy, cfg.learner.variant,
                                                 cfg.transport.max_message_bytes, metrics,
                                                 weights_key(cfg.transport),
                                                 average=cfg.learner.policy_ema_decay > 0)  # what is deployed
        self.evaluations = 0
        self.health = declare_stats(self.session, built.keys, "evaluator", lambda: {
            "evaluations": self.evaluations, "weight_version": self.evaluator.version,
            "latest_version": self.evaluator.weights.latest_version})

    def evaluate(self, env_steps: int, updates: int, min_version: int = -1, wait_s: float = 60.0,
                 checkpoint: str | None = None, **kwargs) -> dict:
        """An evaluation with the newest weights, after waiting up to `wait_s` for version `min_version`
        (the learner's last, which it publishes when it stops) to arrive; or with a `checkpoint`'s deployed
        policy, its critic choosing where actor.critic_choice says so (`policy.load.load_deployed`)."""
        if checkpoint is not None:
            policy, body = load_deployed(self.cfg, checkpoint)
            row = self.evaluator.evaluate(env_steps, updates, policy=(policy, int(body["step"])), **kwargs)
            self.evaluations += 1
            return {**row, "weights": policy_weights(body), "checkpoint": checkpoint,
                    "critic_choice": policy.critic_samples}
        deadline = time.monotonic() + wait_s
        while self.evaluator.weights.latest_version < min_version and time.monotonic() < deadline:
            time.sleep(0.05)
        if self.evaluator.weights.latest_version < min_version:
            log.warning("evaluating with weights %d: version %d did not arrive within %.0f s",
                        self.evaluator.weights.latest_version, min_version, wait_s)
        row = self.evaluator.evaluate(env_steps, updates, **kwargs)
        self.evaluations += 1
        return {**row, "weights": AVERAGE if self.evaluator.weights.average else LAST}

    def run(self, stop: threading.Event, poll_s: float = 5.0) -> None:
        """Standalone (no launcher to ask it): evaluate whenever the replay server has stored another
        `actor.eval_every_steps` agent rows (env steps plus one final row per episode)."""
        cfg, K = self.cfg, self.cfg.replay.shards
        clients = [ReplayClient(self.session, Keys(cfg.run.name).for_shard(i, K), self.built.spec) for i in range(K)]
        every, done = cfg.actor.eval_every_steps, 0
        while not stop.wait(poll_s):
            try:
                rows = sum(c.stats()["agent_rows_total"] for c in clients)  # every replay shard's
            except TimeoutError as e:
                log.warning("evaluator: %s", e)
                continue
            if rows // every > done:
                done = rows // every
                row = self.evaluate(rows, -1)
                log.info("eval @ %d rows: success %.0f%%, return %.1f", rows, 100 * row["success_rate"],
                         row["mean_return"])

    def close(self) -> None:
        self.health.undeclare()
        self.evaluator.weights.close()
        self.evaluator.close()
        self.http.close()
        close_session(self.session)
