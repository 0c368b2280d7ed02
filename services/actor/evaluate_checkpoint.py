"""`sesa eval --checkpoint PATH`: a saved learner's deterministic policy on the evaluation seeds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from common.config import Config
from common.networks import load_policy_params, policy_params
from common.sim.wrappers import DepthSource, OracleDepth
from common.spec import make_spec
from services.actor.evaluator import Evaluator
from services.learner.checkpoint import SHAPE_FIELDS, read_checkpoint
from services.learner.sac import make_learner_state


def evaluate_checkpoint(cfg: Config, path: str | Path, episodes: int | None = None) -> dict:
    body = read_checkpoint(path)
    # the network is the checkpoint's, whatever the preset says
    learner_cfg = dataclasses.replace(cfg.learner, **{k: body["config"][k] for k in SHAPE_FIELDS})
    state = make_learner_state(make_spec(cfg.sim), dataclasses.replace(learner_cfg, device="cpu"))
    state.nets.load_state_dict(body["nets"])
    if episodes:
        cfg = dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, eval_episodes=episodes))
    server = None
    if cfg.sim.depth_source == "oracle":
        depth: DepthSource = OracleDepth()
    else:  # the depth model in this process: no depth service to start for one evaluation
        from services.depth.client import LocalDepthClient, ServedDepth
        from services.depth.server import build_server

        server = build_server(cfg).start()
        depth = ServedDepth(LocalDepthClient(server, make_spec(cfg.sim), cfg.depth.timeout_s, cfg.depth.retries))
    ev = Evaluator(cfg, depth)
    load_policy_params(ev.policy, policy_params(state.nets.policy))
    try:
        return {"checkpoint": str(path), "step": int(body["step"]), "depth_source": cfg.sim.depth_source,
                **ev.evaluate(env_steps=-1, updates=int(body["step"]))}
    finally:
        ev.close()
        if server is not None:
            server.close()

