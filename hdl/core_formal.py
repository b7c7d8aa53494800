"""Formal specs of the ADRC core (:class:`hdl.core.AdrcCore`), run by :mod:`hdl.formal`.

The specs see the core through its ports and its observation hook (:meth:`AdrcCore.observe`,
a :class:`~hdl.core.CoreProbe`: the write-back stage's operands, X, sum and value, aligned to
the cycle of the write-back). Everything about the program comes from :mod:`gen`: the
operations, their shifts and clamp bounds, the register-file slot formats
(``core.schedule.program``) and the latency (``core.latency_cycles``, from the schedule), so
the specs follow a change of the core's internals or of its schedule.

Inputs: ``tick``, ``start``, every ``sensor_<i>`` and ``target_<i>`` free (``AnySeq``), and with
run-time gains ``gain_write``, ``gain_index`` and ``gain_value`` free too: any coefficient-port
value (``2**coef_bits - 1`` at most) at any time. That contains the gains constant over a run
(``AnyConst``) and the ranges the formats were sized for (the designed gains), and every gain
outside them.

**No silent overflow** (``check="writeback"``, k-induction). At every write-back, with ``R``
the rounding shift of X (``floor(X / 2**shift + 1/2)``, negated for ``r_neg``) and the exact
sum ``S = A + R`` computed here in a width no sum can reach:

* the core's accumulator holds ``S`` exactly (nothing wrapped in the shift or the add);
* the value written is ``clamp(S, lo, hi)`` with the operation's bounds: ``S`` itself when it
  lies inside them, else the bound it passed (saturated, never wrapped);
* the value written lies inside its register-file slot's format (a fal() word: inside the
  data port too, below its flag bit);
* every output port lies inside its operation's bounds at all times;
* the coefficient of every multiply lies inside its range (a run-time gain: the port's; else
  the constant, or the largest entry of its table), and ``1/tf`` inside the tf table's range.

The decomposition that closes. The proof is a k-induction over the whole core (register file
and all), but with two things cut so that it does not need a tick's worth of steps:

1. *The operands.* Values read from the register file are **assumed** inside their slots'
   formats (the B word of every operation, the A word where it is added). That is the
   invariant "every stored word is inside its slot's format", which the assertions above
   prove for every write: a trace on which a read first breaks the assumption would read a
   word written earlier on it, inside its format by the assertion at that earlier step, or
   the reset value 0, inside every format. So the assumption holds on every trace.
2. *The product.* The multiplier's output is cut free (Yosys ``cutpoint``: a new value every
   cycle) and **assumed** inside ``[min(c_max lo_D, 0), max(c_max hi_D, 0)]``, negated
   symmetrically for a fal() sign, with ``c_max`` the coefficient's bound (asserted above) and
   ``[lo_D, hi_D]`` the B slot's format (assumed above). That is what an exact product of
   operands in those ranges is (Amaranth's ``*`` is as wide as both factors, and the data
   port as wide as every B slot: ``gen.schedule.build_program`` checks it), and it frees the
   solver from a multiplier. The product's correctness is the bit-exact equality's business
   (IntModel against the RTL), not this proof's.

With both, the write-back stage's state is a function of the last pipeline-depth cycles, so the
induction closes within :data:`PROVE_DEPTH` (where it closes: docs/measurements-engine.md; the
pipeline is 8 stages). Inputs and gains are free as above, so the proof holds for every gain
value the port can carry: for gains outside the ranges the formats were sized for, the values
saturate at their bounds and never wrap (the accumulator was sized for any port value); within
them it is the same statement. Without run-time gains (``runtime_gains=False``) the same proof
holds for the designed constants, whose accumulators are narrower (:data:`hdl.formal.CHECKS`
runs both).

**Timing** (``check="timing"``, a bounded check from reset over two ticks back to back and a
margin, :func:`timing_depth`): with ``latency = core.latency_cycles`` (from the schedule),

* ``done`` is high exactly ``latency`` cycles after each accepted tick (``tick & ~busy``), and
  ``busy`` exactly in between;
* a tick while ``busy`` is refused: it moves neither ``done`` nor ``busy`` (the first
  property) and ``overrun`` is high from the next cycle on; ``overrun`` is sticky and never
  rises without one.

Bounded, not k-induction: the spec counts cycles from an accepting edge, which only a trace
from reset ties to the core's program counter (the hook does not expose it, so that the core's
internals can change). The trace contains a tick in the cycle right after ``done`` and refused
ticks at every offset.

**Idle** (``check="idle"``, k-induction): between ``done`` and the next accepted tick the
register file is not written (its write enable is low, as is every write-back) and no output
port nor ``moving`` changes: tick spacing cannot change the results. It closes because every
write-back is a pipeline-depth delay of an issue, and no operation issues while not busy.

**Inputs** (``check="inputs"``, a bounded check from reset over one whole tick and a margin,
:func:`cover_depth`): the coefficient every gain operation uses is the value the spec's own
copy of the gain port held at the tick's accepting edge, with gain writes at any cycle (a gain
write never takes effect inside a tick); and every operation that reads a sensor sample uses
the one on the port at the accepting edge (a refused tick latches nothing). Bounded for the
reason of the timing check (the spec's copies are tied to the core's registers only by a trace
from reset). Targets are not covered here (they latch at a start, applied at the next tick;
the bit-exact tests check them).

All checks cut the multiplier (:data:`SBY_SCRIPT`); its value matters to none but the
write-back check, which assumes its range. The timing check also cuts every memory (the
register file and the ROMs, :data:`TIMING_SBY_SCRIPT`): the sequencer's timing never depends
on data, so free data only adds behaviours (the check stays sound) and the solver carries no
datapath state (docs/measurements-engine.md). The inputs check cuts every memory but the
microcode (:data:`INPUTS_SBY_SCRIPT`): free data again only adds behaviours, so a PASS holds
for the real core; the microcode stays, because its words select each operation's sources,
and the gain registers and sensor latches the check watches are registers, not memories.

Parameters: the simulation preset, ``channels = 2`` (:data:`CHANNELS`): the smallest count that
exercises the channel interleaving of the pipeline, the register-file addressing by channel and
the fold of the largest displacement over channels into the tf segment; every operation of the
program runs per channel, so one more channel adds no operation. Run-time gains on (the
board's option that widens the accumulator for any port value); the fixed-gain build
(:data:`FIXED_GAINS`) is checked too.
"""

