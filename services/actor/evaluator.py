"""Evaluation: the deterministic policy on seeds training never uses; one CSV row per evaluation.

The same `actor.eval_episodes` seeds every time (the paper's 10 test episodes every 5,000
steps), so successive rows compare the policy, not the luck of the draw. SPL (success weighted
by path length, Anderson et al. 2018) uses the planner's shortest path as the reference.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from common import metrics as M
from common.config import Config
from common.networks import Policy, make_policy
from common.sim.env import NavEnv
from common.sim.wrappers import DepthSource
from common.spec import DEPTH, POS, RGB, make_spec
from services.actor.rollout import env_seeds

if TYPE_CHECKING:
    from services.actor.deploy import ExportedPolicy
    from services.actor.reactive import Shield

EVAL_FIELDS = ("env_steps", "updates", "weight_version", "mean_return", "success_rate", "collision_rate",
               "mean_path_length_m", "spl", "wall_s")


def run_episode(env: NavEnv, depth: DepthSource, policy: Policy | ExportedPolicy, k: int, seed: int,
                shield: Shield | None = None) -> dict:
    """One deterministic episode from `seed`; returns its return, outcome, path length and SPL.
    With a `shield`, each action passes through it (and `overrides` counts the ones it replaced)."""
    obs, _ = env.reset(seed=seed)
    d = depth.predict(obs[RGB][None], obs[DEPTH][None])[0]
    stack, total = np.repeat(d[None], k, 0), 0.0
    if shield is not None:
        shield.reset()
        overridden = shield.overrides
    while True:
        with torch.no_grad():
            a = policy.act(torch.from_numpy(stack[None]), torch.from_numpy(obs[POS][None]), deterministic=True)
        a = a[0].numpy() if shield is None else shield.filter(a[0].numpy(), d, obs[POS])
        obs, reward, term, trunc, info = env.step(a)
        total += reward
        d = depth.predict(obs[RGB][None], obs[DEPTH][None])[0]
        stack = np.concatenate([stack[1:], d[None]])
        if term or trunc:
            break
    shortest, taken = info["optimal_path_m"], info["path_length_m"]
    spl = float(info["success"]) * shortest / max(taken, shortest, 1e-9)
    return {"return": total, "success": bool(info["success"]), "collision": bool(info["collision"]),
            "path_length_m": taken, "spl": spl, "hit": info["hit"], "steps": info["steps"],
            **({"overrides": shield.overrides - overridden} if shield is not None else {})}


class Evaluator:
    def __init__(self, cfg: Config, depth: DepthSource, weights=None, csv_path: str | Path | None = None,
                 metrics: M.Metrics | None = None, policy=None, shield: Shield | None = None):
        """`policy`: anything with Policy.act (an exported one for `sesa eval --policy`); else a fresh
        network that `weights` (a WeightsListener) keeps up to date. `shield`: every action passes
        through it (`sesa eval --shield`), and the row says how often it took over."""
        self.cfg, self.depth, self.weights, self.shield = cfg, depth, weights, shield
        self.spec = make_spec(cfg.sim)
        self.metrics = metrics or M.Metrics("evaluator", cfg.run.name, run=cfg.run.name)
        torch.set_num_threads(1)
        self.policy = policy if policy is not None else make_policy(self.spec, cfg.learner).eval()
        self.version = -1
        self.env = NavEnv(cfg.sim)
        self.seeds = env_seeds(cfg.run.seed, "eval", 0, cfg.actor.eval_episodes)
        self.csv_path = Path(csv_path) if csv_path else None
        self.t0 = time.monotonic()

    def evaluate(self, env_steps: int, updates: int = -1) -> dict:
        if self.weights is not None:
            self.version, _ = self.weights.apply_newer(self.policy, self.version)
        eps = [run_episode(self.env, self.depth, self.policy, self.spec.frame_stack, s, self.shield)
               for s in self.seeds]
        row = {"env_steps": env_steps, "updates": updates, "weight_version": self.version,
               "mean_return": float(np.mean([e["return"] for e in eps])),
               "success_rate": float(np.mean([e["success"] for e in eps])),
               "collision_rate": float(np.mean([e["collision"] for e in eps])),
               "mean_path_length_m": float(np.mean([e["path_length_m"] for e in eps])),
               "spl": float(np.mean([e["spl"] for e in eps])), "wall_s": round(time.monotonic() - self.t0, 1),
               **({"shield_override_rate": sum(e["overrides"] for e in eps) / sum(e["steps"] for e in eps)}
                  if self.shield is not None else {})}
        for name, key in (("return", "mean_return"), ("success_ratio", "success_rate"),
                          ("collision_ratio", "collision_rate"), ("path_length_meters", "mean_path_length_m"),
                          ("spl", "spl")):
            self.metrics(M.EVAL_VALUE, value=name).set(row[key])
        if self.csv_path is not None:
            new = not self.csv_path.exists()
            with open(self.csv_path, "a", newline="") as f:
                w = csv.DictWriter(f, EVAL_FIELDS, extrasaction="ignore")
                if new:
                    w.writeheader()
                w.writerow(row)
        return row

    def close(self) -> None:
        self.env.close()
