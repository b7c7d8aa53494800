"""The program of the core: its operations, their schedule, and their meaning.

One control tick of the core is a fixed list of *operations* per channel (:func:`build_program`),
each the same shape, which is the shape of the core's one datapath::

    X = C * D            (a multiply: C on the coefficient port, D = the B operand on the data port)
    X = [-|abs] B        (an add: the B operand itself, optionally negated or made absolute)
    R = [-] rescale(X, shift)                     round half up (or shift left when shift < 0)
    Y = clamp(A + R, lo, hi)                      A: a register, an input, a ROM word, or 0
    write Y to a register and/or an output port   (with B's sign flag, for fal())

Registers are per-channel *slots* of a register file (block RAM in the core). A *schedule*
(:func:`schedule`) places every (operation, channel) at an issue cycle so that the pipelined
hardware reads every operand after its producer wrote it, and writes no register before its
last reader read it; the pipeline's cycle offsets (:class:`Pipeline`) and the number of register
file read ports are the resources. From the schedule follow:

* the core's microcode (:meth:`Schedule.microcode`): one word per cycle, the issued operation and
  channel, and the one global step (the tf lookup); beside it the cycle's register-file
  addresses (:meth:`Schedule.rf_access`), which the core keeps in the same ROM word;
* the tick-to-done latency (:attr:`Schedule.latency_cycles`, the manifest's ``latency_cycles``);
* the integer model's order of operations: :class:`gen.model.IntModel` runs
  :func:`run_tick`, which executes the scheduled operations one by one in issue order with
  :func:`execute`, the same arithmetic the hardware does. Because every dependent pair of
  operations issues in program order, this order gives the values the pipeline computes.

Change the program (reorder two independent operations, insert an idle step) and the microcode,
the latency and the model's order move together; the outputs do not change
(``tests/test_schedule.py``).
"""

import random
from dataclasses import dataclass, field, replace
from enum import StrEnum

from . import tables as _tables
from .design import derive
from .fixed import Q, bits_for_signed, rescale

__all__ = ["Pipeline", "DEFAULT_PIPELINE", "SLOW_FABRIC_PIPELINE", "SCHEDULE_TRIES",
           "default_schedule", "latency_cycles_for",
           "Kind", "XMode", "Pred", "Rf", "Ext", "Intercept", "Zero", "Gain", "Constant", "Gamma",
           "InvTf", "Slope", "Op", "Program", "Schedule", "RfAccess", "build_program", "schedule",
           "run_tick", "execute", "TickState", "result_range", "needs_clamp"]


def _rom(d, which):
    return d.fal_p if which == "p" else d.fal_v


# --- the instruction set: what an operation is and where its operands come from ------------
class Kind(StrEnum):
    """What an operation does: a multiply (``MAC``: X = C * D), an add (``ALU``: X = B), or an
    idle step (``NOP``) that every later operation waits for."""
    MAC = "mac"
    ALU = "alu"
    NOP = "nop"


class XMode(StrEnum):
    """How X is formed from B: as it is; ``NEG`` -B or ``ABS`` |B| (an add); ``FLAG`` the
    product negated when B carries the fal() sign flag (a multiply)."""
    NONE = "none"
    NEG = "neg"
    ABS = "abs"
    FLAG = "flag"


class Pred(StrEnum):
    """When an operation is on: always, on a starting maneuver's tick, or while the profile
    runs (and does not finish this tick)."""
    ALWAYS = "always"
    STARTING = "starting"
    RUN = "run"


#: The fal() tables: of the position error and of the velocity error.
FAL_TABLES = ("p", "v")
#: The latched per-channel inputs an operand can take: the sensor sample and the target.
EXT_SIGNALS = ("y", "tgt")


def _check_in(owner, name, value, allowed):
    if value not in allowed:
        raise ValueError(f"{owner}: {name} = {value!r} is not one of {', '.join(allowed)}")


@dataclass(frozen=True)
class Rf:
    """A register-file slot of the operation's channel."""
    slot: str


