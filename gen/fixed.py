"""A small fixed-point layer (Amaranth 0.5 has none; RFC 41 is not merged).

A :class:`Q` names a format: signedness, integer bits (including the sign bit when signed) and
fraction bits. Values are carried as Python integers ("raw" values, value = raw * 2**-frac).
The three operations the datapath uses are explicit and named, and the hardware implements
exactly the same ones (``hdl/fixedpoint.py``):

* :func:`rescale` - change the number of fraction bits, rounding half up when bits are dropped
  (add half an LSB, then an arithmetic shift right: ``floor(x / 2**s + 1/2)``);
* :func:`saturate` - clamp to the range of a format;
* :func:`requant` - rescale then saturate.

Nothing wraps: every store into a narrower format goes through :func:`saturate`.
"""

import math
from dataclasses import dataclass

__all__ = ["Q", "rescale", "saturate", "requant", "bits_for_signed", "bits_for_unsigned"]


@dataclass(frozen=True)
class Q:
    """A fixed-point format.

    Parameters
    ----------
    signed : bool
    int_bits : int
        Integer bits, including the sign bit when ``signed``. May be negative for formats whose
        values are all much smaller than one (then ``width = int_bits + frac_bits``).
    frac_bits : int
        Fraction bits (may be negative: an LSB above one).
    """

    signed: bool
    int_bits: int
    frac_bits: int

    def __post_init__(self):
        if self.width < 1:
            raise ValueError(f"fixed-point width must be >= 1, not {self.width} "
                             f"(int_bits = {self.int_bits}, frac_bits = {self.frac_bits})")

    @property
    def width(self):
        return self.int_bits + self.frac_bits

    @property
    def min_raw(self):
        return -(1 << (self.width - 1)) if self.signed else 0

    @property
    def max_raw(self):
        return (1 << (self.width - 1)) - 1 if self.signed else (1 << self.width) - 1

    @property
    def lsb(self):
        return 2.0 ** -self.frac_bits

    @property
    def max_real(self):
        return self.max_raw * self.lsb

    @property
    def min_real(self):
        return self.min_raw * self.lsb

    def from_real(self, value, name="value"):
        """Round a real number to this format; out-of-range values are an error, not clamped."""
        raw = math.floor(value * 2.0 ** self.frac_bits + 0.5)
        if not self.min_raw <= raw <= self.max_raw:
            raise ValueError(f"{name} = {value} does not fit {self}: allowed "
                             f"{self.min_real} .. {self.max_real}")
        return raw

    def to_real(self, raw):
        return raw * 2.0 ** -self.frac_bits

    def __str__(self):
        return f"{'S' if self.signed else 'U'}Q{self.int_bits}.{self.frac_bits}"

    def describe(self):
        return {"signed": self.signed, "int_bits": self.int_bits, "frac_bits": self.frac_bits,
                "width": self.width, "min": self.min_real, "max": self.max_real,
                "name": str(self)}


def rescale(raw, from_frac, to_frac):
    """Change fraction bits; drop bits with round-half-up (exact when adding bits)."""
    shift = from_frac - to_frac
    if shift <= 0:
        return raw << -shift
    return (raw + (1 << (shift - 1))) >> shift


def saturate(raw, fmt):
    """Clamp a raw value into ``fmt``'s range."""
    if raw > fmt.max_raw:
        return fmt.max_raw
    if raw < fmt.min_raw:
        return fmt.min_raw
    return raw


def requant(raw, from_frac, fmt):
    """Rescale to ``fmt``'s fraction bits, then saturate to its range."""
    return saturate(rescale(raw, from_frac, fmt.frac_bits), fmt)


def bits_for_unsigned(max_value):
    """Integer bits needed to hold 0..max_value (max_value >= 0, real)."""
    if max_value < 1:
        return max(1, math.floor(math.log2(max_value)) + 1) if max_value > 0 else 1
    return math.floor(math.log2(max_value)) + 1


def bits_for_signed(max_abs):
    """Integer bits (with sign) needed to hold -max_abs..max_abs."""
    return bits_for_unsigned(max_abs) + 1
