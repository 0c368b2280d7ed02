"""SESA-SAC learns a task that needs the image, and the same run without the image does not."""

import pytest

from tests.services.learner import pointing_task as P

MAX_UPDATES = 1500  # seed 0 solves it at 400 updates (Table I lr 3e-4); the slack absorbs platform drift


@pytest.mark.timeout(300)
def test_sesa_learns_to_point_at_what_the_image_shows_and_fails_blind():
    seen = P.run(MAX_UPDATES, blind=False, seed=0)
    assert seen.solved_at is not None, \
        f"not solved in {MAX_UPDATES} updates: best mean |a - g| {seen.best_distance:.3f}"
    assert seen.best_distance < P.SUCCESS_DISTANCE

    # the control gets at least as many updates as the sighted run needed, from the same seed
    blind = P.run(max(seen.solved_at, 500), blind=True, seed=0)
    assert blind.solved_at is None
    assert blind.best_distance > 0.45  # ~0.61 is the best any policy can do without the image
