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

from dataclasses import dataclass, field
import math

import numpy as np

from .config import AdrcConfig, ConfigError
from .fixed import Q, bits_for_signed
from . import gains as _gains
from . import tables as _tables

__all__ = ["Design", "Coef", "derive"]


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


@dataclass
class Design:
    """All derived numbers of one configuration. Built by :func:`derive`; treat as read-only."""
    cfg: AdrcConfig
    paper_gains: dict
    tick_gains: dict
    poles: dict
    coefs: dict
    fmt: dict
    bounds: dict
    tf_segments: list
    inv_tf_raw: list
    cycloid_lut: list
    fal_p: dict
    fal_v: dict
    u_limit_raw: int
    w_limit_raw: int
    notes: dict = field(default_factory=dict)

    def manifest(self):
        """JSON-ready description (used by ``make rtl``)."""
        return {
            "config": self.cfg.to_dict(),
            "gains": {k: self.paper_gains[k] for k in ("kp", "kd", "beta01", "beta02", "beta03")},
            "tick_gains": self.tick_gains,
            "coefficients": {k: {"value": c.value, "quantised": c.quantised, "raw": c.raw,
                                 "format": str(c.fmt)} for k, c in self.coefs.items()},
            "observer_poles": {k: [[float(p.real), float(p.imag)] for p in v]
                               for k, v in self.poles.items()},
            "formats": {k: {**f.describe(), "why": self.notes.get(k, "")}
                        for k, f in self.fmt.items()},
            "worst_case_bounds": self.bounds,
            "tables": {
                "cycloid_lut": {"depth": len(self.cycloid_lut), "width": self.fmt["gamma"].width,
                                "covers": "t/tf in [0, 1/2], bin centres"},
                "tf": [{**s, "inv_tf_raw": r} for s, r in zip(self.tf_segments, self.inv_tf_raw)],
                "fal_p": {"depth": len(self.fal_p["slope_raw"]),
                          "width": self.fal_p["slope_fmt"].width + self.fal_p["icpt_fmt"].width,
                          "x_max": self.cfg.fal_p_xmax_counts},
                "fal_v": {"depth": len(self.fal_v["slope_raw"]),
                          "width": self.fal_v["slope_fmt"].width + self.fal_v["icpt_fmt"].width,
                          "x_max": self.cfg.fal_v_xmax_counts_per_tick},
            },
            "u_limit_raw": self.u_limit_raw,
        }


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
    icpt_raw = [int(math.floor(c * 2.0 ** icpt_fmt.frac_bits + 0.5)) for c in icpt]
    return {"alpha": alpha, "delta": delta, "x_max": x_max, "x_fmt": x_fmt,
            "x_max_raw": x_max << x_fmt.frac_bits, "seg_shift": seg_shift,
            "out_fmt": out_fmt, "slope_fmt": slope_fmt, "slope_raw": slope_raw,
            "icpt_fmt": icpt_fmt, "icpt_raw": icpt_raw, "f_max": f_max}


