"""The engine's datapath from the operand fetch to the adder (boxes "issue" to "+5" of the
pipeline diagram in :mod:`hdl.core`)."""

from dataclasses import dataclass

from amaranth.hdl import Array, Cat, Const, Mux, Signal, signed, unsigned
from amaranth.lib.memory import Memory

from gen.fixed import bits_for_signed
from gen.schedule import (
    Constant,
    Ext,
    Gain,
    Gamma,
    Intercept,
    InvTf,
    Kind,
    Pred,
    Rf,
    Slope,
    XMode,
    result_range,
)

from ..fixedpoint import shape_of
from .common import GAIN_NAMES, _any, later_reg


@dataclass
class _Operands:
    """The register file's ports and the words read: B on the data port (``b_word``), B for an
    add (``alu_b_word``) and A (``a_word``), each after the bypass; ``bypass_word`` the
    bypass's register (``None`` without ``rf_bypass``)."""
    write_port: object
    b_word: object
    alu_b_word: object
    a_word: object
    bypass_word: Signal


def _operand_fetch(b, seq, code):
    """Operand fetch and bypass (box "read B" at issue, "read B of an add" at +2, "read A"
    at +4): the register file's read ports addressed by the microcode, A redirected to
    ``a_fin``'s slot while the profile finishes; with ``rf_bypass`` the word written back in
    a read's own cycle in place of the block RAM's old word."""
    m, wf, SB, n = b.m, code.fields, b.prog.slot_bits, b.cfg.channels
    m.submodules.rf = rf = Memory(shape=signed(b.word_bits), depth=n << SB, init=[])
    wp = rf.write_port()
    ports = [rf.read_port() for _ in range(b.sched.read_ports)]
    # the A read takes a_fin's slot (same channel) while the profile finishes
    a_port = ports[-1]
    a_ch = wf[f"r{len(ports) - 1}"][SB:]
    fin_now = wf["fin"] & seq.finishing
    for k, port in enumerate(ports):
        r = wf[f"r{k}"]
        m.d.comb += port.addr.eq(Mux(fin_now, Cat(wf["fin_slot"], a_ch), r)
                                 if port is a_port else r)
    rdata_b = ports[0].data
    rdata_alu_b, rdata_a, w_last = b.operand_bypass(b, wf, rdata_b, a_port.data)
    return _Operands(write_port=wp, b_word=rdata_b, alu_b_word=rdata_alu_b, a_word=rdata_a,
                     bypass_word=w_last)


def _no_bypass(b, fields, b_word, a_word):
    """``(alu_b_word, a_word, bypass_word)`` without ``rf_bypass``: the block RAM's words."""
    return b_word, a_word, None


def _bypass_last_word(b, fields, b_word, a_word):
    """``(alu_b_word, a_word, bypass_word)`` with ``rf_bypass``: a read in its producer's
    write-back cycle (the block RAM returns the old word then) takes the written word,
    registered, instead: an add's B and A, by the microcode's bypass bits of the read's cycle,
    a cycle later with the data."""
    m = b.m
    w_last = Signal(signed(b.word_bits), name="rf_bypass_word", reset_less=True)
    byp_b, byp_a = (later_reg(m, fields[f"byp_{k_}"], f"rf_bypass_{k_}") for k_ in "ba")
    return Mux(byp_b, w_last, b_word), Mux(byp_a, w_last, a_word), w_last


def _uses_fal_v(op):
    """Whether ``op`` looks up the velocity error's fal() table (else the position's)."""
    return int((op.coef == Slope("v")) or (op.a == Intercept("v")))


@dataclass
class _Tables:
    """The fal() ROMs' read ports, their tables, the table select and the cycloid's gamma."""
    slope_rd: object
    icpt_rd: object
    roms: dict
    fal_tbl: object
    gamma: Signal


