"""Which depth maps the policy sees: the renderer's (oracle ablation) or the depth model's."""

from __future__ import annotations

import zenoh

from common.config import Config
from common.sim.wrappers import DepthSource, OracleDepth


def make_depth_source(cfg: Config, session: zenoh.Session) -> DepthSource:
    if cfg.sim.depth_source == "oracle":
        return OracleDepth()
    from services.depth.client import make_model_depth_source  # the batched depth service

    return make_model_depth_source(cfg, session)
