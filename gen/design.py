"""Derive everything the datapath needs from a configuration: formats, constants, tables.

:func:`derive` is the single place where widths are chosen. Each signal's format comes from its
worst-case range (documented next to it), so a reader can check every choice here and nowhere
else. It also performs the checks that need derived numbers (observer stability, tables fitting
their ports) and raises :class:`gen.config.ConfigError` naming the parameter to change.

The shared multiplier has two ports: an unsigned *coefficient* port of ``coef_bits`` (gains,
gamma, fal slopes, 1/tf) and a signed *data* port of ``data_bits`` (signals). Every data operand
is rounded to a format of exactly ``data_bits`` whose integer part covers the operand's range;
every coefficient is stored with as many fraction bits as fit, so its relative error is below
2**-(coef_bits-1).
"""

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from . import gains as _gains
from . import tables as _tables
from .config import AdrcConfig, ConfigError
from .fixed import Q, bits_for_signed
from .gains import PaperGains, TickGains
from .tables import TfSegment

__all__ = ["Design", "Formats", "Coef", "Coefs", "FalRom", "Bounds", "Poles", "PaperGains",
           "TickGains", "TfSegment", "derive"]


class _Fields:
    """Name-ordered access to a dataclass's fields, for the few places that iterate over them
    (the manifest, the run-time gain port): the names are the dataclass's, defined once."""

    @classmethod
    def names(cls):
        """The field names, in declaration order."""
        return tuple(f.name for f in fields(cls))

    def items(self):
        """(name, value) pairs in declaration order."""
        return tuple((name, getattr(self, name)) for name in self.names())


@dataclass(frozen=True)
class Coef:
    """A constant on the coefficient port: its real value, format and raw integer."""
    name: str
    value: float
    fmt: Q
    raw: int

    @property
    def quantised(self):
        return self.fmt.to_real(self.raw)


def coef(name, value, bits):
    """Store a positive constant in ``bits`` unsigned bits with the most fraction bits that fit."""
    if not value > 0:
        raise ConfigError(f"{name} = {value} must be positive to sit on the coefficient port")
    e = math.floor(math.log2(value))
    frac = bits - 1 - e
    raw = math.floor(value * 2.0 ** frac + 0.5)
    if raw >> bits:                     # rounded up to the next power of two
        frac -= 1
        raw = math.floor(value * 2.0 ** frac + 0.5)
    return Coef(name, value, Q(False, bits - frac, frac), raw)


def data_fmt(name, max_abs, cfg):
    """The data-port format for an operand bounded by ``max_abs``: ``data_bits`` wide."""
    ib = bits_for_signed(max_abs)
    frac = cfg.data_bits - ib
    if frac < 0:
        raise ConfigError(f"data_bits = {cfg.data_bits} is too small for {name} (|x| <= "
                          f"{max_abs:.6g} needs {ib} integer bits): allowed data_bits >= {ib}")
    return Q(True, ib, frac)


def state_fmt(max_abs, cfg):
    return Q(True, bits_for_signed(max_abs), cfg.state_frac_bits)


@dataclass(frozen=True)
class Coefs(_Fields):
    """The constants on the coefficient port, one :class:`Coef` per tick gain
    (:class:`gen.gains.TickGains` has the same names; the run-time gain port indexes them in
    this order)."""

    l1: Coef
    l2: Coef
    l3: Coef
    kp_t: Coef
    kd_t: Coef
    bt2: Coef
    inv_bt2: Coef


@dataclass(frozen=True)
class Formats(_Fields):
    """The fixed-point format of every signal of the datapath; why each is what it is is in
    :attr:`Design.notes` (and the manifest).

    Attributes
    ----------
    y, u : Q
        Sensor sample (counts) and control voltage.
    z1, z2, z3 : Q
        Observer states in tick units.
    bu, t3, z1p, z2p, e : Q
        Observer intermediates: b T^2 u, z3 + b T^2 u, the predictions, the innovation.
    inv_tf, phase, d, k, gamma, v, p, ref : Q
        Profile: 1/tf, t/tf, displacement, d/tf, 1 - cos, reference velocity and position,
        reference position in counts.
    ep, ev : Q
        Position and velocity errors of the n-PD.
    fal_p_x, fal_p, fal_v_x, fal_v : Q
        fal() inputs (clamped magnitudes) and outputs.
    fal_p_slope, fal_p_icpt, fal_v_slope, fal_v_icpt : Q
        fal() ROM entries.
    a, u0, w, w_acc : Q
        Feed-forward acceleration, n-PD output, u0 - z3 on the data port and before the clamp.
    """

    y: Q
    u: Q
    z1: Q
    z2: Q
    z3: Q
    bu: Q
    t3: Q
    z1p: Q
    z2p: Q
    e: Q
    inv_tf: Q
    phase: Q
    d: Q
    k: Q
    gamma: Q
    v: Q
    p: Q
    ref: Q
    ep: Q
    ev: Q
    fal_p_x: Q
    fal_p: Q
    fal_v_x: Q
    fal_v: Q
    fal_p_slope: Q
    fal_p_icpt: Q
    fal_v_slope: Q
    fal_v_icpt: Q
    a: Q
    u0: Q
    w: Q
    w_acc: Q


