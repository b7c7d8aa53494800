"""The ADRC program: the operations of one control tick (:func:`build_program`)."""

from ..fixed import Q, bits_for_signed
from .isa import (
    TF,
    Constant,
    Ext,
    Gain,
    Gamma,
    Intercept,
    InvTf,
    Kind,
    Op,
    Pred,
    Program,
    Rf,
    Slope,
    XMode,
    Zero,
    fal_table,
)

__all__ = ["build_program"]


class _Builder:
    """What the parts of :func:`build_program` share: the design, its formats, the slots (in
    the order they are first named: their register-file indices) and the operations."""

    def __init__(self, design):
        self.d, self.cfg = design, design.cfg
        self.ops, self.slots = [], {}

    def f(self, name):
        return getattr(self.d.fmt, name)

    def cf(self, name):
        return getattr(self.d.coefs, name).fmt.frac_bits

    def slot(self, name, fmt):
        self.slots.setdefault(name, fmt)
        return name


def build_program(design):
    """The operations of one tick for ``design`` (its configuration's observer form and
    feed-forward), each exactly one fixed-point operation of the integer model's equations."""
    b = _Builder(design)
    cfg, f, slots = b.cfg, b.f, b.slots
    for name in ("u", "z1", "z2", "z3", "p", "v", "k"):
        b.slot(name, f(name))
    b.slot("tgt_f", f("p"))         # target << F (fits p: both cover the sensor range)
    _observer(b)
    _profile(b)
    _control_law(b)
    ops = b.ops
    # Data-port operands must fit the port; the sign flag of a fal() input sits above it.
    for op in ops:
        if op != TF and op.kind is Kind.MAC and isinstance(op.b, Rf):
            fm = slots[op.b.slot]
            if fm.width > cfg.data_bits:
                raise AssertionError(f"{op.name}: operand {op.b.slot} ({fm}) is wider than the "
                                     f"data port ({cfg.data_bits} bits)")
    word = max(max(q.width for q in slots.values()), f("ref").width, cfg.data_bits + 2)
    return Program(ops=tuple(ops), slots=slots, word_bits=word, flag_bit=cfg.data_bits,
                   data_bits=cfg.data_bits)


def _observer(b):
    """The extended state observer: the prediction and the correction by the error e."""
    cfg, f, cf, slot, ops = b.cfg, b.f, b.cf, b.slot, b.ops
    F = cfg.state_frac_bits
    ef = f("e").frac_bits
    current = cfg.observer_form == "current"
    ops.append(Op("bu", Kind.MAC, dst=slot("bu", f("bu")), coef=Gain("bt2"), b=Rf("u"),
                  shift=cf("bt2") + f("u").frac_bits - f("bu").frac_bits,
                  lo=f("bu").min_raw, hi=f("bu").max_raw))
    ops.append(Op("t3", Kind.ALU, dst=slot("t3", f("t3")), a=Rf("bu"), b=Rf("z3"),
                  lo=f("t3").min_raw, hi=f("t3").max_raw))
    ops.append(Op("z2p", Kind.ALU, dst=slot("z2p", f("z2p")), a=Rf("t3"), b=Rf("z2"),
                  lo=f("z2p").min_raw, hi=f("z2p").max_raw))
    z1, z2 = f("z1"), f("z2")
    if current:
        # z1 + z2 + t3/2, summed one fraction bit finer and rounded once: the sum z1 + z2 is
        # kept exact (no saturation) and t3/2 rounded half up onto it
        s12 = Q(True, max(z1.int_bits, z2.int_bits) + 1, F)
        ops.append(Op("s12", Kind.ALU, dst=slot("s12", s12), a=Rf("z1"), b=Rf("z2"),
                      lo=s12.min_raw, hi=s12.max_raw))
        ops.append(Op("z1p", Kind.ALU, dst=slot("z1p", f("z1p")), a=Rf("s12"), b=Rf("t3"),
                      shift=1, lo=f("z1p").min_raw, hi=f("z1p").max_raw))
        # e = requant((y << F) - z1p, F, e) = (y << ef) + rescale(-z1p, F - ef): y << F is a
        # multiple of the rounding step, so it passes the rounding unchanged
        ops.append(Op("e", Kind.ALU, dst=slot("e", f("e")), a=Ext("y", ef), b=Rf("z1p"),
                      x=XMode.NEG, shift=F - ef, lo=f("e").min_raw, hi=f("e").max_raw))
        neg = False
    else:
        ops.append(Op("z1p", Kind.ALU, dst=slot("z1p", f("z1p")), a=Rf("z1"), b=Rf("z2"),
                      lo=f("z1p").min_raw, hi=f("z1p").max_raw))
        # e = requant(z1 - (y_prev << F), F, e) = rescale(z1, F - ef) - (y_prev << ef)
        ops.append(Op("e", Kind.ALU, dst=slot("e", f("e")), a=Rf("y_prev_neg"), b=Rf("z1"),
                      shift=F - ef, lo=f("e").min_raw, hi=f("e").max_raw))
        slot("y_prev_neg", f("e"))
        ops.append(Op("y_prev", Kind.ALU, dst="y_prev_neg", b=Ext("y", ef), r_neg=True,
                      lo=f("e").min_raw, hi=f("e").max_raw))
        neg = True
    for i, (z, addend, init) in enumerate((("z1", "z1p", Ext("y", F)),
                                           ("z2", "z2p", Zero()),
                                           ("z3", "z3", Zero())), 1):
        g = f"l{i}"
        ops.append(Op(z, Kind.MAC, dst=z, coef=Gain(g), b=Rf("e"), a=Rf(addend), r_neg=neg,
                      shift=cf(g) + ef - F, lo=f(z).min_raw, hi=f(z).max_raw, init=init,
                      out=z))


