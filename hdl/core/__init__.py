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
written from the stream, so the two have the same timing). The output registers are a sizeable part
of :class:`AdrcCore`'s area (``make area``), so a design that needs only some outputs takes the
engine.

The room's modules (entered through this door): :mod:`~hdl.core.engine` (the components, their
signatures, the build context that reads the pipeline once), :mod:`~hdl.core.control` (the
sequencer and the microcode), :mod:`~hdl.core.datapath` (operand fetch to the adder),
:mod:`~hdl.core.writeback` (clamp, write-back, output stream, tf-segment fold, probe) and
:mod:`~hdl.core.common` (the helpers they share).
"""

from .common import later_reg
from .engine import (
    GAIN_NAMES,
    OUTPUT_KEYS,
    AdrcCore,
    AdrcEngine,
    CoreProbe,
    core_signature,
    engine_signature,
    output_shapes,
)

__all__ = ["AdrcCore", "AdrcEngine", "CoreProbe", "core_signature", "engine_signature",
           "output_shapes", "GAIN_NAMES", "OUTPUT_KEYS", "later_reg"]
