"""`sesa bench gpu`: learner updates/s (fp32, bf16, compiled; batch 256) and depth frames/s on a CUDA device."""

from __future__ import annotations

import argparse
import json
import sys

from common.config import Config

from ..common import config_args

NO_CUDA_EXIT = 2  # measured nothing: no CUDA device (deploy/gpu-check.sh passes it on)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("gpu", help="on a CUDA device: learner updates/s at batch 256, fp32 vs bf16 vs "
                              "compiled, and depth server frames/s, the card named, as one JSON line (use "
                              "--preset paper for the paper's size); without one, exit 2 saying so")
    p.add_argument("--updates", type=int, default=20, help="updates per learner measurement")
    p.add_argument("--repeats", type=int, default=5, help="learner measurements per mode; medians")
    p.add_argument("--depth-seconds", type=float, default=5.0, help="seconds of the depth server's closed loop")
    config_args(p)


def run(args: argparse.Namespace, cfg: Config) -> int:
    from services.bench.gpu import NoCudaDevice, run_gpu_check

    try:
        res = run_gpu_check(cfg, args.updates, args.repeats, args.depth_seconds,
                            log=lambda line: print(line, file=sys.stderr))
    except NoCudaDevice as e:
        print(f"sesa bench gpu: {e}", file=sys.stderr)
        print(json.dumps({"device": None, "error": str(e)}))
        return NO_CUDA_EXIT
    print(json.dumps(res))
    return 0
