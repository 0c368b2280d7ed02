"""Samples-per-insert rate limiting, after Reverb's SampleToInsertRatio.

`diff = inserts * samples_per_insert - samples` is kept inside
`[min_size * spi - error_buffer, min_size * spi + error_buffer]`: a learner that runs ahead
waits for actors, actors that run ahead wait for the learner (backpressure, never drops).
Only agent items count: the expert region is there from the start and is not "inserted".
A replay shard (replay.shards > 1) holds the run's ratio, not its own: `others` (the other shards'
inserts, as the learner last heard them) counts with its own inserts, and its samples are the run's.
"""

from __future__ import annotations

from common.config import ConfigError


class RateLimiter:
    def __init__(self, min_size: int, samples_per_insert: float = 0.0, error_buffer: float = 1.0):
        if min_size < 1:
            raise ConfigError(f"rate limiter min_size={min_size} must be >= 1")
        if samples_per_insert < 0:
            raise ConfigError(f"samples_per_insert={samples_per_insert} must be >= 0")
        if samples_per_insert > 0 and error_buffer < max(1.0, samples_per_insert):
            raise ConfigError(f"error_buffer={error_buffer} must be >= max(1, samples_per_insert="
                              f"{samples_per_insert}) or one insert could overshoot the ratio for good")
        self.min_size = min_size
        self.spi = samples_per_insert
        self.error_buffer = error_buffer
        self.inserts = 0
        self.samples = 0
        self.others = 0  # the other shards' inserts (0 with one server)

    def _diff(self) -> float:
        return (self.inserts + self.others) * self.spi - self.samples

    def can_insert(self) -> bool:
        if self.spi == 0 or self.inserts + self.others < self.min_size:
            return True
        return self._diff() <= self.min_size * self.spi + self.error_buffer

    def can_sample(self, batch_size: int) -> bool:
        if self.inserts + self.others < self.min_size:
            return False
        if self.spi == 0:
            return True
        return self._diff() - batch_size >= self.min_size * self.spi - self.error_buffer

    def inserted(self, n: int) -> None:
        self.inserts += n

    def sampled(self, n: int) -> None:
        self.samples += n

    def state(self) -> dict:
        return {"inserts": self.inserts, "samples": self.samples}

    def restore(self, state: dict) -> None:
        self.inserts, self.samples = int(state["inserts"]), int(state["samples"])