def _profile(b):
    """The reference profile: a starting maneuver's displacement and tf step, then every
    tick's velocity and position."""
    cfg, f, slot, ops = b.cfg, b.f, b.slot, b.ops
    F = cfg.state_frac_bits
    PF = cfg.phase_frac_bits
    # --- profile: a starting maneuver -------------------------------------------------------
    st = Q(True, f("p").int_bits + 1, 0)
    ops.append(Op("disp", Kind.ALU, dst=slot("disp", f("d")), a=Ext("tgt", 0), b=Rf("p"),
                  shift=F, r_neg=True, lo=f("d").min_raw, hi=f("d").max_raw,
                  pred=Pred.STARTING, dmax=True))
    ops.append(Op("start", Kind.ALU, dst=slot("start", st), b=Rf("p"), shift=F,
                  lo=st.min_raw, hi=st.max_raw, pred=Pred.STARTING))
    # p = saturate(start << F): on the multiplier with a power-of-two coefficient, whose
    # left shift is free (the rounding stage then only shifts by what the port cannot)
    one = cfg.coef_bits - 1
    ops.append(Op("p_start", Kind.MAC, dst="p", coef=Constant(1 << one), b=Rf("start"),
                  shift=one - F, lo=f("p").min_raw, hi=f("p").max_raw, pred=Pred.STARTING))
    ops.append(Op("target", Kind.ALU, dst="tgt_f", a=Ext("tgt", F), lo=f("p").min_raw,
                  hi=f("p").max_raw, pred=Pred.STARTING, init=Ext("y", F)))
    ops.append(TF)
    ops.append(Op("k", Kind.MAC, dst="k", coef=InvTf(), b=Rf("disp"),
                  shift=PF - f("k").frac_bits, lo=f("k").min_raw, hi=f("k").max_raw,
                  pred=Pred.STARTING))
    # --- profile: every tick ----------------------------------------------------------------
    if cfg.feedforward:
        slot("v_prev", f("v"))
        ops.append(Op("v_prev", Kind.ALU, dst="v_prev", b=Rf("v"), lo=f("v").min_raw,
                      hi=f("v").max_raw, init=Zero()))
    ops.append(Op("v", Kind.MAC, dst="v", coef=Gamma(), b=Rf("k"),
                  shift=f("gamma").frac_bits + f("k").frac_bits - f("v").frac_bits,
                  lo=f("v").min_raw, hi=f("v").max_raw, pred=Pred.RUN, zero_when_off=True))
    # p = p + v while running (v = 0 otherwise); the target while finishing (v = 0 then)
    ops.append(Op("p", Kind.ALU, dst="p", a=Rf("p"), a_fin="tgt_f", b=Rf("v"),
                  lo=f("p").min_raw, hi=f("p").max_raw, init=Ext("y", F)))
    ops.append(Op("ref", Kind.ALU, b=Rf("p"), shift=F - f("ref").frac_bits,
                  lo=f("ref").min_raw, hi=f("ref").max_raw, out="ref"))


