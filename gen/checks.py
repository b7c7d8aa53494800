"""The one parameter validator of the project: configuration, gateware and plant.

Every message names the parameter, its value and what is allowed, in one style::

    channels = 0 is out of range: allowed 1 <= channels <= 8
    channels must be an integer, not 2.0
    tf_segments = 3 must be a power of two: allowed 1, 2, 4, ..., 64
    observer_form = 'predictor' must be one of 'current', 'printed'

A value of the wrong type raises ``TypeError``; a value of the right type outside what is
allowed raises ``error`` (``ValueError`` unless the caller passes a subclass, as
:mod:`gen.config` does with its ``ConfigError``). Integers and reals are the abstract
:class:`numbers.Integral` and :class:`numbers.Real` (so numpy scalars count), never ``bool``.
Each check returns the value unchanged, so it can be used inline.
"""

import math
from numbers import Integral, Real

__all__ = ["check_int", "check_real", "check_pow2", "check_bool", "check_one_of", "range_text"]


def range_text(name, low=None, high=None, *, low_open=False, high_open=False):
    """The allowed range as an inequality in ``name``: ``"1 <= channels <= 8"``, ``"x > 0"``."""
    left = "<" if low_open else "<="
    right = "<" if high_open else "<="
    if low is not None and high is not None:
        return f"{low} {left} {name} {right} {high}"
    if low is not None:
        return f"{name} {'>' if low_open else '>='} {low}"
    if high is not None:
        return f"{name} {right} {high}"
    return f"any finite {name}"


def _out_of_range(name, value, allowed, note, error):
    suffix = f" ({note})" if note else ""
    return error(f"{name} = {value} is out of range: allowed {allowed}{suffix}")


def check_int(name, value, low=None, high=None, *, note=None, error=ValueError):
    """Require an integer (not ``bool``) with ``low <= value <= high`` (``None``: unbounded).

    ``note`` is appended in parentheses to the range message (why the bound is what it is).
    """
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise TypeError(f"{name} must be an integer, not {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise _out_of_range(name, value, range_text(name, low, high), note, error)
    return value


def check_real(name, value, low=None, high=None, *, low_open=False, high_open=False,
               note=None, error=ValueError):
    """Require a finite real number (not ``bool``) within ``[low, high]``.

    ``low_open`` / ``high_open`` exclude the bound itself; ``None`` leaves a side unbounded.
    ``note`` is appended in parentheses to the range message.
    """
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"{name} must be a real number, not {value!r}")
    allowed = range_text(name, low, high, low_open=low_open, high_open=high_open)
    if not math.isfinite(value):
        suffix = f" ({note})" if note else ""
        raise error(f"{name} = {value} is not finite: allowed {allowed}{suffix}")
    below = low is not None and (value <= low if low_open else value < low)
    above = high is not None and (value >= high if high_open else value > high)
    if below or above:
        raise _out_of_range(name, value, allowed, note, error)
    return value


def check_pow2(name, value, low, high, *, error=ValueError):
    """Require an integer power of two with ``low <= value <= high`` (both powers of two)."""
    check_int(name, value, low, high, error=error)
    if value & (value - 1):
        raise error(f"{name} = {value} must be a power of two: allowed {low}, {2 * low}, "
                    f"{4 * low}, ..., {high}")
    return value


def check_bool(name, value):
    """Require a ``bool`` (not merely something truthy)."""
    if not isinstance(value, bool):
        raise TypeError(f"{name} must be a bool, not {value!r}")
    return value


def check_one_of(name, value, choices, *, error=ValueError):
    """Require ``value`` to be one of ``choices``."""
    if value not in choices:
        raise error(f"{name} = {value!r} must be one of {', '.join(map(repr, choices))}")
    return value