from amaranth import Array, Elaboratable, Fragment, Module, Mux, Signal, signed
from amaranth.asserts import AnySeq
from amaranth.hdl import Assert, Assume, Cover

from gen.checks import check_one_of
from gen.config import preset
from gen.schedule import (
    SLOW_FABRIC_PIPELINE,
    Constant,
    Ext,
    Gain,
    Gamma,
    InvTf,
    Kind,
    Rf,
    Slope,
    XMode,
    latency_cycles_for,
)
from hdl._validating import validating

from .core import GAIN_NAMES, OUTPUT_KEYS, AdrcCore

__all__ = ["CHANNELS", "PRESET", "CHECKS", "PROVE_DEPTH", "TIMING_MARGIN_CYCLES",
           "CORE_PATH", "SBY_SCRIPT", "TIMING_SBY_SCRIPT", "INPUTS_SBY_SCRIPT", "core_latency",
           "timing_depth",
           "cover_depth", "COVER_PARTS", "DATAPATH_COVER_DEPTH", "CoreSpec", "CoreCover",
           "slow_fabric_core", "SLOW_FABRIC_PIPELINE"]

PRESET = "simulation"
CHANNELS = 2
CHECKS = ("writeback", "timing", "idle", "inputs")
#: k of the write-back and idle k-inductions: the pipeline is 8 stages deep, and k leaves a
#: margin over the depth at which the write-back closes (docs/measurements-engine.md), so
#: that one more stage still closes.
PROVE_DEPTH = 12
#: The parts of :class:`CoreCover`.
COVER_PARTS = ("all", "datapath", "sequencer")
#: Steps of the write-back covers (``CoreCover(part="datapath")``): the first write-backs of
#: a tick from reset come 8 cycles after it (the steps at which the covers are reached:
#: docs/measurements-engine.md).
DATAPATH_COVER_DEPTH = 16
#: Margin of the timing check beyond two ticks back to back.
TIMING_MARGIN_CYCLES = 6
#: The engine's module in the spec's hierarchy (``hdl.formal`` puts the spec in ``top``, the
#: core holds the engine: the multiplier, the register file and the sequencer live there).
CORE_PATH = "top.spec.core.engine"


