"""`sesa bench collect`: the same rollout work as one single-process loop and as the pipeline.

Single process: one `RolloutWorker` stepping all `actor.actors x actor.envs_per_actor` envs,
writing into an in-process replay server. Distributed: the run's Ray actors (replay + the
rollout actors, no learner) over Zenoh. Both for `seconds` of wall time on the same cores,
after a warm-up; env steps/s for each and the ratio.
"""

from __future__ import annotations

import dataclasses
import time

from common.config import Config
from common.spec import make_spec
from common.sim.wrappers import OracleDepth
from services.actor.rollout import RolloutWorker
from services.replay.client import LocalTransitionWriter
from services.replay.server import ReplayServer
from services.replay.table import Table


def bench_single(cfg: Config, seconds: float) -> float:
    one = dataclasses.replace(cfg, actor=dataclasses.replace(
        cfg.actor, envs_per_actor=cfg.actor.actors * cfg.actor.envs_per_actor))
    server = ReplayServer(one, Table(make_spec(one.sim), one.replay))
    if one.sim.depth_source != "oracle":
        raise ValueError("sesa bench collect compares the rollout loop itself: use sim.depth_source=oracle")
    worker = RolloutWorker(one, "single", 0, OracleDepth(), LocalTransitionWriter(server, "single"))
    for _ in range(20):  # warm-up: first forward passes, first resets
        worker.step()
    start, t0 = worker.env_steps, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        worker.step()
    rate = (worker.env_steps - start) / (time.perf_counter() - t0)
    worker.close()
    return rate


def bench_distributed(cfg: Config, seconds: float) -> float:
    import ray

    from services.launcher import init_ray, start_router
    from services.ray_actors import RolloutActor, ServiceActor
    from common.config import to_dict

    router, transport = start_router(cfg)
    cfg = dataclasses.replace(cfg, transport=transport)
    init_ray(cfg)
    try:
        d = to_dict(cfg)
        replay = ServiceActor.remote("replay", d)
        ray.get(replay.stats.remote())
        actors = [RolloutActor.remote(d, i) for i in range(cfg.actor.actors)]
        ray.get([a.stats.remote() for a in actors])
        time.sleep(2.0)  # warm-up
        s0 = sum(st["env_steps"] for st in ray.get([a.stats.remote() for a in actors]))
        t0 = time.perf_counter()
        time.sleep(seconds)
        s1 = sum(st["env_steps"] for st in ray.get([a.stats.remote() for a in actors]))
        rate = (s1 - s0) / (time.perf_counter() - t0)
        ray.get([a.stop.remote() for a in actors])
        ray.get(replay.stop.remote())
        return rate
    finally:
        ray.shutdown()
        router.close()


def run_collect_bench(cfg: Config, seconds: float = 20.0) -> dict:
    # No learner in this bench, so no rate limit, and no snapshots: only collection is measured.
    cfg = dataclasses.replace(cfg, replay=dataclasses.replace(cfg.replay, samples_per_insert=0.0,
                                                              snapshot_every_s=0.0, expert_dir=""))
    single = bench_single(cfg, seconds)
    distributed = bench_distributed(cfg, seconds)
    return {"actors": cfg.actor.actors, "envs_per_actor": cfg.actor.envs_per_actor,
            "image_size": cfg.sim.image_size, "seconds": seconds,
            "single_process_steps_per_s": single, "distributed_steps_per_s": distributed,
            "ratio": distributed / single}
