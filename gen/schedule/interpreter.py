"""The meaning of the program on Python integers: one operation (:func:`execute`), one tick
in the hardware's issue order (:func:`run_tick`, the replay :class:`gen.model.IntModel`
runs), and the value ranges the core is sized by (:func:`result_range`)."""

from dataclasses import dataclass, field

from .. import tables as _tables
from ..fixed import rescale
from .isa import (
    TF,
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
    Zero,
    fal_table,
)

__all__ = ["TickState", "execute", "tf_step", "end_step", "run_tick", "result_range",
           "needs_clamp"]


@dataclass
class TickState:
    """What a tick's operations read and write (the core's registers, in Python integers)."""
    rf: dict                    # (slot, channel) -> raw word
    y: list                     # latched sensor samples
    tgt: list                   # targets of a starting maneuver
    gains: dict                 # coefficient name -> raw
    init: bool = False
    starting: bool = False
    moving: bool = False
    phase: int = 0
    inv_tf: int = 0
    dmax: int = 0
    outputs: dict = field(default_factory=dict)


def _clamp(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


def _signed(raw, bits):
    raw &= (1 << bits) - 1
    return raw - (1 << bits) if raw >> (bits - 1) else raw


def execute(op, ch, st, design, program):
    """One operation for channel ``ch``: exactly the core's datapath (module docstring)."""
    cfg = design.cfg
    PF = cfg.phase_frac_bits
    finishing = st.moving and (st.phase >> PF) != 0
    on = _pred_on(op.pred, st, finishing)

    def ext(src):
        return (st.y[ch] if src.signal == "y" else st.tgt[ch]) << src.shift

    def write(value):
        if op.dst is not None:
            st.rf[(op.dst, ch)] = value
        if op.out is not None:
            st.outputs.setdefault(op.out, [0] * cfg.channels)[ch] = value

    if st.init and op.init is not None:
        write(0 if isinstance(op.init, Zero) else ext(op.init))
        return
    if not on and not op.zero_when_off:
        return
    flag = 0
    if op.b is None:
        x = 0
    else:
        b = ext(op.b) if isinstance(op.b, Ext) else st.rf.get((op.b.slot, ch), 0)
        if op.kind is Kind.MAC:
            data = _signed(b, program.data_bits)
            flag = (b >> program.flag_bit) & 1
            x = _coef(op, st, design, data) * data
            if op.x is XMode.FLAG and flag:
                x = -x
        else:
            x = b
            if op.x is XMode.NEG:
                x = -x
            elif op.x is XMode.ABS:
                flag = int(x < 0)
                x = abs(x)
    r = rescale(x, op.shift, 0)
    if op.r_neg:
        r = -r
    match op.a:
        case None:
            a = 0
        case Rf(slot=slot):
            a = st.rf.get((op.a_fin if (op.a_fin and finishing) else slot, ch), 0)
        case Ext():
            a = ext(op.a)
        case Intercept(table=table):
            rom = fal_table(design, table)
            a = rom.icpt_raw[_fal_seg(rom, _signed(b, program.data_bits))]
        case _:
            raise TypeError(f"operation {op.name}: a = {op.a!r} has no meaning")
    y = _clamp(a + r if on else 0, op.lo, op.hi)
    if op.dmax and on:
        st.dmax = max(st.dmax, abs(y))
    if op.flag_out:
        y = (y & ((1 << program.data_bits) - 1)) | (flag << program.flag_bit)
    write(y)


def _src_range(src, program, design):
    """(min, max) of an A or B source's raw values (a fal() word: of its data bits)."""
    match src:
        case None:
            return 0, 0
        case Rf(slot=slot):
            fmt = program.slots[slot]
            return fmt.min_raw, fmt.max_raw
        case Ext(shift=shift):
            return 0, ((1 << design.cfg.sensor_bits) - 1) << shift
        case Intercept(table=table):
            icpt = fal_table(design, table).icpt_raw
            return min(icpt), max(icpt)
    raise TypeError(f"{src!r} is not an operand source")


def _coef_max(op, design, runtime_gains):
    match op.coef:
        case Gain(name=name):
            return ((1 << design.cfg.coef_bits) - 1 if runtime_gains
                    else getattr(design.coefs, name).raw)
        case Constant(raw=raw):
            return raw
        case InvTf():
            return max(design.inv_tf_raw)
        case Gamma():
            return max(design.cycloid_lut)
        case Slope(table=table):
            return max(fal_table(design, table).slope_raw)
    raise TypeError(f"operation {op.name}: coef = {op.coef!r} is not a coefficient source")


def result_range(op, program, design, runtime_gains=False):
    """Bounds of R and of S = A + R (before the clamp) for any operands in their formats:
    ``((r_min, r_max), (s_min, s_max))``. With ``runtime_gains`` a gain may be any
    coefficient-port value."""
    if op.b is None:
        xr = (0, 0)
    else:
        lo, hi = _src_range(op.b, program, design)
        if op.kind is Kind.MAC:
            c = _coef_max(op, design, runtime_gains)
            xr = (min(c * lo, 0), max(c * hi, 0))
            if op.x is XMode.FLAG:
                m = max(-xr[0], xr[1])
                xr = (-m, m)
        elif op.x is XMode.NEG:
            xr = (-hi, -lo)
        elif op.x is XMode.ABS:
            xr = (0, max(-lo, hi))
        else:
            xr = (lo, hi)
    r = (rescale(xr[0], op.shift, 0), rescale(xr[1], op.shift, 0))
    if op.r_neg:
        r = (-r[1], -r[0])
    alo, ahi = _src_range(op.a, program, design)
    if op.a_fin:
        flo, fhi = _src_range(Rf(op.a_fin), program, design)
        alo, ahi = min(alo, flo), max(ahi, fhi)
    return r, (min(alo + r[0], 0), max(ahi + r[1], 0))


def needs_clamp(op, program, design, runtime_gains=False):
    """Whether the clamp can change the result: False when S provably lies within it."""
    _, (smin, smax) = result_range(op, program, design, runtime_gains)
    return not (op.lo <= smin and smax <= op.hi)


def _fal_seg(rom, x):
    return min(x >> rom.seg_shift, len(rom.slope_raw) - 1)


def _pred_on(pred, st, finishing):
    match pred:
        case Pred.ALWAYS:
            return True
        case Pred.STARTING:
            return st.starting
        case Pred.RUN:
            return st.moving and not finishing
    raise TypeError(f"pred = {pred!r} is not a Pred")


def _coef(op, st, design, data):
    match op.coef:
        case Gain(name=name):
            return st.gains[name]
        case Constant(raw=raw):
            return raw
        case InvTf():
            return st.inv_tf
        case Gamma():
            cfg = design.cfg
            return design.cycloid_lut[_tables.cycloid_lut_index(st.phase, cfg.phase_frac_bits,
                                                                 cfg.cycloid_lut_bits)]
        case Slope(table=table):
            rom = fal_table(design, table)
            return rom.slope_raw[_fal_seg(rom, data)]
    raise TypeError(f"operation {op.name}: coef = {op.coef!r} is not a coefficient source")


def tf_step(st, design):
    """The global step: on a start, 1/tf of the largest |d|'s segment; the phase starts at half
    a step (midpoint velocities) and the profile runs."""
    if st.starting:
        st.inv_tf = design.inv_tf_raw[_tables.tf_segment_index(design.cfg, st.dmax)]
        st.phase = st.inv_tf >> 1
        st.moving = True


def end_step(st, design):
    """After the last operation: the phase advances, or the profile ends on the target."""
    if st.moving:
        if st.phase >> design.cfg.phase_frac_bits:
            st.moving = False
        else:
            st.phase += st.inv_tf


def run_tick(sched, st, design):
    """Execute one tick of ``sched`` on ``st`` in the hardware's issue order."""
    st.dmax = 0
    for item in sched.order():
        if item[0] == TF:
            tf_step(st, design)
        else:
            execute(item[0], item[1], st, design, sched.program)
    end_step(st, design)
