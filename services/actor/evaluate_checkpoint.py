"""`sesa eval`: a saved learner's deterministic policy on the evaluation seeds, from its checkpoint
(`--checkpoint`) or from the file `sesa export-policy` made of it (`--policy`), bare or behind the
reactive controller's safety layer (`--shield`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from common.config import Config
from common.sim.wrappers import DepthSource, OracleDepth
from common.spec import make_spec
from services.actor.deploy import ExportedPolicy, checkpoint_policy
from services.actor.evaluator import Evaluator
from services.actor.reactive import Shield


def local_depth(cfg: Config, source: str) -> tuple[DepthSource, object | None]:
    """(depth source, its in-process depth server or None): the renderer's depth ('oracle'), or the
    depth model ('model') in this process, so an evaluation needs no depth service started."""
    if source == "oracle":
        return OracleDepth(), None
    from services.depth.client import LocalDepthClient, ServedDepth
    from services.depth.server import build_server

    server = build_server(cfg).start()
    return ServedDepth(LocalDepthClient(server, make_spec(cfg.sim), cfg.depth.timeout_s, cfg.depth.retries)), server


def _evaluate(cfg: Config, policy, episodes: int | None, facts: dict, updates: int, shield: bool) -> dict:
    if episodes:
        cfg = dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, eval_episodes=episodes))
    depth, server = local_depth(cfg, cfg.sim.depth_source)
    ev = Evaluator(cfg, depth, policy=policy, shield=Shield(cfg.reactive, cfg.sim) if shield else None)
    try:
        return {**facts, "depth_source": cfg.sim.depth_source, **ev.evaluate(env_steps=-1, updates=updates)}
    finally:
        ev.close()
        if server is not None:
            server.close()


def evaluate_checkpoint(cfg: Config, path: str | Path, episodes: int | None = None, shield: bool = False) -> dict:
    policy, body = checkpoint_policy(cfg, path)  # the network is the checkpoint's, whatever the preset says
    step = int(body["step"])
    return _evaluate(cfg, policy, episodes, {"checkpoint": str(path), "step": step}, step, shield)


def evaluate_exported(cfg: Config, path: str | Path, episodes: int | None = None, shield: bool = False) -> dict:
    policy = ExportedPolicy(path, cfg)
    step = int(policy.card["learner_step"])
    return _evaluate(cfg, policy, episodes, {"policy": str(path), "step": step}, step, shield)
