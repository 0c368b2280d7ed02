"""`python -m services.replay [--shard I] [--preset NAME] [section.key=value ...]`: the replay server
(`--shard I`: shard I of replay.shards, the same as replay.shard=I)."""

from common.service import service_config, service_parser, setup_logging, stop_on_signals, tune_allocator
from services.replay.server import serve


def build_parser():
    p = service_parser("replay")
    p.add_argument("--shard", type=int, default=None, help="this server's shard of replay.shards (replay.shard)")
    return p


if __name__ == "__main__":
    args = build_parser().parse_args()
    if args.shard is not None:
        args.overrides.append(f"replay.shard={args.shard}")
    cfg = service_config("replay", args)
    setup_logging("replay" if cfg.replay.shards == 1 else f"replay-{cfg.replay.shard}")
    tune_allocator()
    serve(cfg, stop_on_signals())
