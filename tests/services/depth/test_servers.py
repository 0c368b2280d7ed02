"""depth.servers=K: rollout actor i asks server i % K, each server on keys of its own (server 0 on the one-server
keys), answering only its own clients."""

import numpy as np
import pytest

from common.config import load_config
from common.spec import make_spec
from common.transport import Keys, open_session
from services.actor.process import depth_server
from services.depth.client import make_depth_source
from services.depth.server import ZenohDepth, build_server


def test_actors_are_assigned_round_robin_and_server_zero_keeps_the_one_server_keys():
    cfg = load_config("tiny", ["depth.servers=2"])
    assert [depth_server(cfg, i) for i in range(5)] == [0, 1, 0, 1, 0]
    assert [depth_server(load_config("tiny", []), i) for i in range(3)] == [0, 0, 0]
    keys = Keys("r")
    assert keys.depth_of(0) == keys.depth == "sesa/r/depth/infer" and keys.depth_service(0) == "depth"
    assert keys.depth_of(1) == "sesa/r/depth-1/infer" and keys.depth_service(1) == "depth-1"


def test_each_server_answers_the_actors_assigned_to_it(zenoh_router):
    cfg = load_config("tiny", ["run.name=t", "sim.depth_source=model", "depth.model=oracle", "depth.servers=2",
                               "sim.image_size=16", "depth.timeout_s=0.3", "depth.retries=0", "depth.patience_s=0"])
    cfg.transport = zenoh_router
    server = build_server(cfg).start()
    zenoh = ZenohDepth(server, Keys("t"), zenoh_router, index=1)  # server 1 alone is up
    n = make_spec(cfg.sim).image_size
    rgb, truth = np.zeros((2, n, n, 3), np.uint8), np.full((2, n, n), 1.25, np.float32)
    try:
        with open_session(zenoh_router) as session:
            actor_1, actor_2 = (make_depth_source(cfg, session, server=depth_server(cfg, i))[0] for i in (1, 2))
            np.testing.assert_array_equal(actor_1.predict_mm(rgb, truth), np.full((2, n, n), 1250, np.uint16))
            assert actor_1.client.stats()["requests"] == 1  # server 1's stats, under its own name
            with pytest.raises(TimeoutError):
                actor_2.predict_mm(rgb, truth)  # server 0's actor: nobody answers it
    finally:
        server.close()
        zenoh.close()
