"""The instruction set: what an operation of the core is and where its operands come from.

Every operation has the shape of the core's one datapath (see :mod:`gen.schedule`). Its
operand sources and kinds are typed (small frozen dataclasses and enums), and :class:`Op`
refuses anything else when the program is built, so a consumer's dispatch on them is
exhaustive.
"""

from dataclasses import dataclass, replace
from enum import StrEnum
from functools import cached_property

__all__ = ["Kind", "XMode", "Pred", "FAL_TABLES", "EXT_SIGNALS", "Rf", "Ext", "Intercept",
           "Zero", "Gain", "Constant", "Gamma", "InvTf", "Slope", "B_SOURCES", "A_SOURCES",
           "INIT_SOURCES", "COEF_SOURCES", "source_tuple", "fal_table", "Op", "TF", "Program"]


def fal_table(design, table):
    """The fal() table ``table`` of ``design``: ``"p"`` the position error's, ``"v"`` the
    velocity error's."""
    return design.fal_p if table == "p" else design.fal_v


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

    @cached_property
    def channel_ops(self):
        # cached: the interpreter reads it for every operation of every tick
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
