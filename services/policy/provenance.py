"""What a shipped policy was trained under, and whether today's default preset still trains it.

`sesa export-policy --protocol FILE` puts on the card the protocol the policy was picked under (its path
and commit), `config_sha256` (the sha256 of `sesa config show --preset default` at the commit the protocol
names, as the protocol states it), and the picked run's resolved config. `training_differences` then
compares that config with today's default preset on the keys that change what training learns: the
test of the shipped card fails as soon as the preset moves away from the policy the README quotes.

Keys that do not change training: where a run writes, how it is reached, watched or restarted, and how
fast a part runs (`NOT_TRAINING`). The protocol's own keys (`PROTOCOL_KEYS`: the seed, the budget) are its
study's, not the preset's. A key added after the card must be declared in `KEPT_BEHAVIOUR` with why its
default trains as before: an undeclared one is a difference, so nobody adds a key that changes the
default's training without the test saying so.
"""

from __future__ import annotations

import re
from pathlib import Path

from common.config import ConfigError

NOT_TRAINING = ("run.name", "run.dir", "transport.", "metrics.", "robot.", "ray.",
                "learner.threads", "learner.checkpoint_keep", "learner.checkpoint_every", "learner.checkpoint_dir",
                "learner.log_every", "learner.tensorboard",
                "replay.expert_dir", "replay.snapshot_dir", "replay.snapshot_every_s", "replay.wal", "replay.wal_fsync",
                "replay.insert_queue", "replay.max_chunk_rows", "replay.sample_timeout_s",
                "depth.max_batch", "depth.max_wait_ms", "depth.queue_frames", "depth.max_request_frames",
                "depth.server_threads", "depth.timeout_s", "depth.retries", "depth.patience_s", "depth_train.threads",
                "actor.ack_window", "actor.ack_timeout_s", "actor.max_restarts", "actor.resource",
                "actor.eval_every_steps", "actor.eval_episodes", "actor.final_eval_episodes",
                "train.max_minutes", "train.ray_address", "train.router_listen", "train.router_cpus", "train.poll_s",
                "train.placement_timeout_s", "train.service_restarts")
PROTOCOL_KEYS = ("run.seed", "train.total_env_steps")  # set by the protocol's study for each seed
# key added after a shipped card -> why its default trains as the card's config did
KEPT_BEHAVIOUR: dict[str, str] = {
    "replay.shards": "1: one replay server holding every item, as before",
    "replay.shard": "0: the one server's index; its keys are the unsharded ones",
    "depth.servers": "1: one depth server for every actor, as before",
    "actor.depth_pipeline": "1: the blocking loop, as before (and rows do not depend on it)",
    "learner.compile": "false: the eager update, as before",
}

# the protocol's own words (docs/protocol/v1.md): "as of commit `f04daca4e60d` (`sesa config show --preset
# default` there has sha256 `...`)"
_PRESET_COMMIT = re.compile(r"as of commit `([0-9a-f]{7,40})`")
_CONFIG_SHA = re.compile(r"has sha256 `([0-9a-f]{64})`")


def protocol_preset(text: str, where: str) -> dict:
    """The preset commit and config sha256 a protocol names -> {"preset_commit", "config_sha256"}."""
    commit, sha = _PRESET_COMMIT.search(text), _CONFIG_SHA.search(text)
    if not (commit and sha):
        raise ConfigError(f"{where}: names no preset commit (\"as of commit `ID`\") and config sha256 "
                          "(\"has sha256 `HEX`\"): not a protocol a shipped policy can be picked under")
    return {"preset_commit": commit.group(1), "config_sha256": sha.group(1)}


def flat(tree: dict, prefix: str = "") -> dict:
    """{"learner": {"lr": x}} -> {"learner.lr": x}."""
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out |= flat(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


def _training(key: str) -> bool:
    return not any(key == n or (n.endswith(".") and key.startswith(n)) for n in NOT_TRAINING + PROTOCOL_KEYS)


def training_differences(card_config: dict, today: dict, kept: dict[str, str] | None = None) -> list[str]:
    """Where today's config (a dict, e.g. `to_dict(load_config("default"))`) would train otherwise than the
    card's: one line per key that differs, that the card had and today lacks, or that today added without a
    declared behaviour-keeping default (`kept`, default KEPT_BEHAVIOUR). Empty: the same training."""
    kept = KEPT_BEHAVIOUR if kept is None else kept
    was, now = flat(card_config), flat(today)
    lines = []
    for key in sorted(was.keys() | now.keys()):
        if not _training(key):
            continue
        if key not in now:
            lines.append(f"{key}: {was[key]!r} on the card, gone from today's config")
        elif key not in was:
            if key not in kept:
                lines.append(f"{key}: added since the card (default {now[key]!r}); declare in "
                             "services/policy/provenance.py KEPT_BEHAVIOUR why it trains as before, or re-ship")
        elif was[key] != now[key]:
            lines.append(f"{key}: {was[key]!r} on the card, {now[key]!r} today")
    return lines


def run_config_of(checkpoint: Path) -> Path:
    """The saved config.yaml of the run a learner checkpoint belongs to (RUN/learner/ckpt-*.sesa)."""
    path = Path(checkpoint).resolve().parent.parent / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"{checkpoint}: no config.yaml in its run directory {path.parent}: the card of a "
                          "protocol's policy carries its run's resolved config")
    return path
