"""The tables of the core, as real numbers and as ROM contents.

One function per table; the integer model, the double model, the RTL ROMs, the report and the
tests all call these, so a change of a size or a width moves every consumer at once.
"""

import math
from dataclasses import dataclass

import numpy as np

from .config import ConfigError

__all__ = ["gamma", "cycloid_lut", "cycloid_lut_index", "fal", "fal_segments", "TfSegment",
           "tf_table", "tf_segment_shift", "tf_segment_index"]


def gamma(x):
    """gamma = 1 - cos(2 pi t/tf), the nonlinear part of the cycloid velocity, eq. (7)."""
    return 1.0 - np.cos(2.0 * np.pi * np.asarray(x, dtype=float))


def cycloid_lut(addr_bits, frac_bits):
    """ROM of gamma over t/tf in [0, 1/2] (the other half follows by symmetry).

    Entry j holds gamma at the *middle* of bin j of 2**(addr_bits+1) equal bins of [0, 1):
    gamma(1 - x) = gamma(x) maps bin j of the second half onto bin ~j of the first, so the fold
    is a bit inversion and the table is exactly symmetric. Sampling at bin centres halves the
    worst error of a plain table and makes the accumulated position (a midpoint sum) accurate.
    Values are UQ2.frac_bits, rounded to nearest.
    """
    depth = 1 << addr_bits
    x = (np.arange(depth) + 0.5) / (2 * depth)
    raw = np.floor(gamma(x) * (1 << frac_bits) + 0.5).astype(np.int64)
    return [int(v) for v in np.minimum(raw, (1 << (frac_bits + 2)) - 1)]


def cycloid_lut_index(phase_raw, phase_frac_bits, addr_bits):
    """LUT address for a phase t/tf in [0, 1) held with ``phase_frac_bits`` fraction bits."""
    j = (phase_raw >> (phase_frac_bits - addr_bits - 1)) & ((2 << addr_bits) - 1)
    if j >> addr_bits:          # second half: fold onto the first by inverting the bits
        return ~j & ((1 << addr_bits) - 1)
    return j


def fal(e, alpha, delta):
    """Han's fal(), eq. (9): linear inside |e| <= delta, |e|**alpha sign(e) outside."""
    e = np.asarray(e, dtype=float)
    a = np.abs(e)
    lin = e / delta ** (1.0 - alpha)
    return np.where(a <= delta, lin, np.sign(e) * a ** alpha)


def fal_segments(alpha, delta, x_max, addr_bits):
    """Slope and intercept of each of the 2**addr_bits chords of fal() over [0, x_max].

    Each segment is the chord through fal() at its two terminal points (paper IV-C), so the
    approximation is continuous and exact at every segment boundary.
    """
    n = 1 << addr_bits
    w = x_max / n
    x0 = np.arange(n) * w
    x1 = x0 + w
    f0 = fal(x0, alpha, delta)
    f1 = fal(x1, alpha, delta)
    slope = (f1 - f0) / w
    intercept = f0 - slope * x0
    return slope, intercept


@dataclass(frozen=True)
class TfSegment:
    """One segment of the tf table (:func:`tf_table`).

    Attributes
    ----------
    d_max_counts : float
        Upper edge of the segment: the largest displacement it holds, in counts.
    tf_ticks : int
        Transient time of the cycloid for a maneuver in this segment, in control ticks.
    tf_s : float
        The same in seconds.
    peak_volts : float
        Largest voltage the cycloid's feed-forward needs at ``d_max_counts`` and ``tf_ticks``.
    moving_mass_kg : float
        Moving mass implied by the controller's b, used for ``peak_volts``.
    """

    d_max_counts: float
    tf_ticks: int
    tf_s: float
    peak_volts: float
    moving_mass_kg: float


