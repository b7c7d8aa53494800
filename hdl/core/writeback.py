"""The engine's clamp, write-back, output stream, tf-segment fold and probe (boxes "+6" and
"+7" of the pipeline diagram in :mod:`hdl.core`)."""

from dataclasses import dataclass

from amaranth.hdl import Array, Cat, Const, Mux, Signal, signed

from gen.model import OUTPUT_KEYS
from gen.schedule import (
    needs_clamp,
)

from ..fixedpoint import clamp, const_compare_low_bit, gt_const
from .common import _any, later_reg


@dataclass
class _Clamped:
    """Box "+6": Y, the clamped sum as the write stage takes it; with the two-stage clamp also
    its parts (whether a bound binds, the bound's value, S), from which the bypass word is
    rebuilt."""
    y: object
    binds: object = None
    bound: object = None
    s: object = None


def _clamp_bounds(b, summed):
    """The clamp's bounds, by a small id decoded in the adder's stage (0: the clamp cannot
    bind), registered: ``(bounds, bid, bid of the operation in the adder's stage)``."""
    prog, d, rg = b.prog, b.d, b.runtime_gains
    bounds = [None]
    for op in b.ops:
        if needs_clamp(op, prog, d, rg) and (op.lo, op.hi) not in bounds:
            bounds.append((op.lo, op.hi))
    bid = Signal(range(len(bounds)), reset_less=True)
    bid_o = b.table(lambda op: bounds.index((op.lo, op.hi)) if needs_clamp(op, prog, d, rg)
                    else 0, range(len(bounds)))(b.opk[b.pipe.add])
    b.m.d.sync += bid.eq(bid_o)
    return bounds, bid, bid_o


def _clamp_one_stage(b, summed):
    """Box "+6": Y = clamp(S, lo, hi), registered (the operation's bounds by its id)."""
    bounds, bid, _ = _clamp_bounds(b, summed)
    s, sw = summed.s, summed.width
    lo = Array(Const(bd[0] if bd else 0, signed(sw)) for bd in bounds)[bid]
    hi = Array(Const(bd[1] if bd else 0, signed(sw)) for bd in bounds)[bid]
    y = Signal(signed(b.word_bits), reset_less=True)
    b.m.d.sync += y.eq(Mux(bid == 0, s, clamp(s, lo, hi)))
    return _Clamped(y=y)


def _clamp_split(b, summed):
    """Box "+6" with ``clamp_stages`` 2: the clamp spans this stage and the write stage, so it
    costs no latency. Here S is compared with each bound (constants: trees of ORs and ANDs of
    S's bits, no subtractor), the flags registered per bound and gated by the operation's
    bound, a one-hot select decoded a stage early, in the write stage, which selects the bound
    or S and writes it. The side that binds is S's sign (every lo <= 0 <= hi), so the bound's
    value is selected here too."""
    m, W = b.m, b.word_bits
    bounds, bid, bid_o = _clamp_bounds(b, summed)
    s, sw = summed.s, summed.width
    bsel = [Signal(name=f"bound{j}", reset_less=True) for j in range(1, len(bounds))]
    m.d.sync += [b_.eq(bid_o == j) for j, b_ in enumerate(bsel, 1)]
    if any(not bd[0] <= 0 <= bd[1] for bd in bounds[1:]):
        raise AssertionError("a clamp's bounds do not enclose 0")
    reduce = _bit_groups(m, s)

    # S > hi or S >= hi (and S < lo or S <= lo), whichever needs the fewer low bits of S:
    # at the bound itself the clamp's result is S either way
    def above(hi_):
        c_ = max((hi_, hi_ - 1), key=lambda c: const_compare_low_bit(c, sw, True))
        return gt_const(s, c_, reduce)

    def below(lo_):
        c_ = max((lo_ - 1, lo_), key=lambda c: const_compare_low_bit(c, sw, True))
        return ~gt_const(s, c_, reduce)
    # (the gate by the bound's select after the comparison would not fit this stage)
    binds = _any(later_reg(m, b_, f"bound{j}_w") &
                 later_reg(m, above(bd[1]) | below(bd[0]), f"binds{j}")
                 for j, (b_, bd) in enumerate(zip(bsel, bounds[1:]), 1))
    lo = Array(Const(bd[0] if bd else 0, signed(W)) for bd in bounds)[bid]
    hi = Array(Const(bd[1] if bd else 0, signed(W)) for bd in bounds)[bid]
    bval = later_reg(m, Mux(s[-1], lo, hi), "bound_value")
    s_c = later_reg(m, s[:W].as_signed(), "s_c")
    y = Signal(signed(W))
    m.d.comb += y.eq(Mux(binds, bval, s_c))
    return _Clamped(y=y, binds=binds, bound=bval, s=s_c)


