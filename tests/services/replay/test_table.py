import math

import numpy as np
import pytest

from common.wire import STEP_FIRST, STEP_MID
from services.replay.table import power
from tests.services.replay.helpers import episode_rows, expert_episode, make_table, rows


def stack_values(batch, key="stack"):
    """s = frames[:, :K], s' = frames[:, 1:], as the wire format documents."""
    frames = batch["frames"][:, :, 0, 0].astype(int)
    return frames[:, :-1] if key == "stack" else frames[:, 1:]


def test_stacks_are_exact_at_episode_start_and_across_episodes():
    t = make_table()
    t.insert(("a", 0), episode_rows(100, 3))   # 100..103, 103 LAST
    t.insert(("a", 0), episode_rows(200, 2))   # a new episode right after a LAST row
    seen = {}
    for _ in range(20):
        b = t.sample(np.random.default_rng(_), 16)
        for s, ns, r, d in zip(stack_values(b), stack_values(b, "next_stack"), b["reward"], b["done"]):
            seen[int(r)] = (list(s), list(ns), bool(d))
    assert seen == {
        100: ([100, 100, 100, 100], [100, 100, 100, 101], False),
        101: ([100, 100, 100, 101], [100, 100, 101, 102], False),
        102: ([100, 100, 101, 102], [100, 101, 102, 103], True),
        200: ([200, 200, 200, 200], [200, 200, 200, 201], False),
        201: ([200, 200, 200, 201], [200, 200, 201, 202], True),
    }


def test_interleaved_streams_keep_their_own_history():
    t = make_table()
    t.insert(("a", 0), rows([1, 2], [STEP_FIRST, STEP_MID]))
    t.insert(("b", 0), rows([50, 51], [STEP_FIRST, STEP_MID]))
    t.insert(("a", 0), rows([3, 4], [STEP_MID, STEP_MID]))
    b = t.sample(np.random.default_rng(0), 64)
    by_reward = {int(r): list(s) for r, s in zip(b["reward"], stack_values(b, "next_stack"))}
    assert by_reward[2] == [1, 1, 2, 3] and by_reward[3] == [1, 2, 3, 4] and by_reward[50] == [50, 50, 50, 51]


def test_ring_wrap_around_is_exact_and_broken_histories_are_never_sampled():
    t = make_table(capacity=10)
    t.insert(("a", 0), rows(np.arange(1, 8), [STEP_FIRST] + [STEP_MID] * 6))
    for v in range(8, 30, 3):  # keeps wrapping the 10-slot ring
        t.insert(("a", 0), rows(np.arange(v, v + 3), [STEP_MID] * 3))
    newest = 31
    for seed in range(30):
        b = t.sample(np.random.default_rng(seed), 32)
        for s, ns in zip(stack_values(b), stack_values(b, "next_stack")):
            assert list(ns) == [s[0] + 1, s[1] + 1, s[2] + 1, s[3] + 1]
            assert list(s) == list(range(s[0], s[0] + 4))      # 4 consecutive real frames
            assert s[0] >= newest - 10 + 1                      # nothing read from an evicted slot
    assert t.num_items(False) == 10 - 4  # 10 rows: newest has no s' yet, 3 oldest lack history


def test_expert_items_survive_eviction():
    t = make_table(capacity=8, expert_rows=6)
    t.load_expert([expert_episode(5, 1000)])
    for v in range(0, 100, 4):
        t.insert(("a", 0), rows(np.arange(v, v + 4), [STEP_FIRST if v == 0 else STEP_MID] + [STEP_MID] * 3))
    assert t.num_items(True) == 5
    b = t.sample(np.random.default_rng(0), 256)
    assert set(np.unique(stack_values(b)[:, -1][b["key"] < 6])) == {1000, 1001, 1002, 1003, 1004}


