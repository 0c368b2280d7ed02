"""`sesa eval`: a driver on a held-out suite, alone or paired against a second one on the same episodes."""

from __future__ import annotations

import argparse
import json
import os

from common.config import Config, ConfigError
from common.suites import SPLITS, SUITES, TEST, VALIDATION

from .common import config_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("eval", help="a driver (a checkpoint's or exported policy, or the reactive controller) "
                              "on a held-out suite: rates with Wilson 95%% intervals, SPL; paired against a second "
                              "driver")
    _driver_args(p)
    p.add_argument("--against", help="a second driver on the same episodes (a checkpoint, a policy file, "
                   "'shipped' or 'reactive'; never shielded): its figures, the paired success difference with "
                   "its interval, and the verdict on both outcomes (criterion: ahead, level or behind, "
                   "docs/results.md)")
    p.add_argument("--suite", default="standard", choices=tuple(SUITES), help="held-out episodes: " +
                   "; ".join(f"{s.name}: {s.help}" for s in SUITES.values()))
    p.add_argument("--episodes", type=int, default=100, help="the first N episodes of the suite's --split")
    p.add_argument("--split", default=VALIDATION, choices=tuple(SPLITS), help="whose first N episodes: " +
                   "; ".join(f"{k}: {sp.help}" for k, sp in SPLITS.items()))
    p.add_argument("--protocol", metavar="FILE", help="the protocol the episodes are driven under (e.g. "
                   "docs/protocol/NAME.md), committed in the project's git history and unmodified in the work tree; "
                   "its path and last commit go into the JSON and every --out row; needed for --split test")
    _driving_args(p)
    p.add_argument("--workers", type=int, metavar="N", help="processes driving the episodes, each with its env, "
                   "depth model and drivers, one torch thread each: the rows and the JSON the same as one gives "
                   "(default: the cores this process may use; 1: one after another in this process)")
    p.add_argument("--out", help="a CSV file for one row per driver and episode")
    p.add_argument("--video", metavar="DIR", help="an MP4 per driver and episode in DIR: the top-down map with the "
                   "path, the camera frame, the depth the driver saw, the action")
    config_args(p)
    p.set_defaults(func=run)


def _driver_args(p: argparse.ArgumentParser) -> None:
    """The first driver, one of four kinds; or two episodes files to pair, with nothing driven."""
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", help="a ckpt-*.sesa file written by the learner: the moving average of its "
                       "policy's weights where it keeps one (learner.policy_ema_decay), else its last; CKPT@last: "
                       "its last weights (also for --against)")
    which.add_argument("--policy", help="a policy file written by `sesa export-policy` (its .json card beside it), "
                       "or 'shipped': the policy the project trained (services/policy/shipped/)")
    which.add_argument("--paired", nargs=2, metavar=("FIRST", "SECOND"), help="pair two episodes files already "
                       "written (`sesa eval --out`, or two runs' final_episodes.csv; any two configs, e.g. frame "
                       "stacks) on the episodes both hold: each one's rates, the paired success difference and the "
                       "criterion's verdict; runs nothing. FILE@DRIVER takes that driver's rows of a file of two "
                       "(e.g. @reactive), else its first driver's")
    which.add_argument("--pooled", nargs="+", metavar="FILE", help="several seeds' paired episodes files already "
                       "written (each `sesa eval --against REFERENCE --out FILE`), the same episodes under the same "
                       "protocol: each seed's figures and verdict, and the criterion over the seeds (hierarchical "
                       "bootstrap: seeds resampled, then episodes); runs nothing")
    which.add_argument("--driver", choices=("reactive",), help="reactive: the reactive controller on the camera, "
                       "through the depth model (the renderer's depth with sim.depth_source=oracle)")


def _driving_args(p: argparse.ArgumentParser) -> None:
    """How the first driver drives: shielded, choosing by its critic, with another scan memory."""
    p.add_argument("--shield", action="store_true", help="every action of the first driver passes the reactive "
                   "controller's safety layer, which replaces one whose arc would hit the camera's scan (reactive.*)")
    p.add_argument("--critic-choice", type=int, metavar="K", help="--checkpoint's driver drives the action its "
                   "critic rates highest among the policy's mean and K samples around it (fixed noise: "
                   "deterministic; 0 = the mean alone; default: actor.critic_choice, for --against's too)")
    p.add_argument("--untrained-memory", action="store_true", help="drive a policy file with this config's scan "
                   "memory (sim.memory_keep_m, ...) where its card says it was trained with another: an experiment; "
                   "the JSON's memory_trained says what it was trained with")


def run(args: argparse.Namespace, cfg: Config) -> int:
    from services.evaluation.runner import evaluate_suite, make_driver
    from services.evaluation.summary import paired_runs, pooled_runs

    if args.paired or args.pooled:  # episodes files written before: nothing is run
        print(json.dumps(paired_runs(*args.paired) if args.paired else pooled_runs(args.pooled)))
        return 0
    protocol = _protocol(args)
    kind, spec = next((k, v) for k, v in (("checkpoint", args.checkpoint), ("policy", args.policy),
                                          ("reactive", args.driver)) if v)
    drivers = [make_driver(cfg, spec, kind, args.shield, args.untrained_memory, args.critic_choice)] + \
        ([make_driver(cfg, args.against, untrained_memory=args.untrained_memory)] if args.against else [])
    workers = cores() if args.workers is None else args.workers
    print(json.dumps(evaluate_suite(cfg, drivers, args.suite, args.episodes, args.out, args.video, args.split,
                                    protocol, workers=workers)))
    return 0


def _protocol(args: argparse.Namespace):
    """--protocol checked to be committed and unmodified (before anything is driven); --split test needs one."""
    from common.protocol import committed_protocol

    if args.protocol is None:
        if args.split == TEST:
            raise ConfigError("--split test needs --protocol FILE: a protocol committed before any test episode is "
                              "driven (docs/results.md)")
        return None
    return committed_protocol(args.protocol)


def cores() -> int:
    """The cores this process may run on (its affinity: a container's or taskset's share, not the host's)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
