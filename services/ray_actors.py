"""Ray actors that host the services: Ray places and restarts them, Zenoh carries their data.

Each actor builds its service from a config dict (how config crosses into Ray) and runs it in
a thread of its own, so the actor stays responsive to `stats()` and `stop()` calls. A rollout
actor starts collecting in its constructor: when Ray restarts a crashed one, it goes on by
itself, continuing its sequence numbers from the replay server's watermark.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

import ray

from common.config import config_from_dict
from common.metrics import Metrics
from common.service import tune_allocator

log = logging.getLogger("sesa.ray")


class _Threaded:
    def _start(self, target) -> None:
        self._stop = threading.Event()
        self._error: str | None = None

        def body():
            try:
                target(self._stop)
            except BaseException as e:  # reported through stats(); Ray logs the traceback
                self._error = f"{type(e).__name__}: {e}"
                log.exception("service thread died")
                raise

        self._thread = threading.Thread(target=body, daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 120.0) -> bool:
        self._stop.set()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def pid(self) -> int:
        return os.getpid()


@ray.remote
class ServiceActor(_Threaded):
    """Hosts `replay`, `learner` or `depth` (their `*Service` classes: `run(stop)` and `stats()`)."""

    def __init__(self, name: str, cfg: dict):
        logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {name} %(levelname)s %(message)s")
        tune_allocator()
        cfg = config_from_dict(cfg)
        if name == "replay":
            from services.replay.server import ReplayService as Service
        elif name == "learner":
            from services.learner.service import LearnerService as Service
        elif name == "depth":
            from services.depth.server import DepthService as Service
        else:
            raise ValueError(f"unknown service {name!r}")
        self.service = Service(cfg)
        self._start(self.service.run)

    def stats(self) -> dict:
        return {**self.service.stats(), "error": self._error}


@ray.remote
class RolloutActor(_Threaded):
    def __init__(self, cfg: dict, index: int, episode_log: str | None = None):
        from common.transport import Keys, open_session
        from common.spec import make_spec
        from services.actor.depth_source import make_depth_source
        from services.actor.rollout import RolloutWorker
        from services.actor.weights import WeightsListener
        from services.replay.client import ReplayClient, TransitionWriter

        cfg = config_from_dict(cfg)
        self.actor_id = f"actor-{index}"
        logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {self.actor_id} %(levelname)s %(message)s")
        keys, spec = Keys(cfg.run.name), make_spec(cfg.sim)
        self.session = open_session(cfg.transport)
        # Continue after what the replay server already stored: no duplicate, no skipped seq.
        next_seq = ReplayClient(self.session, keys, spec).watermark(self.actor_id) + 1
        writer = TransitionWriter(self.session, keys, spec, self.actor_id, next_seq=next_seq)
        metrics = Metrics("actor", self.actor_id)
        self.http = metrics.serve(cfg.metrics)
        if episode_log:
            Path(episode_log).parent.mkdir(parents=True, exist_ok=True)
        self.worker = RolloutWorker(cfg, self.actor_id, index, make_depth_source(cfg, self.session), writer,
                                    None, metrics, episode_log)
        self.worker.weights = WeightsListener(self.session, keys, spec, self.worker.policy, cfg.learner.variant,
                                              cfg.transport.max_message_bytes)
        self._start(self._loop)

    def _loop(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.worker.step()

    def stop(self, timeout_s: float = 120.0) -> bool:
        """Stop stepping, then wait until everything sent has been acknowledged."""
        stopped = super().stop(timeout_s)
        w = self.worker.writer
        return stopped and w.wait_acked(w.next_seq - 1, timeout_s)

    def stats(self) -> dict:
        return {**self.worker.stats(), "error": self._error, "pid": os.getpid(),
                "node": ray.get_runtime_context().get_node_id()}


@ray.remote
class EvaluatorActor:
    def __init__(self, cfg: dict, csv_path: str | None):
        from common.spec import make_spec
        from common.transport import Keys, open_session
        from services.actor.depth_source import make_depth_source
        from services.actor.evaluator import Evaluator
        from services.actor.weights import WeightsListener

        cfg = config_from_dict(cfg)
        self.session = open_session(cfg.transport)
        metrics = Metrics("evaluator", cfg.run.name)
        self.http = metrics.serve(cfg.metrics)
        self.evaluator = Evaluator(cfg, make_depth_source(cfg, self.session), None, csv_path, metrics)
        self.evaluator.weights = WeightsListener(self.session, Keys(cfg.run.name), make_spec(cfg.sim),
                                                 self.evaluator.policy, cfg.learner.variant,
                                                 cfg.transport.max_message_bytes)

    def evaluate(self, env_steps: int, updates: int) -> dict:
        return self.evaluator.evaluate(env_steps, updates)
