"""actor.depth_pipeline: the envs stepped in groups store the blocking loop's rows for the same seeds, with more
than one group's request at the depth server at once; a G the envs cannot make is refused."""

import numpy as np
import pytest
import torch

from common.build import build
from common.config import ConfigError, load_config
from common.sim.wrappers import OracleDepth
from common.spec import STEP_LAST
from common.transport import open_session
from services.actor.worker import worker_from
from services.bench.pipeline import StubDepth
from services.depth.client import DepthClient, ServedDepth
from tests.services.actor.test_worker_shield import _Writer

ENVS = 16


def _cfg(groups: int, *more: str):
    # episodes of 6 steps at most: resets (a single env's depth asked in the middle of a round) and chunk ends
    return load_config("tiny", ["sim.depth_source=oracle", "sim.image_size=16", "sim.max_episode_steps=6",
                                f"actor.envs_per_actor={ENVS}", f"actor.depth_pipeline={groups}", "actor.chunk_rows=4",
                                *more])


def _worker(cfg, depth, writer):
    torch.manual_seed(0)  # the same initial policy weights (a run's come from its learner)
    return worker_from(cfg, "actor-0", 0, depth, writer)


def _rows(groups: int, steps: int, depth=None, cfg=None) -> list:
    writer = _Writer()
    worker = _worker(cfg or _cfg(groups), depth or OracleDepth(), writer)
    for _ in range(steps):
        worker.step()
    worker.close()  # hands over the steps still in flight
    assert worker.env_steps == steps * ENVS
    return writer.chunks


def _assert_same(got: list, want: list) -> None:
    assert len(got) == len(want)
    for (env_a, a), (env_b, b) in zip(got, want):
        assert env_a == env_b and a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"env {env_a}, {k}")


@pytest.mark.parametrize("groups", [2, 4])
def test_the_pipelined_loop_stores_the_blocking_loops_rows(groups):
    blocking = _rows(1, 14)
    assert sum(bool(r["step_type"][-1] == STEP_LAST) for _, r in blocking) >= ENVS  # every env ended an episode at least
    _assert_same(_rows(groups, 14), blocking)


def test_more_than_one_groups_request_is_at_the_depth_server_at_once(zenoh_router):
    """The stub keeps every reply until two requests wait: the pipelined loop goes on (its next group's request
    arrives before the last one's reply), through the real client over Zenoh, storing the blocking loop's rows;
    the blocking loop waiting for each reply never hears back."""
    served = ("sim.depth_source=model", "depth.model=oracle", "sim.max_episode_steps=200", "depth.retries=0",
              "depth.patience_s=0")
    cfg = _cfg(4, *served, "depth.timeout_s=10")  # a loaded machine's round trip, many times over
    built = build(cfg)
    with open_session(zenoh_router) as server, open_session(zenoh_router) as session:
        stub = StubDepth(server, built.keys, built.spec, latency_s=0.0)
        client = DepthClient.from_config(session, cfg, built)
        writer = _Writer()
        worker = _worker(cfg, ServedDepth(client, 0.0), writer)  # its first maps asked one by one
        stub.hold = 2
        for _ in range(3):
            worker.step()
        worker.close()
        assert stub.most_in_flight >= 2 and client.counts["timeouts"] == client.counts["retries"] == 0
        _assert_same(writer.chunks, _rows(1, 3, cfg=_cfg(1, "sim.max_episode_steps=200")))

        stub.hold = 1
        one = _cfg(1, *served, "depth.timeout_s=1")
        blocking = worker_from(one, "actor-0", 0, ServedDepth(DepthClient.from_config(session, one, built), 0.0),
                               _Writer())
        stub.hold = 2
        with pytest.raises(TimeoutError):
            blocking.step()
        stub.close()


def test_the_pipeline_runs_where_the_depth_answers_in_this_process():
    """A `DepthSource` with nothing to wait for (the oracle, an in-process server) answers at submit."""
    depth = OracleDepth()
    rgb, truth = np.zeros((2, 4, 4, 3), np.uint8), np.full((2, 4, 4), 1.5, np.float32)
    np.testing.assert_array_equal(depth.submit(rgb, truth)(), depth.predict_mm(rgb, truth))


@pytest.mark.parametrize("groups, why", [(0, "actor.depth_pipeline=0 is out of range"),
                                         (ENVS + 1, "exceeds actor.envs_per_actor")])
def test_a_bad_group_count_is_a_config_error(groups, why):
    with pytest.raises(ConfigError, match=why):
        _cfg(groups)