@dataclass(frozen=True)
class Ext:
    """The channel's latched sensor sample (``"y"``) or target (``"tgt"``), shifted left by
    ``shift`` bits."""
    signal: str
    shift: int

    def __post_init__(self):
        _check_in("Ext", "signal", self.signal, EXT_SIGNALS)


@dataclass(frozen=True)
class Intercept:
    """The fal() intercept ROM word of ``table`` (``"p"`` or ``"v"``), addressed by B."""
    table: str

    def __post_init__(self):
        _check_in("Intercept", "table", self.table, FAL_TABLES)


@dataclass(frozen=True)
class Zero:
    """The initial value 0."""


@dataclass(frozen=True)
class Gain:
    """A coefficient of :class:`gen.design.Coefs` by name (a run-time gain register with
    ``runtime_gains``)."""
    name: str


@dataclass(frozen=True)
class Constant:
    """A constant on the coefficient port (raw)."""
    raw: int


@dataclass(frozen=True)
class Gamma:
    """The cycloid LUT's gamma of the current phase."""


@dataclass(frozen=True)
class InvTf:
    """1/tf of the current maneuver."""


@dataclass(frozen=True)
class Slope:
    """The fal() slope ROM word of ``table`` (``"p"`` or ``"v"``), addressed by the data."""
    table: str

    def __post_init__(self):
        _check_in("Slope", "table", self.table, FAL_TABLES)


#: The sources each operand of an :class:`Op` may take (``None``: none).
B_SOURCES = (Rf, Ext)
A_SOURCES = (Rf, Ext, Intercept)
INIT_SOURCES = (Zero, Ext)
COEF_SOURCES = (Gain, Constant, Gamma, InvTf, Slope)


def source_tuple(src):
    """An operand source as the manifest's list: its tag, then its fields (``("rf", "u")``,
    ``("ext", "y", 8)``, ``("icpt", "p")``, ``("gamma",)`` ...)."""
    tag = {Rf: "rf", Ext: "ext", Intercept: "icpt", Zero: "zero", Gain: "gain",
           Constant: "const", Gamma: "gamma", InvTf: "inv_tf", Slope: "slope"}[type(src)]
    return (tag,) + tuple(getattr(src, f) for f in src.__dataclass_fields__)


