"""`sesa bench`: the benchmarks, a module each; every one prints its figures as a JSON line last."""

from __future__ import annotations

import argparse

from common.config import Config

from . import chaos, collect, commits, depth, env, fuzz, gpu, learner, pipeline, policy, replay, robot, scale, stall

# in the order `sesa bench --help` lists them; each module's name is its subcommand's
BENCHES = (env, collect, policy, replay, learner, commits, depth, pipeline, scale, fuzz, chaos, robot, stall, gpu)


def _name(module) -> str:
    return module.__name__.rpartition(".")[2]


def register(subparsers: argparse._SubParsersAction) -> None:
    bench = subparsers.add_parser("bench", help="benchmarks; each prints its figures as a JSON line last")
    bsub = bench.add_subparsers(dest="bench", required=True)
    for module in BENCHES:
        module.register(bsub)
    bench.set_defaults(func=run)


def run(args: argparse.Namespace, cfg: Config) -> int:
    return next(m for m in BENCHES if _name(m) == args.bench).run(args, cfg)
