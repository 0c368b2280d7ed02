"""`sesa export-policy`: a checkpoint's policy, or an ensemble of exported ones, as a file for a robot."""

from __future__ import annotations

import argparse
import json

from common.config import Config
from common.spec import EXPORT_FORMATS

from .common import config_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("export-policy", help="a checkpoint's deterministic policy as an ONNX or TorchScript "
                              "file (depth stack + P_t -> action and twist) with a JSON card, for a robot; or an "
                              "ensemble of exported ONNX policies as one")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--checkpoint", help="a ckpt-*.sesa file written by the learner: the moving "
                       "average of its policy's weights where it keeps one (learner.policy_ema_decay), else its last "
                       "(the card's `weights` says which)")
    which.add_argument("--ensemble", nargs="+", metavar="FILE", help="two or more ONNX policy files exported from "
                       "one config (e.g. its seeds; 'shipped' counts): one ONNX policy whose action is the mean of "
                       "theirs, or one member's (--combine; --format onnx)")
    p.add_argument("--combine", help="an ensemble's action (with --ensemble only): mean (default): the "
                   "mean of its members'; medoid: the action of the member nearest the others (3 or more members)")
    p.add_argument("--critic-choice", type=int, metavar="K", help="the checkpoint's critic goes into the file "
                   "and chooses the action it rates highest among the policy's mean and K samples around it (as "
                   "`sesa eval --critic-choice K`; 0 = the mean alone; default: actor.critic_choice)")
    p.add_argument("--protocol", metavar="FILE", help="the committed protocol the checkpoint's run was picked under "
                   "(e.g. docs/protocol/v1.md): the card names it and carries its config_sha256 and the run's "
                   "resolved config (its config.yaml, which then replaces --preset and overrides)")
    p.add_argument("--format", required=True, choices=EXPORT_FORMATS, help="file format to write")
    p.add_argument("--out", required=True, help="file to write (atomically); the card goes to OUT.json")
    config_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace, cfg: Config) -> int:
    from services.policy.export import export_ensemble, export_policy
    from services.policy.load import PolicyExportError

    if args.ensemble:
        if args.format != "onnx":
            raise PolicyExportError(f"--ensemble writes ONNX, not {args.format} (--format onnx)")
        if args.protocol:
            raise PolicyExportError("--protocol names one run's policy, picked under it (--checkpoint), not an ensemble")
        if args.critic_choice:  # the config's is a checkpoint's default: an ensemble of files has no critic
            raise PolicyExportError("--critic-choice needs a checkpoint's critic (--checkpoint), not an ensemble's")
        print(json.dumps(export_ensemble(args.ensemble, args.out, args.combine or "mean")))
        return 0
    if args.combine is not None:
        raise PolicyExportError("--combine is an ensemble's (--ensemble FILE FILE ...), not a checkpoint's")
    protocol = None
    if args.protocol:
        from common.protocol import committed_protocol
        protocol = committed_protocol(args.protocol)
    print(json.dumps(export_policy(cfg, args.checkpoint, args.format, args.out, args.critic_choice, protocol)))
    return 0
