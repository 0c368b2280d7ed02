"""`sesa eval --checkpoint PATH`: a saved learner's deterministic policy on the evaluation seeds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from common.config import Config
from common.networks import load_policy_params, policy_params
from common.sim.wrappers import OracleDepth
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
    if cfg.sim.depth_source != "oracle":
        raise NotImplementedError("sesa eval with the depth model: start the depth service (issue 5)")
    ev = Evaluator(cfg, OracleDepth())
    load_policy_params(ev.policy, policy_params(state.nets.policy))
    try:
        return {"checkpoint": str(path), "step": int(body["step"]), **ev.evaluate(env_steps=-1, updates=int(body["step"]))}
    finally:
        ev.close()