#: Yosys commands after ``prep`` (:func:`hdl.formal.run`): the multiplier's product is cut
#: free (a new value each cycle; the specs assume it inside the range the operands and the
#: coefficient port allow, see the module docstring), and the ROMs become constant logic (an
#: unwritten memory is still state to smtbmc, so free at the start of an induction step).
SBY_SCRIPT = (f"cutpoint {CORE_PATH}/t:$mul", "memory_map -rom-only", "opt_clean")
#: The timing check's commands: the multiplier and every memory's read data cut free (see the
#: module docstring).
TIMING_SBY_SCRIPT = (f"cutpoint {CORE_PATH}/t:$mul", f"cutpoint {CORE_PATH}/t:$mem_v2",
                     "opt_clean")
#: The inputs check's commands: the multiplier and the read data of every memory but the
#: microcode (the register file, the fal() ROMs, the cycloid table) cut free; the microcode
#: ROM becomes constant logic as in :data:`SBY_SCRIPT` (see the module docstring).
INPUTS_SBY_SCRIPT = (f"cutpoint {CORE_PATH}/t:$mul",
                     f"cutpoint {CORE_PATH}/t:$mem_v2 {CORE_PATH}/ucode %d",
                     "memory_map -rom-only", "opt_clean")
#: Each check's commands (:attr:`CoreSpec.sby_script`).
_CHECK_SBY_SCRIPT = {"timing": TIMING_SBY_SCRIPT, "inputs": INPUTS_SBY_SCRIPT}


def _config(base, channels):
    """The specs' controller: ``base`` (default the :data:`PRESET` preset's) on ``channels``."""
    return (preset(PRESET) if base is None else base).replace(channels=channels)


def core_latency(channels=CHANNELS, pipeline=None, base=None):
    """``latency_cycles`` of the specs' core (from its schedule), without building one
    (``base``: the controller, default the :data:`PRESET` preset's)."""
    return latency_cycles_for(_config(base, channels), pipeline=pipeline)


def slow_fabric_core(cfg, **core_args):
    """The core with the slow-fabric pipeline (a ``core_cls`` for :class:`CoreSpec`)."""
    return AdrcCore(cfg, pipeline=SLOW_FABRIC_PIPELINE, **core_args)


def timing_depth(latency):
    """Steps of the timing check: two ticks back to back, a third begun, and a margin."""
    return 2 * latency + TIMING_MARGIN_CYCLES


def cover_depth(latency):
    """Steps of the covers: one tick and its ``done``, an idle cycle, margin."""
    return latency + TIMING_MARGIN_CYCLES


def _in_slot_format(m, word, fmt, data_bits, flagged, name):
    """A register word inside ``fmt``; a fal() word (``flagged``): its data bits inside it,
    its flag bit free, nothing above."""
    ok = Signal(name=name)
    if flagged:
        data = word[:data_bits].as_signed()
        m.d.comb += ok.eq((data >= fmt.min_raw) & (data <= fmt.max_raw)
                          & (word[data_bits + 1:] == 0))
    else:
        m.d.comb += ok.eq((word >= fmt.min_raw) & (word <= fmt.max_raw))
    return ok