def _bit_groups(m, s):
    """``reduce(lo, hi, kind)`` for :func:`hdl.fixedpoint.gt_const`: the OR (``"any"``) or AND
    of S's bits ``lo..hi-1``, from ORs and ANDs of S's bits by aligned groups of 4 and of 16
    bits, kept and shared by the bounds (unkept, synthesis shares the bounds' overlapping
    ranges by chaining them)."""
    groups = {}

    def kept(value, name):
        sig = Signal(name=name, attrs={"keep": 1})
        m.d.comb += sig.eq(value)
        return sig

    def combine(terms, kind):
        return _any(terms) if kind == "any" else ~_any(~t_ for t_ in terms)

    def group(g0, size, kind):
        if (g0, size, kind) not in groups:
            parts = ([s[i] for i in range(g0, g0 + 4)] if size == 4 else
                     [group(g, 4, kind) for g in range(g0, g0 + 16, 4)])
            groups[(g0, size, kind)] = kept(combine(parts, kind), f"s_{kind}{size}_{g0}")
        return groups[(g0, size, kind)]

    def reduce(lo, hi, kind):
        terms, i = [], lo
        while i < hi:
            size = next((z for z in (16, 4) if i % z == 0 and i + z <= hi), 1)
            terms.append(s[i] if size == 1 else group(i, size, kind))
            i += size
        return combine(terms, kind)
    return reduce


@dataclass
class _WriteBack:
    """Box "+7": the operation written back (``active``: valid and enabled; ``op``, ``ch``),
    its value Y (``value``) and the word written (``word``, with a fal() word's flag)."""
    active: object
    op: Signal
    ch: Signal
    value: object
    word: Signal


def _with_flag(b, word, flagged, flag):
    """The written word: a fal() word's data bits with its sign flag above them."""
    return Mux(flagged, Cat(word[:b.data_bits], flag), word)


def _write_back(b, code, rf, prod, summed, clamped):
    """Box "+7": Y (with a fal() word's sign flag) into the register file; with ``rf_bypass``
    the bypass word a cycle later (rebuilt from the write stage's own registers after a
    two-stage clamp: the register of the written word would put a second load on the write
    stage's select, already the longest path there)."""
    m, K_W, y = b.m, b.pipe.write, clamped.y
    o, c, fl = b.opk[K_W], b.chk[K_W], prod.flag[K_W]
    flag_out = b.control(lambda op: int(bool(op.flag_out)), 1, K_W, "flag_out")
    has_dst = b.control(lambda op: int(op.dst is not None), 1, K_W, "has_dst")
    wdata = Signal(signed(b.word_bits))
    m.d.comb += wdata.eq(_with_flag(b, y, flag_out, fl))
    if b.bypass_word is not None:
        b.bypass_word(b, rf, clamped, wdata, flag_out, fl)
    active = b.valid[K_W] & summed.wen[K_W]
    wp = rf.write_port
    m.d.comb += [wp.addr.eq(code.fields["w"]), wp.data.eq(wdata), wp.en.eq(active & has_dst)]
    return _WriteBack(active=active, op=o, ch=c, value=y, word=wdata)


def _bypass_registered(b, rf, clamped, wdata, flag_out, flag):
    """The bypass word: the written word, registered (``rf_bypass`` after a one-stage
    clamp)."""
    b.m.d.sync += rf.bypass_word.eq(wdata)


def _bypass_rebuilt(b, rf, clamped, wdata, flag_out, flag):
    """The bypass word after a two-stage clamp, rebuilt a cycle later from the write stage's
    own registers (the clamp's parts, the flag select and the flag)."""
    m = b.m
    w_y = Mux(later_reg(m, clamped.binds, "binds_last"),
              later_reg(m, clamped.bound, "bound_last"), later_reg(m, clamped.s, "s_last"))
    m.d.comb += rf.bypass_word.eq(_with_flag(b, w_y, later_reg(m, flag_out, "flag_out_last"),
                                             later_reg(m, flag, "flag_last")))