@dataclass(frozen=True)
class Pipeline:
    """Cycle offsets of the core's pipeline, relative to an operation's issue cycle.

    ``mul_stages`` is the number of register stages up to the product (1: coefficient x data
    registered; 2: the coefficient registered first, off the multiplier's path);
    ``shift_stages`` those of the rounding shift (2: coarse then fine; 1: one barrel shift). A
    multiply reads its B operand at offset 0 (so the fal() ROM address, which comes from it,
    has a cycle before the coefficient is needed); an add reads B later, at the cycle its value
    is needed beside the product; the addend A is read just before the adder; the result is
    written back at ``write`` (the end of that cycle) and can be read from the next.

    Three options take logic off the adder's, the clamp's and the controls' paths for a slow
    fabric (the iCE40 UP5K, where a 40-bit carry chain alone takes most of a 20 ns cycle):

    * ``a_stages`` 2: A is read one cycle earlier and its select (register file, intercept
      ROM, input) is registered, so the adder adds two registers (the A dependencies get one
      cycle longer);
    * ``clamp_stages`` 2: the clamp stage only compares S with the bounds; the write stage
      selects the bound or S and writes it (no added latency: the write-back already has its
      own stage);
    * ``early_controls``: the per-operation controls of the product, shift, adder and write
      stages are decoded a stage early and registered (a few registers more, a few LUT levels
      less after the pipeline registers).

    One option shortens the dependencies instead, which the deeper stages lengthen:

    * ``rf_bypass``: an A read or an add's B read may happen in the cycle of its producer's
      write-back; the value comes from a register of the written word instead of the block RAM
      (which returns the old word then). The microcode says which reads do
      (:meth:`Schedule.rf_access`, ``bypass``). A multiply's B read does not: it feeds the
      fal() ROM address, the slow fabric's other long path. A write-back then comes strictly
      after the reads of the value it replaces.
    """
    mul_stages: int = 2
    shift_stages: int = 1
    a_stages: int = 1
    clamp_stages: int = 1
    early_controls: bool = False
    rf_bypass: bool = False

    def __post_init__(self):
        for name, value, hi in (("mul_stages", self.mul_stages, 2),
                                ("shift_stages", self.shift_stages, 2),
                                ("a_stages", self.a_stages, 2),
                                ("clamp_stages", self.clamp_stages, 2)):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= hi:
                raise ValueError(f"{name} = {value!r} is out of range: allowed integers "
                                 f"1 <= {name} <= {hi}")
        for name in ("early_controls", "rf_bypass"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} = {getattr(self, name)!r} must be a bool")

    mac_read = 0

    def read_offset(self, op, kind):
        """Offset of ``op``'s register-file read of kind ``"a"`` or ``"b"`` (:attr:`Op.reads`)."""
        if kind == "a":
            return self.a_read
        return self.mac_read if op.kind is Kind.MAC else self.alu_read

    def bypassable(self, op, kind):
        """Whether ``op``'s read of kind ``kind`` may take its value in the producer's
        write-back cycle (``rf_bypass``; not an A read that ``a_fin`` may redirect)."""
        return self.rf_bypass and ((kind == "a" and not op.a_fin) or
                                   (kind == "b" and op.kind is Kind.ALU))

    def read_after_write(self, op, kind):
        """Cycles from a producer's issue to the earliest issue of ``op`` reading its result."""
        return max(1, self.write + 1 - self.read_offset(op, kind)
                   - int(self.bypassable(op, kind)))

    def write_after_read(self, read_offset):
        """Cycles from a reader's issue to the earliest issue of an operation that overwrites
        what it reads at ``read_offset``."""
        return max(1, read_offset + int(self.rf_bypass) - self.write)

    @property
    def alu_read(self):
        return self.mul_stages

    @property
    def product(self):
        """Stage whose end registers the product (and the add's X)."""
        return self.mul_stages + 1

    @property
    def coarse(self):
        """Stage of the coarse shift (the only shift stage with ``shift_stages=1``)."""
        return self.product + 1

    @property
    def fine(self):
        return self.product + self.shift_stages

    @property
    def a_read(self):
        return self.fine + 1 - self.a_stages

    @property
    def add(self):
        return self.fine + 1

    @property
    def clamp(self):
        return self.add + 1

    @property
    def write(self):
        return self.add + 2

    @property
    def dmax_fold(self):
        """Offset after which the largest displacement holds a written-back result (the
        tf step waits for it): registered, and once more after a two-stage clamp."""
        return self.write + 1 + self.clamp_stages


#: The core's default pipeline (``Pipeline()``): the coefficient registered before the
#: multiplier, off its path, and the rounding shift in one stage (the same depth as the
#: product in one stage and a two-stage shift, at a higher Fmax on a soft multiplier:
#: docs/measurements-engine.md).
DEFAULT_PIPELINE = Pipeline()

#: The pipeline for a slow fabric (the iCE40 UP5K): the same arithmetic with the rounding
#: shift in two stages, A registered before the adder, the clamp's compare and select in two
#: stages and the controls registered; the A and add-B reads bypassed from the write-back
#: (which wins back the cycles the deeper stages add to the dependencies); more area
#: (``make area``).
SLOW_FABRIC_PIPELINE = Pipeline(mul_stages=2, shift_stages=2, a_stages=2, clamp_stages=2,
                                early_controls=True, rf_bypass=True)

#: Tries of the scheduler's search (:func:`schedule`) per pipeline, the schedule policy. The
#: default keeps its plain list schedule (and so its cosim and experiment digests, although
#: a search would shorten it); the slow pipeline is searched (the cycles each saves:
#: docs/measurements-engine.md).
SCHEDULE_TRIES = {DEFAULT_PIPELINE: 1, SLOW_FABRIC_PIPELINE: 100}