class _Harness:
    """The core with free inputs, its probe and the exact sum of the operation at write-back."""

    def __init__(self, m, core, platform):
        self.core = core
        self.probe = probe = core.observe()
        # elaborated here, not lazily: the probe's state registers exist after elaboration
        fragment = Fragment.get(core, platform)
        m.submodules.core = fragment
        cfg = core.cfg
        ops = core.schedule.program.channel_ops
        self.ops = ops
        n = cfg.channels
        inputs = [core.tick, core.start]
        inputs += [getattr(core, f"{k}_{i}") for k in ("sensor", "target") for i in range(n)]
        if core.runtime_gains:
            inputs += [core.gain_write, core.gain_index, core.gain_value]
        m.d.comb += [port.eq(AnySeq(len(port))) for port in inputs]
        self.accept = Signal()
        m.d.comb += self.accept.eq(core.tick & ~core.busy)

        # per operation: (lo, hi) and the exact sum from X and A
        self.flags = {dst for dst in (op.dst for op in ops if op.flag_out)}
        wide = len(probe.sum) + 4
        self.exact = Signal(signed(wide))
        self.lo, self.hi = Signal(signed(wide)), Signal(signed(wide))
        self.exact_clamped = Signal(signed(wide))
        x = probe.x
        with m.Switch(probe.op):
            for index, op in enumerate(ops):
                with m.Case(index):
                    if op.shift > 0:
                        r = (x + (1 << (op.shift - 1))) >> op.shift
                    else:
                        r = x << -op.shift
                    r = -r if op.r_neg else r
                    m.d.comb += [self.exact.eq(probe.a + Mux(probe.r_on, r, 0)),
                                 self.lo.eq(op.lo), self.hi.eq(op.hi)]
        m.d.comb += self.exact_clamped.eq(Mux(self.exact < self.lo, self.lo,
                                              Mux(self.exact > self.hi, self.hi, self.exact)))


