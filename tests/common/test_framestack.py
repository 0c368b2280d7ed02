"""FrameStack against the stacks it replaced (the env wrapper's, the rollout worker's and the
evaluator's) and against the replay's padding, on episodes shorter than K too."""

import numpy as np
import pytest

from common.framestack import FrameStack, pad_history
from common.spec import STEP_LAST
from tests.services.replay.helpers import SPEC, episode_rows, expert_episode, frames, make_table


def wrapper_stack(episode: np.ndarray, k: int) -> list[np.ndarray]:
    """The env wrapper's former stack: filled at reset, shifted in place."""
    stack, out = np.zeros((k, *episode.shape[1:]), np.float32), []
    stack[:] = episode[0][None]
    out.append(stack.copy())
    for d in episode[1:]:
        stack[:-1] = stack[1:]
        stack[-1] = d
        out.append(stack.copy())
    return out


def rollout_stack(episode: np.ndarray, k: int) -> list[np.ndarray]:
    """The rollout worker's and the evaluator's former stack: np.repeat, then concatenate."""
    stack = np.repeat(episode[0][None], k, 0)
    out = [stack]
    for d in episode[1:]:
        stack = np.concatenate([stack[1:], d[None]])
        out.append(stack)
    return out


@pytest.mark.parametrize("k", [1, 3, 4])
def test_batched_stacks_are_the_old_stacks_of_every_env_across_resets(k):
    rng = np.random.default_rng(k)
    lengths = [[1, 2, 7], [5, 1, 4]]  # two envs, episodes shorter and longer than k, resets at different steps
    episodes = [[rng.uniform(0, 5, (n, 3, 4)).astype(np.float32) for n in env] for env in lengths]
    want = [[s for ep in env for s in rollout_stack(ep, k)] for env in episodes]
    old = [[s for ep in env for s in wrapper_stack(ep, k)] for env in episodes]
    assert all(np.array_equal(a, b) for i in range(2) for a, b in zip(want[i], old[i]))  # the two agreed
    seq = [[(ep, t) for ep in env for t in range(len(ep))] for env in episodes]  # (episode, step) per env step
    fs = FrameStack.of(np.stack([env[0][0] for env in episodes]), k)
    assert fs.stack.shape == (2, k, 3, 4) and fs.stack.dtype == np.float32 and len(fs) == 2
    for step in range(len(seq[0])):
        if step:
            fs.push(np.stack([ep[t] for ep, t in (s[step] for s in seq)]))
            for i, s in enumerate(seq):
                ep, t = s[step]
                if t == 0:  # env i started its next episode at this step
                    fs.reset(i, ep[0])
        for i in range(2):
            assert np.array_equal(fs.stack[i], want[i][step]), (k, i, step)
            assert np.array_equal(fs.newest[i], want[i][step][-1])


def test_the_stack_is_the_live_buffer_and_shapes_are_checked():
    fs = FrameStack(2, 3, (4, 4))
    assert np.asarray(fs) is fs.stack and not fs.stack.any()
    kept = np.array(fs, copy=True)
    fs.push(np.ones((2, 4, 4)))
    assert fs.stack[:, -1].all() and not kept.any()
    with pytest.raises(ValueError, match=r"push: frames of shape \(1, 4, 4\), expected \(2, 4, 4\)"):
        fs.push(np.ones((1, 4, 4)))
    with pytest.raises(ValueError, match=r"reset: frames of shape \(4, 5\)"):
        fs.reset(0, np.ones((4, 5)))
    with pytest.raises(ValueError, match="env 2 is not one of the 2 envs"):
        fs.reset(2, np.ones((4, 4)))
    with pytest.raises(ValueError, match="k >= 1"):
        FrameStack(1, 0, (4, 4))


def _pushed_stacks(depth_mm: np.ndarray, k: int) -> np.ndarray:
    """(T, k, H, W): the stack at each row of one episode, as a FrameStack holds it live."""
    fs, out = FrameStack.of(depth_mm[:1], k, np.uint16), [None] * len(depth_mm)
    out[0] = fs.stack[0].copy()
    for t in range(1, len(depth_mm)):
        fs.push(depth_mm[t:t + 1])
        out[t] = fs.stack[0].copy()
    return np.stack(out)


def test_the_replays_padding_gives_the_frame_stacks_stacks_on_short_episodes():
    k = SPEC.frame_stack
    assert k == 4
    expert = [expert_episode(2, 500)]               # 3 rows: 2 items, both shorter than k
    table = make_table(capacity=64, expert_rows=3)
    table.load_expert(expert)
    episodes = {}                                     # first row id -> the episode's depth_mm
    episodes[0] = expert[0]["depth_mm"]
    for env, (base, length) in enumerate([(0, 1), (100, 2), (200, 3), (300, 6)]):  # 1..3 steps: shorter than k
        rows = episode_rows(base, length)
        episodes[table.E + table.agent_total] = rows["depth_mm"]
        table.insert(("a0", env), rows)
    items = {first + t: (first, t) for first, ep in episodes.items() for t in range(len(ep) - 1)}
    assert table.size == len(items) == 2 + 1 + 2 + 3 + 6
    # every item's history by links is the stack FrameStack held at that row
    ids = np.array(sorted(items))
    hist = table._history(ids)
    by_links = np.stack([table.depth_mm[table.slot(h)] for h in hist[::-1]], axis=1)
    want = {first: _pushed_stacks(ep, k) for first, ep in episodes.items()}
    for row, (first, t) in zip(by_links, (items[i] for i in ids)):
        assert np.array_equal(row, want[first][t]), (first, t)
    # and what sampling serves: equal priorities, stratified, one draw per item
    batch = table.sample(np.random.default_rng(0), len(items))
    assert sorted(batch["key"]) == sorted(items)
    for key, f in zip(batch["key"], batch["frames"]):
        first, t = items[int(key)]
        assert np.array_equal(f[:k], want[first][t]) and np.array_equal(f[1:], want[first][t + 1]), (first, t)
    assert table.step_type[table.slot(ids[-1] + 1)] == STEP_LAST


def test_pad_history_repeats_an_episodes_first_row():
    prev = np.array([-1, 0, 1, -1, 3])  # two episodes: rows 0-2 and 3-4
    hist = pad_history(prev.__getitem__, np.array([0, 2, 4]), 4)
    assert np.stack(hist[::-1], 1).tolist() == [[0, 0, 0, 0], [0, 0, 1, 2], [3, 3, 3, 4]]
    stacks = FrameStack.of(frames([3])[:, :2, :2], 4, np.uint16)
    stacks.push(frames([4])[:, :2, :2])
    assert stacks.stack[0, :, 0, 0].tolist() == [3, 3, 3, 4]  # rows 3, 4: the same padding
