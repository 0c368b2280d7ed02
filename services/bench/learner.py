"""Learner throughput: updates/s per variant and precision, and where an update's time goes.

`run_learner_bench(cfg)` times, for each variant and mode, `repeats` runs of `updates` SAC
updates (modes taken round-robin, after warm-up) on one synthetic wire batch (64x64 x 4
frames, batch 128 by default), split into
  prep     decoding the wire `batch` message and staging it for the device as the learner's
           prefetch thread does (services/learner/feed.py; what the learner pays per sample when the
           replay server has the batch ready),
  forward  Eq. 2 target, critic and actor forwards and the losses,
  backward the gradients of the three losses,
  step     the Adam steps and the Polyak update,
and `publish`: `export_policy` plus encoding the wire `weights` message, once per repeat.
Figures are medians over repeats. `sesa bench learner` prints the table, then a JSON line.

A mode this machine cannot run (bf16 on a CPU without native bf16, or with SESA_CPU_BF16=off,
which stands for a CPU without AMX) is skipped, not raised: the JSON's `skipped` names each
skipped mode and why, and the modes it has are measured.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import time

import numpy as np
import torch

from common import wire
from common.config import Config, load_config
from common.runtime import CPU_BF16_ENV, resolve_runtime
from common.spec import ACTION, VECTOR, make_spec, quantize_depth
from services.bench.names import MODES, VARIANTS
from services.learner import sac
from services.learner.feed import Feeder

STAGES = ("prep", "forward", "backward", "step")


def synthetic_batch_message(spec, batch_size: int, seed: int = 0) -> bytes:
    r = np.random.default_rng(seed)
    k, s, b, pos, act = spec.frame_stack, spec.image_size, batch_size, spec[VECTOR].shape, spec[ACTION].shape
    body = {"mass": float(b), "items": b, "min_mass": 1.0, "inserts": b,  # a uniform table of b items
            "key": np.arange(b, dtype=np.int64), "prob": np.full(b, 1.0 / b), "weight": np.ones(b, np.float32),
            "frames": quantize_depth(r.uniform(0.05, spec.depth_max_m, (b, k + 1, s, s))),
            "pos": r.normal(size=(b, *pos)).astype(np.float32),
            "action": r.uniform(-1, 1, (b, *act)).astype(np.float32),
            "reward": r.normal(size=b).astype(np.float32), "done": r.uniform(size=b) < 0.02,
            "next_pos": r.normal(size=(b, *pos)).astype(np.float32)}
    return wire.encode(wire.make_schemas(spec)["batch"], body)


def _one_run(state: sac.LearnerState, schemas: dict, raw: bytes, updates: int, warmup: int) -> dict | None:
    dev = state.runtime.device
    feeder = Feeder(dev)

    def batch():
        return feeder.take(feeder.stage(wire.decode(schemas["batch"], raw)))

    for _ in range(warmup):  # oneDNN builds its primitives on the first calls (torch.compile its code)
        sac.update(state, batch())
    if updates == 0:
        return None
    timer = sac.StageTimer(device=dev)
    t0 = time.perf_counter()
    for _ in range(updates):
        with timer("prep"):
            b = batch()
        state, _, _ = sac.update(state, b, timer)
    seconds = timer.read()  # on CUDA the one sync of the run: its end
    wall = time.perf_counter() - t0
    t1 = time.perf_counter()
    wire.encode(schemas["weights"], {"version": state.step, "variant": state.cfg.variant,
                                     "params": sac.export_policy(state)})
    out = {stage: seconds[stage] / updates for stage in STAGES}
    out["publish"] = time.perf_counter() - t1
    out["update"] = (wall - seconds["prep"]) / updates
    return out


def run_learner_bench(cfg: Config | None = None, updates: int = 6, repeats: int = 5,
                      variants: tuple[str, ...] = VARIANTS, modes: tuple[str, ...] = ("fp32", "fp32_cl", "bf16"),
                      warmup: int = 2, log=None) -> dict:
    """Medians over `repeats` of per-update seconds by stage, and updates/s, per variant and mode."""
    cfg = cfg or load_config(None)
    spec = make_spec(cfg.sim)
    schemas = wire.make_schemas(spec)
    raw = synthetic_batch_message(spec, cfg.learner.batch_size)
    skipped = {mode: why for mode in modes if (why := mode_unavailable(cfg, mode))}
    states = {}
    for variant in variants:
        for mode in (m for m in modes if m not in skipped):
            precision, fmt, compiled = MODES[mode]
            lcfg = dataclasses.replace(cfg.learner, variant=variant, precision=precision, memory_format=fmt,
                                       compile=compiled)
            states[variant, mode] = sac.make_learner_state(spec, lcfg, seed=0)
            _one_run(states[variant, mode], schemas, raw, updates=0, warmup=warmup)
    runs: dict = {key: [] for key in states}
    for _ in range(repeats):  # round-robin, so a slow spell on a shared machine hits every mode alike
        for key, state in states.items():
            runs[key].append(_one_run(state, schemas, raw, updates, warmup=0))
    results: dict = {}
    for (variant, mode), rs in runs.items():
        med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
        results.setdefault(variant, {})[mode] = {
            "runtime": states[variant, mode].runtime.describe(),
            "updates_per_s": 1.0 / med["update"],
            "updates_per_s_with_prep": 1.0 / (med["update"] + med["prep"]),
            "seconds": {k: med[k] for k in (*STAGES, "publish")},
            "updates_per_s_runs": [1.0 / r["update"] for r in rs],
        }
        if log:
            log(f"{variant:8s} {mode:11s} {results[variant][mode]['updates_per_s']:6.2f} updates/s")
    ratios = {v: {m: r[m]["updates_per_s"] / r["fp32"]["updates_per_s"] for m in r if m != "fp32"}
              for v, r in results.items() if "fp32" in r}
    return {"host": _host(), "image_size": spec.image_size, "frame_stack": spec.frame_stack,
            "batch_size": cfg.learner.batch_size, "updates": updates, "repeats": repeats,
            "results": results, "speedup_vs_fp32": ratios, "skipped": skipped}


def mode_unavailable(cfg: Config, mode: str) -> str | None:
    """Why this machine cannot run `mode` (the runtime's own refusal), or None where it can."""
    precision, fmt, _ = MODES[mode]
    try:
        runtime = resolve_runtime(cfg.learner.device, precision, fmt, what="learner")
    except RuntimeError as e:
        return str(e)
    if runtime.amp_dtype is not None and runtime.device.type == "cpu" and os.environ.get(CPU_BF16_ENV) == "off":
        return f"{CPU_BF16_ENV}=off: this CPU is taken to have no fast bf16 (as one without AMX)"
    return None


def profile_update(cfg: Config | None = None, variant: str = "sesa", mode: str = "bf16", updates: int = 3,
                   rows: int = 12) -> str:
    """torch.profiler's table of the ops that dominate one mode's updates (self CPU time)."""
    from torch.profiler import ProfilerActivity, profile
    cfg = cfg or load_config(None)
    spec = make_spec(cfg.sim)
    schemas = wire.make_schemas(spec)
    raw = synthetic_batch_message(spec, cfg.learner.batch_size)
    precision, fmt, compiled = MODES[mode]
    state = sac.make_learner_state(spec, dataclasses.replace(cfg.learner, variant=variant, precision=precision,
                                                             memory_format=fmt, compile=compiled))
    batch = sac.batch_from_wire(wire.decode(schemas["batch"], raw), state.runtime.device)
    for _ in range(2):
        sac.update(state, batch)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if torch.cuda.is_available() else [])
    with profile(activities=activities, record_shapes=True) as prof:
        for _ in range(updates):
            sac.update(state, batch)
    return prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=rows)