class CoreSpec(Elaboratable):
    """The core with free inputs and the properties of the module docstring.

    Parameters
    ----------
    check : str
        One of :data:`CHECKS`.
    channels : int
        Channels of the :data:`PRESET` configuration.
    runtime_gains : bool
        The core's run-time gain port.
    core_cls : type
        The core class; tests pass a deliberately broken subclass.
    base : AdrcConfig or None
        The controller (its ``channels`` replaced by ``channels``); default the :data:`PRESET`
        preset's (``python -m hdl.formal --design FILE`` passes the design's).
    """

    def __init__(self, *, check, channels=CHANNELS, runtime_gains=True, core_cls=AdrcCore,
                 base=None):
        with validating(self):
            check_one_of("check", check, CHECKS)
            if check == "inputs" and not runtime_gains:
                raise ValueError("check = 'inputs' needs runtime_gains = True, not False")
            self.check = check
            self.core = core_cls(_config(base, channels), runtime_gains=runtime_gains)
        lat = self.core.latency_cycles
        self.depth = {"timing": timing_depth(lat), "inputs": cover_depth(lat)}.get(check,
                                                                               PROVE_DEPTH)
        self.sby_script = _CHECK_SBY_SCRIPT.get(check, SBY_SCRIPT)

    def elaborate(self, platform):
        m = Module()
        h = _Harness(m, self.core, platform)
        getattr(self, f"_{self.check}")(m, h)
        return m

    def _writeback(self, m, h):
        core, probe = self.core, h.probe
        cfg, d = core.cfg, core.design
        prog = core.schedule.program
        slots = prog.slots
        DB = cfg.data_bits
        # the coefficient port's bound, which the product's range below rests on: 1/tf is a
        # register loaded only from the tf table (it starts at 0)
        m.d.comb += Assert(probe.state["inv_tf"] <= max(d.inv_tf_raw),
                           "invariant: 1/tf inside the tf table's range")
        if "bypass_word" in probe.state:
            # what a bypassed read takes is the word the block RAM was written with in the
            # read's cycle (which reads take it is the schedule's: its replay test)
            m.d.comb += Assert(probe.state["bypass_word"] == probe.state["written_before"],
                               "writeback: the bypass word is the word written back a cycle "
                               "before")
        # operands read from the register file lie inside their slots' formats
        with m.If(probe.valid):
            with m.Switch(probe.op):
                for index, op in enumerate(h.ops):
                    with m.Case(index):
                        self._operation(m, h, op, slots, DB)
        # every output port inside its operation's bounds, always
        writers = {op.out: op for op in h.ops if op.out}
        for key in OUTPUT_KEYS:
            op = writers[key]
            for i in range(cfg.channels):
                port = getattr(core, f"{key}_{i}")
                m.d.comb += Assert((port >= op.lo) & (port <= op.hi),
                                   f"writeback: output {key}_{i} inside its bounds")

    def _operation(self, m, h, op, slots, DB):
        probe = h.probe
        fl = op.name
        if isinstance(op.b, Rf):
            ok = _in_slot_format(m, probe.b, slots[op.b.slot], DB, op.b.slot in h.flags,
                                 f"b_ok_{fl}")
            m.d.comb += Assume(ok)
        if isinstance(op.a, Rf):
            for slot in {op.a.slot, op.a_fin} - {None}:
                fmt = slots[slot]
                if fmt != slots[op.a.slot]:
                    raise AssertionError(f"{op.name}: a and a_fin slots differ in format")
            ok = _in_slot_format(m, probe.a, slots[op.a.slot], DB, op.a.slot in h.flags,
                                 f"a_ok_{fl}")
            with m.If(probe.r_on):
                m.d.comb += Assume(ok)
        m.d.comb += [
            Assert(probe.sum == h.exact,
                   f"writeback: {op.name} accumulator holds the exact sum"),
            Assert(probe.value == h.exact_clamped,
                   f"writeback: {op.name} stores the sum, or the bound it passed"),
        ]
        if op.kind is Kind.MAC:
            lo, hi = _product_range(op, self.core, slots)
            m.d.comb += [
                Assume((probe.x >= lo) & (probe.x <= hi)),
                Assert(probe.coef <= _coef_max(op, self.core),
                       f"writeback: {op.name} coefficient inside its range"),
            ]
        if op.dst is not None:
            fmt = slots[op.dst]
            ok = (probe.value >= fmt.min_raw) & (probe.value <= fmt.max_raw)
            if op.flag_out:
                ok = ok & (probe.value >= -(1 << (DB - 1))) & (probe.value < (1 << (DB - 1)))
            m.d.comb += Assert(ok, f"writeback: {op.name} value inside its slot's format")

    def _timing(self, m, h):
        core = self.core
        lat = core.latency_cycles
        cnt = Signal(range(lat + 2), name="since_accept")
        ran = Signal(name="accepted_once")
        with m.If(h.accept):
            m.d.sync += [cnt.eq(1), ran.eq(1)]
        with m.Elif(cnt != lat + 1):
            m.d.sync += cnt.eq(cnt + 1)
        m.d.comb += [
            Assert(core.done == (ran & (cnt == lat)),
                   "timing: done exactly latency cycles after each accepted tick"),
            Assert(core.busy == (ran & (cnt >= 1) & (cnt < lat)),
                   "timing: busy from the accepting edge until done"),
        ]
        past = _Past(m)
        refused = past(core.tick & core.busy, "refused")
        was_overrun = past(core.overrun, "was_overrun")
        started = past(Signal(init=1), "started", init=0)
        m.d.comb += [
            Assert(~(started & refused) | core.overrun, "timing: a tick while busy sets overrun"),
            Assert(~(started & was_overrun) | core.overrun, "timing: overrun is sticky"),
            Assert(~(started & core.overrun) | refused | was_overrun,
                   "timing: overrun rises only after a tick while busy"),
        ]

    def _idle(self, m, h):
        core, probe = self.core, h.probe
        past = _Past(m)
        started = past(Signal(init=1), "started", init=0)
        # from done until the next accepted tick (busy low; the accepting cycle included)
        m.d.comb += Assert(core.busy | ~(probe.valid | probe.rf_write),
                           "idle: nothing written between done and the next tick")
        idle_before = past(~core.busy & ~h.accept, "idle_before")
        watched = [core.moving] + [getattr(core, f"{k}_{i}") for k in OUTPUT_KEYS
                                   for i in range(core.cfg.channels)]
        for sig in watched:
            m.d.comb += Assert(~(started & idle_before) | (sig == past(sig, f"past_{sig.name}")),
                               f"idle: {sig.name} holds between done and the next tick")

    def _inputs(self, m, h):
        core, probe = self.core, h.probe
        d = core.design
        pending = {g: Signal(core.cfg.coef_bits, name=f"spec_pending_{g}",
                             init=getattr(d.coefs, g).raw) for g in GAIN_NAMES}
        applied = {g: Signal(core.cfg.coef_bits, name=f"spec_applied_{g}",
                             init=getattr(d.coefs, g).raw) for g in GAIN_NAMES}
        with m.If(core.gain_write):
            with m.Switch(core.gain_index):
                for index, g in enumerate(GAIN_NAMES):
                    with m.Case(index):
                        m.d.sync += pending[g].eq(core.gain_value)
        with m.If(h.accept):
            m.d.sync += [applied[g].eq(pending[g]) for g in GAIN_NAMES]
        # the sensor samples the spec saw at the last accepting edge
        n = core.cfg.channels
        ys = [Signal(core.cfg.sensor_bits, name=f"spec_y_{i}") for i in range(n)]
        with m.If(h.accept):
            m.d.sync += [ys[i].eq(getattr(core, f"sensor_{i}")) for i in range(n)]
        y_ch = Array(ys)[probe.ch]
        with m.If(probe.valid):
            with m.Switch(probe.op):
                for index, op in enumerate(h.ops):
                    checks = []
                    if isinstance(op.coef, Gain):
                        checks.append(Assert(probe.coef == applied[op.coef.name],
                                             f"inputs: {op.name} uses the {op.coef.name} of "
                                             f"its tick's accepting edge"))
                    if isinstance(op.b, Ext) and op.b.signal == "y":
                        checks.append(Assert(probe.b == (y_ch << op.b.shift),
                                             f"inputs: {op.name} uses the sample of its "
                                             f"tick's accepting edge"))
                    if isinstance(op.a, Ext) and op.a.signal == "y":
                        checks.append(Assert(~probe.r_on | (probe.a == (y_ch << op.a.shift)),
                                             f"inputs: {op.name} uses the sample of its "
                                             f"tick's accepting edge"))
                    if checks:
                        with m.Case(index):
                            m.d.comb += checks