def _output_stream(b, wb):
    """Box "+7", outputs: the write-back of an output operation on the engine's stream
    (``out_valid``, ``out_key``, ``out_channel``, ``out_data``)."""
    m, e, K_W = b.m, b.engine, b.pipe.write
    has_out = b.control(lambda op: int(bool(op.out)), 1, K_W, "has_out")
    out_key = b.control(lambda op: OUTPUT_KEYS.index(op.out) if op.out else 0,
                        range(len(OUTPUT_KEYS)), K_W, "out_key")
    m.d.comb += [e.out_valid.eq(wb.active & has_out), e.out_key.eq(out_key),
                 e.out_channel.eq(wb.ch), e.out_data.eq(wb.value)]


def _dmax_fold(b, seq, wb, clamped):
    """Box "+7", tf segment of max |d|: a displacement's segment, registered, then folded into
    the tick's largest a cycle later (the schedule leaves the tf step that cycle)."""
    m, cfg, K_W = b.m, b.cfg, b.pipe.write
    seg_shift = seq.seg_shift
    # tf segment of |d|: floor(-d / 2**s) = (~d >> s) + (d has no bits below s), for d < 0
    is_dmax = b.control(lambda op: int(bool(op.dmax)), 1, K_W, "is_dmax")
    dw = wb.value[:cfg.sensor_bits + 1].as_signed()
    dmax_v = wb.active & is_dmax
    if clamped.binds is not None:
        # (after a two-stage clamp y is the clamp's select, and the segment after it would
        # not fit the cycle: the fold comes a cycle later)
        dw, dmax_v = later_reg(m, dw, "y_dmax"), later_reg(m, dmax_v, "dmax_v")
    mag_seg = Mux(dw < 0, (~dw >> seg_shift) + (dw[:seg_shift] == 0), dw >> seg_shift)
    top_seg = cfg.tf_segments - 1
    cand = Signal(range(cfg.tf_segments), reset_less=True)
    cand_v = Signal()
    m.d.sync += [cand.eq(Mux(mag_seg > top_seg, top_seg, mag_seg)),
                 cand_v.eq(dmax_v)]
    with m.If(cand_v & (cand > seq.dseg)):
        m.d.sync += seq.dseg.eq(cand)


def _later(m, value, cycles, name):
    """``value`` ``cycles`` cycles later, through registers ``probe_<name>_<k>``."""
    for k in range(cycles):
        value = later_reg(m, value, f"probe_{name}_{k}")
    return value


def _drive_probe(b, probe, seq, rf, prod, enables, summed, wb):
    """The observation hook (formal specs only, :mod:`hdl.core_formal`): the write stage's
    operands, X, sum and value, each delayed to the cycle of its write-back."""
    m, K_P, K_S, K_W = b.m, b.pipe.product, b.pipe.add, b.pipe.write
    b_mac = _later(m, rf.b_word, K_P - 1, "b_mac")          # a multiply reads B at issue
    b_kp = Mux(prod.mac, b_mac, prod.b_operand)
    xp = prod.x
    m.d.comb += [probe.valid.eq(wb.active), probe.rf_write.eq(rf.write_port.en),
                 probe.op.eq(wb.op), probe.ch.eq(wb.ch), probe.value.eq(wb.value),
                 probe.coef.eq(_later(m, prod.coef, K_W - K_P, "coef")),
                 # X as the operation defines it: -B where the hardware keeps B
                 probe.x.eq(_later(m, Mux(prod.x_negate, -xp, xp), K_W - K_P - 1, "x")),
                 probe.b.eq(_later(m, b_kp, K_W - K_P, "b")),
                 probe.a.eq(_later(m, summed.a, K_W - K_S, "a")),
                 probe.r_on.eq(_later(m, enables.r_on, K_W - K_S, "r_on")),
                 probe.sum.eq(_later(m, summed.s, K_W - K_S - 1, "sum"))]
    probe.state.update(inv_tf=seq.inv_tf)
    if rf.bypass_word is not None:
        # the bypass word (read in the cycle after a write-back) against the word written
        # back, a cycle later
        probe.state.update(bypass_word=rf.bypass_word,
                           written_before=_later(m, wb.word, 1, "written"))
