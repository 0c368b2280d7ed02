"""Ray actors that host the services: Ray places and restarts them, Zenoh carries their data.

Each actor builds its service from a config dict (how config crosses into Ray) and runs it in
a thread of its own, so the actor stays responsive to `stats()` and `stop()` calls. A rollout
actor starts collecting in its constructor: when Ray restarts a crashed one, it goes on by
itself, continuing its sequence numbers from the replay server's watermark.

`remote(cls, instance)` makes the Ray actor class of one instance: Ray titles a worker process
`ray::<class name>` (what `ps`, `top` and Ray's own tools show), so each instance gets a class of
its own named after it (`replay`, `learner`, `depth`, `actor-0`, `evaluator`), short enough for the
15 characters of a process's `comm`; its Ray actor name adds the run (`<run>-<instance>`).
"""

from __future__ import annotations

import logging
import os
import threading

import ray

from common.config import config_from_dict
from services.run.routers import node_config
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

    def __repr__(self) -> str:  # Ray's log prefix and `ray list actors`' repr_name
        return type(self).__name__

    def pid(self) -> int:
        return os.getpid()


class ServiceActor(_Threaded):
    """Hosts `replay`, `learner` or `depth` (their `*Service` classes: `run(stop)` and `stats()`)."""

    def __init__(self, name: str, cfg: dict, index: int = 0):
        """`index`: which depth server (depth.servers) a `depth` one is."""
        logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {name} %(levelname)s %(message)s")
        tune_allocator()
        cfg = node_config(config_from_dict(cfg))
        if name == "replay":
            from services.replay.server import ReplayService as Service
        elif name == "learner":
            from services.learner.service import LearnerService as Service
        elif name == "depth":
            from services.depth.server import DepthService as Service
        else:
            raise ValueError(f"unknown service {name!r}")
        self.service = Service(cfg, index) if name == "depth" else Service(cfg)
        self._start(self.service.run)

    def stats(self) -> dict:
        return {**self.service.stats(), "error": self._error}

    def drain(self) -> None:
        """The replay service admits every insert from now on (see ReplayService.drain)."""
        self.service.drain()


class RolloutActor(_Threaded):
    def __init__(self, cfg: dict, index: int, episode_log: str | None = None):
        from services.actor.process import RolloutProcess, actor_id

        logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {actor_id(index)} %(levelname)s %(message)s")
        self.rollout = RolloutProcess(node_config(config_from_dict(cfg)), index, episode_log)
        self.worker = self.rollout.worker
        # the router its session reached (the one of its node, services/run/routers.py); kept: gone at close
        self.router = ",".join(str(z) for z in self.rollout.session.info.routers_zid())
        self._start(self.rollout.run)

    def stop(self, timeout_s: float = 120.0) -> bool:
        """Stop stepping, wait until everything sent has been acknowledged, then close (its /metrics
        target file goes with it)."""
        stopped = super().stop(timeout_s) and self.rollout.drain(timeout_s)
        if stopped:
            self.rollout.close()
        return stopped

    def stats(self) -> dict:
        return {**self.worker.stats(), "error": self._error, "pid": os.getpid(),
                "node": ray.get_runtime_context().get_node_id(), "router": self.router}


class EvaluatorActor:
    def __init__(self, cfg: dict, csv_path: str | None):
        from services.actor.process import EvaluatorProcess

        self.process = EvaluatorProcess(node_config(config_from_dict(cfg)), csv_path)

    def evaluate(self, env_steps: int, updates: int, **kwargs) -> dict:
        return self.process.evaluate(env_steps, updates, **kwargs)

    def close(self) -> None:
        self.process.close()

    def pid(self) -> int:
        return os.getpid()

    def __repr__(self) -> str:
        return type(self).__name__


def remote(cls: type, instance: str, run: str, name: str = "", **options):
    """The Ray actor class for one `instance` of `cls` (ServiceActor, RolloutActor, EvaluatorActor,
    RouterActor), named after it, with `options` (restarts, resources) and the Ray actor name `name`
    (default `<run>-<instance>`)."""
    named = type(instance, (cls,), {"__qualname__": instance, "__module__": cls.__module__})
    return ray.remote(named).options(name=name or f"{run}-{instance}", **options)