def _tables(b, seq):
    """The tables: fal() slopes and intercepts (one ROM each, both tables in it) and the
    cycloid LUT (box "+2": the coefficient sources; "+4": the intercept address)."""
    m, cfg, d = b.m, b.cfg, b.d
    roms = {"p": d.fal_p, "v": d.fal_v}
    fab = cfg.fal_addr_bits
    m.submodules.fal_slope = slope_mem = Memory(
        shape=unsigned(cfg.coef_bits), depth=2 << fab,
        init=list(roms["p"].slope_raw + roms["v"].slope_raw))
    # the intercepts without their zero low bits (FAL_ICPT_ROM_BITS: one block RAM)
    icpt_w = max(bits_for_signed(max(map(abs, roms[w].icpt_stored)) + 1) for w in "pv")
    m.submodules.fal_icpt = icpt_mem = Memory(
        shape=signed(icpt_w), depth=2 << fab,
        init=list(roms["p"].icpt_stored + roms["v"].icpt_stored))
    slope_rd, icpt_rd = slope_mem.read_port(), icpt_mem.read_port()
    fal_tbl = b.flag_of(_uses_fal_v)
    gamma = _cycloid(b, seq.phase)
    return _Tables(slope_rd=slope_rd, icpt_rd=icpt_rd, roms=roms, fal_tbl=fal_tbl, gamma=gamma)


@dataclass
class _DataPort:
    """The data port's register (box "+1"): the data bits and the sign flag of B."""
    data: Signal
    flag: Signal


def _data_port(b, rf, tables):
    """Box "+1": the data port register (a fal() output's magnitude: its sign negates X, in
    the rounding stage, like an add's -B), and the fal() segment of the data as the slope
    ROM's address, carried to the intercept ROM's address at the A read."""
    m, cfg, DB, K_A = b.m, b.cfg, b.data_bits, b.pipe.a_read
    roms, slope_rd, icpt_rd = tables.roms, tables.slope_rd, tables.icpt_rd
    fab = cfg.fal_addr_bits
    dr = Signal(signed(DB), reset_less=True)
    flag1 = Signal(reset_less=True)
    data1 = rf.b_word[:DB].as_signed()
    m.d.sync += [dr.eq(data1), flag1.eq(rf.b_word[b.prog.flag_bit])]
    sp, sv = roms["p"].seg_shift, roms["v"].seg_shift
    is_v = {k: b.control(_uses_fal_v, 1, k, f"fal_v{k}") for k in (1, K_A)}
    seg_raw = Mux(is_v[1], data1 >> sv, data1 >> sp)
    top = (1 << fab) - 1
    seg = Signal(fab)
    m.d.comb += [seg.eq(Mux(seg_raw > top, top, seg_raw)),
                 slope_rd.addr.eq(Cat(seg, is_v[1]))]
    segk = {2: Signal(fab, name="seg2", reset_less=True)}
    m.d.sync += segk[2].eq(seg)
    for k in range(3, K_A + 1):
        segk[k] = Signal(fab, name=f"seg{k}", reset_less=True)
        m.d.sync += segk[k].eq(segk[k - 1])
    m.d.comb += icpt_rd.addr.eq(Cat(segk[K_A], is_v[K_A]))
    return _DataPort(data=dr, flag=flag1)


def _coefficient(b, seq, tables):
    """Box "+2": the coefficient port, an AND-OR of its sources (constant or gain, gamma,
    1/tf, fal() slope) by one-hot selects decoded a stage early."""
    m, cfg, d, K_C = b.m, b.cfg, b.d, 2
    # (c0, the constant or gain, is 0 for the other kinds already)
    kind = {k: b.early(lambda op, src=src: int(isinstance(op.coef, src)), 1, K_C,
                       f"coef_{k}")
            for k, src in (("gamma", Gamma), ("inv_tf", InvTf), ("slope", Slope))}
    if b.runtime_gains:
        gidx = b.early(lambda op: GAIN_NAMES.index(op.coef.name)
                       if isinstance(op.coef, Gain) else 0, 3, K_C, "gain_idx")
        const_c = b.early(lambda op: op.coef.raw if isinstance(op.coef, Constant)
                          else 0, cfg.coef_bits, K_C, "const_coef")
        is_gain = b.early(lambda op: int(isinstance(op.coef, Gain)), 1, K_C, "is_gain")
        c0 = Mux(is_gain, Array(seq.gains[g] for g in GAIN_NAMES)[gidx], const_c)
    else:
        c0 = b.early(lambda op: _const_coef(op, d), cfg.coef_bits, K_C, "const_coef")
    coef = Signal(cfg.coef_bits)
    m.d.comb += coef.eq(c0 | Mux(kind["gamma"], tables.gamma, 0)
                        | Mux(kind["inv_tf"], seq.inv_tf, 0)
                        | Mux(kind["slope"], tables.slope_rd.data, 0))
    return coef


