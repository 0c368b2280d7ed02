"""Typed configuration: one dataclass per section, YAML presets, `key=value` overrides.

Every field carries a help string and, where it makes sense, an allowed range or set of choices
(common/config/options.py); the dataclass defaults are the `default` preset, what `sesa train`
runs. The loader (common/config/loader.py) refuses unknown, renamed, mistyped and out-of-range
keys with a `ConfigError` that names the field.
"""

from common.config.depth import DepthConfig, DepthTrainConfig
from common.config.expert import ExpertConfig, ReactiveConfig
from common.config.learner import ABLATION_SWITCHES, LearnerConfig
from common.config.loader import (PRESET_DIR, config_from_dict, describe, dump_yaml, load_config, parse_override,
                                  preset_path, to_dict, validate)
from common.config.options import KEY_SEGMENT, ConfigError, check_segment, opt
from common.config.renamed import RENAMED, reject_renamed
from common.config.replay import ReplayConfig
from common.config.robot import RobotConfig
from common.config.root import Config
from common.config.run import ActorConfig, RayConfig, RunConfig, TrainConfig
from common.config.sim import SIM_ADDED_LATER, SimConfig
from common.config.transport import MetricsConfig, TransportConfig

__all__ = ["ABLATION_SWITCHES", "KEY_SEGMENT", "PRESET_DIR", "RENAMED", "SIM_ADDED_LATER", "ActorConfig", "Config",
           "ConfigError", "DepthConfig", "DepthTrainConfig", "ExpertConfig", "LearnerConfig", "MetricsConfig",
           "RayConfig", "ReactiveConfig", "ReplayConfig", "RobotConfig", "RunConfig", "SimConfig", "TrainConfig",
           "TransportConfig", "check_segment", "config_from_dict", "describe", "dump_yaml", "load_config", "opt",
           "parse_override", "preset_path", "reject_renamed", "to_dict", "validate"]
