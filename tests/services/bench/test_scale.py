"""`sesa bench scale` through the CLI at a tiny size: its keys, nothing lost, its figures positive (no speed
asserted: speed goals live in the bench's output, docs/bench/scale.txt)."""

import os

import pytest

from services.bench.scale import cpu_s
from services.cli import main
from tests.services.bench.test_cli import run_bench

KEYS = {"replay_batches_per_s", "depth_frames_per_s", "depth_pipeline_speedup", "depth_pipeline_of_ideal",
        "cpu_s_per_sample", "cpu_s_per_insert", "cpu_s_per_depth_frame", "cpu_s_per_routed_msg", "saturates_first",
        "lost_rows"}
TINY = ("--actors", "2", "--steps", "16", "--envs", "4", "--updates", "20", "--repeats", "1", "--pipeline-envs", "4",
        "--pipeline-groups", "2", "--pipeline-latency-ms", "5", "--pipeline-steps", "2", "--pipeline-repeats", "1",
        "sim.image_size=16", "actor.chunk_rows=16", "learner.batch_size=16")


def test_bench_scale(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the children's logs under runs/bench-scale/
    res = run_bench(capsys, "scale", "--shards", "1,2", *TINY)
    assert KEYS <= set(res)
    assert res["lost_rows"] == 0
    assert set(res["replay_batches_per_s"]) == set(res["depth_frames_per_s"]) == {"1", "2"}
    assert min(res["replay_batches_per_s"].values()) > 0 and min(res["depth_frames_per_s"].values()) > 0
    assert min(res[k] for k in KEYS if k.startswith(("cpu_s", "depth_pipeline"))) > 0
    assert res["saturates_first"] in {"replay", "depth", "router"}
    assert (tmp_path / "runs" / "bench-scale" / "replay-1-K2-0.log").exists()  # shard 1 ran, logging there


@pytest.mark.parametrize("args", [("--shards", "0"), ("--shards", "1,x")])
def test_bad_shard_counts_refused(capsys, args):
    with pytest.raises(SystemExit):
        run_bench(capsys, "scale", *args)
    assert "--shards" in capsys.readouterr().err


def test_no_actor_rows_refused(capsys):
    assert main(["bench", "scale", "--steps", "1", "--envs", "1"]) != 0
    assert "under one chunk" in capsys.readouterr().err


def test_cpu_s_counts_this_process():
    before = cpu_s(os.getpid())
    sum(i * i for i in range(3_000_000))  # some CPU work, well over one clock tick
    assert cpu_s(os.getpid()) > before


def test_bad_pipeline_groups_refused_before_the_runs(capsys):
    assert main(["bench", "scale", "--pipeline-envs", "4", "--pipeline-groups", "5"]) != 0
    assert "depth_pipeline" in capsys.readouterr().err