@dataclass
class _Product:
    """Box "+3" (the end of stage ``pipe.product``): X registered (``x``, the product or B),
    whether X is to be negated (``x_negate``), the sign flag carried to the write stage by
    stage (``flag``), and for the probe the operands as multiplied."""
    x: Signal
    x_negate: Signal
    flag: dict
    mac: object             # this operation multiplies (stage pipe.product)
    b_operand: object       # B as the add takes it (the input, or the register word)
    coef: object            # the coefficient as multiplied
    negating: list          # the operations whose X is negated (an add's -B or |B|, a fal() flag)


def _multiply(b, seq, rf, tables, port):
    """Box "+3": the product C x D, or X = B for an add (the coefficient and data registered
    first with ``mul_stages`` 2), registered with the sign flag and X's negation."""
    m, W, K_P = b.m, b.word_bits, b.pipe.product
    coef = _coefficient(b, seq, tables)

    def flag_p(fn, name):
        return b.control(lambda op: int(bool(fn(op))), 1, K_P, name)
    b_ext = flag_p(lambda op: isinstance(op.b, Ext), "b_ext")
    ext_b = _ext(b, "b", b.opk[K_P], b.chk[K_P], seq.ys, seq.tgt)
    xb = Mux(b_ext, ext_b, rf.alu_b_word)
    x_neg = flag_p(lambda op: op.x is XMode.NEG, "x_neg")
    x_abs = flag_p(lambda op: op.x is XMode.ABS, "x_abs")
    has_b = flag_p(lambda op: op.b is not None, "has_b")
    mac_p = flag_p(lambda op: op.kind is Kind.MAC, "mac_p")
    c_m, d_m, flag_m = b.multiplier_operands(b, coef, port)
    # the sign flag: a multiply's comes with its data word, an |B|'s is B's sign
    flag_now = Mux(mac_p, flag_m, x_abs & xb[-1])
    prod = Cat(c_m, Const(0, 1)).as_signed() * d_m
    xb_in = Mux(has_b, xb, 0)
    # X = -B (an add's, or |B| of a negative B) and X = -(C D) (a multiply by a fal()
    # output of negative sign) are not negated here: an adder as wide as the word. X stays
    # B or C D, and the rounding stage inverts the shifted word instead, with the +1 of the
    # negation folded into the carry-in of S (see there).
    x_flag_p = flag_p(lambda op: op.x is XMode.FLAG, "x_flag")
    x_negate = Signal(name="x_negate", reset_less=True)
    xw = max(len(prod), W) + 1
    xp = Signal(signed(xw), reset_less=True)
    flagk = {K_P + 1: Signal(name=f"flag{K_P + 1}", reset_less=True)}
    m.d.sync += [xp.eq(Mux(mac_p, prod, xb_in)), flagk[K_P + 1].eq(flag_now),
                 x_negate.eq(Mux(mac_p, x_flag_p & flag_m, x_neg | (x_abs & xb[-1])))]
    negating = [op for op in b.ops if op.x in (XMode.NEG, XMode.ABS, XMode.FLAG)]
    for k in range(K_P + 2, b.pipe.write + 1):
        flagk[k] = Signal(name=f"flag{k}", reset_less=True)
        m.d.sync += flagk[k].eq(flagk[k - 1])
    return _Product(x=xp, x_negate=x_negate, flag=flagk, mac=mac_p, b_operand=xb, coef=c_m,
                    negating=negating)


