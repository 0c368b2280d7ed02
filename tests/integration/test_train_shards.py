"""`sesa train` with replay.shards=2: two replay Ray actors, the actors split between them, the learner
drawing from both."""

from services.run.launcher import prepare, train


def test_a_tiny_run_on_two_replay_shards_loses_nothing_and_learns(tmp_path):
    cfg = prepare("tiny", [f"run.dir={tmp_path}", f"replay.expert_dir={tmp_path / 'expert'}", "replay.shards=2",
                           "replay.samples_per_insert=4", "train.total_env_steps=800"], resume=None)
    out = train(cfg)
    assert out["env_steps"] >= 800 and out["updates"] > 0
    assert out["rows_sent"] == out["rows_stored"] > 0 and out["replay_gaps"] == 0
    assert all(sent == acked for sent, acked in out["seqs"].values()), out["seqs"]
    for shard in (0, 1):  # actor-0 and actor-1 go to shards 0 and 1: each kept its own snapshot
        assert list((tmp_path / "tiny" / "replay" / f"shard-{shard}").glob("snapshot-*.json")), shard