def default_schedule(design, read_ports=2, pipeline=None):
    """The schedule the core uses by default for ``design`` (``pipeline`` default
    :data:`DEFAULT_PIPELINE`; searched with :data:`SCHEDULE_TRIES`)."""
    pipe = DEFAULT_PIPELINE if pipeline is None else pipeline
    return schedule(build_program(design), design.cfg.channels, pipeline=pipe,
                    read_ports=read_ports, tries=SCHEDULE_TRIES.get(pipe, 1))


def latency_cycles_for(cfg, read_ports=2, pipeline=None):
    """Tick-to-done latency in cycles of the core for ``cfg`` (an :class:`AdrcConfig`): that of
    its default schedule (:func:`default_schedule`) with ``read_ports`` and ``pipeline``."""
    return default_schedule(derive(cfg), read_ports=read_ports,
                            pipeline=pipeline).latency_cycles


@dataclass(frozen=True)
class Op:
    """One operation of the program, applied to each channel (see the module docstring).

    Sources are typed: ``b`` one of :data:`B_SOURCES` (a register-file slot :class:`Rf` of
    the channel, or its latched sensor sample or target :class:`Ext`), ``a`` one of
    :data:`A_SOURCES` (also the fal() intercept ROM word :class:`Intercept` addressed by the B
    operand), ``coef`` one of :data:`COEF_SOURCES` on the coefficient port (:class:`Gain`,
    :class:`Constant`, :class:`Gamma`, :class:`InvTf`, the fal() slope :class:`Slope`),
    ``init`` one of :data:`INIT_SOURCES`; each may be ``None``. Anything else is refused here,
    when the program is built.

    ``x`` (:class:`XMode`): for an add, X = ``NEG`` -B or ``ABS`` |B| (then B's sign is the
    flag); for a multiply, ``FLAG`` negates the product when B carries the sign flag (the fal()
    outputs keep their magnitude and sign apart: -(c m) is exact, so the sign goes into the
    product that uses them).

    ``pred`` (:class:`Pred`): when it is false the operation writes nothing, or 0 with
    ``zero_when_off``. ``init``: on the first tick after reset the result is replaced by the
    ``init`` value. ``a_fin``: a slot read as A instead of ``a`` while the profile finishes.
    ``flag_out``: store the flag (the sign of B for ``x=ABS``, B's own flag for a multiply)
    above the data-port bits of the result (the fal() inputs and outputs). ``dmax``: fold
    |result| into the largest displacement of the tick. ``kind=NOP``: an idle step that every
    later operation waits for.
    """
    name: str
    kind: Kind
    dst: str = None
    b: Rf | Ext = None
    shift: int = 0
    lo: int = 0
    hi: int = 0
    coef: Gain | Constant | Gamma | InvTf | Slope = None
    a: Rf | Ext | Intercept = None
    a_fin: str = None
    x: XMode = XMode.NONE
    r_neg: bool = False
    pred: Pred = Pred.ALWAYS
    zero_when_off: bool = False
    init: Zero | Ext = None
    flag_out: bool = False
    dmax: bool = False
    out: str = None
    cycles: int = 1           # issue slots taken (idle steps)

    def __post_init__(self):
        for name, enum in (("kind", Kind), ("x", XMode), ("pred", Pred)):
            if not isinstance(getattr(self, name), enum):
                raise TypeError(f"operation {self.name}: {name} = {getattr(self, name)!r} is "
                                f"not a {enum.__name__} (allowed: "
                                f"{', '.join(e.name for e in enum)})")
        for name, kinds in (("b", B_SOURCES), ("a", A_SOURCES), ("coef", COEF_SOURCES),
                            ("init", INIT_SOURCES)):
            value = getattr(self, name)
            if value is not None and type(value) not in kinds:
                raise TypeError(f"operation {self.name}: {name} = {value!r} is not one of "
                                f"{', '.join(k.__name__ for k in kinds)} or None")
        if self.kind is Kind.MAC and (self.coef is None or self.b is None):
            raise TypeError(f"operation {self.name}: a multiply needs a coef and a b")

    @property
    def reads(self):
        """(slot, offset kind) of every register-file read: ``"b"`` or ``"a"``."""
        r = []
        if isinstance(self.b, Rf):
            r.append((self.b.slot, "b"))
        if isinstance(self.a, Rf):
            r.append((self.a.slot, "a"))
        if self.a_fin:
            r.append((self.a_fin, "a"))
        return r

    @property
    def uses_profile_state(self):
        """Reads what the tf step writes (1/tf, the phase's gamma, run/finishing)."""
        return (isinstance(self.coef, (Gamma, InvTf)) or self.pred is Pred.RUN
                or self.a_fin is not None)


