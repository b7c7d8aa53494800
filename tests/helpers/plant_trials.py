"""Trials of one plant for the batch tests: drawn noise seeds and initial positions."""

import dataclasses

import numpy as np

from sim.plant import CENTRE_COUNTS


def vary_seed_and_start(base, n):
    """``n`` copies of ``base`` with drawn noise seeds and initial positions."""
    rng = np.random.default_rng(3)
    return [dataclasses.replace(
        base, seed=int(rng.integers(2**62)),
        initial_counts=tuple(float(x) for x in CENTRE_COUNTS + rng.integers(
            -25000, 25000, size=base.n_channels)))
        for _ in range(n)]
