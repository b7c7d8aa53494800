"""The configurations the equality runs sweep, beside the simulation preset
(:func:`gen.config.swept_configs`, which the digest fixture sweeps too)."""

from gen.config import swept_configs

SWEEP = swept_configs()
