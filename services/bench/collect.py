"""`sesa bench collect`: the same rollout work as one single-process loop and as the pipeline.

Single process: one `RolloutWorker` stepping all `actor.actors x actor.envs_per_actor` envs,
writing into an in-process replay server; with sim.depth_source=model its depth maps come
from the depth server's own predict function called in-process (`make_predict`: the same
model, runtime resolution, thread count and millimetre rounding), with oracle from the
renderer. Distributed: what `sesa train` runs, less the learner and the evaluator: the replay
server, the depth server (sim.depth_source=model) and the rollout actors as Ray actors, the
actors asking the batched depth server over Zenoh. So the two sides differ only in
distribution. Both for `seconds` of wall time on the same cores, after a warm-up; env steps/s
for each and the ratio. A configuration the bench cannot measure is refused up front
(`check_collect_bench`, a `ConfigError` naming the field).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import tempfile
import time

import numpy as np

from common.config import Config, ConfigError
from common.sim.wrappers import DepthSource, OracleDepth
from common.spec import make_spec, quantize_depth
from services.actor.worker import worker_from
from services.bench.children import print_ray_logs
from services.replay.client import LocalTransitionWriter
from services.replay.server import server_from
from services.replay.table import Table

WARMUP_STEPS = 20   # single process: first forward passes, first resets
WARMUP_S = 2.0      # distributed: the same, in every actor, and the depth server's first batches


class InProcessDepth(DepthSource):
    """The depth server's model without the server: no batcher, no wire, no Zenoh.

    `make_predict` is what the server runs, so the maps are the served ones to the millimetre.
    Its torch threads are the server's (depth.server_threads; 0 is torch's default, which in a
    Ray worker is one): set around each call, since the rollout worker pins its own to one.
    """

    def __init__(self, cfg: Config):
        from services.depth.server import make_predict

        self._predict, self.needs_truth, self.what = make_predict(cfg)
        self.threads = 0 if self.needs_truth else cfg.depth.server_threads or 1  # the oracle runs no torch

    def predict_mm(self, rgb: np.ndarray, true_depth: np.ndarray | None = None) -> np.ndarray:
        truth = quantize_depth(true_depth) if self.needs_truth else None  # the oracle server is sent mm
        with _torch_threads(self.threads):
            return self._predict(rgb, truth)


@contextlib.contextmanager
def _torch_threads(n: int):
    """torch's intra-op threads at `n` for the block (0: leave them); a no-op when already there."""
    import torch

    before = torch.get_num_threads()
    if not n or n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def check_collect_bench(cfg: Config, seconds: float) -> None:
    """Refuse, in one line naming the field, what this bench cannot measure."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise ConfigError(f"--seconds={seconds}: the measured seconds of each side must be > 0")
    address = cfg.train.ray_address or os.environ.get("RAY_ADDRESS", "")
    if address:  # a cluster's cores against this machine's would not compare the same work
        raise ConfigError(f"train.ray_address={address!r} (or RAY_ADDRESS): sesa bench collect runs both sides "
                          "on this machine's cores; leave it empty")
    if cfg.metrics.port:  # every process of the pipeline serves /metrics, all on this machine
        n = cfg.actor.actors + 1 + (cfg.sim.depth_source == "model")  # the actors, replay, depth
        raise ConfigError(f"metrics.port={cfg.metrics.port}: sesa bench collect runs {n} "
                          "processes with /metrics on one machine; use metrics.port=0 (a free port each)")
    if cfg.sim.depth_source == "model" and cfg.depth.model != "oracle":
        from common.runtime import resolve_runtime

        try:  # both sides run the model on it: a device or precision this machine lacks stops both
            resolve_runtime(cfg.depth.device, cfg.depth.precision, cfg.depth.memory_format, what="depth")
        except RuntimeError as e:
            raise ConfigError(str(e)) from None


def _bench_config(cfg: Config, scratch: str) -> Config:
    """No learner in this bench, so no rate limit, no expert seed, no snapshots: only collection is
    measured. The replay's write-ahead log stays on as in a run, in a scratch directory (never the
    run's, whose snapshot it would restore and overwrite); no Prometheus target files."""
    from services.run.launcher import resolve_paths

    cfg = resolve_paths(cfg)  # absolute paths (transport files): Ray's workers need not share our cwd
    return dataclasses.replace(
        cfg, replay=dataclasses.replace(cfg.replay, samples_per_insert=0.0, snapshot_every_s=0.0, expert_dir="",
                                        snapshot_dir=scratch),
        metrics=dataclasses.replace(cfg.metrics, sd_dir=""))


