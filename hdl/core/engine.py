"""The engine and the core as components: their signatures, :class:`AdrcEngine` (the chain of
stage builders, :class:`_Build` its context), :class:`AdrcCore` and :class:`CoreProbe`."""


from amaranth.hdl import Array, Const, Module, Signal, signed
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from gen.checks import check_one_of
from gen.config import AdrcConfig
from gen.design import derive
from gen.model import OUTPUT_KEYS
from gen.schedule import (
    default_schedule,
)
from hdl._validating import silence_unused, validating

from ..fixedpoint import shape_of
from .common import GAIN_NAMES, _const_mux
from .control import _microcode, _sequencer
from .datapath import (
    _a_enables_in_stage,
    _a_enables_registered,
    _a_select_in_stage,
    _a_select_registered,
    _add,
    _bypass_last_word,
    _data_port,
    _enables_a_early,
    _enables_early,
    _enables_in_stage,
    _low_zero_by_mask,
    _low_zero_by_widths,
    _multiply,
    _no_bypass,
    _operand_fetch,
    _operands_direct,
    _operands_registered,
    _shift_one_stage,
    _shift_round,
    _shift_two_stages,
    _tables,
)
from .writeback import (
    _bypass_rebuilt,
    _bypass_registered,
    _clamp_one_stage,
    _clamp_split,
    _dmax_fold,
    _drive_probe,
    _output_stream,
    _write_back,
)

__all__ = ["AdrcCore", "AdrcEngine", "CoreProbe", "core_signature", "engine_signature",
           "output_shapes", "GAIN_NAMES", "OUTPUT_KEYS"]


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


def engine_signature(cfg, word_bits, runtime_gains=False):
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
        super().__init__(engine_signature(cfg, self._sched.program.word_bits,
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


def _lut_symmetric(d):
    """gamma(1/2 - x) == 2 - gamma(x) holds exactly for the stored table."""
    lut, g = d.cycloid_lut, d.cfg.gamma_frac_bits
    n = len(lut)
    return n >= 2 and all(lut[n - 1 - j] == (2 << g) - lut[j] for j in range(n // 2))


# --- the engine's stage builders ------------------------------------------------------------
# Each takes the build context and the bundles of the stages before it and returns its own
# bundle (named signals, as in the module docstring's diagram), and is called in the
# diagram's order by AdrcEngine.elaborate; the order of their statements is part of the
# emitted Verilog (the digests of ``make digests`` hold it fixed).


class _Build:
    """The build context of one :meth:`AdrcEngine.elaborate`: the module, the engine's
    parameters, the per-operation decoders and the pipeline's choice of stage variants.

    The pipeline's options are read here, once, as the variants of the stages that differ:
    :attr:`multiplier_operands` (``mul_stages``), :attr:`barrel_shift` (``shift_stages``),
    :attr:`low_zero` and :meth:`control` (``early_controls``: a stage's controls decoded a
    stage early and registered), :attr:`enables`, :attr:`a_enables` and :attr:`a_select`
    (``early_controls``, ``a_stages``), :attr:`clamp` (``clamp_stages``), :attr:`operand_bypass` and
    :attr:`bypass_word` (``rf_bypass``; ``bypass_word`` is ``None`` without it). ``opk``,
    ``chk`` and ``valid`` (the operation, channel and valid bit of every stage) are set by
    :func:`_microcode`.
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
        self.enables = (_enables_early if pipe.early_controls else
                        _enables_a_early if self.a_registered else _enables_in_stage)
        self.a_enables = (_a_enables_registered if pipe.early_controls and self.a_registered
                          else _a_enables_in_stage)
        self.a_select = _a_select_registered if self.a_registered else _a_select_in_stage
        self.operand_bypass = _bypass_last_word if pipe.rf_bypass else _no_bypass
        self.clamp = _clamp_split if pipe.clamp_stages == 2 else _clamp_one_stage
        self.low_zero = _low_zero_by_widths if pipe.early_controls else _low_zero_by_mask
        self.multiplier_operands = (_operands_registered if pipe.mul_stages == 2
                                    else _operands_direct)
        self.barrel_shift = _shift_two_stages if pipe.shift_stages == 2 else _shift_one_stage
        self.bypass_word = (None if not pipe.rf_bypass else
                            _bypass_rebuilt if pipe.clamp_stages == 2 else _bypass_registered)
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