def _host() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "torch": torch.__version__, "threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
            "avx512_bf16": bool(torch.cpu._is_avx512_bf16_supported()),
            "amx": bool(torch.cpu._is_amx_tile_supported()), "onednn": torch.backends.mkldnn.is_available()}


def format_bench(res: dict) -> str:
    h = res["host"]
    lines = [f"learner bench: {res['image_size']}x{res['image_size']}x{res['frame_stack']}, batch "
             f"{res['batch_size']}, {res['updates']} updates x {res['repeats']} repeats (medians); "
             f"{h['cpu']}, {h['threads']} threads, torch {h['torch']}, AVX512-BF16 {h['avx512_bf16']}, "
             f"AMX {h['amx']}",
             f"{'variant':8s} {'mode':9s} {'runtime':24s} {'upd/s':>6s} {'x fp32':>6s} "
             + " ".join(f"{s + '_ms':>11s}" for s in (*STAGES, "publish"))]
    lines += [f"skipped {m}: {why}" for m, why in res.get("skipped", {}).items()]
    for v, modes in res["results"].items():
        for m, r in modes.items():
            ratio = res["speedup_vs_fp32"].get(v, {}).get(m, 1.0)
            lines.append(f"{v:8s} {m:9s} {r['runtime']:24s} {r['updates_per_s']:6.2f} {ratio:6.2f} "
                         + " ".join(f"{r['seconds'][s] * 1e3:11.1f}" for s in (*STAGES, "publish")))
    return "\n".join(lines)
