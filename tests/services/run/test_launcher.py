"""The launcher's progress bar, its progress file and stop requests, without starting a run."""

import json
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from common.config import load_config
from common.build import run_paths
from services.run.launcher import Progress, Stop, _descendants, _drive, reap

STATS = {"env_steps": 1200, "updates": 300, "weight_version": 250, "timeouts": 4,
         "learner_runtime": "cpu/fp32/channels_last"}


@pytest.mark.parametrize("limits,by_time,total", [
    (["train.total_env_steps=5000", "train.max_minutes=0"], False, 5000),
    (["train.total_env_steps=0", "train.max_minutes=2"], True, 120),
    (["train.total_env_steps=5000", "train.max_minutes=2"], False, 5000),
    (["train.total_env_steps=0", "train.max_minutes=0"], False, None),
])
def test_the_bar_counts_toward_the_limit_and_moves_while_evaluating(limits, by_time, total):
    cfg = load_config("tiny", limits)
    progress = Progress(cfg, before=1000, t0=time.monotonic() - 30)
    try:
        assert progress.by_time == by_time and progress.bar.total == total
        progress.update(STATS, evaluating=True, last_success=0.5)
        shown = str(progress.bar)
        if by_time:  # elapsed / limit, with an ETA, and the env steps beside it
            assert progress.bar.n == pytest.approx(30, abs=2) and "/120 s" in shown and "steps=1200" in shown
        else:
            assert progress.bar.n == 1200
        assert "eval=running" in shown and "updates=300" in shown and "timeouts=4" in shown
        assert ("time_left" in shown) == (total == 5000 and "train.max_minutes=2" in limits)
        progress.update(STATS, evaluating=False, last_success=0.5)
        assert "eval=running" not in str(progress.bar)
    finally:
        progress.bar.close()


def test_the_first_signal_asks_to_stop_and_the_second_is_counted(capsys):
    # what was there before: Python's default_int_handler, or SIG_IGN in a process started in the
    # background by a non-interactive shell (which ignores SIGINT for its background jobs)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with Stop().installed() as stop:
        assert signal.getsignal(signal.SIGINT) is stop and signal.getsignal(signal.SIGTERM) is stop
        signal.raise_signal(signal.SIGINT)
        assert stop.count == 1 and stop.event.is_set()
        signal.raise_signal(signal.SIGTERM)
        assert stop.count == 2
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before  # put back as it was
    assert "stopping (SIGINT)" in capsys.readouterr().err


class _Killed(Exception):
    pass


def test_a_run_killed_outright_has_left_its_last_polled_env_steps_to_resume_from(tmp_path):
    """No stop, no `finish`: the process just ends (here: its 6th poll raises). What a resume reads
    (progress.json) is the count of the last poll, not of a stop long before."""
    cfg = load_config("tiny", [f"run.dir={tmp_path}", "train.total_env_steps=100000", "train.max_minutes=0",
                               "train.poll_s=0.1", "actor.eval_every_steps=1000000"])
    paths = run_paths(cfg)
    paths.root.mkdir(parents=True)
    paths.progress.write_text(json.dumps({"env_steps": 2484, "updates": 333, "saved": True,  # an earlier stop's
                                          "learner_runtimes": [[0, "cpu/bf16/channels_last"]]}))  # on AMX
    polls = []

    def poll():
        if len(polls) == 6:
            raise _Killed
        polls.append({**STATS, "env_steps": 2484 + 1000 * len(polls), "updates": 333 + 400 * len(polls)})
        return polls[-1]

    run = SimpleNamespace(paths=paths, poll=poll, evals=[])
    with pytest.raises(_Killed):
        _drive(run, cfg, time.monotonic(), 2484, Stop())
    # resumed on a machine without AMX: the run says from which env step its learner ran in fp32
    assert json.loads(paths.progress.read_text()) == {
        "env_steps": 7484, "updates": 2333, "saved": False,
        "learner_runtimes": [[0, "cpu/bf16/channels_last"], [2484, "cpu/fp32/channels_last"]]}
    assert [p.name for p in paths.root.iterdir()] == [paths.progress.name]  # replaced in place, no temp left


def test_what_outlives_the_grace_is_killed_and_named_and_what_ended_is_left_alone():
    stuck = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    done = subprocess.Popen([sys.executable, "-c", "pass"])
    done.wait()  # ended (and reaped) before the grace: nothing to kill
    assert stuck.pid in _descendants()
    t0 = time.monotonic()
    killed = reap({stuck.pid, done.pid}, grace_s=0.5)
    assert time.monotonic() - t0 >= 0.5  # it waited the grace out first
    assert killed == [f"{sys.executable} -c import time; time.sleep(60)"]
    assert stuck.wait(10) == -signal.SIGKILL
    assert reap({stuck.pid}, grace_s=5.0) == []  # a zombie or a gone process ends the wait at once


@pytest.mark.parametrize("gpus", [(), ("ray.learner_gpus=0.5", "ray.depth_gpus=0.5")])
def test_the_learner_and_depth_actors_ask_ray_for_the_configured_gpus(tmp_path, monkeypatch, gpus):
    """Run's Ray actors with the options Ray is given (Ray itself stood in for: no cluster needed)."""
    import services.run.launcher as launcher
    import services.run.ray_actors as ray_actors

    asked = {}

    def remote(cls, instance, run, **options):
        asked[instance] = options
        handle = SimpleNamespace(stats=SimpleNamespace(remote=lambda: {"model": "m"}))
        return SimpleNamespace(remote=lambda *a, **kw: handle)

    monkeypatch.setattr(ray_actors, "remote", remote)
    monkeypatch.setattr(launcher.ray, "get", lambda ref: ref)
    # train.placement_timeout_s=0: no waiting for the stand-ins to start (tests/integration/test_placement.py)
    cfg = load_config("tiny", [f"run.dir={tmp_path}", "sim.depth_source=model", "train.placement_timeout_s=0", *gpus])
    launcher.Run(cfg, router=None)
    want = 0.5 if gpus else 0.0
    assert asked["learner"]["num_gpus"] == asked["depth"]["num_gpus"] == want
    assert "num_gpus" not in asked["replay"] and "num_gpus" not in asked["actor-0"]
