"""The learner service: pull batches, update, send priorities, broadcast weights, checkpoint.

    python -m services.learner [--preset NAME] [section.key=value ...]

The loop reads a `BatchSource` (the Zenoh replay client with prefetching in production, an
in-process table in tests), so the update never waits when a batch is ready. Weights go out
on `learner/weights` as a wire `weights` message whose `version` is the update step (monotonic
across restarts, since the step is checkpointed). Checkpoints are written every
`learner.checkpoint_every` updates and on SIGTERM; on start the newest good one is restored.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np
import torch
import zenoh

from common import metrics as M
from common.config import Config
from common.spec import make_spec
from common.transport import Keys, open_session, reliable_publisher, weights_key
from common.wire import encode, make_schemas, seal
from services.learner.checkpoint import restore_latest, save_checkpoint
from services.learner.sac import LearnerState, StageTimer, batch_from_wire, export_policy, make_learner_state, update
from services.replay.client import Prefetcher, ReplayClient

log = logging.getLogger("sesa.learner")


class BatchSource:
    """Batches from a replay client (Zenoh or in-process), `depth` sample queries kept in flight."""

    def __init__(self, client, batch_size: int, depth: int):
        self.client = client
        self.prefetch = Prefetcher(client, batch_size, depth=depth)

    def next_batch(self, timeout_s: float) -> dict[str, np.ndarray]:
        return self.prefetch.get(timeout_s)

    def update_priorities(self, keys: np.ndarray, priorities: np.ndarray) -> None:
        self.client.update_priorities(keys, priorities)

    def close(self) -> None:
        self.prefetch.close()


class WeightPublisher:
    def __init__(self, session: zenoh.Session, cfg: Config):
        self.schema = make_schemas(make_spec(cfg.sim))["weights"]
        self.variant, self.key = cfg.learner.variant, weights_key(cfg.transport)
        self.pub = reliable_publisher(session, Keys(cfg.run.name).weights)

    def publish(self, state: LearnerState) -> int:
        raw = encode(self.schema, {"version": state.step, "variant": self.variant, "params": export_policy(state)})
        self.pub.put(raw if self.key is None else seal(raw, self.key))  # signed: actors drop what does not verify
        return state.step


def checkpoint_dir(cfg: Config) -> Path:
    return Path(cfg.learner.checkpoint_dir or Path(cfg.run.dir) / cfg.run.name / "learner")


class Learner:
    """The loop, transport-free: a `BatchSource` in, a `publish(state)` callable out."""

    def __init__(self, cfg: Config, source: BatchSource, publish, metrics: M.Metrics | None = None):
        self.cfg, self.source, self.publish = cfg, source, publish
        self.metrics = metrics or M.Metrics("learner", cfg.run.name, run=cfg.run.name)
        if cfg.learner.threads:
            torch.set_num_threads(cfg.learner.threads)
        self.state = make_learner_state(make_spec(cfg.sim), cfg.learner, seed=cfg.run.seed)
        self.timer = StageTimer(self.state.runtime.device)
        path, _ = restore_latest(checkpoint_dir(cfg), self.state)
        self.resumed_from = path
        if path:
            log.info("resumed from %s at update %d", path, self.state.step)
        self.version = -1

    def checkpoint(self) -> Path:
        path = save_checkpoint(checkpoint_dir(self.cfg), self.state)
        log.info("checkpoint %s", path)
        return path

    def step(self, timeout_s: float = 5.0) -> dict | None:
        """One update from the next batch; None when no batch came within `timeout_s`."""
        t0 = time.perf_counter()
        try:
            fields = self.source.next_batch(timeout_s)
        except TimeoutError as e:
            log.warning("no batch: %s", e)
            return None
        self.metrics(M.LEARNER_BATCH_WAIT).observe(time.perf_counter() - t0)
        batch = batch_from_wire(fields, self.state.runtime.device)
        self.state, out, priorities = update(self.state, batch, self.timer)
        for stage, seconds in self.timer.seconds.items():
            self.metrics(M.LEARNER_STAGE_SECONDS, stage=stage).inc(seconds)
        self.timer.seconds.clear()
        if priorities is None:
            self.metrics(M.LEARNER_SKIPPED).inc()
        else:
            self.source.update_priorities(fields["key"], priorities)
            self.metrics(M.LEARNER_UPDATES).inc()
        if priorities is not None:
            for loss in ("critic", "actor", "alpha"):
                self.metrics(M.LEARNER_LOSS, loss=loss).set(out[f"loss_{loss}"])
            self.metrics(M.LEARNER_ALPHA).set(out["alpha"])
            self.metrics(M.LEARNER_ENTROPY).set(out["entropy"])
        cfg = self.cfg.learner
        if self.state.step % cfg.publish_every == 0 and self.state.step != self.version:
            self.version = self.publish(self.state)
            self.metrics(M.LEARNER_WEIGHT_VERSION).set(self.version)
        if cfg.checkpoint_every and self.state.step % cfg.checkpoint_every == 0 and priorities is not None:
            self.checkpoint()
        return out

    def run(self, stop: threading.Event) -> None:
        """Until `stop` or `learner.max_updates`; always leaves a checkpoint behind."""
        limit = self.cfg.learner.max_updates
        try:
            while not stop.is_set() and (limit == 0 or self.state.step < limit):
                self.step()
        finally:
            self.checkpoint()


class LearnerService:
    """The whole service: Zenoh session, replay client with prefetching, learner, /metrics."""

    def __init__(self, cfg: Config):
        self.metrics = M.Metrics("learner", cfg.run.name, run=cfg.run.name)
        self.http = self.metrics.serve(cfg.metrics)
        log.info("metrics at %s", self.http.url)
        self.session = open_session(cfg.transport)
        client = ReplayClient(self.session, Keys(cfg.run.name), make_spec(cfg.sim))
        self.source = BatchSource(client, cfg.learner.batch_size, cfg.learner.prefetch)
        self.learner = Learner(cfg, self.source, WeightPublisher(self.session, cfg).publish, self.metrics)
        log.info("learner %s on %s, step %d", cfg.learner.variant, self.learner.state.runtime.describe(),
                 self.learner.state.step)

    def stats(self) -> dict:
        st = self.learner.state
        return {"updates": st.step, "skipped": st.skipped, "weight_version": self.learner.version,
                "alpha": st.alpha}

    def run(self, stop: threading.Event) -> None:
        try:
            self.learner.run(stop)
        finally:
            self.source.close()
            self.session.close()
            self.http.close()


def serve(cfg: Config, stop: threading.Event) -> None:
    LearnerService(cfg).run(stop)