def _operands_direct(b, coef, port):
    """The multiplier's (coefficient, data, flag) with ``mul_stages`` 1: the coefficient port
    and the data port register as they are."""
    return coef, port.data, port.flag


def _operands_registered(b, coef, port):
    """With ``mul_stages`` 2: the coefficient and the data registered first, off the
    multiplier's path."""
    c_m = Signal(b.cfg.coef_bits, name="coef_r", reset_less=True)
    d_m = Signal(signed(b.data_bits), name="data_r", reset_less=True)
    flag_m = Signal(name="flag2", reset_less=True)
    b.m.d.sync += [c_m.eq(coef), d_m.eq(port.data), flag_m.eq(port.flag)]
    return c_m, d_m, flag_m


@dataclass
class _Shifted:
    """Box "+4": the rounding shift's word, inverted for a negation (``t_inv``), and the
    carry-in of S that completes the rounding and the negation (``t_c_now``); ``t`` and
    ``t_c`` their registers (written by :func:`_add` with its enables)."""
    t_inv: object
    t_c_now: object
    t: Signal
    t_c: Signal
    width: int              # bits of t


def _shift_round(b, prod):
    """Box "+4": the rounding shift (coarse then fine with ``shift_stages`` 2), R's sign and
    X's negation as an inversion of the shifted word, their +1 as the carry-in of S.

    R = rescale(X, s) for s in [-L, max]: t = (X << (L + 1)) >> (s + L), R = (t + 1) >> 1
    (== floor(X / 2**s + 1/2)).
    """
    m, pipe, ops = b.m, b.pipe, b.ops
    xp = prod.x
    shifts = [op.shift for op in ops]
    L = max(0, -min(shifts))
    amt_max = max(shifts) + L
    r_bits = max(bits_for_signed(max(-r[0], r[1])) for r in
                 (result_range(op, b.prog, b.d, b.runtime_gains)[0] for op in ops))
    tw = r_bits + 2
    xl = Signal(signed(len(xp) + L + 1))
    m.d.comb += xl.eq(xp << (L + 1))

    def amt(k):
        return b.early(lambda op: op.shift + L, range(amt_max + 1), k, f"shift{k}")
    t = Signal(signed(tw), reset_less=True)
    r_neg = b.control(lambda op: int(bool(op.r_neg)), 1, pipe.fine, "r_neg")
    tshift = b.barrel_shift(b, xl, amt, tw)
    # R = floor((t0 + 1)/2) for t0 = floor(X / 2**(s-1)) (the half bit kept in t0): S adds
    # t >> 1 with the carry-in t_c, t = t0 or ~t0 (t0 >> 1 + t0[0] == (t0 + 1) >> 1):
    # * -R: -floor((t0 + 1)/2) == floor((~t0 + 1)/2): t = ~t0, t_c = t[0];
    # * X = -B: t0(-B) = -ceil(B / q) = ~t0(B) + z (z: B's bits below q all zero), so
    #   R = floor((~t0 + z + 1)/2): t = ~t0, t_c = t[0] | z;
    # * both: -floor((~t0 + z + 1)/2) == floor((t0 - z + 1)/2): t = t0, t_c = t[0] & ~z.
    xz = b.low_zero(b, prod)
    xneg = prod.x_negate
    for k in range(pipe.coarse, pipe.fine):
        xneg, xz = (later_reg(m, xneg, f"x_negate{k + 1}"),
                    later_reg(m, xz, f"x_low0_{k + 1}"))
    t_inv = Mux(r_neg ^ xneg, ~tshift, tshift)
    t_c = Signal(name="t_c", reset_less=True)
    t_c_now = Mux(xneg & ~r_neg, t_inv[0] | xz,
                  Mux(xneg & r_neg, t_inv[0] & ~xz, t_inv[0]))
    return _Shifted(t_inv=t_inv, t_c_now=t_c_now, t=t, t_c=t_c, width=tw)


