"""`sesa bench scale`: the per-operation costs of replay shards, depth servers and the router, K=1 vs K=2."""

from __future__ import annotations

import argparse
import json

from common.config import Config, ConfigError

from ..common import config_args


def _ks(text: str) -> tuple[int, ...]:
    try:
        ks = tuple(int(k) for k in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of shard counts, e.g. 1,2") from None
    if not ks or min(ks) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: every shard count must be >= 1")
    return ks


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("scale", help="the real replay shards, depth servers and router as processes, with stub "
                              "actors and a stub learner: batches/s per K, CPU seconds per operation, what saturates "
                              "first; then the depth pipeline's figures. Logs in runs/bench-scale/")
    p.add_argument("--shards", type=_ks, default=(1, 2), help="the K measured, comma-separated: K replay shards and "
                   "K depth servers each; the costs are the first K's")
    p.add_argument("--actors", type=int, default=4, help="N stub actors, a process each")
    p.add_argument("--steps", type=int, default=200, help="steps of each stub actor (one depth query of --envs "
                   "frames and --envs rows each)")
    p.add_argument("--envs", type=int, default=8, help="synthetic frames (and rows) of a stub actor's step")
    p.add_argument("--rate", type=float, default=0.0, help="steps/s of each stub actor (0: as fast as it goes)")
    p.add_argument("--updates", type=int, default=200, help="updates of the stub learner (each one batch of "
                   "learner.batch_size and its priorities)")
    p.add_argument("--update-ms", type=float, default=4.0, help="the stub learner's time per update (4: a GPU's)")
    p.add_argument("--repeats", type=int, default=3, help="measurements of each K, alternating; medians reported")
    p.add_argument("--pipeline-envs", type=int, default=16, help="`sesa bench pipeline --envs`")
    p.add_argument("--pipeline-groups", type=int, default=4, help="`sesa bench pipeline --groups` (G)")
    p.add_argument("--pipeline-latency-ms", type=float, default=20.0, help="`sesa bench pipeline --latency-ms` (L)")
    p.add_argument("--pipeline-steps", type=int, default=10, help="`sesa bench pipeline --steps`")
    p.add_argument("--pipeline-repeats", type=int, default=9, help="`sesa bench pipeline --repeats`")
    config_args(p)


def run(args: argparse.Namespace, cfg: Config) -> int:
    from services.bench.scale import run_scale_bench

    for name in ("actors", "steps", "envs", "updates", "repeats", "pipeline_envs", "pipeline_steps",
                 "pipeline_repeats"):
        if getattr(args, name) < 1:
            raise ConfigError(f"sesa bench scale: --{name.replace('_', '-')} must be >= 1")
    if args.steps * args.envs < cfg.actor.chunk_rows:
        raise ConfigError(f"sesa bench scale: --steps x --envs ({args.steps * args.envs}) is under one chunk "
                          f"(actor.chunk_rows={cfg.actor.chunk_rows}): the actors would insert nothing")
    if args.update_ms <= 0:
        raise ConfigError("sesa bench scale: --update-ms must be > 0 (the learner's updates/s is 1000 / it)")
    if cfg.replay.samples_per_insert <= 0:
        raise ConfigError("sesa bench scale: replay.samples_per_insert must be > 0: the learner's need of inserts "
                          "(what saturates first) is its samples over it")
    from services.bench.pipeline import bench_config

    bench_config(cfg, args.pipeline_envs, args.pipeline_groups)  # a G the envs cannot make refused before the runs
    pipeline = {"envs": args.pipeline_envs, "groups": args.pipeline_groups, "latency_ms": args.pipeline_latency_ms,
                "steps": args.pipeline_steps, "repeats": args.pipeline_repeats}
    res = run_scale_bench(cfg, shards=args.shards, actors=args.actors, steps=args.steps, envs=args.envs,
                          rate=args.rate, updates=args.updates, update_ms=args.update_ms, repeats=args.repeats,
                          pipeline=pipeline)
    print(f"saturates first: {res['saturates_first']} (cores needed: "
          + ", ".join(f"{k} {v:.2f}" for k, v in res["demand_cores"].items()) + f"); {res['lost_rows']} rows lost")
    print(json.dumps(res))
    return 0
