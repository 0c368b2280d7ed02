"""A run whose Ray actors fit no node fails naming them, instead of waiting at 0 env steps for good."""

import pytest

from services.run.launcher import prepare, train


def test_actors_no_node_can_place_fail_the_run_by_name(tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}",
                           "actor.resource=nowhere", "train.placement_timeout_s=20"], resume=None)
    with pytest.raises(RuntimeError, match=r"actor-0, actor-1 not started within train.placement_timeout_s=20: "
                                           r"no node has the resources"):
        train(cfg)