def tf_segment_shift(cfg):
    """Right shift of the largest |displacement| (counts) that gives its tf-table segment.

    The segments split the sensor range into ``tf_segments`` (a power of two) equal parts, so
    the segment is the displacement's top ``log2(tf_segments)`` bits; the hardware does exactly
    this shift (see :func:`tf_segment_index`).
    """
    return cfg.sensor_bits - int(math.log2(cfg.tf_segments))


def tf_segment_index(cfg, dmax_counts):
    """The tf-table segment of a maneuver whose largest |displacement| is ``dmax_counts``.

    The one rule used by the models, the RTL (which takes :func:`tf_segment_shift` from here)
    and the analysis: ``dmax >> tf_segment_shift(cfg)``, clamped to the last segment. For every
    displacement within the sensor range this is the smallest segment whose upper edge
    (:attr:`TfSegment.d_max_counts`) covers it.
    """
    return min(dmax_counts >> tf_segment_shift(cfg), cfg.tf_segments - 1)


def tf_table(cfg):
    """Transient time per stroke segment, derived from what the actuator can deliver.

    Segment s holds maneuvers whose largest displacement D is in (s/S, (s+1)/S] of the full
    sensor range; tf is sized for the segment's upper edge. For a cycloid of displacement D and
    duration tf the actuator needs, at every instant,

        V(t) = (R / Kt) (m a(t) + Fc + mu v(t)) + Kt v(t),
        v(t) = D/tf (1 - cos 2 pi t/tf),  a(t) = 2 pi D/tf^2 sin 2 pi t/tf,

    (coil inductance neglected: its corner is ~4 kHz, far above a maneuver's band). The moving
    mass is the one the controller already assumes through b: b = Kt Ks / (R m), so
    m = Kt Ks / (R b). tf is the shortest whole number of ticks, and at least tf_min_s, for which
    max V(t) <= tf_supply_fraction * supply_volts; the remaining supply is left to the feedback
    and to disturbance rejection.

    Returns a tuple of :class:`TfSegment`, one per segment.
    """
    T = cfg.period_s
    kt = cfg.motor_constant_n_per_a
    r = cfg.coil_resistance_ohm
    ks = cfg.sensor_gain_counts_per_um * 1e6                 # counts per metre
    m = kt * ks / (r * cfg.b)
    v_allow = cfg.tf_supply_fraction * cfg.supply_volts
    t = np.linspace(0.0, 1.0, 2001)

    def peak_volts(d_m, tf_s):
        vel = d_m / tf_s * (1 - np.cos(2 * np.pi * t))
        acc = 2 * np.pi * d_m / tf_s ** 2 * np.sin(2 * np.pi * t)
        return float(np.max(r / kt * (m * acc + cfg.coulomb_n + cfg.viscous_n_s_per_m * vel)
                            + kt * vel))

    full = cfg.sensor_max_counts
    segs = []
    for s in range(cfg.tf_segments):
        d_counts = full * (s + 1) / cfg.tf_segments
        d_m = d_counts / ks
        if r / kt * cfg.coulomb_n >= v_allow:
            raise ConfigError(
                f"tf_supply_fraction * supply_volts = {v_allow} V cannot even overcome Coulomb "
                f"friction ({r / kt * cfg.coulomb_n:.3f} V): allowed supply_volts > "
                f"{r / kt * cfg.coulomb_n / cfg.tf_supply_fraction:.3f}")
        ticks = max(2, math.ceil(cfg.tf_min_s / T))
        # Peak voltage falls monotonically with tf: grow, then bisect on whole ticks.
        hi = ticks
        while peak_volts(d_m, hi * T) > v_allow:
            hi *= 2
        lo = max(ticks, hi // 2)
        if peak_volts(d_m, lo * T) <= v_allow:
            hi = lo
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if peak_volts(d_m, mid * T) <= v_allow:
                hi = mid
            else:
                lo = mid
        segs.append(TfSegment(d_max_counts=d_counts, tf_ticks=hi, tf_s=hi * T,
                              peak_volts=peak_volts(d_m, hi * T), moving_mass_kg=m))
    return tuple(segs)
