"""Evaluation suites: seeds no training run draws, episodes fixed across processes, what `hard` changes."""

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.config import ActorConfig, ConfigError, DepthTrainConfig, SimConfig, load_config
from common.sim.env import NavEnv
from common.sim.layout import NO_ECHO
from common.suites import (ROTATION, ROTATION_START, SEED_BLOCK, SPLITS, SUITE_EPISODES, SUITES, TEST, TEST_EPISODES,
                           TEST_START, VALIDATION, episode_seed, get_suite, rotation_episodes, split_episodes,
                           suite_sim)
from services.controllers.expert import expert_seeds
from services.actor.worker import env_seeds
from services.depth.data import SPLITS as DEPTH_SPLITS, split_seeds
from tests.configs import paper_sim
from tests.protocols import committed_key

ROOT = Path(__file__).resolve().parents[2]
RUN_SEEDS = (0, 1, 2, 7, 42, 1234, 99_999, 2**31 - 1)   # config: run.seed in [0, 2**31 - 1]


def _suite_seed_ranges(suite, key) -> list[range]:
    """Its validation and rotation seeds, and its test split's."""
    return [range(episode_seed(suite, 0), episode_seed(suite, SUITE_EPISODES - 1) + 1),
            range(episode_seed(suite, TEST_START, key), episode_seed(suite, TEST_START + TEST_EPISODES - 1, key) + 1)]


def test_suite_seeds_are_disjoint_from_every_training_expert_and_depth_seed(tmp_path):
    key = committed_key(tmp_path / "repo")
    blocks = [b for s in SUITES.values() for b in _suite_seed_ranges(s, key)]
    assert all(b.start >= SEED_BLOCK for b in blocks)
    for i, a in enumerate(blocks):  # suites do not share seeds either
        assert all(a.stop <= b.start or b.stop <= a.start for b in blocks[i + 1:])
    drawn = set()
    for run_seed in RUN_SEEDS:
        for index in range(64):  # actor index: envs_per_actor seeds each; restarts start a new epoch
            for epoch in (0, 1, 1000):
                drawn.update(env_seeds(run_seed, "train", index, 16, epoch))
                drawn.update(env_seeds(run_seed, "policy", index, 1, epoch))
        drawn.update(expert_seeds(run_seed, 1000))
    depth = DepthTrainConfig(train_scenes=1_000_000, val_scenes=1_000_000, test_scenes=1_000_000)  # the config's most
    drawn.update(split_seeds(split, depth)[-1] for split in DEPTH_SPLITS)
    assert max(drawn) < SEED_BLOCK and min(drawn) >= 0
    assert not any(any(s in b for b in blocks) for s in drawn)


def test_episode_indices_and_windows():
    s = get_suite("standard")
    assert episode_seed(s, 0) == SEED_BLOCK and episode_seed(get_suite("hard"), 3) == 2 * SEED_BLOCK + 3
    assert list(split_episodes(3)) == [0, 1, 2] == list(split_episodes(3, VALIDATION))
    assert list(split_episodes(3, ROTATION)) == rotation_episodes(0, 3) == [ROTATION_START + k for k in range(3)]
    assert split_episodes(SUITE_EPISODES - ROTATION_START, ROTATION)[-1] == SUITE_EPISODES - 1
    w = [rotation_episodes(j, 10) for j in range(5)]
    assert w[0] == list(range(ROTATION_START, ROTATION_START + 10)) and w[1][0] == ROTATION_START + 10
    assert len({i for window in w for i in window}) == 50  # five windows, fifty different episodes
    last = (SUITE_EPISODES - ROTATION_START) // 10
    assert rotation_episodes(last, 10) == w[0]  # round the rotation split, then again from its start
    assert all(ROTATION_START <= i < SUITE_EPISODES for i in rotation_episodes(12_345, 7))
    for bad in (lambda: episode_seed(s, SUITE_EPISODES), lambda: episode_seed(s, -1), lambda: split_episodes(0),
                lambda: split_episodes(ROTATION_START + 1), lambda: split_episodes(1, "train"),
                lambda: split_episodes(SUITE_EPISODES - ROTATION_START + 1, ROTATION),
                lambda: episode_seed(s, TEST_START - 1), lambda: episode_seed(s, TEST_START + TEST_EPISODES),
                lambda: rotation_episodes(0, 0), lambda: get_suite("x")):
        with pytest.raises(ConfigError):
            bad()


