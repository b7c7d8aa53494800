"""The ADRC core: one tick of every channel per ``tick`` strobe, on one sequenced datapath.

Architecture
------------
A control tick has 2,400 clock cycles at 50 MHz and needs about thirty operations per channel,
so one datapath serves every operation of every channel (the paper's point is area on a small
FPGA). Everything the datapath does is data (:mod:`gen.schedule`):

* the *program*: each operation is one multiply-or-add, rounding shift, add, clamp and
  write-back, with its operands named by register-file slot;
* the *schedule*: the cycle at which each (operation, channel) issues, from which the
  *microcode* ROM (one word per cycle: operation, channel, tf step, and the cycle's
  register-file read and write addresses) and the latency follow.

The channel state (observer, reference, temporaries) lives in a register file in block RAM
(``Memory``: one write port and one or two read ports, addressed by (channel, slot)); the
operands are addressed, not multiplexed. The tables (cycloid LUT, fal() slopes and intercepts,
the microcode) are ``Memory`` ROMs. The pipeline, per operation (offsets in
:class:`gen.schedule.Pipeline`)::

    issue   read B (a multiply's data operand)
    +1      data port register (a fal() output's sign applied); fal() ROM address from it
    +2      coefficient (constant, gain, gamma, 1/tf, fal() slope) and data registered; read
            B of an add
    +3      product = coefficient x data  |  X = B (an add)                  -> register
    +4      rounding shift; the sign of R and the add's -B or |B| as an inversion of the
            shifted word (their +1 becomes the carry-in of S); R zeroed when not added; read
            A; fal() intercept address                                       -> register
    +5      S = A + R  (R rounded half up through the carry-in)              -> register
    +6      Y = clamp(S, lo, hi)                                             -> register
    +7      write back Y (with a fal() word's sign flag), outputs, tf segment of max |d|

(This is the default pipeline, :data:`gen.schedule.DEFAULT_PIPELINE`; ``Pipeline(1, 2)`` multiplies
at +2 from the unregistered coefficient and shifts in two stages, the same depth. The slow-fabric
pipeline, :data:`gen.schedule.SLOW_FABRIC_PIPELINE`, splits the shift, the A select and the clamp
over more stages and bypasses the register file from the write stage: see
:class:`gen.schedule.Pipeline`.) Channels
interleave in the pipeline, so its depth is hidden; the schedule guarantees that every
operand is read after its producer wrote it. :class:`gen.model.IntModel` executes the same
program in the same order with the same arithmetic, which is the bit-exact contract.

Ports and timing
----------------
``tick`` (a one-cycle strobe) latches the sensors and starts the computation; ``done`` is a
one-cycle strobe ``latency_cycles`` clock edges later. From ``done`` until the next accepted
tick every output holds that tick's value; *between* ``tick`` and ``done`` the outputs change
one by one as their operations write back. The latency is fixed (it never depends on the data).
A ``tick`` while ``busy`` is refused (nothing happens to the computation) and sets the sticky
``overrun`` flag, cleared only by reset. The core has no timer: the board (or
:class:`hdl.standalone.AdrcStandalone`) strobes ``tick`` once per control period.

:class:`AdrcEngine` is the datapath and sequencer with the outputs as its write-back stream
(``out_valid``, ``out_key``, ``out_channel``, ``out_data``: each output of each channel once per
tick); :class:`AdrcCore` adds one register per output and channel (the parallel ports above,
written from the stream, so the two have the same timing). The output registers are about a fifth
of :class:`AdrcCore`'s area (``make area``), so a design that needs only some outputs takes the
engine.
"""

from dataclasses import dataclass

from amaranth.hdl import Array, Cat, Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from gen.checks import check_one_of
from gen.config import AdrcConfig
from gen.design import Coefs, derive
from gen.fixed import bits_for_signed
from gen.model import OUTPUT_KEYS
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
    default_schedule,
    needs_clamp,
    result_range,
)
from gen.tables import tf_segment_shift
from hdl._validating import silence_unused, validating

from .fixedpoint import clamp, const_compare_low_bit, gt_const, shape_of

__all__ = ["AdrcCore", "AdrcEngine", "CoreProbe", "core_signature", "engine_signature",
           "GAIN_NAMES", "OUTPUT_KEYS"]

