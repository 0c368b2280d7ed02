"""The replay server: prioritized sampling, the rate limiter, the expert data, snapshots and the log."""

from __future__ import annotations

from dataclasses import dataclass

from common.config.options import ConfigError, opt


@dataclass
class ReplayConfig:
    capacity: int = opt(100_000, "agent transitions kept (FIFO); the expert region comes on top (Table I)",
                        lo=16, hi=100_000_000)
    sampler: str = opt("prioritized", "how items are drawn: proportional PER over everything, uniform, "
                       "or a fixed expert/agent mix (uniform within each)", choices=("prioritized", "uniform", "mix"))
    alpha: float = opt(0.6, "PER exponent: P(i) ~ p_i^alpha", lo=0.0, hi=1.0)
    beta_start: float = opt(0.4, "initial importance-sampling exponent, annealed to beta_end", lo=0.0, hi=1.0)
    beta_end: float = opt(1.0, "final importance-sampling exponent", lo=0.0, hi=1.0)
    beta_steps: int = opt(100_000, "sample calls over which beta is annealed linearly", lo=1, hi=10**12)
    priority_eps: float = opt(1e-6, "added to |TD error| so no item's priority is zero", lo=1e-12, hi=1.0)
    expert_bonus: float = opt(1e-3, "priority bonus of expert items (DQfD's epsilon_d)", lo=0.0, hi=1e6)
    expert_fraction: float = opt(0.5, "share of each batch drawn from expert data with sampler=mix (RLPD: 0.5)",
                                 lo=0.0, hi=1.0)
    min_size: int = opt(500, "agent items stored before the first sample is served", lo=1, hi=100_000_000)
    samples_per_insert: float = opt(32.0, "items sampled per agent item inserted (0 = unlimited)", lo=0.0, hi=1e6)
    error_buffer: float = opt(2000.0, "tolerance of the samples-per-insert ratio, in items", lo=1.0, hi=1e12)
    expert_dir: str = opt("data/expert-default-k05-odom-model", "directory of the expert episodes (named for what "
                          "they hold: the default preset's, scan memory kept 0.5 m, moved by noisy odometry, the "
                          "depth model's maps, expert.stored_depth): `sesa collect-expert` writes them there "
                          "(and `sesa train` first, when it holds none), the replay server loads them at start "
                          "('' = none)")
    snapshot_dir: str = opt("", "where snapshots go and are restored from ('' = <run.dir>/<run.name>/replay)")
    snapshot_every_s: float = opt(300.0, "seconds between periodic snapshots (0 = only on SIGTERM)", lo=0.0, hi=1e6)
    wal: bool = opt(True, "log every accepted insert chunk to disk (<snapshot_dir>/wal) before acknowledging it, "
                    "so a killed server restarts with everything it acknowledged (snapshot + log)")
    wal_fsync: bool = opt(False, "fsync the log after every chunk: survives a lost machine, not only a killed "
                          "process, at the disk's sync latency per chunk")
    insert_queue: int = opt(64, "decoded-insert queue length; when full, inserts block upstream (backpressure)",
                            lo=1, hi=100_000)
    max_chunk_rows: int = opt(4096, "largest transitions chunk accepted, in rows", lo=1, hi=1_000_000)
    shards: int = opt(1, "replay servers of the run, each with its own table, log, snapshots, rate limiter and "
                      "every K-th expert episode; actors go to one by a stable hash of their id, and the "
                      "learner draws across them as from one table (docs/REPLAY.md#shards)", lo=1, hi=64)
    shard: int = opt(0, "which of the replay.shards servers this replay process is (0 .. shards-1)", lo=0, hi=63)
    sample_timeout_s: float = opt(1.0, "how long a sample query waits for the rate limiter before 'not_ready'",
                                  lo=0.0, hi=3600.0)

    def check(self) -> None:
        if self.shard >= self.shards:
            raise ConfigError(f"replay.shard={self.shard} must be below replay.shards={self.shards}")
        if self.shards > 1 and self.sampler == "mix":  # its fixed expert share is per table, not of the union
            raise ConfigError("replay.shards > 1 draws as one table by mass: it needs replay.sampler=prioritized "
                              "or uniform, not mix")
        if self.samples_per_insert > 0 and self.error_buffer < max(1.0, self.samples_per_insert):
            raise ConfigError(f"replay.error_buffer={self.error_buffer} must be >= max(1, replay.samples_per_insert="
                              f"{self.samples_per_insert}), or one insert could overshoot the ratio for good")
