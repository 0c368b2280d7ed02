"""The paper's setting end to end: the policy sees the depth model's maps, served by the depth service; here by
two depth servers (depth.servers=2, actor i asks server i % 2), to actors stepping their envs in two groups
(actor.depth_pipeline=2)."""

from services.run.launcher import prepare, train


def test_tiny_run_with_two_depth_servers_and_pipelined_actors(tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}", "sim.image_size=32",
                           "sim.depth_source=model", "train.total_env_steps=600", "depth.servers=2",
                           "actor.envs_per_actor=4", "actor.depth_pipeline=2"], resume=None)
    out = train(cfg)
    assert out["rows_sent"] == out["rows_stored"] > 0 and out["replay_gaps"] == 0
    assert out["updates"] > 0 and out["last_eval"]["weight_version"] >= 0
    assert len(out["depth_frames"]) == 2 and min(out["depth_frames"]) > 0, out["depth_frames"]  # both served