def _shift_one_stage(b, xl, amt, tw):
    """The rounding shift in one barrel shifter (``shift_stages`` 1)."""
    return xl >> amt(b.pipe.fine)


def _shift_two_stages(b, xl, amt, tw):
    """The rounding shift coarse (by multiples of 8, registered) then fine (``shift_stages``
    2)."""
    h = Signal(signed(tw + 7), reset_less=True)
    b.m.d.sync += h.eq(xl >> Cat(Const(0, 3), amt(b.pipe.coarse)[3:]))
    return h >> amt(b.pipe.fine)[:3]


def _low_zero_by_mask(b, prod):
    """Whether X's bits below the rounding point are all zero (what a negation's rounding
    needs): by a mask table of the operation in the coarse shift stage."""
    ZB = max([1] + [op.shift - 1 for op in prod.negating])
    if ZB > len(prod.x):
        raise AssertionError(f"a negated operand's shift exceeds X ({ZB} > {len(prod.x)} bits)")
    low_mask = b.table(lambda op: (1 << max(0, op.shift - 1)) - 1 if op in prod.negating
                       else 0, ZB)
    return (prod.x[:ZB] & low_mask(b.opk[b.pipe.coarse])) == 0


def _low_zero_by_widths(b, prod):
    """As :func:`_low_zero_by_mask`, with ``early_controls``: by the few distinct widths, each
    a zero test of X's low bits, the width by a one-hot select registered a stage early (not
    a mask table after the X register)."""
    negating = prod.negating
    ZB = max([1] + [op.shift - 1 for op in negating])
    if ZB > len(prod.x):
        raise AssertionError(f"a negated operand's shift exceeds X ({ZB} > {len(prod.x)} bits)")
    widths = sorted({max(0, op.shift - 1) for op in negating} - {0})
    zsel = {w_: b.early(lambda op, w_=w_: int(op in negating and op.shift - 1 == w_), 1,
                        b.pipe.coarse, f"x_low_w{w_}") for w_ in widths}
    return ~_any(zsel[w_] & prod.x[:w_].any() for w_ in widths)


@dataclass
class _Enables:
    """Box "+5"'s controls: whether the operation is on (its predicate), writes its initial
    value, adds R; for the adder's stage (``on``, ``use_init``, ``r_on``), the stage before
    it (``on4``, ``init4``, ``r_on4``) and, where A's select comes earlier, the one before
    that (``on3``, ``init3``)."""
    on: Signal
    use_init: Signal
    r_on: Signal
    on4: object
    init4: object
    r_on4: object
    on3: object = None
    init3: object = None


def _pred_of(b, o_):
    return b.table(lambda op: {Pred.ALWAYS: 0, Pred.STARTING: 1, Pred.RUN: 2}[op.pred], 2)(o_)


def _init_of(b, seq, o_):
    return seq.init & b.flag_of(lambda op: op.init is not None)(o_)


def _enables_in_stage(b, seq):
    """The enables decoded in the stage before the adder's and registered (the default
    pipeline)."""
    m, K_S = b.m, b.pipe.add
    o4 = b.opk[K_S - 1]
    init4 = _init_of(b, seq, o4)
    on4 = Array([Const(1), seq.starting, seq.run, Const(0)])[_pred_of(b, o4)]
    on, use_init, r_on = (Signal(name=n_, reset_less=True)
                          for n_ in ("on", "use_init", "r_on"))
    r_on4 = on4 & ~init4
    m.d.sync += [on.eq(on4), use_init.eq(init4), r_on.eq(r_on4)]
    return _Enables(on=on, use_init=use_init, r_on=r_on, on4=on4, init4=init4, r_on4=r_on4)