def test_the_splits_never_overlap_for_any_suite_or_episode_count(tmp_path):
    """Validation, the training-time rotation (every window, any actor.eval_episodes the config allows) and the
    test split hold disjoint seeds in every suite, at the largest count each allows (`sesa eval --episodes N`
    refuses one more), and lie in their suite's own block."""
    key = committed_key(tmp_path / "repo")
    eval_hi = max(f.metadata["hi"] for f in dataclasses.fields(ActorConfig)
                  if f.name in ("eval_episodes", "final_eval_episodes"))
    for suite in SUITES.values():
        seeds = {}
        for name, sp in SPLITS.items():
            most = split_episodes(sp.size, name, key)
            with pytest.raises(ConfigError, match=f"holds 1 to {sp.size}"):
                split_episodes(sp.size + 1, name, key)
            seeds[name] = range(episode_seed(suite, most[0], key), episode_seed(suite, most[-1], key) + 1)
        for n in (1, 7, eval_hi):  # a run's rotating evaluations, whatever their size, stay in the rotation
            for window in (0, 1, (SUITE_EPISODES - ROTATION_START) // n, 10**9):
                window_episodes = rotation_episodes(window, n)
                assert min(window_episodes) in SPLITS[ROTATION] and max(window_episodes) in SPLITS[ROTATION]
        ranges = sorted(seeds.values(), key=lambda r: r.start)
        assert all(a.stop <= b.start for a, b in zip(ranges, ranges[1:])), seeds
        block = range((suite.code + 1) * SEED_BLOCK, (suite.code + 2) * SEED_BLOCK)
        assert all(r.start in block and r.stop - 1 in block for r in ranges)
        # far from both: half a block of seeds from the episodes driven before it and from the next suite's
        assert seeds[TEST].start - seeds[ROTATION].stop > 2**30 and block.stop - seeds[TEST].stop > 2**30


def test_the_test_split_is_refused_without_a_committed_protocol(tmp_path):
    s = get_suite("standard")
    for no_key in (None, "docs/protocol/x.md", object()):
        for drive in (lambda: split_episodes(1, TEST, no_key), lambda: episode_seed(s, TEST_START, no_key),
                      lambda: episode_seed(s, TEST_START + TEST_EPISODES - 1, no_key)):
            with pytest.raises(ConfigError, match="the test split is driven only under a committed protocol"):
                drive()
    key = committed_key(tmp_path / "repo")
    assert list(split_episodes(2, TEST, key)) == [TEST_START, TEST_START + 1]
    assert episode_seed(s, TEST_START, key) == SEED_BLOCK + TEST_START
    assert list(split_episodes(2, VALIDATION, key)) == [0, 1]  # a protocol may also name validation runs


def test_nothing_but_sesa_eval_asks_for_the_key():
    """Only `sesa eval --split test --protocol FILE` makes a Protocol (common/protocol.py's check): no study,
    in-run evaluation or bench can reach a test episode. `sesa export-policy --protocol` makes one too, to
    name it on a card: it drives no episode."""
    callers = sorted(str(f.relative_to(ROOT)) for top in ("common", "services", "studies")
                     for f in (ROOT / top).rglob("*.py") if "committed_protocol(" in f.read_text())
    assert callers == ["common/protocol.py", "services/cli/eval.py", "services/cli/export_policy.py"]


def test_evaluation_episode_counts_the_config_allows_fit_a_half_suite():
    fields = {f.name: f for f in dataclasses.fields(ActorConfig)}
    for name in ("eval_episodes", "final_eval_episodes"):
        assert fields[name].metadata["hi"] <= ROTATION_START, name


def test_standard_is_the_runs_sim_and_hard_is_denser_and_longer():
    sim = paper_sim(image_size=16)
    assert suite_sim(sim, get_suite("standard")) == sim
    hard = suite_sim(sim, get_suite("hard"))
    assert (hard.image_size, hard.max_episode_steps) == (sim.image_size, sim.max_episode_steps)  # the policy's
    found = {}
    for name, cfg in (("standard", sim), ("hard", hard)):
        env = NavEnv(cfg, render_camera=False)
        counts, no_echo, straight, optimal = [], 0, [], []
        try:
            for i in range(20):
                env.reset(seed=episode_seed(get_suite(name), i))
                lay = env.layout
                counts.append(len(lay.obstacles))
                no_echo += sum(o.material in NO_ECHO for o in lay.obstacles)
                straight.append(math.dist(lay.start[:2], lay.goal))
                optimal.append(lay.optimal_path_m)
        finally:
            env.close()
        assert cfg.obstacles_min <= min(counts) and max(counts) <= cfg.obstacles_max
        assert min(straight) >= cfg.min_start_goal_m
        found[name] = (np.mean(counts), no_echo / sum(counts), np.mean(optimal))
    assert found["hard"][0] > 2 * found["standard"][0] - 1     # 10-16 obstacles against 4-8
    assert found["hard"][1] > found["standard"][1]             # more black and mirror-like ones
    assert found["hard"][2] > 1.3 * found["standard"][2]       # longer shortest paths
    with pytest.raises(ConfigError, match="suite 'hard' does not fit"):
        suite_sim(load_config("tiny").sim, get_suite("hard"))  # 3 m arena: no room for 3 m apart


PROBE = """
import hashlib, sys
from tests.configs import paper_sim
from tests.protocols import committed_key
from common.sim.env import NavEnv
from common.suites import episode_seed, get_suite, rotation_episodes, suite_sim
for name, i in (("standard", 0), ("standard", 1), ("standard", rotation_episodes(3, 10)[4]), ("hard", 0)):
    suite = get_suite(name)
    env = NavEnv(suite_sim(paper_sim(image_size=16), suite))
    obs, _ = env.reset(seed=episode_seed(suite, i))
    h = hashlib.sha256(repr(env.layout).encode())
    for key in sorted(obs):
        h.update(obs[key].tobytes())
    print(name, i, h.hexdigest())
    env.close()
"""


def test_a_suite_episode_is_byte_identical_in_two_processes():
    runs = [subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True, check=True,
                           timeout=120).stdout.split("\n") for _ in range(2)]
    lines = [[ln for ln in r if ln.startswith(("standard", "hard"))] for r in runs]
    assert len(lines[0]) == 4 and lines[0] == lines[1]
    assert len({ln.split()[-1] for ln in lines[0]}) == 4  # and different episodes differ
