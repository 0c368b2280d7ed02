"""The paper's setting end to end: the policy sees the depth model's maps, served by the depth service."""

from services.run.launcher import prepare, train


def test_tiny_run_with_the_depth_service(tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}", "sim.image_size=32",
                           "sim.depth_source=model", "train.total_env_steps=600"], resume=None)
    out = train(cfg)
    assert out["rows_sent"] == out["rows_stored"] > 0 and out["replay_gaps"] == 0
    assert out["updates"] > 0 and out["last_eval"]["weight_version"] >= 0