def _enables_a_early(b, seq):
    """With ``a_stages`` 2 but no ``early_controls``: the adder's enables decoded in the
    stage before it, A's (``on3``, ``init3``) a stage earlier (:func:`_a_enables_in_stage`)."""
    run_d = later_reg(b.m, seq.run, "run_d")
    on3, init3 = _a_enables_in_stage(b, seq, run_d)
    en = _enables_in_stage(b, seq)
    en.on3, en.init3 = on3, init3
    return en


def _enables_early(b, seq):
    """The enables decoded two stages before the adder's and registered again, as they fan out
    to every bit of R (``early_controls``); A's (``on3``, ``init3``) by the build's
    :attr:`~hdl.core.engine._Build.a_enables`. ``run`` is taken a cycle late: it changes only
    at the tf step and at the end step, and an operation on run issues after the tf step, so by
    this stage run_d == run."""
    m = b.m
    run_d = later_reg(m, seq.run, "run_d")
    on3, init3 = b.a_enables(b, seq, run_d)
    on4, init4, r_on4 = (later_reg(m, v_, n_) for v_, n_ in
                         ((on3, "on4"), (init3, "init4"), (on3 & ~init3, "r_on4")))
    on, use_init, r_on = (later_reg(m, v_, n_) for v_, n_ in
                          ((on4, "on"), (init4, "use_init"), (r_on4, "r_on")))
    return _Enables(on=on, use_init=use_init, r_on=r_on, on4=on4, init4=init4, r_on4=r_on4,
                    on3=on3, init3=init3)


def _a_enables_in_stage(b, seq, run_d):
    """``(on3, init3)``: the enables of the operation two stages before the adder's, decoded in
    that stage (``run_d`` is ``run`` a cycle late, see :func:`_enables_early`)."""
    o3 = b.opk[b.pipe.add - 2]
    init3 = _init_of(b, seq, o3)
    on3 = Array([Const(1), seq.starting, run_d, Const(0)])[_pred_of(b, o3)]
    return on3, init3


def _a_enables_registered(b, seq, run_d):
    """``(on3, init3)`` decoded a stage earlier and registered (``early_controls`` with
    ``a_stages`` 2: A's select comes right after them)."""
    m, o2 = b.m, b.opk[b.pipe.add - 3]
    init3 = later_reg(m, _init_of(b, seq, o2), "init3")
    on3 = later_reg(m, Array([Const(1), seq.starting, run_d, Const(0)])[_pred_of(b, o2)], "on3")
    return on3, init3


def _a_kind(op):
    return {type(None): 0, Rf: 1, Intercept: 2, Ext: 3}[type(op.a)]


@dataclass
class _ASelect:
    """Where A is selected (box "+4", read A): the stage ``k`` whose operation and channel
    choose it, their enables (``on``, ``init``) and A's source kind there (``kind``), and
    whether A is registered in that stage (``a_stages`` 2) or goes on to the adder's stage
    combinationally."""
    k: int
    on: object
    init: object
    kind: object
    registered: bool


def _a_select_in_stage(b, enables):
    """A selected in the stage before the adder's (``a_stages`` 1)."""
    k = b.pipe.add - 1
    return _ASelect(k=k, on=enables.on4, init=enables.init4,
                    kind=b.control(_a_kind, 2, k, "a_kind4"), registered=False)


def _a_select_registered(b, enables):
    """A selected two stages before the adder's and registered (``a_stages`` 2)."""
    k = b.pipe.add - 2
    return _ASelect(k=k, on=enables.on3, init=enables.init3,
                    kind=b.early(_a_kind, 2, k, "a_kind3"), registered=True)


