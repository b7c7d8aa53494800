"""The engine's sequencer and microcode (box "issue" of the pipeline diagram in :mod:`hdl.core`)."""

from dataclasses import dataclass

from amaranth.hdl import Array, Const, Mux, Signal, unsigned
from amaranth.lib.memory import Memory

from gen.tables import tf_segment_shift

from ..fixedpoint import shape_of
from .common import GAIN_NAMES, _const_mux


@dataclass
class _Sequencer:
    """Box "issue" and the tick's state: what the sequencer holds across the tick."""
    busy: Signal
    pc: Signal
    init: Signal            # this tick initialises the channels on their samples
    starting: Signal
    moving: Signal
    phase: Signal
    inv_tf: Signal
    dseg: Signal            # the tf segment of max |d| so far
    seg_shift: int
    tgt: list
    ys: list
    accept: Signal
    finishing: Signal
    run: Signal
    gains: dict


def _sequencer(b):
    """The sequencer ("issue" in the diagram): tick, start and sensors latched, busy, the
    program counter, done and overrun, the phase's end step."""
    m, e, cfg, d, n = b.m, b.engine, b.cfg, b.d, b.cfg.channels
    PF = cfg.phase_frac_bits
    busy = Signal()
    pc = Signal(range(b.sched.cycles + 1))
    init_done = Signal()
    init = Signal()
    start_req = Signal()
    starting = Signal()
    moving = Signal()
    phase = Signal(shape_of(d.fmt.phase))
    inv_tf = Signal(cfg.coef_bits)
    # only the tf segment of max |d| matters: min(max|d| >> seg_shift, segments - 1)
    seg_shift = tf_segment_shift(cfg)
    dseg = Signal(range(cfg.tf_segments))
    tgt_latch = [Signal(cfg.sensor_bits, name=f"tgt_latch_{i}", reset_less=True)
                 for i in range(n)]
    tgt = [Signal(cfg.sensor_bits, name=f"tgt_{i}", reset_less=True) for i in range(n)]
    ys = [Signal(cfg.sensor_bits, name=f"y_{i}", reset_less=True) for i in range(n)]
    accept = Signal()
    m.d.comb += [accept.eq(e.tick & ~busy), e.busy.eq(busy)]
    finishing = Signal()
    run = Signal()
    m.d.comb += [finishing.eq(moving & phase[PF]), run.eq(moving & ~finishing)]

    with m.If(e.start):
        m.d.sync += start_req.eq(1)
        for i in range(n):
            m.d.sync += tgt_latch[i].eq(getattr(e, f"target_{i}"))
    with m.If(e.tick & busy):
        m.d.sync += e.overrun.eq(1)
    gains = _gain_registers(b, accept) if b.runtime_gains else {}

    m.d.sync += e.done.eq(0)
    last = b.sched.cycles - 1
    with m.If(accept):
        m.d.sync += [busy.eq(1), pc.eq(0), dseg.eq(0), init.eq(~init_done),
                     init_done.eq(1), starting.eq(start_req & init_done)]
        m.d.sync += [ys[i].eq(getattr(e, f"sensor_{i}")) for i in range(n)]
        with m.If(start_req & init_done):
            m.d.sync += start_req.eq(e.start)     # a start in this very cycle waits
            m.d.sync += [tgt[i].eq(tgt_latch[i]) for i in range(n)]
    with m.Elif(busy):
        m.d.sync += pc.eq(pc + 1)
        with m.If(pc == last):
            # the end step: the phase advances, or the profile ends on its target
            m.d.sync += [busy.eq(0), e.done.eq(1), e.moving.eq(run)]
            with m.If(run):
                m.d.sync += phase.eq(phase + inv_tf)
            with m.If(finishing):
                m.d.sync += moving.eq(0)
    return _Sequencer(busy=busy, pc=pc, init=init, starting=starting, moving=moving,
                      phase=phase, inv_tf=inv_tf, dseg=dseg, seg_shift=seg_shift, tgt=tgt, ys=ys,
                      accept=accept, finishing=finishing, run=run, gains=gains)


def _gain_registers(b, accept):
    """The run-time gains (part of the sequencer): written through the gain port into a
    pending copy, applied at the next accepted tick."""
    m, e, d = b.m, b.engine, b.d
    gains, pending = {}, {}
    for g in GAIN_NAMES:
        raw = getattr(d.coefs, g).raw
        gains[g] = Signal(b.cfg.coef_bits, name=f"gain_{g}", init=raw)
        pending[g] = Signal(b.cfg.coef_bits, name=f"gain_{g}_next", init=raw)
    with m.If(e.gain_write):
        with m.Switch(e.gain_index):
            for idx, g in enumerate(GAIN_NAMES):
                with m.Case(idx):
                    m.d.sync += pending[g].eq(e.gain_value)
    with m.If(accept):
        m.d.sync += [gains[g].eq(pending[g]) for g in GAIN_NAMES]
    return gains