@dataclass(frozen=True)
class FalRom:
    """One fal() ROM and the formats around it (:func:`gen.tables.fal_segments`).

    Attributes
    ----------
    alpha, delta : float
        The fal() parameters.
    x_max : int
        The input clamp, a power of two (counts or counts/tick).
    x_fmt : Q
        Clamped |e| on the data port; ``x_max_raw`` is x_max in it.
    x_max_raw : int
    seg_shift : int
        Right shift of the raw clamped |e| that gives the segment (ROM address).
    out_fmt : Q
        fal() output.
    slope_fmt, icpt_fmt : Q
        Formats of the ROM words; ``slope_raw`` and ``icpt_raw`` are their contents.
    slope_raw, icpt_raw : tuple of int
    icpt_step_bits : int
        Every ``icpt_raw`` is a multiple of ``2**icpt_step_bits``: the intercept ROM stores
        ``icpt_raw >> icpt_step_bits`` in :data:`FAL_ICPT_ROM_BITS` bits (one block RAM).
    f_max : float
        fal(x_max), the largest output.
    """

    alpha: float
    delta: float
    x_max: int
    x_fmt: Q
    x_max_raw: int
    seg_shift: int
    out_fmt: Q
    slope_fmt: Q
    slope_raw: tuple
    icpt_fmt: Q
    icpt_raw: tuple
    icpt_step_bits: int
    f_max: float

    @property
    def icpt_stored(self):
        """The intercept ROM's words: ``icpt_raw`` without its zero low bits."""
        return tuple(c >> self.icpt_step_bits for c in self.icpt_raw)


@dataclass(frozen=True)
class Bounds(_Fields):
    """Worst-case magnitudes the formats are sized for (tick units; ``w_limit`` is the clamp of
    u0 - z3 before the 1/(b T^2) multiply)."""

    z1: float
    z2: float
    z3: float
    e: float
    k: float
    v: float
    ep: float
    ev: float
    u0: float
    w_limit: float


@dataclass(frozen=True)
class Poles(_Fields):
    """Observer poles of both forms with the unquantised gains (tuples of complex)."""

    current: tuple
    printed: tuple


@dataclass(frozen=True, eq=False)
class Design:
    """All derived numbers of one configuration. Built by :func:`derive`; read-only.

    Attributes
    ----------
    cfg : AdrcConfig
    paper_gains : PaperGains
    tick_gains : TickGains
    poles : Poles
    coefs : Coefs
    fmt : Formats
    bounds : Bounds
    tf_segments : tuple of TfSegment
        One per segment; :meth:`tf_segment` picks a maneuver's.
    inv_tf_raw : tuple of int
        1/tf of each segment in ``fmt.inv_tf``.
    cycloid_lut : tuple of int
    fal_p, fal_v : FalRom
    u_limit_raw, w_limit_raw : int
        Saturation of u (in ``fmt.u``) and clamp of u0 - z3 (state fraction bits).
    notes : tuple of (str, str)
        (field name of ``fmt``, why that format is what it is), for the manifest; formats
        without a note are left out.
    """

    cfg: AdrcConfig
    paper_gains: PaperGains
    tick_gains: TickGains
    poles: Poles
    coefs: Coefs
    fmt: Formats
    bounds: Bounds
    tf_segments: tuple
    inv_tf_raw: tuple
    cycloid_lut: tuple
    fal_p: FalRom
    fal_v: FalRom
    u_limit_raw: int
    w_limit_raw: int
    notes: tuple

    def tf_segment(self, dmax_counts):
        """The :class:`TfSegment` of a maneuver of largest |displacement| ``dmax_counts``."""
        return self.tf_segments[_tables.tf_segment_index(self.cfg, dmax_counts)]

    def manifest(self):
        """JSON-ready description (used by ``make rtl``)."""
        # beta itself is not written: it is exp(-wo T), and wo is in the config
        pg = self.paper_gains
        why = dict(self.notes)
        return {
            "config": self.cfg.to_dict(),
            "gains": {"kp": pg.kp, "kd": pg.kd, "beta01": pg.beta01, "beta02": pg.beta02,
                      "beta03": pg.beta03},
            "tick_gains": asdict(self.tick_gains),
            "coefficients": {k: {"value": c.value, "quantised": c.quantised, "raw": c.raw,
                                 "format": str(c.fmt)} for k, c in self.coefs.items()},
            "observer_poles": {k: [[float(p.real), float(p.imag)] for p in v]
                               for k, v in self.poles.items()},
            "formats": {k: {**f.describe(), "why": why.get(k, "")}
                        for k, f in self.fmt.items()},
            "worst_case_bounds": dict(self.bounds.items()),
            "tables": {
                "cycloid_lut": {"depth": len(self.cycloid_lut), "width": self.fmt.gamma.width,
                                "covers": "t/tf in [0, 1/2], bin centres"},
                "tf": [{**asdict(s), "inv_tf_raw": r}
                       for s, r in zip(self.tf_segments, self.inv_tf_raw)],
                "fal_p": {"depth": len(self.fal_p.slope_raw),
                          "width": self.fal_p.slope_fmt.width + self.fal_p.icpt_fmt.width,
                          "x_max": self.cfg.fal_p_xmax_counts},
                "fal_v": {"depth": len(self.fal_v.slope_raw),
                          "width": self.fal_v.slope_fmt.width + self.fal_v.icpt_fmt.width,
                          "x_max": self.cfg.fal_v_xmax_counts_per_tick},
            },
            "u_limit_raw": self.u_limit_raw,
        }


