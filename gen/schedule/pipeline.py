"""The core's pipeline as cycle offsets (:class:`Pipeline`), its two pipelines and the
schedule policy (how hard the scheduler searches for each)."""

from dataclasses import dataclass

from ..checks import check_bool, check_int
from .isa import Kind

__all__ = ["Pipeline", "DEFAULT_PIPELINE", "SLOW_FABRIC_PIPELINE", "SCHEDULE_TRIES"]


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
        for name in ("mul_stages", "shift_stages", "a_stages", "clamp_stages"):
            check_int(name, getattr(self, name), 1, 2)
        for name in ("early_controls", "rf_bypass"):
            check_bool(name, getattr(self, name))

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
