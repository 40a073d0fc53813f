"""Seeds derived from a run's seed, the same in every job, report and test that needs them."""

from __future__ import annotations

import numpy as np


def episode_seed(seed: int, episode: int) -> int:
    """A stable 63-bit seed for episode `episode` of a run seeded with `seed`."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(2, np.uint64)[0] >> np.uint64(1))