def _addend(b, seq, rf, tables, enables):
    """Box "+4" (read A) into "+5": A by one-hot selects decoded in its select stage (the
    build's :attr:`~hdl.core.engine._Build.a_select`), and the input path zeroed unless it is
    A: an AND-OR of its three sources (register file, intercept ROM, the latched input or the
    initial value; 0 when the operation is off)."""
    m, K_S = b.m, b.pipe.add
    sel = b.a_select(b, enables)
    on_a, init_a, kind_a = sel.on, sel.init, sel.kind
    o_a, ch_a = b.opk[sel.k], b.chk[sel.k]
    r_on_a = on_a & ~init_a
    a_rf, a_icpt = Signal(name="a_rf", reset_less=True), Signal(name="a_icpt",
                                                                reset_less=True)
    a_ext = init_a | (on_a & (kind_a == 3))
    m.d.sync += [a_rf.eq(r_on_a & (kind_a == 1)), a_icpt.eq(r_on_a & (kind_a == 2))]
    zero_off = b.flag_of(lambda op: op.zero_when_off)(b.opk[K_S])
    # one input path for A's Ext sources and the initial values (selected a stage early too,
    # by channel, and registered)
    ext_a = _ext(b, "s", o_a, ch_a, seq.ys, seq.tgt, init=init_a, en=a_ext,
                 decode=lambda fn, shape, name: b.control(fn, shape, sel.k, name))
    ext_s = Signal(ext_a.shape(), name="ext_s", reset_less=True)
    m.d.sync += ext_s.eq(ext_a)
    # the intercept back at its scale (a shift per table, by wiring when they agree)
    icpt_data, roms = tables.icpt_rd.data, tables.roms
    ip, iv = roms["p"].icpt_step_bits, roms["v"].icpt_step_bits
    icpt_a = (icpt_data << ip if ip == iv else
              Mux(tables.fal_tbl(b.opk[sel.k + 1]), icpt_data << iv, icpt_data << ip))
    a_sel = Mux(a_rf, rf.a_word, 0) | Mux(a_icpt, icpt_a, 0) | ext_s
    a_val = Signal(signed(b.word_bits + 1), name="a_val", reset_less=sel.registered)
    domain = m.d.sync if sel.registered else m.d.comb
    domain += a_val.eq(a_sel)
    return a_val, zero_off


@dataclass
class _Sum:
    """Box "+5": S = A + R registered (``s``, ``width`` bits), the write enable carried to the
    write stage (``wen``), and for the probe A as added (``a``)."""
    s: Signal
    width: int
    wen: dict
    a: Signal


def _add(b, seq, rf, tables, shifted, enables):
    """Box "+5": R registered (zeroed when it is not added: off, or an initial value; the
    clear rides in the shift's last LUT instead of a gate of its own before the adder), then
    S = A + R with R's rounding as the adder's carry-in."""
    m, K_S = b.m, b.pipe.add
    t, t_c = shifted.t, shifted.t_c
    m.d.sync += [t.eq(Mux(enables.r_on4, shifted.t_inv, 0)),
                 t_c.eq(enables.r_on4 & shifted.t_c_now)]
    a_val, zero_off = _addend(b, seq, rf, tables, enables)
    sw = max(b.word_bits, shifted.width) + 2
    s = Signal(signed(sw), reset_less=True)
    # A + floor(t/2) + t_c as one adder with t_c as its carry-in: (2A + c) + (2B + c)
    # = 2(A + B + c), so the sum's bits above the lowest are A + B + c (an incrementer
    # before the adder would cost as many LUTs as the adder itself without carry chains)
    wide = (Cat(t_c, a_val).as_signed() + Cat(t_c, t >> 1).as_signed())
    m.d.sync += s.eq(wide[1:].as_signed())
    wen = {K_S + 1: Signal(name=f"wen{K_S + 1}", reset_less=True)}
    m.d.sync += wen[K_S + 1].eq(enables.use_init | enables.on | zero_off)
    for k in range(K_S + 2, b.pipe.write + 1):
        wen[k] = Signal(name=f"wen{k}", reset_less=True)
        m.d.sync += wen[k].eq(wen[k - 1])
    return _Sum(s=s, width=sw, wen=wen, a=a_val)