@dataclass
class _Microcode:
    """The microcode word of the issuing cycle, by field (``valid``, ``op``, ``ch``, ``tf``,
    the register-file addresses ``r<k>``, ``fin``, ``fin_slot``, ``w``, ``byp_a``/``byp_b``)."""
    fields: dict


def _microcode_words(b):
    """The microcode ROM's fields (name, width; low to high) and words, from the schedule."""
    sched, prog, n = b.sched, b.prog, b.cfg.channels
    SB = prog.slot_bits
    OB = max(1, (len(b.ops) - 1).bit_length())
    CB = max(1, (n - 1).bit_length())
    slot_index = {s: i for i, s in enumerate(prog.slots)}
    # Beside (valid, op, channel, tf), each word holds that cycle's register-file
    # addresses (from the schedule): the read and write ports take them straight from the
    # ROM instead of decoding the operations in flight (fewer LUTs, and the op decode
    # leaves the path to the register file). The fields, low to high:
    fields = [("valid", 1), ("op", OB), ("ch", CB), ("tf", 1)]
    fields += [(f"r{k}", SB + CB) for k in range(sched.read_ports)]
    fields += [("fin", 1), ("fin_slot", SB), ("w", SB + CB)]
    if b.pipe.rf_bypass:
        fields += [("byp_b", 1), ("byp_a", 1)]

    def rf_addr(loc):
        return 0 if loc is None else slot_index[loc[0]] | (loc[1] << SB)

    words = []
    for (valid, o, c, t), acc in zip(sched.microcode(), sched.rf_access()):
        val = {"valid": valid, "op": o, "ch": c, "tf": t, "w": rf_addr(acc.w),
               "fin": int(acc.a_fin is not None),
               "fin_slot": slot_index[acc.a_fin] if acc.a_fin else 0,
               "byp_b": int(acc.bypass_b), "byp_a": int(acc.bypass_a)}
        if sched.read_ports == 2:
            val.update(r0=rf_addr(acc.b), r1=rf_addr(acc.a))
        else:                   # the schedule never reads A and B in one cycle then
            if acc.a is not None and acc.b is not None:
                raise AssertionError("one read port, and an A and a B read in one cycle")
            val["r0"] = rf_addr(acc.a if acc.a is not None else acc.b)
        word_val, pos = 0, 0
        for name, width in fields:
            word_val |= val[name] << pos
            pos += width
        words.append(word_val)
    return fields, words


def _microcode(b, seq):
    """The microcode ROM (box "issue"): one word per cycle, read a cycle ahead; the operation,
    channel and valid bit carried down the stages (``b.opk``, ``b.chk``, ``b.valid``); the tf
    step's load of 1/tf and the phase."""
    m, cfg, d, n, ops = b.m, b.cfg, b.d, b.cfg.channels, b.ops
    busy, pc = seq.busy, seq.pc
    fields, words = _microcode_words(b)
    word = Signal(sum(w for _, w in fields))
    wf, pos = {}, 0
    for name, width in fields:
        wf[name] = word[pos:pos + width]
        pos += width
    if b.engine._ucode == "memory":
        # one word beyond the last, so that the look-ahead address never leaves the ROM
        m.submodules.ucode = rom = Memory(shape=unsigned(len(word)), depth=len(words) + 1,
                                          init=words + [0])
        rd = rom.read_port()
        m.d.comb += [rd.addr.eq(Mux(busy, pc + 1, 0)), word.eq(rd.data)]
    else:
        m.d.comb += word.eq(Array(Const(w, len(word)) for w in words + [0])[pc])
    depth = b.pipe.write + 1
    v = [Signal(name=f"v{k}") for k in range(depth)]
    opk = [Signal(range(max(2, len(ops))), name=f"op{k}", reset_less=True)
           for k in range(depth)]
    chk = [Signal(range(max(2, n)), name=f"ch{k}", reset_less=True) for k in range(depth)]
    m.d.comb += [v[0].eq(busy & wf["valid"]), opk[0].eq(wf["op"]), chk[0].eq(wf["ch"])]
    for k in range(1, depth):
        m.d.sync += [v[k].eq(v[k - 1]), opk[k].eq(opk[k - 1]), chk[k].eq(chk[k - 1])]
    b.valid, b.opk, b.chk = v, opk, chk
    tf_step = Signal()
    m.d.comb += tf_step.eq(busy & wf["tf"])
    with m.If(tf_step & seq.starting):
        inv = _const_mux([Const(r, cfg.coef_bits) for r in d.inv_tf_raw], seq.dseg)
        m.d.sync += [seq.inv_tf.eq(inv), seq.phase.eq(inv >> 1), seq.moving.eq(1)]
    return _Microcode(fields=wf)