class _Past:
    """One-cycle-delayed copies of values (``past(value, name)``)."""

    def __init__(self, m):
        self.m = m

    def __call__(self, value, name, init=0):
        reg = Signal(value.shape(), name=f"past_{name}", init=init)
        self.m.d.sync += reg.eq(value)
        return reg


def _coef_max(op, core):
    """The largest value on the coefficient port for ``op``: any port value for a run-time
    gain, else the constant or the largest entry of its table. (Restated from the design, not
    imported from ``gen.schedule``, whose private twin sizes the accumulator: the spec's bound
    should not be the sizing's own.)"""
    d = core.design
    match op.coef:
        case Gain(name=name):
            return ((1 << core.cfg.coef_bits) - 1 if core.runtime_gains
                    else getattr(d.coefs, name).raw)
        case Constant(raw=raw):
            return raw
        case InvTf():
            return max(d.inv_tf_raw)
        case Gamma():
            return max(d.cycloid_lut)
        case Slope(table=table):
            return max((d.fal_p if table == "p" else d.fal_v).slope_raw)
    raise TypeError(f"operation {op.name}: coef = {op.coef!r} is not a coefficient source")


def _product_range(op, core, slots):
    """(min, max) of a multiply's X = c * D (negated by a fal() sign) for a coefficient in
    [0, c_max] and D inside the B slot's format: the range the product can take."""
    c_max = _coef_max(op, core)
    fmt = slots[op.b.slot]
    lo, hi = min(c_max * fmt.min_raw, 0), max(c_max * fmt.max_raw, 0)
    if op.x is XMode.FLAG:
        lo, hi = -max(-lo, hi), max(-lo, hi)
    return lo, hi


