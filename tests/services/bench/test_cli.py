"""Every `sesa bench` subcommand through the CLI at a tiny size: exit 0, its last stdout line JSON with the keys
it documents (`sesa bench --help`: "each prints its figures as a JSON line last"). The benches' own figures are
checked in their test files; collect's and policy's CLI runs are in test_collect.py and
tests/services/actor/test_deploy.py, commits', depth's and stall's in their files, chaos' in test_chaos.py."""

import json

import pytest

from services.cli import main


# A run as short as a bench's figures allow: no expert data to collect first, no evaluation, no step budget
SHORT_RUN = ("replay.expert_dir=''", "train.total_env_steps=0", "actor.eval_every_steps=100000",
             "actor.final_eval_episodes=1")


def run_bench(capsys, *args: str, stderr: list | None = None) -> dict:
    """The bench's JSON (its stdout's last line), after checking it exited 0; its stderr appended to `stderr`."""
    assert main(["bench", *args]) == 0
    out, err = capsys.readouterr()
    if stderr is not None:
        stderr.append(err)
    return json.loads(out.strip().splitlines()[-1])


def test_bench_env(capsys):
    res = run_bench(capsys, "env", "--steps", "20", "--repeats", "1", "sim.image_size=16")
    assert {"steps", "steps_per_s", "step_ms", "render_ms", "physics_ms", "reset_ms", "step_to_render"} <= set(res)


@pytest.mark.parametrize("preset", ["default", "paper"])
def test_bench_replay_under_each_preset(capsys, tmp_path, monkeypatch, preset):
    """The paper preset's Zenoh stage once failed: its server ran the default preset (P_t 28 wide, not 4)."""
    monkeypatch.chdir(tmp_path)
    err = []
    res = run_bench(capsys, "replay", "--preset", preset, "--repeats", "1", "--seconds", "0.5",
                    "replay.capacity=1000", "sim.image_size=16", stderr=err)
    assert {"capacity", "image_size", "frame_stack", "batch", "ours_insert_rows_per_s", "ours_sample_per_s",
            "cpprb_insert_rows_per_s", "cpprb_sample_per_s", "sample_ratio_vs_cpprb", "table_bytes",
            "memory_ratio", "skipped", "zenoh_inserted_transitions_per_s", "zenoh_sampled_batches_per_s"} <= set(res)
    assert res["zenoh_sampled_batches_per_s"] > 0 and res["ours_sample_per_s"] > 0
    assert (res["cpprb_sample_per_s"] is None) == ("cpprb" in res["skipped"])
    log = tmp_path / "runs" / "bench-replay" / "replay-server.log"
    assert "replay INFO" in log.read_text() and f"log {log}" in err[0]  # the server's log, where the bench says


def test_bench_learner(capsys):
    res = run_bench(capsys, "learner", "--updates", "1", "--repeats", "1", "--variants", "sac", "--modes", "fp32,bf16",
                    "sim.image_size=16", "learner.batch_size=4", "learner.hidden_1=16", "learner.hidden_2=16",
                    "learner.feature_dim=8", "learner.device=cpu")
    assert {"host", "image_size", "frame_stack", "batch_size", "updates", "repeats", "results", "speedup_vs_fp32",
            "skipped"} <= set(res)
    assert set(res["results"]["sac"]) | set(res["skipped"]) == {"fp32", "bf16"}  # measured or said why not


def test_bench_robot(capsys, tmp_path):
    res = run_bench(capsys, "robot", "--episodes", "1", "--dir", str(tmp_path), "sim.max_episode_steps=20")
    assert {"suite", "episodes", "policy", "closed_loop", "eval", "paired", "same_path", "frames_unanswered",
            "latency_ms", "robot"} <= set(res)
    assert res["latency_ms"]["decisions"] > 0
    assert {"router.log", "robot.log", "sim-robot.log"} <= {p.name for p in tmp_path.iterdir()}


def test_bench_fuzz(capsys, tmp_path, monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    res = run_bench(capsys, "fuzz", "--rate", "50", "--seconds", "1", "--rounds", "1", "--kinds", "",
                    "--preset", "tiny", *SHORT_RUN, f"run.dir={tmp_path}")
    assert {"rate_msg_per_s", "seconds", "rounds", "kinds"} <= set(res)
    assert set(res["kinds"]) == {"all"} and res["kinds"]["all"]["ratio_median"] > 0


def test_bench_pipeline(capsys):
    res = run_bench(capsys, "pipeline", "--envs", "4", "--groups", "2", "--latency-ms", "5", "--steps", "2",
                    "--repeats", "1", "--preset", "tiny", "sim.image_size=16")
    assert {"envs", "G", "L_ms", "C_ms", "blocking_ms_per_step", "pipelined_ms_per_step", "speedup", "ideal",
            "of_ideal", "runs_ms"} <= set(res)
    assert res["G"] == 2 and res["L_ms"] == 5 and res["C_ms"] > 0 and res["of_ideal"] == res["speedup"] / res["ideal"]


def test_bench_pipeline_refuses_more_groups_than_envs():
    from common.config import ConfigError, load_config
    from services.bench.pipeline import run_pipeline_bench

    with pytest.raises(ConfigError, match="actor.depth_pipeline=5 groups exceeds actor.envs_per_actor=4"):
        run_pipeline_bench(load_config("tiny", []), envs=4, groups=5)
