"""Fixed-point helpers (``gen.fixed``)."""

from gen.fixed import rescale


def test_rescale_rounds_half_up():
    assert rescale(3, 1, 0) == 2 and rescale(-3, 1, 0) == -1 and rescale(5, 2, 0) == 1
    assert rescale(3, 0, 2) == 12