#: Width of the fal() intercept ROM's words: a block RAM of the target families (M9K, iCE40
#: EBR) is 512 x 18, which holds both tables (2 x 2**fal_addr_bits words, fal_addr_bits = 8).
#: An intercept keeps this many significant bits, a relative step of 2**-17 of the largest,
#: as fine as the 18-bit slopes (a wider word would take a second block RAM).
FAL_ICPT_ROM_BITS = 18


def _fal_rom(cfg, which):
    alpha, delta, x_max = ((cfg.alpha_p, cfg.delta_p, cfg.fal_p_xmax_counts) if which == "p" else
                           (cfg.alpha_v, cfg.delta_v, cfg.fal_v_xmax_counts_per_tick))
    n = cfg.fal_addr_bits
    slope, icpt = _tables.fal_segments(alpha, delta, x_max, n)
    # Input: |e| clamped to x_max, on the data port.
    x_fmt = data_fmt(f"|e_{which}| (clamped to x_max = {x_max})", x_max, cfg)
    seg_shift = x_fmt.frac_bits + int(math.log2(x_max)) - n
    if seg_shift < 0:
        raise ConfigError(
            f"fal_addr_bits = {n} is too fine for fal_{which} x_max = {x_max} with data_bits = "
            f"{cfg.data_bits}: allowed fal_addr_bits <= {x_fmt.frac_bits + int(math.log2(x_max))}")
    f_max = float(_tables.fal(x_max, alpha, delta))
    out_fmt = data_fmt(f"fal_{which}", f_max * 1.001 + 1, cfg)
    slope_c = coef(f"fal_{which} slope", float(slope.max()), cfg.coef_bits)
    slope_fmt = slope_c.fmt
    slope_raw = [int(math.floor(s * 2.0 ** slope_fmt.frac_bits + 0.5)) for s in slope]
    icpt_max = float(np.abs(icpt).max())
    icpt_fmt = Q(True, bits_for_signed(icpt_max), out_fmt.frac_bits)
    # The intercepts are rounded to FAL_ICPT_ROM_BITS significant bits (the low bits of the
    # output format are kept for the product): one block RAM word, whatever the output's range.
    step = max(0, icpt_fmt.width - FAL_ICPT_ROM_BITS)
    while True:
        stored = [int(math.floor(c * 2.0 ** (icpt_fmt.frac_bits - step) + 0.5)) for c in icpt]
        if all(-1 << (FAL_ICPT_ROM_BITS - 1) <= c < 1 << (FAL_ICPT_ROM_BITS - 1)
               for c in stored):
            break
        step += 1                       # rounding carried into one more bit
    return FalRom(alpha=alpha, delta=delta, x_max=x_max, x_fmt=x_fmt,
                  x_max_raw=x_max << x_fmt.frac_bits, seg_shift=seg_shift, out_fmt=out_fmt,
                  slope_fmt=slope_fmt, slope_raw=tuple(slope_raw), icpt_fmt=icpt_fmt,
                  icpt_raw=tuple(c << step for c in stored), icpt_step_bits=step, f_max=f_max)


