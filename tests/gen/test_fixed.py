"""Fixed-point helpers (``gen.fixed``), against references written from their definitions."""

import functools
import itertools
import math
from fractions import Fraction

from gen.fixed import Q, requant, rescale, saturate

#: Every format of width 1 to 5 with integer and fraction bits in these ranges (negative ones
#: included: an LSB above one, all values below one), signed and unsigned.
SMALL_FORMATS = [Q(signed, int_bits, frac_bits)
                 for signed, int_bits, frac_bits in itertools.product(
                     (False, True), range(-2, 5), range(-2, 5))
                 if 1 <= int_bits + frac_bits <= 5]
#: Raw inputs: beyond every small format's range on both sides (requant's, -40..40, too, before
#: its rescale takes them further out or nearer in).
RAWS = range(-80, 81)
FRACS = range(-3, 5)


def value_of_word(fmt, word):
    """The real value of a ``fmt.width``-bit word, from the definition of the format: two's
    complement when signed, times 2**-frac_bits."""
    w = fmt.width
    signed_word = word - (1 << w) if fmt.signed and word >> (w - 1) else word
    return Fraction(signed_word) * Fraction(2) ** -fmt.frac_bits


@functools.cache
def representable(fmt):
    """Every value ``fmt`` holds, from its words, and the least and greatest of them."""
    values = frozenset(value_of_word(fmt, word) for word in range(1 << fmt.width))
    return values, min(values), max(values)


def ref_rescale(raw, from_frac, to_frac):
    """The value raw * 2**-from_frac rounded to a multiple of 2**-to_frac, halves up: the
    raw of the result."""
    scaled = Fraction(raw) * Fraction(2) ** (to_frac - from_frac)
    return math.floor(scaled + Fraction(1, 2))


def ref_saturate(raw, fmt):
    """The raw of raw * 2**-frac_bits clamped to the least and the greatest value ``fmt``
    holds (a value between them is one it holds: its LSB is the format's)."""
    values, least, greatest = representable(fmt)
    lsb = Fraction(2) ** -fmt.frac_bits
    value = min(max(raw * lsb, least), greatest)
    assert value in values
    return int(value / lsb)


def test_small_formats_cover_both_signs_and_negative_bit_counts():
    assert len(SMALL_FORMATS) > 40
    assert any(f.int_bits < 0 for f in SMALL_FORMATS) and any(f.frac_bits < 0
                                                            for f in SMALL_FORMATS)
    assert {f.signed for f in SMALL_FORMATS} == {False, True}


def test_saturate_clamps_to_the_format():
    for fmt, raw in itertools.product(SMALL_FORMATS, RAWS):
        assert saturate(raw, fmt) == ref_saturate(raw, fmt), (raw, fmt)


def test_rescale_rounds_half_up():
    assert rescale(3, 1, 0) == 2 and rescale(-3, 1, 0) == -1 and rescale(5, 2, 0) == 1
    assert rescale(3, 0, 2) == 12
    for raw, from_frac, to_frac in itertools.product(RAWS, FRACS, FRACS):
        assert rescale(raw, from_frac, to_frac) == ref_rescale(raw, from_frac, to_frac), (
            raw, from_frac, to_frac)


def test_requant_rounds_then_saturates():
    """requant: the value rounded half up to the format's LSB, then clamped to the format
    (rounding first matters: a value just past a bound may round onto it)."""
    for fmt, raw, from_frac in itertools.product(SMALL_FORMATS, range(-40, 41), FRACS):
        rounded = ref_rescale(raw, from_frac, fmt.frac_bits)
        assert requant(raw, from_frac, fmt) == ref_saturate(rounded, fmt), (raw, from_frac, fmt)
