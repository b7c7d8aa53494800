"""The hardware side of :mod:`gen.fixed`: the same named operations on Amaranth values.

Each function builds exactly the arithmetic its namesake in ``gen.fixed`` computes on Python
integers, so the integer model and the RTL agree bit for bit:

* :func:`rescale` - add half an LSB and shift right arithmetically (round half up), or shift left;
* :func:`saturate` - clamp to a format's range (no wrapping);
* :func:`requant` - both.
"""

from amaranth.hdl import Const, Mux, signed, unsigned

__all__ = ["shape_of", "rescale", "saturate", "requant", "clamp", "gt_const", "lt_const",
           "const_compare_low_bit"]


def shape_of(fmt):
    """Amaranth shape of a :class:`gen.fixed.Q`."""
    return signed(fmt.width) if fmt.signed else unsigned(fmt.width)


def rescale(value, from_frac, to_frac):
    shift = from_frac - to_frac
    if shift <= 0:
        return value << -shift
    return (value + (1 << (shift - 1))) >> shift


def clamp(value, lo, hi):
    return Mux(value > hi, hi, Mux(value < lo, lo, value))


def _runs(cu, n):
    """The runs of equal bits of the ``n``-bit ``cu`` below its top bit, from the top down:
    ``(j, i, bit)`` for the run ``[j, i)``."""
    i = n - 1
    while i > 0:
        bit, j = (cu >> (i - 1)) & 1, i - 1
        while j > 0 and (cu >> (j - 1)) & 1 == bit:
            j -= 1
        yield j, i, bit
        i = j


def gt_const(value, c, reduce=None):
    """``value > c`` for a constant ``c``, without a subtractor (its carry chain is the
    critical path of a clamp on a slow fabric, the iCE40 UP5K): from the top bit down, over the
    runs of equal bits of ``c`` (as unsigned: the sign bit flipped), ``value`` is greater where
    it has a one in a run of zeros below a prefix equal to ``c``'s. A clamp's bounds are mostly
    powers of two, whose runs are few, so this is a few ORs and ANDs of bit ranges.
    ``reduce(lo, hi, kind)``, if given, makes the OR (``kind="any"``) or AND (``"all"``) of
    ``value[lo:hi]`` (e.g. from shared groups); it is never asked for the sign bit."""
    n = len(value)
    signed_ = value.shape().signed
    lo_v, hi_v = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signed_ else (0, (1 << n) - 1)
    if c >= hi_v:
        return Const(0, 1)
    if c < lo_v:
        return Const(1, 1)
    bits = value.as_unsigned()
    if reduce is None:
        def reduce(lo, hi, kind):
            return getattr(bits[lo:hi], kind)()
    cu = c - lo_v                          # as unsigned (the sign bit flipped)
    top = ~bits[n - 1] if signed_ else bits[n - 1]
    if (cu >> (n - 1)) & 1:
        gt, eq = Const(0, 1), top
    else:
        gt, eq = top, ~top
    for j, i, bit in _runs(cu, n):
        if bit:
            eq = eq & reduce(j, i, "all")
        else:
            anyone = reduce(j, i, "any")
            gt, eq = gt | (eq & anyone), eq & ~anyone
    return gt


def const_compare_low_bit(c, width, is_signed):
    """The lowest bit of a ``width``-bit value that :func:`gt_const` reads for ``c`` (the
    bottom of the lowest run of zeros of ``c`` as unsigned; ``width`` when none): the higher,
    the fewer bits in the comparison."""
    lo_v = -(1 << (width - 1)) if is_signed else 0
    cu = c - lo_v
    if not 0 <= cu < (1 << width) - 1:
        return width
    low = width
    for j, _, bit in _runs(cu, width):
        if not bit:
            low = j
    return low


def lt_const(value, c, reduce=None):
    """``value < c`` for a constant ``c`` (see :func:`gt_const`)."""
    return ~gt_const(value, c - 1, reduce)


def saturate(value, fmt):
    """Clamp into ``fmt``; the result still has ``value``'s width (assign it to narrow it)."""
    return clamp(value, fmt.min_raw, fmt.max_raw)


def requant(value, from_frac, fmt):
    return saturate(rescale(value, from_frac, fmt.frac_bits), fmt)