def derive(cfg):
    """Every derived number of ``cfg``; raises ConfigError for an unrealisable configuration."""
    if not isinstance(cfg, AdrcConfig):
        raise TypeError(f"cfg must be an AdrcConfig, not {cfg!r}")
    F = cfg.state_frac_bits
    T = cfg.period_s
    pg = _gains.paper_gains(cfg)
    tg = _gains.tick_gains(cfg)
    fmt, notes = {}, {}

    def put(name, q, why=""):
        """Record the format of signal ``name`` (a :class:`Formats` field) and why it is so."""
        fmt[name] = q
        if why:
            notes[name] = why
        return q

    poles = Poles(current=tuple(_gains.observer_poles(cfg, "current")),
                  printed=tuple(_gains.observer_poles(cfg, "printed")))
    radius = max(abs(p) for p in getattr(poles, cfg.observer_form))
    if radius >= 1.0:
        if cfg.observer_form == "printed":
            lim = _gains.printed_form_wo_t_limit()
            raise ConfigError(
                f"wo = {cfg.wo} rad/s with period_s = {cfg.period_s} (wo*T = {cfg.wo * T:.4g}) "
                f"makes the printed-form observer unstable (pole radius {radius:.4f}): allowed "
                f"wo*period_s < {lim:.4f}, i.e. wo < {lim / T:.1f} rad/s")
        raise ConfigError(f"wo = {cfg.wo}: observer unstable (pole radius {radius:.4f})")

    # Coefficients (unsigned, coef_bits).
    coefs = Coefs(**{name: coef(name, getattr(tg, name), cfg.coef_bits)
                     for name in Coefs.names()})
    # With quantised gains the poles move a little: the quantised observer must be stable too.
    q_tg = replace(tg, l1=coefs.l1.quantised, l2=coefs.l2.quantised, l3=coefs.l3.quantised)
    q_radius = max(abs(_gains.observer_poles(cfg, cfg.observer_form, q_tg)))
    if q_radius >= 1.0:
        raise ConfigError(f"coef_bits = {cfg.coef_bits}: the quantised observer gains are "
                          f"unstable (pole radius {q_radius:.6f}); allowed: more coef_bits")

    y_max = float(cfg.sensor_max_counts)
    u_max = cfg.supply_volts
    put("y", Q(True, cfg.sensor_bits + 1, 0),
        "sensor sample, unsigned counts held signed for the arithmetic")
    put("u", Q(True, bits_for_signed(u_max), cfg.u_frac_bits),
        "control voltage; saturated to +-supply_volts (no windup: the observer sees it)")
    u_limit_raw = math.floor(u_max * 2 ** cfg.u_frac_bits)

    # Observer states: the l1-norm bound is the true worst case for any admissible y and u;
    # a 1% + 4-count margin covers rounding (<= 1/2 LSB per tick, amplified by the same norms).
    zb = _gains.l1_bounds(cfg, y_max, u_max)
    zb = [float(b) * 1.01 + 4 for b in zb]
    bu_b = tg.bt2 * u_max * 1.01 + 1
    for i, b in enumerate(zb, 1):
        put(f"z{i}", state_fmt(b, cfg),
            f"observer state (tick units); worst case |z{i}| <= {b:.6g} from the l1 norm of its "
            f"impulse responses to y in [0, {y_max:g}] and |u| <= {u_max:g} V")
    put("bu", state_fmt(bu_b, cfg), "b T^2 u, counts/tick^2")
    t3_b = zb[2] + bu_b
    put("t3", state_fmt(t3_b, cfg), "z3 + b T^2 u (triangle bound)")
    if cfg.observer_form == "current":
        z1p_b = zb[0] + zb[1] + t3_b / 2
        z2p_b = zb[1] + t3_b
        e_b = y_max + z1p_b
    else:
        z1p_b = zb[0] + zb[1]
        z2p_b = zb[1] + t3_b
        e_b = y_max + zb[0]
    why = "observer prediction before the correction (triangle bound)"
    put("z1p", state_fmt(z1p_b, cfg), why)
    put("z2p", state_fmt(z2p_b, cfg), why)
    put("e", data_fmt("observer error e", e_b, cfg),
        "observer innovation y - z1 (or z1 - y, printed form), on the data port")

    # Profile: the tf table and the derived ranges.
    segs = _tables.tf_table(cfg)
    inv_fmt = Q(False, 1, cfg.phase_frac_bits)
    inv_tf_raw = tuple(math.floor(2 ** cfg.phase_frac_bits / s.tf_ticks + 0.5) for s in segs)
    if max(inv_tf_raw) >> cfg.coef_bits:
        raise ConfigError(
            f"tf_min_s = {cfg.tf_min_s}: 1/tf = {max(inv_tf_raw)} with phase_frac_bits = "
            f"{cfg.phase_frac_bits} does not fit coef_bits = {cfg.coef_bits}; allowed "
            f"phase_frac_bits <= "
            f"{cfg.phase_frac_bits - (max(inv_tf_raw).bit_length() - cfg.coef_bits)}")
    put("inv_tf", inv_fmt, "1/tf per tick, also the phase increment")
    put("phase", Q(False, 1, cfg.phase_frac_bits),
        "t/tf in [0, 1 + 1/tf): one integer bit flags the end")
    put("d", Q(True, cfg.sensor_bits + 1, 0), "maneuver displacement target - start, counts")
    inv_max = max(inv_tf_raw) / 2 ** cfg.phase_frac_bits
    k_b = y_max * inv_max * 1.001
    put("k", data_fmt("k = d/tf", k_b, cfg),
        "d/tf (counts/tick), precomputed per maneuver, multiplied by gamma each tick")
    gamma = put("gamma", Q(False, 2, cfg.gamma_frac_bits), "1 - cos(2 pi t/tf) in [0, 2]")
    if gamma.width > cfg.coef_bits:
        raise ConfigError(f"gamma_frac_bits = {cfg.gamma_frac_bits} does not fit coef_bits = "
                          f"{cfg.coef_bits}: allowed gamma_frac_bits <= {cfg.coef_bits - 2}")
    v_b = 2 * k_b + 1
    put("v", state_fmt(v_b, cfg), "reference velocity, counts/tick")
    put("p", state_fmt(y_max + 1, cfg), "reference position (accumulated velocity), counts")
    put("ref", Q(True, cfg.sensor_bits + 2, 0),
        "reference position rounded to counts (output port)")

    # n-PD.
    ep_b = y_max + 1 + zb[0]
    ev_b = v_b + zb[1]
    put("ep", state_fmt(ep_b, cfg), "position error p - z1")
    put("ev", state_fmt(ev_b, cfg), "velocity error v - z2")
    fal_p = _fal_rom(cfg, "p")
    fal_v = _fal_rom(cfg, "v")
    for w, rom in (("p", fal_p), ("v", fal_v)):
        put(f"fal_{w}_x", rom.x_fmt, f"|e_{w}| clamped to x_max: beyond it the n-PD saturates")
        put(f"fal_{w}", rom.out_fmt, f"fal(e_{w}) output, range fal(x_max)")
    for w, rom in (("p", fal_p), ("v", fal_v)):
        put(f"fal_{w}_slope", rom.slope_fmt)
        put(f"fal_{w}_icpt", rom.icpt_fmt)
    a_b = 2 * v_b
    put("a", state_fmt(a_b, cfg),
        "reference acceleration v(k) - v(k-1) (feed-forward), counts/tick^2")
    u0_b = (coefs.kp_t.quantised * fal_p.f_max + coefs.kd_t.quantised * fal_v.f_max
            + (a_b if cfg.feedforward else 0)) * 1.01 + 1
    put("u0", state_fmt(u0_b, cfg), "n-PD output, counts/tick^2")
    # (u0 - z3) is clamped before the 1/(b T^2) multiply to the smallest power of two that
    # still saturates u: the clamp changes no output and gives the data port more fraction bits.
    w_lim = 2.0 ** math.ceil(math.log2(u_max * tg.bt2))
    put("w", data_fmt("u0 - z3 (clamped)", w_lim, cfg),
        f"u0 - z3 clamped to +-{w_lim:g} counts/tick^2 (beyond it u saturates anyway)")
    put("w_acc", state_fmt(u0_b + zb[2], cfg))
    w_limit_raw = int(w_lim * 2 ** F)

    bounds = Bounds(z1=zb[0], z2=zb[1], z3=zb[2], e=e_b, k=k_b, v=v_b, ep=ep_b, ev=ev_b,
                    u0=u0_b, w_limit=w_lim)
    # Formats(**fmt) fails on a missing or a misspelt name
    return Design(cfg=cfg, paper_gains=pg, tick_gains=tg, poles=poles, coefs=coefs,
                  fmt=Formats(**fmt), bounds=bounds, tf_segments=segs, inv_tf_raw=inv_tf_raw,
                  cycloid_lut=tuple(_tables.cycloid_lut(cfg.cycloid_lut_bits,
                                                        cfg.gamma_frac_bits)),
                  fal_p=fal_p, fal_v=fal_v, u_limit_raw=u_limit_raw, w_limit_raw=w_limit_raw,
                  notes=tuple(notes.items()))
