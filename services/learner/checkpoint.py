"""Learner checkpoints: atomic, checksummed, the last few kept, resume from the newest good one.

A file is `ckpt-<step>.sesa`: an 8-byte magic, a format version, the payload length and its
sha256, then the payload (a `torch.save` of plain containers and tensors, read back with
`weights_only=True`, so loading a checkpoint executes no pickled code). It holds the weights,
the optimizer states, log alpha, the step counters and every RNG the run draws from (the
learner's own generator, torch's, numpy's and Python's), so a resumed run continues exactly.

Saving writes a temp file in the same directory, fsyncs it, renames it over the final name and
fsyncs the directory: a crash leaves either the old set or the new one, never a torn file.
A file that is truncated or fails its checksum is skipped for the previous one on restore.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import logging
import random
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.config import ABLATION_SWITCHES, LearnerConfig, reject_renamed
from common.durable import atomic_open
from common.networks import AVERAGE_PREFIX, POLICY_PREFIX
from services.learner.sac import LearnerState, adam_options

log = logging.getLogger(__name__)

MAGIC = b"SESACKPT"
FORMAT_VERSION = 1
HEADER = struct.Struct("<8sIQ32s")  # magic, version, payload length, sha256 of the payload
NAME_RE = re.compile(r"^ckpt-(\d{12})\.sesa$")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, torn, corrupted, or was written by an incompatible learner."""


def checkpoint_path(directory: Path, step: int) -> Path:
    return Path(directory) / f"ckpt-{step:012d}.sesa"


def list_checkpoints(directory: str | Path) -> list[Path]:
    """Checkpoint files, newest (highest step) first; temp files are never listed."""
    d = Path(directory)
    if not d.is_dir():
        return []
    return sorted((p for p in d.iterdir() if NAME_RE.match(p.name)), reverse=True)


# ---- RNG states as plain containers (weights_only loading accepts nothing else) -------------

def _rng_state(state: LearnerState) -> dict:
    np_state = np.random.get_state()
    out = {"learner": state.generator.get_state(), "torch": torch.get_rng_state(),
           "numpy": [np_state[0], np_state[1].tolist(), int(np_state[2]), int(np_state[3]), float(np_state[4])],
           "python": random.getstate()}
    if torch.cuda.is_available():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def _set_rng_state(state: LearnerState, rng: dict) -> None:
    state.generator.set_state(rng["learner"])
    torch.set_rng_state(rng["torch"])
    name, key, pos, has_gauss, gauss = rng["numpy"]
    np.random.set_state((name, np.array(key, dtype=np.uint32), pos, has_gauss, gauss))
    random.setstate(rng["python"])
    if "cuda" in rng and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])


# ---- save ---------------------------------------------------------------------------------

def _payload(state: LearnerState, extra: dict | None) -> bytes:
    body = {
        "format": FORMAT_VERSION,
        "config": dataclasses.asdict(state.cfg),
        "nets": state.nets.state_dict(),
        "critic_opt": state.critic_opt.state_dict(),
        "actor_opt": state.actor_opt.state_dict(),
        "alpha_opt": state.alpha_opt.state_dict() if state.alpha_opt is not None else None,
        "log_alpha": state.log_alpha.detach().clone(),
        "step": state.step,
        "skipped": state.skipped,
        "rng": _rng_state(state),
        "extra": extra or {},
    }
    buf = io.BytesIO()
    torch.save(body, buf)
    return buf.getvalue()