def _cycloid(b, phase):
    """gamma = LUT(phase), registered: valid two cycles after the phase changes (the
    schedule issues the operations that use it at least a cycle after the tf step, so
    their coefficient stage comes three cycles after it)."""
    m, cfg, d = b.m, b.cfg, b.d
    a = cfg.cycloid_lut_bits
    PF = cfg.phase_frac_bits
    j = phase[PF - a - 1:PF]
    idx = Mux(j[a], ~j[:a], j[:a])             # fold [1/2, 1) onto [0, 1/2)
    gamma = Signal(cfg.coef_bits, reset_less=True)
    if b.lut_fold:
        half = list(d.cycloid_lut[:len(d.cycloid_lut) // 2])
        m.submodules.cycloid_lut = lut = Memory(shape=unsigned(cfg.gamma_frac_bits + 1),
                                                depth=len(half), init=half)
        rd = lut.read_port()
        hi = Signal(reset_less=True)
        m.d.comb += rd.addr.eq(Mux(idx[a - 1], ~idx[:a - 1], idx[:a - 1]))
        m.d.sync += hi.eq(idx[a - 1])       # aligned with the read data
        m.d.sync += gamma.eq(Mux(hi, (2 << cfg.gamma_frac_bits) - rd.data, rd.data))
    else:
        m.submodules.cycloid_lut = lut = Memory(shape=shape_of(d.fmt.gamma),
                                                depth=len(d.cycloid_lut),
                                                init=list(d.cycloid_lut))
        rd = lut.read_port()
        m.d.comb += rd.addr.eq(idx)
        m.d.sync += gamma.eq(rd.data)
    return gamma


def _ext(b, which, op_sig, ch_sig, ys, tgt, init=None, en=None, decode=None):
    """The channel's latched sample or target, shifted, for operation ``op_sig``: its B
    source (``which="b"``), or (``"s"``) its A source, or its initial value while ``init``;
    0 where it has none, or unless ``en`` (if given: it gates the select, not the word).
    ``decode(fn, shape, name)``, if given, decodes the per-operation selects instead of a
    table on ``op_sig`` (a registered decode, a stage early)."""
    m, ops = b.m, b.ops

    def srcs(op):
        if which == "b":
            return [op.b], [None]
        return [op.a], [op.init]

    def ext(s_):
        return (s_.signal, s_.shift) if isinstance(s_, Ext) else None
    cases = sorted({ext(x) for op in ops for part in srcs(op) for x in part} - {None})
    if not cases:
        return Const(0, 1)

    def sel_of(op, k):
        x = ext(srcs(op)[k][0])
        return 1 + cases.index(x) if x else 0
    if decode is None:
        def decode(fn, shape, name):
            return Array(Const(fn(op), shape) for op in ops)[op_sig]
    sel_a = decode(lambda op: sel_of(op, 0), range(len(cases) + 1), f"ext_{which}_sel")
    if which == "s":
        sel_i = decode(lambda op: sel_of(op, 1), range(len(cases) + 1), "ext_init_sel")
        sel = Mux(init, sel_i, sel_a)
    else:
        sel = sel_a
    if en is not None:
        sel = Mux(en, sel, 0)
    val = Signal(signed(b.cfg.sensor_bits + 2 + max(c[1] for c in cases)),
                 name=f"ext_{which}")
    y_ch, t_ch = Array(ys)[ch_sig], Array(tgt)[ch_sig]
    with m.Switch(sel):
        for k, (what, sh) in enumerate(cases, 1):
            with m.Case(k):
                m.d.comb += val.eq((y_ch if what == "y" else t_ch) << sh)
    return val


def _const_coef(op, d):
    """The constant part of ``op``'s coefficient: a fixed gain's or a constant's raw value, 0
    for a table's (ORed in from its own source) or none."""
    match op.coef:
        case Gain(name=name):
            return getattr(d.coefs, name).raw
        case Constant(raw=raw):
            return raw
        case None | Gamma() | InvTf() | Slope():
            return 0
    raise TypeError(f"operation {op.name}: coef = {op.coef!r} is not a coefficient source")