#: The coefficients a run-time gain port can overwrite, by index (raw values, each in its
#: format ``getattr(design.coefs, name).fmt``, which stays fixed): the fields of
#: :class:`gen.design.Coefs`, in their order.
GAIN_NAMES = Coefs.names()


def output_shapes(design):
    """Amaranth shape of each per-channel output port."""
    return {k: shape_of(getattr(design.fmt, k)) for k in OUTPUT_KEYS}


def _input_members(cfg, runtime_gains):
    members = {"tick": In(1), "start": In(1)}
    if runtime_gains:
        members["gain_write"] = In(1)
        members["gain_index"] = In(range(len(GAIN_NAMES)))
        members["gain_value"] = In(cfg.coef_bits)
    for i in range(cfg.channels):
        members[f"sensor_{i}"] = In(cfg.sensor_bits)
        members[f"target_{i}"] = In(cfg.sensor_bits)
    return members


def _status_members():
    return {"moving": Out(1), "done": Out(1), "busy": Out(1), "overrun": Out(1)}


def engine_signature(cfg, design, word_bits, runtime_gains=False):
    """Port list of :class:`AdrcEngine`: the core's inputs and status, the outputs as the
    write-back stream (``out_valid``, ``out_key``, ``out_channel``, ``out_data``)."""
    members = _input_members(cfg, runtime_gains)
    members["out_valid"] = Out(1)
    members["out_key"] = Out(range(len(OUTPUT_KEYS)))
    members["out_channel"] = Out(range(max(2, cfg.channels)))
    members["out_data"] = Out(signed(word_bits))
    members.update(_status_members())
    return wiring.Signature(members)


def core_signature(cfg, design, runtime_gains=False):
    """Port list of the core (also written to the JSON manifest)."""
    members = _input_members(cfg, runtime_gains)
    shapes = output_shapes(design)
    for i in range(cfg.channels):
        for k in OUTPUT_KEYS:
            members[f"{k}_{i}"] = Out(shapes[k])
    members.update(_status_members())
    return wiring.Signature(members)


