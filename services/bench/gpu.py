"""`sesa bench gpu` (deploy/gpu-check.sh): what one CUDA device gives, as one JSON line, the card named.

The learner's updates/s at the configured size (the paper's with `--preset paper`) and batch 256, fp32 vs
bf16 vs torch.compile'd (`sesa bench learner`'s modes), and the depth server's frames/s on the same card
(`sesa bench depth`'s closed loop, batching on, and its bare batched forward). Without a CUDA device it
measures nothing and says so (`NoCudaDevice`).
"""

from __future__ import annotations

import dataclasses

import torch

from common.config import Config
from services.bench.depth import run_depth_bench
from services.bench.learner import run_learner_bench

BATCH = 256  # the batch for the GPU figures
LEARNER_MODES = ("fp32", "bf16", "fp32_compiled", "bf16_compiled")


class NoCudaDevice(RuntimeError):
    """torch sees no CUDA device: nothing to measure."""


def device_name() -> str:
    if not torch.cuda.is_available():
        build = f"built for CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
        raise NoCudaDevice(f"no CUDA device: torch {torch.__version__} ({build}) sees none")
    return torch.cuda.get_device_name()


def run_gpu_check(cfg: Config, updates: int = 20, repeats: int = 5, depth_seconds: float = 5.0,
                  depth_clients: int = 4, log=None) -> dict:
    name = device_name()
    cfg = dataclasses.replace(cfg, learner=dataclasses.replace(cfg.learner, batch_size=BATCH, device="cuda"),
                              depth=dataclasses.replace(cfg.depth, device="cuda"))
    learner = run_learner_bench(cfg, updates, repeats, variants=(cfg.learner.variant,), modes=LEARNER_MODES,
                                warmup=3, log=log)
    depth = run_depth_bench(cfg, clients=(depth_clients,), seconds=depth_seconds, inflight=8, frames=8,
                            image_size=cfg.sim.image_size, log=log or (lambda _: None))
    modes = learner["results"][cfg.learner.variant]
    return {"device": name, "torch": torch.__version__, "variant": cfg.learner.variant, "batch_size": BATCH,
            "image_size": cfg.sim.image_size, "frame_stack": cfg.sim.frame_stack,
            "learner_updates_per_s": {m: r["updates_per_s"] for m, r in modes.items()},
            "learner_runtime": {m: r["runtime"] for m, r in modes.items()}, "learner_skipped": learner["skipped"],
            "depth_frames_per_s": depth["on"][str(depth_clients)]["frames_per_s"],
            "depth_bare_frames_per_s": depth["bare"], "depth_runtime": depth["runtime"],
            "depth_clients": depth_clients}
