"""`sesa bench pipeline`: an actor's envs in G groups (actor.depth_pipeline) against the blocking loop."""

from __future__ import annotations

import argparse
import json

from common.config import Config
from services.bench.names import PIPELINE_STEPS

from ..common import config_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("pipeline", help="one actor's s/step in G groups vs the blocking loop against a stub "
                              "depth server of fixed latency: C, L, G, speedup and of_ideal")
    p.add_argument("--envs", type=int, default=16, help="envs of the actor")
    p.add_argument("--groups", type=int, default=4, help="G, the groups of the pipelined loop")
    p.add_argument("--latency-ms", type=float, default=20.0, help="L, the stub depth server's reply latency")
    p.add_argument("--steps", type=int, default=PIPELINE_STEPS, help="steps of every env per measurement (each "
                   "ends by draining the pipeline, which a run does once: enough steps make that what a run sees)")
    p.add_argument("--repeats", type=int, default=9, help="measurements of each loop, alternating; medians reported")
    config_args(p)


def run(args: argparse.Namespace, cfg: Config) -> int:
    from services.bench.pipeline import run_pipeline_bench

    res = run_pipeline_bench(cfg, envs=args.envs, groups=args.groups, latency_ms=args.latency_ms, steps=args.steps,
                             repeats=args.repeats)
    print(f"C {res['C_ms']:.1f} ms, L {res['L_ms']:.0f} ms, G {res['G']}: speedup {res['speedup']:.2f}x of an ideal "
          f"{res['ideal']:.2f}x ({100 * res['of_ideal']:.0f}%)")
    print(json.dumps(res))
    return 0