#: The global step between the displacements and the profile: tf lookup on the largest |d|.
TF = "tf"


@dataclass(frozen=True)
class Program:
    """The operations of a tick in program order, the register-file slots and their formats."""
    ops: tuple
    slots: dict                 # slot -> Q (the values it holds)
    word_bits: int              # register-file word width
    flag_bit: int               # bit of a fal() input word holding the sign of its error
    data_bits: int

    @property
    def channel_ops(self):
        return tuple(op for op in self.ops if op != TF)

    @property
    def slot_bits(self):
        return max(1, (len(self.slots) - 1).bit_length())

    def slot_index(self, name):
        return list(self.slots).index(name)

    def swapped(self, first, second):
        """The program with two operations (by name) exchanged."""
        names = [op if op == TF else op.name for op in self.ops]
        i, j = names.index(first), names.index(second)
        ops = list(self.ops)
        ops[i], ops[j] = ops[j], ops[i]
        return replace(self, ops=tuple(ops))

    def with_idle(self, after, cycles=1):
        """The program with an idle step of ``cycles`` issue slots after operation ``after``."""
        names = [op if op == TF else op.name for op in self.ops]
        i = names.index(after)
        idle = Op(name=f"idle_after_{after}", kind=Kind.NOP, cycles=cycles)
        return replace(self, ops=self.ops[:i + 1] + (idle,) + self.ops[i + 1:])


def build_program(design):
    """The operations of one tick for ``design`` (its configuration's observer form and
    feed-forward), each exactly one fixed-point operation of the integer model's equations."""
    d = design
    cfg = d.cfg
    F = cfg.state_frac_bits
    PF = cfg.phase_frac_bits
    f = lambda name: getattr(d.fmt, name)       # noqa: E731
    cf = lambda name: getattr(d.coefs, name).fmt.frac_bits       # noqa: E731
    ef = f("e").frac_bits
    current = cfg.observer_form == "current"
    slots = {}

    def slot(name, fmt):
        slots.setdefault(name, fmt)
        return name

    for name in ("u", "z1", "z2", "z3", "p", "v", "k"):
        slot(name, f(name))
    slot("tgt_f", f("p"))           # target << F (fits p: both cover the sensor range)
    ops = []
    # --- observer ---------------------------------------------------------------------------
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
    # --- n-PD and control law ---------------------------------------------------------------
    ops.append(Op("ep", Kind.ALU, dst=slot("ep", f("ep")), a=Rf("p"), b=Rf("z1"), r_neg=True,
                  lo=f("ep").min_raw, hi=f("ep").max_raw))
    ops.append(Op("ev", Kind.ALU, dst=slot("ev", f("ev")), a=Rf("v"), b=Rf("z2"), r_neg=True,
                  lo=f("ev").min_raw, hi=f("ev").max_raw))
    for w in "pv":
        rom = _rom(d, w)
        x = rom.x_fmt
        ops.append(Op(f"fal_{w}_x", Kind.ALU, dst=slot(f"x_{w}", x), b=Rf(f"e{w}"), x=XMode.ABS,
                      shift=F - x.frac_bits, lo=max(0, x.min_raw),
                      hi=min(rom.x_max_raw, x.max_raw), flag_out=True))
    for w in "pv":
        rom = _rom(d, w)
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


# --- schedule -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Issue:
    cycle: int
    op: int                     # index into Program.channel_ops
    ch: int