def derive(cfg):
    """Every derived number of ``cfg``; raises ConfigError for an unrealisable configuration."""
    if not isinstance(cfg, AdrcConfig):
        raise TypeError(f"cfg must be an AdrcConfig, not {cfg!r}")
    F = cfg.state_frac_bits
    T = cfg.period_s
    pg = _gains.paper_gains(cfg)
    tg = _gains.tick_gains(cfg)
    notes = {}

    poles = {form: _gains.observer_poles(cfg, form) for form in ("current", "printed")}
    radius = max(abs(poles[cfg.observer_form]))
    if radius >= 1.0:
        if cfg.observer_form == "printed":
            lim = _gains.printed_form_wo_t_limit()
            raise ConfigError(
                f"wo = {cfg.wo} rad/s with period_s = {cfg.period_s} (wo*T = {cfg.wo * T:.4g}) "
                f"makes the printed-form observer unstable (pole radius {radius:.4f}): allowed "
                f"wo*period_s < {lim:.4f}, i.e. wo < {lim / T:.1f} rad/s")
        raise ConfigError(f"wo = {cfg.wo}: observer unstable (pole radius {radius:.4f})")

    # Coefficients (unsigned, coef_bits).
    coefs = {name: coef(name, tg[name], cfg.coef_bits)
             for name in ("l1", "l2", "l3", "kp_t", "kd_t", "bt2", "inv_bt2")}
    # With quantised gains the poles move a little: the quantised observer must be stable too.
    qg = {k: coefs[k].quantised for k in ("l1", "l2", "l3")}
    q_radius = max(abs(_gains.observer_poles(cfg, cfg.observer_form, {**tg, **qg})))
    if q_radius >= 1.0:
        raise ConfigError(f"coef_bits = {cfg.coef_bits}: the quantised observer gains are "
                          f"unstable (pole radius {q_radius:.6f}); allowed: more coef_bits")

    y_max = float(cfg.sensor_max_counts)
    u_max = cfg.supply_volts
    fmt = {}
    fmt["y"] = Q(True, cfg.sensor_bits + 1, 0)
    notes["y"] = "sensor sample, unsigned counts held signed for the arithmetic"
    fmt["u"] = Q(True, bits_for_signed(u_max), cfg.u_frac_bits)
    notes["u"] = "control voltage; saturated to +-supply_volts (no windup: the observer sees it)"
    u_limit_raw = math.floor(u_max * 2 ** cfg.u_frac_bits)

    # Observer states: the l1-norm bound is the true worst case for any admissible y and u;
    # a 1% + 4-count margin covers rounding (<= 1/2 LSB per tick, amplified by the same norms).
    zb = _gains.l1_bounds(cfg, y_max, u_max)
    zb = [float(b) * 1.01 + 4 for b in zb]
    bu_b = tg["bt2"] * u_max * 1.01 + 1
    for i, b in enumerate(zb, 1):
        fmt[f"z{i}"] = state_fmt(b, cfg)
        notes[f"z{i}"] = (f"observer state (tick units); worst case |z{i}| <= {b:.6g} from the "
                          f"l1 norm of its impulse responses to y in [0, {y_max:g}] and "
                          f"|u| <= {u_max:g} V")
    fmt["bu"] = state_fmt(bu_b, cfg)
    notes["bu"] = "b T^2 u, counts/tick^2"
    t3_b = zb[2] + bu_b
    fmt["t3"] = state_fmt(t3_b, cfg)
    notes["t3"] = "z3 + b T^2 u (triangle bound)"
    if cfg.observer_form == "current":
        z1p_b = zb[0] + zb[1] + t3_b / 2
        z2p_b = zb[1] + t3_b
        e_b = y_max + z1p_b
    else:
        z1p_b = zb[0] + zb[1]
        z2p_b = zb[1] + t3_b
        e_b = y_max + zb[0]
    fmt["z1p"] = state_fmt(z1p_b, cfg)
    fmt["z2p"] = state_fmt(z2p_b, cfg)
    notes["z1p"] = notes["z2p"] = "observer prediction before the correction (triangle bound)"
    fmt["e"] = data_fmt("observer error e", e_b, cfg)
    notes["e"] = "observer innovation y - z1 (or z1 - y, printed form), on the data port"

    # Profile: the tf table and the derived ranges.
    segs = _tables.tf_table(cfg)
    inv_fmt = Q(False, 1, cfg.phase_frac_bits)
    inv_tf_raw = [math.floor(2 ** cfg.phase_frac_bits / s["tf_ticks"] + 0.5) for s in segs]
    if max(inv_tf_raw) >> cfg.coef_bits:
        raise ConfigError(
            f"tf_min_s = {cfg.tf_min_s}: 1/tf = {max(inv_tf_raw)} with phase_frac_bits = "
            f"{cfg.phase_frac_bits} does not fit coef_bits = {cfg.coef_bits}; allowed "
            f"phase_frac_bits <= {cfg.phase_frac_bits - (max(inv_tf_raw).bit_length() - cfg.coef_bits)}")
    fmt["inv_tf"] = inv_fmt
    notes["inv_tf"] = "1/tf per tick, also the phase increment"
    fmt["phase"] = Q(False, 1, cfg.phase_frac_bits)
    notes["phase"] = "t/tf in [0, 1 + 1/tf): one integer bit flags the end"
    fmt["d"] = Q(True, cfg.sensor_bits + 1, 0)
    notes["d"] = "maneuver displacement target - start, counts"
    inv_max = max(inv_tf_raw) / 2 ** cfg.phase_frac_bits
    k_b = y_max * inv_max * 1.001
    fmt["k"] = data_fmt("k = d/tf", k_b, cfg)
    notes["k"] = "d/tf (counts/tick), precomputed per maneuver, multiplied by gamma each tick"
    fmt["gamma"] = Q(False, 2, cfg.gamma_frac_bits)
    notes["gamma"] = "1 - cos(2 pi t/tf) in [0, 2]"
    if fmt["gamma"].width > cfg.coef_bits:
        raise ConfigError(f"gamma_frac_bits = {cfg.gamma_frac_bits} does not fit coef_bits = "
                          f"{cfg.coef_bits}: allowed gamma_frac_bits <= {cfg.coef_bits - 2}")
    v_b = 2 * k_b + 1
    fmt["v"] = state_fmt(v_b, cfg)
    notes["v"] = "reference velocity, counts/tick"
    fmt["p"] = state_fmt(y_max + 1, cfg)
    notes["p"] = "reference position (accumulated velocity), counts"
    fmt["ref"] = Q(True, cfg.sensor_bits + 2, 0)
    notes["ref"] = "reference position rounded to counts (output port)"

    # n-PD.
    ep_b = y_max + 1 + zb[0]
    ev_b = v_b + zb[1]
    fmt["ep"] = state_fmt(ep_b, cfg)
    fmt["ev"] = state_fmt(ev_b, cfg)
    notes["ep"] = "position error p - z1"
    notes["ev"] = "velocity error v - z2"
    fal_p = _fal_rom(cfg, "p")
    fal_v = _fal_rom(cfg, "v")
    fmt["fal_p_x"], fmt["fal_p"] = fal_p["x_fmt"], fal_p["out_fmt"]
    fmt["fal_v_x"], fmt["fal_v"] = fal_v["x_fmt"], fal_v["out_fmt"]
    fmt["fal_p_slope"], fmt["fal_p_icpt"] = fal_p["slope_fmt"], fal_p["icpt_fmt"]
    fmt["fal_v_slope"], fmt["fal_v_icpt"] = fal_v["slope_fmt"], fal_v["icpt_fmt"]
    for w in ("p", "v"):
        notes[f"fal_{w}_x"] = f"|e_{w}| clamped to x_max: beyond it the n-PD saturates"
        notes[f"fal_{w}"] = f"fal(e_{w}) output, range fal(x_max)"
    a_b = 2 * v_b
    fmt["a"] = state_fmt(a_b, cfg)
    notes["a"] = "reference acceleration v(k) - v(k-1) (feed-forward), counts/tick^2"
    u0_b = (coefs["kp_t"].quantised * fal_p["f_max"] + coefs["kd_t"].quantised * fal_v["f_max"]
            + (a_b if cfg.feedforward else 0)) * 1.01 + 1
    fmt["u0"] = state_fmt(u0_b, cfg)
    notes["u0"] = "n-PD output, counts/tick^2"
    # (u0 - z3) is clamped before the 1/(b T^2) multiply to the smallest power of two that
    # still saturates u: the clamp changes no output and gives the data port more fraction bits.
    w_lim = 2.0 ** math.ceil(math.log2(u_max * tg["bt2"]))
    fmt["w"] = data_fmt("u0 - z3 (clamped)", w_lim, cfg)
    notes["w"] = f"u0 - z3 clamped to +-{w_lim:g} counts/tick^2 (beyond it u saturates anyway)"
    fmt["w_acc"] = state_fmt(u0_b + zb[2], cfg)
    w_limit_raw = int(w_lim * 2 ** F)

    bounds = {"z1": zb[0], "z2": zb[1], "z3": zb[2], "e": e_b, "k": k_b, "v": v_b,
              "ep": ep_b, "ev": ev_b, "u0": u0_b, "w_limit": w_lim}
    return Design(cfg=cfg, paper_gains=pg, tick_gains=tg, poles=poles, coefs=coefs, fmt=fmt,
                  bounds=bounds, tf_segments=segs, inv_tf_raw=inv_tf_raw,
                  cycloid_lut=_tables.cycloid_lut(cfg.cycloid_lut_bits, cfg.gamma_frac_bits),
                  fal_p=fal_p, fal_v=fal_v, u_limit_raw=u_limit_raw, w_limit_raw=w_limit_raw,
                  notes=notes)