class AdrcEngine(wiring.Component):
    """The multi-channel ADRC core's datapath and sequencer (see the module docstring), with
    its outputs as the write-back stream: :class:`AdrcCore` is this plus the parallel output
    registers.

    Parameters
    ----------
    cfg : AdrcConfig
    design : Design or None
        ``derive(cfg)`` by default.
    runtime_gains : bool
        Replace the seven coefficients (:data:`GAIN_NAMES`) by registers loadable through
        ``gain_write/gain_index/gain_value``, applied at the next accepted tick.
    sched : gen.schedule.Schedule or None
        The program and its schedule; default :func:`gen.schedule.default_schedule` with
        ``read_ports``. Give the same one to :class:`gen.model.IntModel`.
    read_ports : int
        Register-file read ports (1 or 2): two halve the latency, one saves the block RAM of
        the second copy.
    ucode : str
        ``"memory"`` (the microcode in a ROM ``Memory``) or ``"logic"`` (a constant table in
        LUTs).
    pipeline : gen.schedule.Pipeline or None
        The pipeline's stages; default :data:`gen.schedule.DEFAULT_PIPELINE` (the coefficient
        registered before the multiplier, a one-stage rounding shift). Ignored with ``sched``
        (its pipeline is used).
    lut_fold : bool
        Store the half of the cycloid LUT up to t/tf = 1/4 and fold the rest
        (gamma(1/2 - x) = 2 - gamma(x)), when the table is exactly symmetric (it is for the
        presets: checked, else the full table is stored).

    Ports
    -----
    tick : In(1)
        One-cycle strobe: latch the sensors (and, on a pending start, the targets) and compute
        one control tick. Refused while ``busy`` (see ``overrun``).
    sensor_<i> : In(sensor_bits)
        Position samples in ADC counts, latched on an accepted ``tick``.
    target_<i>, start : In
        A one-cycle ``start`` latches all targets; the maneuver begins at the next tick.
    out_valid, out_key, out_channel, out_data : Out
        The write-back of an output: in a cycle with ``out_valid`` high, the value of
        output ``OUTPUT_KEYS[out_key]`` (u, ref, z1, z2 or z3) of channel ``out_channel`` is
        ``out_data`` truncated to that output's shape (``output_shapes(design)``). Each
        output is written exactly once per tick, between the accepting edge and ``done``.
    moving : Out(1)
        A profile is running (updated with ``done``).
    done : Out(1)
        One-cycle strobe: the tick's outputs are all valid.
    busy : Out(1)
        A tick is being computed (from the cycle after ``tick`` to the cycle before ``done``).
    overrun : Out(1)
        Sticky: a ``tick`` came while ``busy`` and was refused.
    gain_write, gain_index, gain_value : In (only with ``runtime_gains=True``)
        Overwrite coefficient ``GAIN_NAMES[gain_index]`` with the raw ``gain_value``.

    Members
    -------
    cfg, design, schedule, latency_cycles
    """

    def __init__(self, cfg, design=None, runtime_gains=False, sched=None, read_ports=2,
                 ucode="memory", lut_fold=True, pipeline=None):
        with validating(self):
            if not isinstance(cfg, AdrcConfig):
                raise TypeError(f"cfg must be an AdrcConfig, not {cfg!r}")
            check_one_of("ucode", ucode, ("memory", "logic"))
            self._cfg = cfg
            self._design = derive(cfg) if design is None else design
            self._sched = (default_schedule(self._design, read_ports=read_ports,
                                            pipeline=pipeline)
                           if sched is None else sched)
            if self._sched.channels != cfg.channels:
                raise ValueError(f"the schedule is for {self._sched.channels} channels, the "
                                 f"configuration has {cfg.channels}")
        self._runtime_gains = bool(runtime_gains)
        self._ucode = ucode
        self._lut_fold = lut_fold and _lut_symmetric(self._design)
        super().__init__(engine_signature(cfg, self._design, self._sched.program.word_bits,
                                          self._runtime_gains))

    cfg = property(lambda self: self._cfg)
    design = property(lambda self: self._design)
    schedule = property(lambda self: self._sched)
    runtime_gains = property(lambda self: self._runtime_gains)

    @property
    def latency_cycles(self):
        return self._sched.latency_cycles

    def elaborate(self, platform):
        """The chain of stage builders, in the order of the module docstring's diagram (each
        builder's docstring names its box); the pipeline's options are read once, by
        :class:`_Build`, which picks the variants of the stages that differ."""
        b = _Build(self, Module())
        seq = _sequencer(b)
        code = _microcode(b, seq)
        rf = _operand_fetch(b, seq, code)
        tables = _tables(b, seq)
        port = _data_port(b, rf, tables)
        prod = _multiply(b, seq, rf, tables, port)
        shifted = _shift_round(b, prod)
        enables = b.enables(b, seq)
        summed = _add(b, seq, rf, tables, shifted, enables)
        clamped = b.clamp(b, summed)
        wb = _write_back(b, code, rf, prod, summed, clamped)
        _output_stream(b, wb)
        _dmax_fold(b, seq, wb, clamped)
        probe = getattr(self, "_probe", None)
        if probe is not None:
            _drive_probe(b, probe, seq, rf, prod, enables, summed, wb)
        return b.m

    def observe(self):
        """Observation hook for the formal specs (:mod:`hdl.core_formal`); call before
        elaboration. Returns a :class:`CoreProbe` that elaborate drives (it adds the probe's
        delay registers only then: an ordinary build is unchanged)."""
        self._probe = CoreProbe(self)
        return self._probe