@dataclass(frozen=True)
class Schedule:
    """Issue cycle of every (operation, channel) and of the tf step.

    Members
    -------
    program, pipeline, channels, read_ports
    issues : tuple of Issue, in issue order
    tf_cycle : int
    cycles : int
        Cycles from the first issue to the last write-back, inclusive.
    latency_cycles : int
        Clock edges from the one that accepts ``tick`` (and latches the sensors) to the one
        after which ``done`` is high and every output holds the tick's value: ``cycles + 1``.
    """
    program: Program
    pipeline: Pipeline
    channels: int
    read_ports: int
    issues: tuple
    tf_cycle: int
    cycles: int

    @property
    def latency_cycles(self):
        return self.cycles + 1

    def order(self):
        """Execution order: ("tf",) or (op, channel), the issue order of the hardware."""
        events = [(i.cycle, 1, (self.program.channel_ops[i.op], i.ch)) for i in self.issues]
        events.append((self.tf_cycle, 0, (TF,)))
        return [e[2] for e in sorted(events, key=lambda e: (e[0], e[1]))]

    def swapped(self, first, second):
        """The schedule with the issue cycles of two instances, ``(op name, channel)`` each,
        exchanged (whether that is still legal is for the caller to check)."""
        ops = self.program.channel_ops
        key = {(ops[i.op].name, i.ch): i for i in self.issues}
        a, b = key[first], key[second]
        moved = {id(a): Issue(b.cycle, a.op, a.ch), id(b): Issue(a.cycle, b.op, b.ch)}
        issues = sorted((moved.get(id(i), i) for i in self.issues), key=lambda i: i.cycle)
        return replace(self, issues=tuple(issues))

    def microcode(self):
        """One word per cycle: ``(valid, op index, channel, tf)``."""
        words = [[0, 0, 0, 0] for _ in range(self.cycles)]
        for i in self.issues:
            words[i.cycle][:3] = [1, i.op, i.ch]
        words[self.tf_cycle][3] = 1
        return [tuple(w) for w in words]

    def rf_access(self):
        """The register-file accesses of each cycle, as the pipeline makes them (so the
        hardware can take its addresses from the microcode instead of decoding them): one
        :class:`RfAccess` per cycle. (An access after the last cycle, which only a schedule
        with its ``cycles`` cut short has, never happens, and is left out.)"""
        acc = [RfAccess() for _ in range(self.cycles)]
        ops, pipe = self.program.channel_ops, self.pipeline
        for i in self.issues:
            op = ops[i.op]
            for slot, kind in op.reads:
                c = i.cycle + pipe.read_offset(op, kind)
                if slot == op.a_fin or c >= self.cycles:
                    continue                # a_fin: the alternative of the A read, same cycle
                if getattr(acc[c], kind) is not None:
                    raise AssertionError(f"cycle {c}: two {kind} reads")
                setattr(acc[c], kind, (slot, i.ch))
                if kind == "a" and op.a_fin:
                    acc[c].a_fin = op.a_fin
            if op.dst is not None and i.cycle + pipe.write < self.cycles:
                acc[i.cycle + pipe.write].w = (op.dst, i.ch)
        if pipe.rf_bypass:
            # a read of the location written back in its own cycle is a bypass read (a
            # write-back comes strictly after the reads of the old value, so no other read
            # meets it); the scheduler allows it only where the pipeline does
            for c, a in enumerate(acc):
                for kind in ("a", "b"):
                    if a.w is not None and getattr(a, kind) == a.w:
                        setattr(a, f"bypass_{kind}", True)
                if a.bypass_a and a.a_fin:
                    raise AssertionError(f"cycle {c}: a bypass read where a_fin redirects A")
        return acc


@dataclass
class RfAccess:
    """One cycle's register-file accesses: ``b``/``a`` the (slot, channel) read on the B/A
    port (``None``: none), ``a_fin`` the slot A reads instead while the profile finishes, ``w``
    the (slot, channel) written back (when the operation writes); ``bypass_a``/``bypass_b``:
    the read takes the word written back in this cycle (``Pipeline.rf_bypass``)."""
    b: tuple = None
    a: tuple = None
    a_fin: str = None
    w: tuple = None
    bypass_a: bool = False
    bypass_b: bool = False