def _control_law(b):
    """The n-PD law on the fal() errors, the disturbance compensation and the saturations."""
    d, cfg, f, cf, slot, ops = b.d, b.cfg, b.f, b.cf, b.slot, b.ops
    F = cfg.state_frac_bits
    ops.append(Op("ep", Kind.ALU, dst=slot("ep", f("ep")), a=Rf("p"), b=Rf("z1"), r_neg=True,
                  lo=f("ep").min_raw, hi=f("ep").max_raw))
    ops.append(Op("ev", Kind.ALU, dst=slot("ev", f("ev")), a=Rf("v"), b=Rf("z2"), r_neg=True,
                  lo=f("ev").min_raw, hi=f("ev").max_raw))
    for w in "pv":
        rom = fal_table(d, w)
        x = rom.x_fmt
        ops.append(Op(f"fal_{w}_x", Kind.ALU, dst=slot(f"x_{w}", x), b=Rf(f"e{w}"), x=XMode.ABS,
                      shift=F - x.frac_bits, lo=max(0, x.min_raw),
                      hi=min(rom.x_max_raw, x.max_raw), flag_out=True))
    for w in "pv":
        rom = fal_table(d, w)
        out = rom.out_fmt
        ops.append(Op(f"fal_{w}", Kind.MAC, dst=slot(f"fal_{w}", out), coef=Slope(w),
                      b=Rf(f"x_{w}"), a=Intercept(w),
                      shift=rom.slope_fmt.frac_bits + rom.x_fmt.frac_bits - out.frac_bits,
                      lo=out.min_raw, hi=out.max_raw, flag_out=True))
    if cfg.feedforward:
        ops.append(Op("acc", Kind.ALU, dst=slot("acc", f("a")), a=Rf("v"), b=Rf("v_prev"),
                      r_neg=True, lo=f("a").min_raw, hi=f("a").max_raw))
    slot("u0", f("u0"))
    ops.append(Op("u0_p", Kind.MAC, dst="u0", coef=Gain("kp_t"), b=Rf("fal_p"), x=XMode.FLAG,
                  a=Rf("acc") if cfg.feedforward else None,
                  shift=cf("kp_t") + d.fal_p.out_fmt.frac_bits - f("u0").frac_bits,
                  lo=f("u0").min_raw, hi=f("u0").max_raw))
    ops.append(Op("u0_v", Kind.MAC, dst="u0", coef=Gain("kd_t"), b=Rf("fal_v"), a=Rf("u0"),
                  x=XMode.FLAG,
                  shift=cf("kd_t") + d.fal_v.out_fmt.frac_bits - f("u0").frac_bits,
                  lo=f("u0").min_raw, hi=f("u0").max_raw))
    # (u0 - z3) saturated to w_acc, then clamped to +-w_limit: one clamp to the intersection
    # (the slot's values are those of the clamp, narrow enough for the data port)
    wa = f("w_acc")
    lo, hi = max(wa.min_raw, -d.w_limit_raw), min(wa.max_raw, d.w_limit_raw)
    wq = Q(True, bits_for_signed(max(-lo, hi) / 2 ** F), F)
    ops.append(Op("w", Kind.ALU, dst=slot("w_acc", wq), a=Rf("u0"), b=Rf("z3"), r_neg=True,
                  lo=lo, hi=hi))
    wf = f("w").frac_bits
    if wf >= F:
        # w = w_acc << (wf - F) is exact: folded into the multiply's shift
        u_src, u_frac = "w_acc", F
    else:
        slot("w", f("w"))
        ops.append(Op("w_round", Kind.ALU, dst="w", b=Rf("w_acc"), shift=F - wf,
                      lo=f("w").min_raw, hi=f("w").max_raw))
        u_src, u_frac = "w", wf
    u = f("u")
    ops.append(Op("u", Kind.MAC, dst="u", coef=Gain("inv_bt2"), b=Rf(u_src),
                  shift=cf("inv_bt2") + u_frac - u.frac_bits,
                  lo=max(u.min_raw, -d.u_limit_raw), hi=min(u.max_raw, d.u_limit_raw),
                  init=Zero(), out="u"))