def test_stale_priority_update_is_ignored():
    t = make_table(capacity=8, sampler="prioritized")
    t.insert(("a", 0), rows(np.arange(5), [STEP_FIRST] + [STEP_MID] * 4))
    key = int(t.sample(np.random.default_rng(0), 1)["key"][0])
    for v in range(5, 40, 5):
        t.insert(("a", 0), rows(np.arange(v, v + 5), [STEP_MID] * 5))
    before = t.tree._sum.copy()
    assert t.update_priorities(np.array([key]), np.array([123.0])) == 0
    assert t.counters["stale_priority_updates"] == 1
    np.testing.assert_array_equal(before, t.tree._sum)


def test_sampling_frequency_is_proportional_to_priority_alpha():
    n, alpha = 50, 0.6
    t = make_table(capacity=n + 1, sampler="prioritized", alpha=alpha, priority_eps=1e-9)
    t.insert(("a", 0), rows(np.arange(n + 1), [STEP_FIRST] + [STEP_MID] * n))
    keys = np.arange(n)
    pri = np.linspace(0.05, 5.0, n)
    assert t.update_priorities(keys, pri) == n
    counts = np.zeros(n)
    rng = np.random.default_rng(1)
    draws = 400
    for _ in range(draws):
        counts += np.bincount(t.sample(rng, 128)["key"], minlength=n)
    expected = pri ** alpha / (pri ** alpha).sum() * draws * 128
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 100, chi2  # 49 dof: the 99.99th percentile is ~95; a uniform sampler scores thousands
    uniform = np.full(n, draws * 128 / n)
    assert ((uniform - expected) ** 2 / expected).sum() > 1000  # the test can tell uniform apart


def test_importance_weights_match_the_formula():
    n = 20
    t = make_table(capacity=n + 1, sampler="prioritized", alpha=0.6, beta_start=0.4, beta_steps=10)
    t.insert(("a", 0), rows(np.arange(n + 1), [STEP_FIRST] + [STEP_MID] * n))
    pri = np.arange(1, n + 1, dtype=float)
    t.update_priorities(np.arange(n), pri)
    p = (pri + t.cfg.priority_eps) ** 0.6
    p /= p.sum()
    b = t.sample(np.random.default_rng(0), 64)
    np.testing.assert_allclose(b["prob"], p[b["key"]], rtol=1e-9)
    w = (n * p[b["key"]]) ** -0.4 / (n * p.min()) ** -0.4
    np.testing.assert_allclose(b["weight"], w, rtol=1e-6)
    for _ in range(20):
        t.sample(np.random.default_rng(0), 1)
    assert t.beta == 1.0  # annealed to beta_end


def test_priorities_are_raised_by_libms_pow_bit_for_bit():
    """The same bits on every CPU: NumPy's `**` takes an AVX-512 kernel where there is one, pow() does not."""
    x = np.random.default_rng(0).uniform(1e-6, 50.0, 5000)
    for exponent in (0.6, -0.4, 1.0):
        assert power(x, exponent).tolist() == [math.pow(v, exponent) for v in x]
    n = 30
    t = make_table(capacity=n + 1, sampler="prioritized", alpha=0.6)
    t.insert(("a", 0), rows(np.arange(n + 1), [STEP_FIRST] + [STEP_MID] * n))
    t.update_priorities(np.arange(n), x[:n])
    assert t.tree.get(np.arange(n)).tolist() == [math.pow(v + t.cfg.priority_eps, 0.6) for v in x[:n]]


def test_mix_sampler_draws_the_configured_expert_share():
    t = make_table(capacity=200, expert_rows=41, sampler="mix", expert_fraction=0.25)
    t.load_expert([expert_episode(40, 1000)])
    t.insert(("a", 0), rows(np.arange(101), [STEP_FIRST] + [STEP_MID] * 100))
    b = t.sample(np.random.default_rng(0), 128)
    assert (b["key"] < 41).sum() == 32
    np.testing.assert_allclose(b["prob"][b["key"] < 41], 0.25 / 40)
    np.testing.assert_allclose(b["prob"][b["key"] >= 41], 0.75 / 100)


def test_bad_priorities_are_refused():
    t = make_table()
    t.insert(("a", 0), episode_rows(0, 3))
    with pytest.raises(ValueError):
        t.update_priorities(np.array([0]), np.array([np.nan]))