def schedule(program, channels, pipeline=None, read_ports=2, tries=1):
    """List-schedule every (operation, channel): cycle by cycle, issue the ready instance with
    the longest dependency path to the end of the tick (ties: program order).

    Resources per cycle: one issue, ``read_ports`` register-file reads (with two ports, one
    serves the B operands and one the A operands), one tf step. An instance is ready when every
    earlier instance (in program order) touching one of its registers is placed and the timing
    allows it: a read at least one cycle after the producer's write-back, a write-back no
    earlier than the cycle of an earlier read of the old value, and issue after the other
    instance, so that issue order is a valid program order (with ``Pipeline.rf_bypass`` a
    bypassed read may be in the write-back's cycle, and a write-back comes strictly after the
    old value's reads). An idle step waits for everything before it and holds everything after
    it back.

    ``tries`` > 1 searches: try k = 1, 2, ... adds to each instance's priority a perturbation
    drawn from ``random.Random(k)`` (up to :data:`SEARCH_SPREAD` cycles either way), and the
    shortest schedule wins (ties: the earliest try; try 0 is the plain list schedule). Greedy
    list scheduling leaves cycles unused where the issue slot and the read ports are nearly
    all taken, as at 3 channels; the search is deterministic, so the schedule is still a
    function of its arguments.
    """
    pipe = DEFAULT_PIPELINE if pipeline is None else pipeline
    if read_ports not in (1, 2):
        raise ValueError(f"read_ports = {read_ports!r} must be 1 or 2")
    if isinstance(tries, bool) or not isinstance(tries, int) or not 1 <= tries <= 100000:
        raise ValueError(f"tries = {tries!r} is out of range: allowed integers "
                         f"1 <= tries <= 100000")
    if tries == 1:
        return _schedule(program, channels, pipe, read_ports, tries)
    # a search takes a fraction of a second per call: kept per program and arguments
    key = (program.ops, tuple(program.slots.items()), program.word_bits, program.flag_bit,
           program.data_bits, channels, pipe, read_ports, tries)
    if key not in _SEARCHED:
        _SEARCHED[key] = _schedule(program, channels, pipe, read_ports, tries)
    return _SEARCHED[key]


_SEARCHED = {}