class AdrcCore(wiring.Component):
    """The multi-channel ADRC core (see the module docstring): :class:`AdrcEngine` and one
    register per output and channel, written from its write-back stream.

    Parameters
    ----------
    cfg, design, runtime_gains, sched, read_ports, ucode, pipeline, lut_fold
        As :class:`AdrcEngine`.

    Ports
    -----
    The engine's inputs and status (``tick``, ``sensor_<i>``, ``start``, ``target_<i>``,
    ``gain_*``, ``moving``, ``done``, ``busy``, ``overrun``), and:

    u_<i>, ref_<i>, z1_<i>, z2_<i>, z3_<i> : Out(signed)
        Control voltage (``design.fmt.u``), reference position (counts) and observer
        states, valid from ``done`` to the next accepted tick (between ``tick`` and ``done``
        they change one by one as their operations write back).

    Members
    -------
    engine, cfg, design, schedule, latency_cycles
    """

    def __init__(self, cfg, design=None, runtime_gains=False, sched=None, read_ports=2,
                 ucode="memory", lut_fold=True, pipeline=None):
        self._engine = AdrcEngine(cfg, design=design, runtime_gains=runtime_gains, sched=sched,
                                  read_ports=read_ports, ucode=ucode, lut_fold=lut_fold,
                                  pipeline=pipeline)
        # the engine is elaborated with this core or not at all: the core's own "never
        # elaborated" warning (or its silencing, by a wrapper that rejects it) speaks for both
        silence_unused(self._engine)
        super().__init__(core_signature(cfg, self._engine.design, self._engine.runtime_gains))

    engine = property(lambda self: self._engine)
    cfg = property(lambda self: self._engine.cfg)
    design = property(lambda self: self._engine.design)
    schedule = property(lambda self: self._engine.schedule)
    runtime_gains = property(lambda self: self._engine.runtime_gains)
    latency_cycles = property(lambda self: self._engine.latency_cycles)

    def observe(self):
        """The engine's observation hook (:meth:`AdrcEngine.observe`)."""
        return self._engine.observe()

    def elaborate(self, platform):
        m = Module()
        m.submodules.engine = e = self._engine
        for name, member in e.signature.members.items():
            if name.startswith("out_"):
                continue
            if member.flow == In:
                m.d.comb += getattr(e, name).eq(getattr(self, name))
            else:
                m.d.comb += getattr(self, name).eq(getattr(e, name))
        # the output registers need no reset: each is written on every tick before done
        for k, key in enumerate(OUTPUT_KEYS):
            for i in range(self.cfg.channels):
                port = getattr(self, f"{key}_{i}")
                reg = Signal(port.shape(), name=f"out_{key}_{i}", reset_less=True)
                m.d.comb += port.eq(reg)
                with m.If(e.out_valid & (e.out_key == k) & (e.out_channel == i)):
                    m.d.sync += reg.eq(e.out_data)
        return m


class CoreProbe:
    """What the core's write-back stage does, aligned to the cycle of the write-back.

    Attributes (Signals, driven by :meth:`AdrcEngine.elaborate` after ``observe()``)
    ----------
    valid : an operation writes back this cycle (its register and/or its output port)
    rf_write : the register file's write enable
    op, ch : the operation (index into ``schedule.program.channel_ops``) and its channel
    coef : the multiplier's coefficient (a multiply)
    b : the B operand word as read (register word with its flag bit, or the input value)
    x : X, the product (a multiply) or B, -B or |B| (an add), as registered for the shift
    a : the addend A as added (0 when the operation is off; the initial value on the
        first tick)
    r_on : R = rescale(X) is added (not for an initial value, nor when off)
    sum : S = A + R, the accumulator before the clamp
    value : Y, the value written (before a fal() word's flag is attached) and output
    state : dict of registers a spec states invariants about, by name: ``inv_tf`` (the
        1/tf coefficient, loaded only from the tf table); with ``Pipeline.rf_bypass`` also
        ``bypass_word`` (what a bypassed read takes) and ``written_before`` (the word written
        back in the cycle before)
    """

    def __init__(self, core):
        cfg, prog = core.cfg, core.schedule.program
        wide = prog.word_bits + cfg.coef_bits + cfg.data_bits + 8
        self.valid, self.rf_write = Signal(name="probe_valid"), Signal(name="probe_rf_write")
        self.op = Signal(range(max(2, len(prog.channel_ops))), name="probe_op")
        self.ch = Signal(range(max(2, cfg.channels)), name="probe_ch")
        self.coef = Signal(cfg.coef_bits, name="probe_coef")
        self.b = Signal(signed(wide), name="probe_b")
        self.x = Signal(signed(wide), name="probe_x")
        self.a = Signal(signed(wide), name="probe_a")
        self.r_on = Signal(name="probe_r_on")
        self.sum = Signal(signed(wide), name="probe_sum")
        self.value = Signal(signed(prog.word_bits), name="probe_value")
        self.state = {}


