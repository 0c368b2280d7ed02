"""How fast the simulator is: `run_env_bench` behind `sesa bench env`.

Three costs of the same trajectories (same seeds, same random actions), on one core:
  step_ms     a full env step (kinematics, collision query, LiDAR, camera, observation)
  render_ms   the bare camera render alone (computeViewMatrix + getCameraImage) at the very
              poses the full steps reached, timed right after each step
  physics_ms  a step with the camera off (render_camera=False): everything but the render
Resets (drawing and building a new scene) are timed apart as reset_ms; steps_per_s is the
throughput including them. Each figure is the median over `repeats` runs.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time

import numpy as np

from common.config import SimConfig
from common.sim.env import NavEnv


@contextlib.contextmanager
def _one_core():
    """Pin the calling thread to one CPU (the env is single-threaded; this keeps timings honest)."""
    if not hasattr(os, "sched_setaffinity"):
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(before)})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def _run(env: NavEnv, actions: np.ndarray, seed: int, time_render: bool) -> dict:
    clock = time.perf_counter
    step_s = render_s = reset_s = 0.0
    resets = 0
    env.reset(seed=seed)
    for a in actions:
        t0 = clock()
        _, _, terminated, truncated, _ = env.step(a)
        t1 = clock()
        step_s += t1 - t0
        if time_render:
            t1 = clock()
            env.camera.capture(*env.pose)
            render_s += clock() - t1
        if terminated or truncated:
            t2 = clock()
            env.reset()
            reset_s += clock() - t2
            resets += 1
    n = len(actions)
    return {"step_ms": 1e3 * step_s / n, "render_ms": 1e3 * render_s / n,
            "reset_ms": 1e3 * reset_s / max(resets, 1), "steps_per_s": n / (step_s + reset_s),
            "episodes": resets}


def run_env_bench(cfg: SimConfig, steps: int = 2000, repeats: int = 5) -> dict:
    if steps < 1 or repeats < 1:
        raise ValueError(f"steps={steps} and repeats={repeats} must both be >= 1")
    full_env, physics_env = NavEnv(cfg), NavEnv(cfg, render_camera=False)
    runs, physics = [], []
    try:
        with _one_core():
            for r in range(repeats):
                actions = np.random.default_rng(r).uniform(-1, 1, (steps, 2)).astype(np.float32)
                runs.append(_run(full_env, actions, seed=r, time_render=True))
                physics.append(_run(physics_env, actions, seed=r, time_render=False)["step_ms"])
    finally:
        full_env.close()
        physics_env.close()

    def med(key: str) -> float:
        return statistics.median(run[key] for run in runs)

    step_ms, render_ms = med("step_ms"), med("render_ms")
    return {"image_size": cfg.image_size, "steps": steps, "repeats": repeats,
            "steps_per_s": round(med("steps_per_s"), 1), "step_ms": round(step_ms, 4),
            "render_ms": round(render_ms, 4), "physics_ms": round(statistics.median(physics), 4),
            "reset_ms": round(med("reset_ms"), 3), "step_to_render": round(step_ms / render_ms, 3),
            "episodes_per_run": med("episodes")}