def _one_of(sig, values):
    ok = 0
    for raw in sorted(set(values)):
        ok = ok | (sig == raw)
    return ok


class CoreCover(Elaboratable):
    """Covers within one tick and a half from reset: the properties of :class:`CoreSpec` are
    not vacuous. Reached: ``done``; a refused tick setting ``overrun``; a write-back whose sum
    lies inside its bounds and one above and one below them (stored as the bound); an idle
    cycle after ``done`` (outputs held); a gain written while busy, used by no operation of
    that tick, and the tick done.

    ``part`` (one of :data:`COVER_PARTS`) selects them: ``"all"`` (``make formal``'s
    ``core_cover``, every cover in one run at :func:`cover_depth`, minutes, the datapath
    carried through all its steps); ``"datapath"``, the three write-back covers, at
    :data:`DATAPATH_COVER_DEPTH` steps with the same script as ``"all"``; ``"sequencer"``, the
    others, at :func:`cover_depth` with the timing check's cuts (:data:`TIMING_SBY_SCRIPT`).
    The cuts free only the multiplier's and the memories' read data, and those covers watch
    ``done``, ``busy``, ``overrun`` and the inputs, which the core drives from its program
    counter, the tick and constants alone: no cut value reaches them, so each is reached under
    the cuts exactly when it is reached without them (and ``done`` is still not reached before
    ``latency_cycles``: ``tests/hdl/test_core_formal.py``).
    """

    def __init__(self, *, channels=CHANNELS, runtime_gains=True, part="all", core_cls=AdrcCore,
                 base=None):
        with validating(self):
            check_one_of("part", part, COVER_PARTS)
            self.part = part
            self.core = core_cls(_config(base, channels), runtime_gains=runtime_gains)
        self.depth = (DATAPATH_COVER_DEPTH if part == "datapath"
                      else cover_depth(self.core.latency_cycles))
        self.sby_script = TIMING_SBY_SCRIPT if part == "sequencer" else SBY_SCRIPT

    def elaborate(self, platform):
        m = Module()
        h = _Harness(m, self.core, platform)
        core, probe = self.core, h.probe
        past = _Past(m)
        if self.part != "sequencer":
            m.d.comb += [
                Cover(probe.valid & (h.exact >= h.lo) & (h.exact <= h.hi) & (h.exact != 0),
                      "cover: a write-back of a non-zero sum inside its bounds"),
                Cover(probe.valid & (h.exact > h.hi) & (probe.value == h.hi),
                      "cover: a write-back saturates at its upper bound"),
                Cover(probe.valid & (h.exact < h.lo) & (probe.value == h.lo),
                      "cover: a write-back saturates at its lower bound"),
            ]
        if self.part != "datapath":
            m.d.comb += [
                Cover(core.done, "cover: done"),
                Cover(core.overrun, "cover: a refused tick sets overrun"),
                Cover(past(core.done, "done") & ~core.busy & ~core.tick,
                      "cover: an idle cycle after done"),
            ]
            if core.runtime_gains:
                written = Signal(name="gain_written_while_busy")
                with m.If(core.gain_write & core.busy):
                    m.d.sync += written.eq(1)
                m.d.comb += Cover(written & core.done, "cover: a gain written inside a tick")
        return m
