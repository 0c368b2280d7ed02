"""What a process derives from its config, built in one place.

A process's entry point calls `build(cfg)` once: the spec (shapes and dtypes), the wire schemas,
the run's Zenoh keys, its paths on disk and its metrics. Components are handed the pieces they
use (a spec, a schema, a key, a path, a sub-config), not the whole `Config`, so what a component
depends on reads off its signature and a test builds it from those pieces.

`RunPaths` is the one place a run's files are laid out: everything of run `name` lives under
`<run.dir>/<name>/`, and the checkpoint and snapshot folders may be moved by config.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from common import metrics as M
from common.config import Config
from common.spec import Spec, make_spec
from common.transport import Keys
from common.wire import Schemas, make_schemas


# a run directory's files, by name: what the launcher and the services write, what plots and studies read
CONFIG, PROGRESS, FINAL_EVAL = "config.yaml", "progress.json", "final_eval.json"
FINAL_EPISODES = "final_episodes.csv"  # the final evaluation's episodes, one row each (`sesa eval --paired`)
EVAL_CSV, LEARNER_CSV = "eval.csv", "learner.csv"
EPISODES = "episodes"  # a folder: one CSV per rollout actor


@dataclass(frozen=True)
class RunPaths:
    root: Path         # <run.dir>/<run.name>: the run's config, logs and progress
    checkpoints: Path  # learner.checkpoint_dir, else <root>/learner
    snapshots: Path    # replay.snapshot_dir, else <root>/replay

    @classmethod
    def at(cls, root: str | Path) -> "RunPaths":
        """The layout of a run directory found on disk (a study's, a plot's), folders where they default."""
        root = Path(root)
        return cls(root, root / "learner", root / "replay")

    @property
    def config(self) -> Path:
        return self.root / CONFIG

    @property
    def wal(self) -> Path:
        return self.snapshots / "wal"

    @property
    def learner_csv(self) -> Path:
        return self.root / LEARNER_CSV

    @property
    def tensorboard(self) -> Path:
        return self.root / "tb" / "learner"

    @property
    def eval_csv(self) -> Path:
        return self.root / EVAL_CSV

    @property
    def episodes(self) -> Path:
        return self.root / EPISODES

    @property
    def progress(self) -> Path:
        return self.root / PROGRESS

    @property
    def final_eval(self) -> Path:
        return self.root / FINAL_EVAL

    @property
    def final_episodes(self) -> Path:
        return self.root / FINAL_EPISODES


def snapshot_root(cfg: Config) -> Path:
    """replay.snapshot_dir, else <root>/replay: the replay's snapshots (with shards, a folder each below it)."""
    return Path(cfg.replay.snapshot_dir or RunPaths.at(Path(cfg.run.dir) / cfg.run.name).snapshots)


def run_paths(cfg: Config) -> RunPaths:
    default = RunPaths.at(Path(cfg.run.dir) / cfg.run.name)
    snapshots = snapshot_root(cfg)
    if cfg.replay.shards > 1:  # a shard's snapshots and log of its own, under the one folder
        snapshots = snapshots / f"shard-{cfg.replay.shard}"
    return RunPaths(default.root, Path(cfg.learner.checkpoint_dir or default.checkpoints), snapshots)


@dataclass(frozen=True)
class Built:
    spec: Spec
    schemas: Schemas
    keys: Keys
    paths: RunPaths

    @property
    def run(self) -> str:
        return self.keys.run

    def labels(self, service: str, instance: str | None = None) -> dict[str, str]:
        """A process's identity on /metrics and in its file_sd target's name; `instance` defaults to the
        run name (one replay, learner, depth, evaluator per run)."""
        return {"run": self.run, "service": service, "instance": instance or self.run}

    def metrics(self, service: str, instance: str | None = None) -> M.Metrics:
        """This process's metrics, labelled as `labels` says."""
        return M.Metrics(**self.labels(service, instance))


def build(cfg: Config) -> Built:
    """`keys`: with replay.shards > 1, their replay endpoints are shard replay.shard's (a replay server's
    own; a learner or actor picks its shards' with `Keys.for_shard`)."""
    spec = make_spec(cfg.sim)
    keys = Keys(cfg.run.name).for_shard(cfg.replay.shard, cfg.replay.shards)
    return Built(spec, make_schemas(spec), keys, run_paths(cfg))