def later_reg(m, value, name):
    """``value`` one cycle later (a register named ``name``)."""
    reg = Signal(value.shape(), name=name, reset_less=True)
    m.d.sync += reg.eq(value)
    return reg


def _any(terms):
    """OR of ``terms`` as a balanced tree (a chain of ORs would stay a chain of LUTs)."""
    level = list(terms) or [Const(0, 1)]
    while len(level) > 1:
        level = [level[k] | level[k + 1] if k + 1 < len(level) else level[k]
                 for k in range(0, len(level), 2)]
    return level[0]


def _const_mux(values, index):
    """``values[index]`` as a tree of ``Mux``: continuous assignments in the Verilog. (As an
    ``Array`` Amaranth emits an ``always @*`` case, which Icarus never evaluates when the index
    keeps its initial value; the tf table's index does while every maneuver is short.)"""
    level, bit = list(values), 0
    while len(level) > 1:
        level = [Mux(index[bit], level[k + 1], level[k]) if k + 1 < len(level) else level[k]
                 for k in range(0, len(level), 2)]
        bit += 1
    return level[0]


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


def _lut_symmetric(d):
    """gamma(1/2 - x) == 2 - gamma(x) holds exactly for the stored table."""
    lut, g = d.cycloid_lut, d.cfg.gamma_frac_bits
    n = len(lut)
    return n >= 2 and all(lut[n - 1 - j] == (2 << g) - lut[j] for j in range(n // 2))


# --- the engine's stage builders ------------------------------------------------------------
# Each takes the build context and the bundles of the stages before it and returns its own
# bundle (named signals, as in the module docstring's diagram). They are called in the
# diagram's order by AdrcEngine.elaborate; the order of their statements is part of the
# emitted Verilog (the digests of ``make digests`` hold it fixed).


class _Build:
    """The build context of one :meth:`AdrcEngine.elaborate`: the module, the engine's
    parameters, the per-operation decoders and the pipeline's choice of stage variants.

    The pipeline's options are read here, once: :attr:`enables` and :attr:`clamp` are the
    stage builders the pipeline takes, :meth:`control` decodes a stage's control early (and
    registers it) only with ``early_controls``. ``opk``, ``chk`` and ``valid`` (the operation,
    channel and valid bit of every stage) are set by :func:`_microcode`.
    """

    def __init__(self, engine, m):
        self.engine, self.m = engine, m
        self.cfg, self.d, self.sched = engine.cfg, engine.design, engine.schedule
        self.prog, self.pipe = self.sched.program, self.sched.pipeline
        self.ops = self.prog.channel_ops
        self.runtime_gains = engine.runtime_gains
        self.lut_fold = engine._lut_fold
        self.word_bits, self.data_bits = self.prog.word_bits, self.cfg.data_bits
        pipe = self.pipe
        # With early_controls the tables cover every value of an operation index, the ones
        # past the program decoding to 0 (no effect): the same stage's controls then come from
        # different decodes (early and late), and they must agree on every index, reachable or
        # not (the write-back proof's induction starts from any state).
        self.n_idx = ((1 << max(1, (len(self.ops) - 1).bit_length())) if pipe.early_controls
                      else len(self.ops))
        self.early_controls = pipe.early_controls
        self.a_registered = pipe.a_stages == 2
        self.enables = (_enables_early if pipe.early_controls or self.a_registered
                        else _enables_in_stage)
        self.clamp = _clamp_split if pipe.clamp_stages == 2 else _clamp_one_stage
        self.low_zero = _low_zero_by_widths if pipe.early_controls else _low_zero_by_mask
        self.opk = self.chk = self.valid = None

    def values(self, fn, shape):
        return ([Const(fn(op), shape) for op in self.ops] +
                [Const(0, shape)] * (self.n_idx - len(self.ops)))

    def table(self, fn, shape):
        """Per-operation constant, selected by an operation index."""
        return lambda op_sig: Array(self.values(fn, shape))[op_sig]

    def flag_of(self, fn):
        return self.table(lambda op: int(bool(fn(op))), 1)

    def early(self, fn, shape, k, name):
        """``fn(op)`` of the operation in stage ``k``, decoded in stage ``k - 1`` and
        registered: the decode leaves the stage's path (timing). A tree of ``Mux``, not an
        ``Array``: Yosys would turn a registered constant table into a block-RAM ROM."""
        reg = Signal(shape, name=name, reset_less=True)
        self.m.d.sync += reg.eq(_const_mux(self.values(fn, shape), self.opk[k - 1]))
        return reg

    def control(self, fn, shape, k, name):
        """``fn(op)`` of the operation in stage ``k``: registered a stage early with
        ``early_controls``, else decoded in the stage."""
        return (self.early(fn, shape, k, name) if self.early_controls
                else self.table(fn, shape)(self.opk[k]))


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
    rdata_b, rdata_a = ports[0].data, a_port.data
    # with pipe.rf_bypass, a read in its producer's write-back cycle (the block RAM returns
    # the old word then) takes the written word, registered, instead: an add's B and A,
    # by the microcode's bypass bits of the read's cycle, a cycle later with the data
    w_last = None
    if b.pipe.rf_bypass:
        w_last = Signal(signed(b.word_bits), name="rf_bypass_word", reset_less=True)
        byp_b, byp_a = (later_reg(m, wf[f"byp_{k_}"], f"rf_bypass_{k_}") for k_ in "ba")
        rdata_alu_b = Mux(byp_b, w_last, rdata_b)
        rdata_a = Mux(byp_a, w_last, rdata_a)
    else:
        rdata_alu_b = rdata_b
    return _Operands(write_port=wp, b_word=rdata_b, alu_b_word=rdata_alu_b, a_word=rdata_a,
                     bypass_word=w_last)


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
    m, cfg, DB, W, K_P = b.m, b.cfg, b.data_bits, b.word_bits, b.pipe.product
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
    if b.pipe.mul_stages == 1:
        c_m, d_m, flag_m = coef, port.data, port.flag
    else:
        c_m = Signal(cfg.coef_bits, name="coef_r", reset_less=True)
        d_m = Signal(signed(DB), name="data_r", reset_less=True)
        flag_m = Signal(name="flag2", reset_less=True)
        m.d.sync += [c_m.eq(coef), d_m.eq(port.data), flag_m.eq(port.flag)]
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
    if pipe.shift_stages == 2:
        h = Signal(signed(tw + 7), reset_less=True)
        m.d.sync += h.eq(xl >> Cat(Const(0, 3), amt(pipe.coarse)[3:]))
        tshift = h >> amt(pipe.fine)[:3]
    else:
        tshift = xl >> amt(pipe.fine)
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


def _enables_early(b, seq):
    """The enables decoded two stages before the adder's (with ``early_controls`` registered
    again, as they fan out to every bit of R; with ``a_stages`` 2, A's select is a stage
    earlier). ``run`` is taken a cycle late: it changes only at the tf step and at the end
    step, and an operation on run issues after the tf step, so by this stage run_d == run."""
    m, K_S = b.m, b.pipe.add
    o3 = b.opk[K_S - 2]
    run_d = later_reg(m, seq.run, "run_d")
    if b.early_controls and b.a_registered:  # registered too: A's select comes right after
        o2 = b.opk[K_S - 3]
        init3 = later_reg(m, _init_of(b, seq, o2), "init3")
        on3 = later_reg(m, Array([Const(1), seq.starting, run_d, Const(0)])[_pred_of(b, o2)],
                        "on3")
    else:
        init3 = _init_of(b, seq, o3)
        on3 = Array([Const(1), seq.starting, run_d, Const(0)])[_pred_of(b, o3)]
    if not b.early_controls:
        return _enables_in_stage_after(b, seq, on3, init3)
    on4, init4, r_on4 = (later_reg(m, v_, n_) for v_, n_ in
                         ((on3, "on4"), (init3, "init4"), (on3 & ~init3, "r_on4")))
    on, use_init, r_on = (later_reg(m, v_, n_) for v_, n_ in
                          ((on4, "on"), (init4, "use_init"), (r_on4, "r_on")))
    return _Enables(on=on, use_init=use_init, r_on=r_on, on4=on4, init4=init4, r_on4=r_on4,
                    on3=on3, init3=init3)


def _enables_in_stage_after(b, seq, on3, init3):
    """With ``a_stages`` 2 but no ``early_controls``: the adder's enables decoded in the
    stage before it, A's (``on3``, ``init3``) a stage earlier."""
    en = _enables_in_stage(b, seq)
    en.on3, en.init3 = on3, init3
    return en


def _a_kind(op):
    return {type(None): 0, Rf: 1, Intercept: 2, Ext: 3}[type(op.a)]


def _addend(b, seq, rf, tables, enables):
    """Box "+4" (read A) into "+5": A by one-hot selects decoded here, and the input path
    zeroed unless it is A: an AND-OR of its three sources (register file, intercept ROM, the
    latched input or the initial value; 0 when the operation is off). With ``a_stages`` 2 all
    of it happens a stage earlier and A is registered."""
    m, K_S, q = b.m, b.pipe.add, int(b.a_registered)
    if q:
        on_a, init_a, o_a, ch_a = enables.on3, enables.init3, b.opk[K_S - 2], b.chk[K_S - 2]
        kind_a = b.early(_a_kind, 2, K_S - 2, "a_kind3")
    else:
        on_a, init_a, o_a, ch_a = enables.on4, enables.init4, b.opk[K_S - 1], b.chk[K_S - 1]
        kind_a = b.control(_a_kind, 2, K_S - 1, "a_kind4")
    r_on_a = on_a & ~init_a
    a_rf, a_icpt = Signal(name="a_rf", reset_less=True), Signal(name="a_icpt",
                                                                reset_less=True)
    a_ext = init_a | (on_a & (kind_a == 3))
    m.d.sync += [a_rf.eq(r_on_a & (kind_a == 1)), a_icpt.eq(r_on_a & (kind_a == 2))]
    zero_off = b.flag_of(lambda op: op.zero_when_off)(b.opk[K_S])
    # one input path for A's Ext sources and the initial values (selected a stage early too,
    # by channel, and registered)
    k_a = K_S - 1 - q
    ext_a = _ext(b, "s", o_a, ch_a, seq.ys, seq.tgt, init=init_a, en=a_ext,
                 decode=(lambda fn, shape, name: b.control(fn, shape, k_a, name))
                 if b.early_controls else None)
    ext_s = Signal(ext_a.shape(), name="ext_s", reset_less=True)
    m.d.sync += ext_s.eq(ext_a)
    # the intercept back at its scale (a shift per table, by wiring when they agree)
    icpt_data, roms = tables.icpt_rd.data, tables.roms
    ip, iv = roms["p"].icpt_step_bits, roms["v"].icpt_step_bits
    icpt_a = (icpt_data << ip if ip == iv else
              Mux(tables.fal_tbl(b.opk[K_S - q]), icpt_data << iv, icpt_data << ip))
    a_sel = Mux(a_rf, rf.a_word, 0) | Mux(a_icpt, icpt_a, 0) | ext_s
    a_val = Signal(signed(b.word_bits + 1), name="a_val", reset_less=bool(q))
    if q:
        m.d.sync += a_val.eq(a_sel)
    else:
        m.d.comb += a_val.eq(a_sel)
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
    if b.pipe.rf_bypass and clamped.binds is not None:
        w_y = Mux(later_reg(m, clamped.binds, "binds_last"),
                  later_reg(m, clamped.bound, "bound_last"), later_reg(m, clamped.s, "s_last"))
        m.d.comb += rf.bypass_word.eq(_with_flag(b, w_y, later_reg(m, flag_out, "flag_out_last"),
                                                 later_reg(m, fl, "flag_last")))
    elif b.pipe.rf_bypass:
        m.d.sync += rf.bypass_word.eq(wdata)
    active = b.valid[K_W] & summed.wen[K_W]
    wp = rf.write_port
    m.d.comb += [wp.addr.eq(code.fields["w"]), wp.data.eq(wdata), wp.en.eq(active & has_dst)]
    return _WriteBack(active=active, op=o, ch=c, value=y, word=wdata)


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
    if b.pipe.rf_bypass:
        # the bypass word (read in the cycle after a write-back) against the word written
        # back, a cycle later
        probe.state.update(bypass_word=rf.bypass_word,
                           written_before=_later(m, wb.word, 1, "written"))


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