def _schedule(program, channels, pipe, read_ports, tries):
    chops = program.channel_ops
    op_index = {id(op): k for k, op in enumerate(chops)}

    # Instances in program order: ("op", op, ch), ("tf",), ("nop", op).
    inst = []
    for op in program.ops:
        if op == TF:
            inst.append(("tf", None, None))
        elif op.kind is Kind.NOP:
            inst.append(("nop", op, None))
        else:
            inst.extend(("op", op, ch) for ch in range(channels))

    def read_offset(op, kind):
        return pipe.read_offset(op, kind)

    # Dependencies: deps[j] = [(i, delta)]: t_j >= t_i + delta.
    deps = [[] for _ in inst]
    last_w, reads_since = {}, {}
    dmax_writers, tf_index, barrier = [], None, None
    for j, (kind, op, ch) in enumerate(inst):
        if barrier is not None:
            deps[j].append((barrier, op_cycles(inst[barrier][1], channels)))
        if kind == "tf":
            # the tf segment of max |d| is folded in after the write-back
            deps[j] += [(i, pipe.dmax_fold) for i in dmax_writers]
            tf_index = j
            continue
        if kind == "nop":
            deps[j] += [(i, 1) for i in range(j)]
            barrier = j
            continue
        for slot, rk in op.reads:
            loc = (slot, ch)
            if loc in last_w:
                deps[j].append((last_w[loc], pipe.read_after_write(op, rk)))
        if op.dst is not None:
            loc = (op.dst, ch)
            for i, o in reads_since.get(loc, []):
                deps[j].append((i, pipe.write_after_read(o)))
            if loc in last_w:
                deps[j].append((last_w[loc], 1))
        if op.uses_profile_state:
            deps[j].append((tf_index, 1))
        for slot, rk in op.reads:
            reads_since.setdefault((slot, ch), []).append((j, read_offset(op, rk)))
        if op.dst is not None:
            last_w[(op.dst, ch)] = j
            reads_since[(op.dst, ch)] = []
        if op.dmax:
            dmax_writers.append(j)

    # Priority: the longest path (in cycles) from an instance to the end of the tick.
    succ = [[] for _ in inst]
    for j, dl in enumerate(deps):
        for i, delta in dl:
            succ[i].append((j, delta))
    height = [0] * len(inst)
    for i in reversed(range(len(inst))):
        base = pipe.write if inst[i][0] == "op" else 0
        height[i] = max([base] + [delta + height[j] for j, delta in succ[i]])

    def place(bias):
        placed = {}
        port_use = set()
        issued = set()
        remaining = set(range(len(inst)))
        prio = [h + b for h, b in zip(height, bias)]
        t = 0
        while remaining:
            ready = []
            for j in remaining:
                if all(i in placed and placed[i] + delta <= t for i, delta in deps[j]):
                    ready.append(j)
            # the global tf step and idle steps take no read port; an idle step takes the cycles
            for j in sorted(ready):
                kind, op, ch = inst[j]
                if kind == "tf":
                    placed[j] = t
                    remaining.discard(j)
                elif kind == "nop" and t not in issued:
                    n_cyc = op_cycles(op, channels)
                    for c in range(t, t + n_cyc):
                        issued.add(c)
                    placed[j] = t
                    remaining.discard(j)
            if t not in issued:
                best = None
                for j in ready:
                    kind, op, ch = inst[j]
                    if kind != "op" or j not in remaining:
                        continue
                    ports = [((0 if read_ports == 1 or rk == "b" else 1),
                              t + read_offset(op, rk)) for _, rk in op.reads]
                    if any(p in port_use for p in ports) or len(set(ports)) < len(ports) \
                            and not op.a_fin:
                        continue
                    if best is None or (prio[j], -j) > (prio[best[0]], -best[0]):
                        best = (j, ports)
                if best is not None:
                    j, ports = best
                    placed[j] = t
                    issued.add(t)
                    port_use.update(ports)
                    remaining.discard(j)
            t += 1
            if t > 100000:
                raise AssertionError("the scheduler made no progress")
        return placed

    def length(placed):
        ends = [placed[j] + pipe.write for j, x in enumerate(inst) if x[0] == "op"]
        ends += [placed[j] + op_cycles(x[1], channels) - 1 for j, x in enumerate(inst)
                 if x[0] == "nop"]
        return max(ends + [placed[tf_index]]) + 1

    placed = place([0] * len(inst))
    cycles = length(placed)
    for k in range(1, tries):
        rng = random.Random(k)
        trial = place([rng.uniform(-SEARCH_SPREAD, SEARCH_SPREAD) for _ in inst])
        if length(trial) < cycles:
            placed, cycles = trial, length(trial)
    issues = sorted((Issue(placed[j], op_index[id(op)], ch) for j, (kind, op, ch)
                     in enumerate(inst) if kind == "op"), key=lambda i: i.cycle)
    return Schedule(program=program, pipeline=pipe, channels=channels, read_ports=read_ports,
                    issues=tuple(issues), tf_cycle=placed[tf_index], cycles=cycles)


#: The largest perturbation (cycles of priority) of a search try (:func:`schedule`).
SEARCH_SPREAD = 4.0


def op_cycles(op, channels):
    """Issue slots an idle step takes: ``op.cycles`` per channel."""
    return op.cycles * channels


# --- meaning: one operation on Python integers ----------------------------------------------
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
            rom = _rom(design, table)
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
            icpt = _rom(design, table).icpt_raw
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
            return max(_rom(design, table).slope_raw)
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
            rom = _rom(design, table)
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
