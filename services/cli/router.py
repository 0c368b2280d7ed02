"""`sesa router`: the run's Zenoh router as a process of its own (compose, a cluster)."""

from __future__ import annotations

import argparse
import json

from common.config import Config, ConfigError

from .common import config_args


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("router", help="the run's Zenoh router on its own, until SIGTERM: train.router_listen, "
                              "with the run's transport settings (block-don't-drop, TLS, authentication, access "
                              "control), as `sesa train` runs one on each Ray node")
    config_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace, cfg: Config) -> int:
    from common.service import stop_on_signals
    from common.transport import close_session
    from services.run.launcher import start_router

    if cfg.train.router_listen.endswith(":0"):
        raise ConfigError("sesa router: give train.router_listen a port (services connect to it by address)")
    stop = stop_on_signals()
    router, client = start_router(cfg)
    print(json.dumps({"router": client.connect[0]}), flush=True)
    stop.wait()
    close_session(router)
    return 0
