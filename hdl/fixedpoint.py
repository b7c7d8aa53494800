"""The hardware side of :mod:`gen.fixed`: the same named operations on Amaranth values.

Each function builds exactly the arithmetic its namesake in ``gen.fixed`` computes on Python
integers, so the integer model and the RTL agree bit for bit:

* :func:`rescale` - add half an LSB and shift right arithmetically (round half up), or shift left;
* :func:`saturate` - clamp to a format's range (no wrapping);
* :func:`requant` - both.
"""

from amaranth.hdl import Const, Mux, signed, unsigned

__all__ = ["shape_of", "rescale", "saturate", "requant", "clamp", "gt_const", "lt_const"]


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


def gt_const(value, c):
    """``value > c`` for a constant ``c``, as a balanced tree of bit comparisons (depth
    log2 of the width) instead of a subtractor: its carry chain is the critical path of a
    clamp on a slow fabric (iCE40 UP5K)."""
    n = len(value)
    signed_ = value.shape().signed
    lo_v, hi_v = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signed_ else (0, (1 << n) - 1)
    if c >= hi_v:
        return Const(0, 1)
    if c < lo_v:
        return Const(1, 1)
    bits = value.as_unsigned()
    # the common bounds, by the bits above a power of two (an OR tree: no comparison needed)
    k = (c + 1).bit_length() - 1
    if c >= 0 and c + 1 == 1 << k:              # value >= 2**k
        return ~bits[n - 1] & bits[k:n - 1].any() if signed_ else bits[k:].any()
    k = (-c - 1).bit_length() - 1
    if signed_ and c < -1 and -c - 1 == 1 << k:  # value > -2**k - 1, i.e. >= -2**k
        return ~bits[n - 1] | bits[k:n - 1].all()
    # as unsigned: flip the sign bit of both
    u = bits ^ (1 << (n - 1)) if signed_ else bits
    cu = c - lo_v

    def cmp(lo, hi):                       # (value[lo:hi] > cu[lo:hi], ... ==) as expressions
        if hi - lo == 1:
            bit = (cu >> lo) & 1
            return (Const(0, 1) if bit else u[lo]), (u[lo] if bit else ~u[lo])
        mid = (lo + hi) // 2
        g_l, e_l = cmp(lo, mid)
        g_h, e_h = cmp(mid, hi)
        return g_h | (e_h & g_l), e_h & e_l
    return cmp(0, n)[0]


def lt_const(value, c):
    """``value < c`` for a constant ``c`` (see :func:`gt_const`)."""
    return ~gt_const(value, c - 1)


def saturate(value, fmt):
    """Clamp into ``fmt``; the result still has ``value``'s width (assign it to narrow it)."""
    return clamp(value, fmt.min_raw, fmt.max_raw)


def requant(value, from_frac, fmt):
    return saturate(rescale(value, from_frac, fmt.frac_bits), fmt)