def save_checkpoint(directory: str | Path, state: LearnerState, extra: dict | None = None,
                    keep: int | None = None) -> Path:
    """Write `ckpt-<state.step>.sesa` atomically, then delete all but the `keep` newest."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    payload = _payload(state, extra)
    final = checkpoint_path(d, state.step)
    with atomic_open(final) as f:
        f.write(HEADER.pack(MAGIC, FORMAT_VERSION, len(payload), hashlib.sha256(payload).digest()))
        f.write(payload)
    _prune(d, keep if keep is not None else state.cfg.checkpoint_keep)
    return final


def _prune(d: Path, keep: int) -> None:
    for old in list_checkpoints(d)[keep:]:
        old.unlink(missing_ok=True)
    for stale in d.glob(".ckpt-*.tmp"):  # left by a hard kill mid-save; never a valid checkpoint
        stale.unlink(missing_ok=True)


# ---- load ---------------------------------------------------------------------------------

def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The verified payload of one file; CheckpointError if it is torn or corrupted."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{p}: cannot read ({e})") from None
    if len(raw) < HEADER.size:
        raise CheckpointError(f"{p}: truncated ({len(raw)} bytes, header is {HEADER.size})")
    magic, version, length, digest = HEADER.unpack_from(raw)
    if magic != MAGIC:
        raise CheckpointError(f"{p}: not a SESA-SAC checkpoint")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{p}: format version {version}, this build reads {FORMAT_VERSION}")
    payload = raw[HEADER.size:]
    if len(payload) != length:
        raise CheckpointError(f"{p}: truncated payload ({len(payload)} of {length} bytes)")
    if hashlib.sha256(payload).digest() != digest:
        raise CheckpointError(f"{p}: sha256 mismatch (corrupted)")
    return torch.load(io.BytesIO(payload), map_location=map_location, weights_only=True)


# Fields that change parameter shapes or optimizer groups; the rest (lr, tau, ...) may change on resume.
SHAPE_FIELDS = ("variant", "conv_channels", "feature_dim", "vector_features", "hidden_1", "hidden_2",
                "autotune_alpha", "input_scale", *ABLATION_SWITCHES)


def saved_field(saved: dict[str, Any], name: str) -> Any:
    """A learner field of a checkpoint's config; checkpoints older than the field hold its default. One that
    stores a renamed key is refused with its new name (its value would otherwise silently be the default)."""
    reject_renamed(saved, "learner", "the checkpoint's config")
    return saved.get(name, LearnerConfig.__dataclass_fields__[name].default)


def load_into(state: LearnerState, body: dict[str, Any], source: str = "checkpoint") -> None:
    """Restore `body` (from `read_checkpoint`) into a state built with a compatible config."""
    saved = body["config"]
    for name in SHAPE_FIELDS:
        if saved_field(saved, name) != getattr(state.cfg, name):
            raise CheckpointError(f"{source}: learner.{name}={saved_field(saved, name)!r} in the checkpoint, "
                                  f"{getattr(state.cfg, name)!r} now")
    try:
        state.nets.load_state_dict(_with_average(state, body["nets"], source))
    except RuntimeError as e:  # another image size or stack depth
        raise CheckpointError(f"{source}: weights do not fit this network ({e})") from None
    flags = adam_options(state.runtime.device)
    state.critic_opt.load_state_dict(_on_this_device(body["critic_opt"], flags))
    state.actor_opt.load_state_dict(_on_this_device(body["actor_opt"], flags))
    if state.alpha_opt is not None:
        state.alpha_opt.load_state_dict(_on_this_device(body["alpha_opt"], flags))
    with torch.no_grad():
        state.log_alpha.copy_(body["log_alpha"])  # in place: the alpha optimizer holds this tensor
    state.step, state.skipped = int(body["step"]), int(body["skipped"])
    _set_rng_state(state, body["rng"])


def _on_this_device(opt_state: dict[str, Any], flags: dict[str, Any]) -> dict[str, Any]:
    """An optimizer state_dict with this runtime's Adam flags (sac.adam_options): a checkpoint written on a GPU
    (fused) resumed on a CPU stays foreach, and the reverse fused, its step counters on the device fused Adam
    keeps them on (the load places them by these flags)."""
    return {**opt_state, "param_groups": [{**g, **flags} for g in opt_state["param_groups"]]}


def _with_average(state: LearnerState, nets: dict[str, torch.Tensor], source: str) -> dict[str, torch.Tensor]:
    """`nets` fitted to whether this learner keeps a policy average (learner.policy_ema_decay may change on
    resume): a saved average is dropped when it keeps none; one it keeps but the checkpoint lacks begins at
    the checkpoint's policy."""
    saved = any(k.startswith(AVERAGE_PREFIX) for k in nets)
    if state.nets.policy_average is None:
        return {k: v for k, v in nets.items() if not k.startswith(AVERAGE_PREFIX)}
    if not saved:
        log.info("%s has no policy average: it begins at the checkpoint's policy", source)
        return {**nets, **{AVERAGE_PREFIX + k[len(POLICY_PREFIX):]: v.clone() for k, v in nets.items()
                           if k.startswith(POLICY_PREFIX)}}
    return nets


def restore_latest(directory: str | Path, state: LearnerState) -> tuple[Path | None, dict]:
    """Load the newest good checkpoint into `state`; returns (path, extra) or (None, {}) if there
    is none. Bad files are logged and skipped; CheckpointError if files exist but none is good."""
    candidates = list_checkpoints(directory)
    errors = []
    for path in candidates:
        try:
            body = read_checkpoint(path, map_location=state.runtime.device)
        except CheckpointError as e:
            log.warning("skipping checkpoint: %s", e)
            errors.append(str(e))
            continue
        load_into(state, body, str(path))
        return path, body["extra"]
    if errors:
        raise CheckpointError("no usable checkpoint: " + "; ".join(errors))
    return None, {}
