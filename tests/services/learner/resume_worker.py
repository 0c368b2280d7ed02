"""Run in a fresh process by test_checkpoint: restore the newest checkpoint in DIR, train
batches FIRST..FIRST+K-1, and save again. `python -m tests.services.learner.resume_worker DIR FIRST K VARIANT`."""

import json
import random
import sys

import numpy as np
import torch

from services.learner import checkpoint, sac
from tests.services.learner.helpers import make_batch, make_state


def rng_draws() -> list[float]:
    """One draw from each global RNG the checkpoint restores (then put back as they were)."""
    t, n, p = torch.get_rng_state(), np.random.get_state(), random.getstate()
    out = [torch.rand(1).item(), float(np.random.rand()), random.random()]
    torch.set_rng_state(t), np.random.set_state(n), random.setstate(p)
    return out


def main(directory: str, first: int, k: int, variant: str) -> None:
    state = make_state(seed=99, variant=variant)  # a different seed: everything must come from the file
    path, extra = checkpoint.restore_latest(directory, state)
    assert path is not None and state.step == first and extra == {"batches": first}, (path, state.step, extra)
    print(json.dumps({"path": str(path), "rng": rng_draws()}))
    for i in range(first, first + k):
        state, _, _ = sac.update(state, make_batch(i))
    checkpoint.save_checkpoint(directory, state, extra={"batches": first + k})


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