def bench_single(cfg: Config, seconds: float) -> tuple[float, str]:
    """(env steps/s, what made the depth maps) of one process stepping every env."""
    one = dataclasses.replace(cfg, actor=dataclasses.replace(
        cfg.actor, envs_per_actor=cfg.actor.actors * cfg.actor.envs_per_actor))
    server = server_from(one, Table(make_spec(one.sim), one.replay))
    depth = InProcessDepth(one) if one.sim.depth_source == "model" else OracleDepth()
    what = depth.what if isinstance(depth, InProcessDepth) else "renderer depth in the actors (no depth server)"
    worker = worker_from(one, "single", 0, depth, LocalTransitionWriter(server, "single"))
    for _ in range(WARMUP_STEPS):
        worker.step()
    start, t0 = worker.env_steps, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        worker.step()
    rate = (worker.env_steps - start) / (time.perf_counter() - t0)
    worker.close()
    return rate, what


def _check(name: str, stats: dict) -> dict:
    if stats.get("error"):
        raise RuntimeError(f"{name} failed: {stats['error']}")
    return stats


def bench_distributed(cfg: Config, seconds: float) -> tuple[float, dict | None]:
    """(env steps/s over all rollout actors, the depth server's counts over the window or None)."""
    import ray

    from common.config import to_dict
    from services.run.launcher import init_ray
    from services.run.ray_actors import RolloutActor, ServiceActor, remote
    from services.run.routers import start_routers

    init_ray(cfg)
    print_ray_logs()
    try:
        cfg = start_routers(cfg)[1]  # as `sesa train` runs them: a router per node, off this process
        d, name = to_dict(cfg), cfg.run.name
        replay = remote(ServiceActor, "replay", name).remote("replay", d)
        _check("replay", ray.get(replay.stats.remote()))
        depth = None
        if cfg.sim.depth_source == "model":  # as `sesa train` starts it: serving before any actor asks
            depth = remote(ServiceActor, "depth", name).remote("depth", d)
            _check("depth", ray.get(depth.stats.remote()))
        actors = [remote(RolloutActor, f"actor-{i}", name).remote(d, i) for i in range(cfg.actor.actors)]

        def sample() -> tuple[int, dict | None]:
            steps = sum(_check(f"actor-{i}", st)["env_steps"]
                        for i, st in enumerate(ray.get([a.stats.remote() for a in actors])))
            return steps, None if depth is None else _check("depth", ray.get(depth.stats.remote()))

        sample()
        time.sleep(WARMUP_S)
        (s0, d0), t0 = sample(), time.perf_counter()
        time.sleep(seconds)
        s1, d1 = sample()
        rate = (s1 - s0) / (time.perf_counter() - t0)
        ray.get([a.stop.remote() for a in actors])
        if depth is not None:
            ray.get(depth.stop.remote())
        ray.get(replay.stop.remote())
        served = None
        if d0 is not None:
            delta = {k: d1[k] - d0[k] for k in ("requests", "frames", "batches", "busy")}
            # beside the actors' env steps of the same window: each step is one frame served (resets add some)
            served = {**delta, "mean_batch_frames": delta["frames"] / max(1, delta["batches"]), "env_steps": s1 - s0}
        return rate, served
    finally:
        ray.shutdown()


def run_collect_bench(cfg: Config, seconds: float = 20.0) -> dict:
    check_collect_bench(cfg, seconds)
    with tempfile.TemporaryDirectory(prefix="sesa-bench-collect-") as scratch:
        cfg = _bench_config(cfg, scratch)
        single, what = bench_single(cfg, seconds)
        distributed, served = bench_distributed(cfg, seconds)
    return {"actors": cfg.actor.actors, "envs_per_actor": cfg.actor.envs_per_actor,
            "image_size": cfg.sim.image_size, "depth_source": cfg.sim.depth_source, "depth": what,
            "seconds": seconds, "single_process_steps_per_s": single, "distributed_steps_per_s": distributed,
            "ratio": distributed / single, "depth_server": served}
