"""Held-out evaluation suites: named, fixed sets of episodes that no training run draws.

A suite is a name, the sim settings it changes (applied over the run's own `sim`: the camera and
the episode length stay the policy's) and a block of env seeds of its own. Episode i of a suite
is the env reset with seed `(code + 1) * 2**32 + i`, so it is a pure function of (suite, i, the
sim settings): the same layout, start, goal, materials and observations in any process.

Disjoint by construction: every other seed the project draws is below 2**32 (training envs, the
policy's sampling noise and the expert episodes: `SeedSequence.generate_state(dtype=uint32)`;
the depth model's scenes: small integers), and every suite seed is at least 2**32. A training
env continues its own generator after its first episode, a stream seeded from one of those
seeds, never from a suite seed.

Each suite has SUITE_EPISODES episodes in two halves: episodes [0, ROTATION_START) are the
reported ones (`sesa eval`, a run's final evaluation); the periodic evaluations during training
rotate through [ROTATION_START, SUITE_EPISODES), a new window each time, so a reported figure
is on episodes that nothing during training, not even its learning curve, has seen. `sesa eval
--half rotation` drives the rotation half's first episodes instead: where an option that changes
no training (e.g. `--critic-choice K`) is chosen, so that the report is on episodes it was not
chosen on.

    standard  the training distribution: the run's sim unchanged
    hard      10-16 obstacles (4-8), 35% black and 25% mirror-like (25%, 15%), start and goal
              at least 3.0 m apart (1.5 m): about 1.5x the shortest path, in a 5 m arena
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from common.config import ConfigError, SimConfig, validate

SUITE_EPISODES = 100_000
ROTATION_START = 50_000   # the reported half below, the training-time rotation above
SEED_BLOCK = 2 ** 32      # suite `code` owns seeds [(code + 1) * 2**32, (code + 1) * 2**32 + SUITE_EPISODES)


@dataclass(frozen=True)
class Suite:
    name: str
    code: int                                   # its seed block; never reused for another suite
    overrides: tuple[tuple[str, object], ...]   # (sim field, value) applied over the run's sim
    help: str


STANDARD = "standard"
SUITES = {s.name: s for s in (
    Suite(STANDARD, 0, (), "the training distribution (the run's sim settings)"),
    Suite("hard", 1, (("obstacles_min", 10), ("obstacles_max", 16), ("black_fraction", 0.35),
                      ("mirror_fraction", 0.25), ("min_start_goal_m", 3.0)),
          "denser: 10-16 obstacles, more black and mirror-like ones, start and goal >= 3 m apart"),
)}


def get_suite(name: str) -> Suite:
    if name not in SUITES:
        raise ConfigError(f"suite {name!r} is not one of {', '.join(SUITES)}")
    return SUITES[name]


def suite_sim(sim: SimConfig, suite: Suite) -> SimConfig:
    """The run's sim with the suite's settings; refused if they do not fit (e.g. too small an arena)."""
    out = dataclasses.replace(sim, **dict(suite.overrides))
    try:
        validate(out, "sim")
    except ConfigError as e:
        raise ConfigError(f"suite {suite.name!r} does not fit this sim: {e}") from None
    return out


def episode_seed(suite: Suite, episode: int) -> int:
    """The env seed of the suite's episode `episode`: >= 2**32, so no training seed."""
    if not 0 <= episode < SUITE_EPISODES:
        raise ConfigError(f"suite episode {episode} is outside [0, {SUITE_EPISODES})")
    return (suite.code + 1) * SEED_BLOCK + episode


@dataclass(frozen=True)
class Half:
    name: str
    start: int    # [start, end): its episodes
    end: int
    help: str

    @property
    def size(self) -> int:
        return self.end - self.start


REPORTED, ROTATION = "reported", "rotation"
HALVES = {h.name: h for h in (
    Half(REPORTED, 0, ROTATION_START, f"the reported half (episodes 0 to {ROTATION_START - 1}): what a report and "
         "a run's final evaluation drive"),
    Half(ROTATION, ROTATION_START, SUITE_EPISODES, f"the rotation half (episodes {ROTATION_START} on), which the "
         "periodic evaluations draw from and no report uses: to choose an option such as --critic-choice K on"),
)}


def half_episodes(episodes: int, half: str = REPORTED) -> range:
    """The first `episodes` of a half: the reported one (what a report uses) or the rotation."""
    if half not in HALVES:
        raise ConfigError(f"half {half!r} is not one of {', '.join(HALVES)}")
    h = HALVES[half]
    if not 1 <= episodes <= h.size:
        raise ConfigError(f"episodes={episodes}: a suite's {half} half holds 1 to {h.size} episodes")
    return range(h.start, h.start + episodes)


def rotation_episodes(window: int, episodes: int) -> list[int]:
    """Window `window` of `episodes` consecutive episodes in the rotation half (wrapping round it)."""
    h = HALVES[ROTATION]
    if not 1 <= episodes <= h.size:
        raise ConfigError(f"actor.eval_episodes={episodes}: a rotating evaluation takes 1 to {h.size} episodes")
    return [h.start + (window * episodes + k) % h.size for k in range(episodes)]
