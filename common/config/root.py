"""The whole config, one field per section, and the checks that span sections."""

from __future__ import annotations

from dataclasses import dataclass, field

from common.config.depth import DepthConfig, DepthTrainConfig
from common.config.expert import ExpertConfig, ReactiveConfig
from common.config.learner import LearnerConfig
from common.config.options import ConfigError
from common.config.replay import ReplayConfig
from common.config.robot import RobotConfig
from common.config.run import ActorConfig, RayConfig, RunConfig, TrainConfig
from common.config.sim import SimConfig
from common.config.transport import MetricsConfig, TransportConfig
from common.constants import MAX_LINEAR_MPS


@dataclass
class Config:
    run: RunConfig = field(default_factory=RunConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    reactive: ReactiveConfig = field(default_factory=ReactiveConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    depth_train: DepthTrainConfig = field(default_factory=DepthTrainConfig)
    actor: ActorConfig = field(default_factory=ActorConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    ray: RayConfig = field(default_factory=RayConfig)
    transport: TransportConfig = field(default_factory=TransportConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)

    def check(self) -> None:
        if self.learner.barrier_weight > 0:
            if not self.sim.memory_bins:
                raise ConfigError("learner.barrier_weight > 0 reads P_t's scan memory: it needs sim.memory_bins > 0")
            reach = self.learner.barrier_margin_m + MAX_LINEAR_MPS * self.learner.barrier_horizon_s
            if reach >= self.sim.memory_range_m:  # a sector with nothing remembered reads the range: no barrier
                raise ConfigError(f"learner.barrier_margin_m + the arc's reach in learner.barrier_horizon_s ({reach:.3g} m) "
                                  f"must stay below sim.memory_range_m={self.sim.memory_range_m}, the gap an empty "
                                  "sector reads")
            if self.learner.barrier_min_speed_mps > MAX_LINEAR_MPS:
                raise ConfigError(f"learner.barrier_min_speed_mps={self.learner.barrier_min_speed_mps} is above the "
                                  f"robot's top speed {MAX_LINEAR_MPS} m/s")
        # A sample needs batch_size items of slack; less than that and the limiter blocks both sides.
        if self.replay.samples_per_insert > 0 and 2 * self.replay.error_buffer < self.learner.batch_size:
            raise ConfigError(f"replay.error_buffer={self.replay.error_buffer} must be >= learner.batch_size / 2 = "
                              f"{self.learner.batch_size / 2} when replay.samples_per_insert > 0 "
                              "(inserts and samples would block each other forever)")
