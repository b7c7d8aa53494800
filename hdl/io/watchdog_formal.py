"""Formal specs of the sensor watchdog (:class:`hdl.io.watchdog.Watchdog`), run by
:mod:`hdl.formal`.

Samples, ``sample_valid``, ``tick`` and ``clear`` are all free (``AnySeq``): any sample values,
any spacing of ticks and samples, clears at any time. The spec restates the two fault
conditions from the watchdog's docstring in its own terms, per channel ``i``:

* **range**: ``sample_valid[i]`` with a sample outside ``[min_counts, max_counts]``, or
  ``disturbance_valid`` with ``|disturbance[i]| > disturbance_limit`` (the disturbance check,
  an instantaneous check like the range one: its own fault bit DISTURBANCE, the same channel
  bits, the same latching and clear rules);
* **stale**: ``ticks_since[i] == max_missed_ticks + 1``, where ``ticks_since`` counts the
  ``tick`` strobes since the channel's last sample (a sample in a tick's cycle belongs to the
  period that tick ends, so it restarts the count at 1; ``clear`` restarts it at 1 too, as if a
  sample had just come). This is a count of ticks, not the watchdog's seen-flag and
  missed-period counter, so the two formulations check each other.

Properties (``WatchdogSpec``, k-induction), with ``expected`` = the
:class:`~hdl.io.link_format.Fault` bits of the conditions present in a cycle (SENSOR_STALE,
SENSOR_RANGE, bit ``8 + i`` for each channel involved) and ``expected_range`` its range part:

* **reaction, N = 1**: every bit a cycle must latch is set in ``faults`` one cycle later, and
  ``safe`` is high: all of ``expected``, or in a cycle with ``clear`` its range part
  ``expected_range`` (the clear restarts the stale count, so a stale condition ends there).
  For a stale sensor that is 2 cycles after the ``tick`` strobe that ends the
  ``max_missed_ticks``-th empty period (the count reaches its limit at that tick's clock edge);
* **latched**: no ``faults`` bit falls unless ``clear`` was high the cycle before;
* **clear**: the cycle after ``clear``, ``faults`` is exactly ``expected_range`` of the clear's
  cycle: what was latched before is gone, a bad sample in the very cycle of the clear is
  latched (before the fix of issue 11 a clear won over it and the fault was lost; the test
  ``test_clear_property_catches_a_clear_that_wins_over_a_new_fault`` keeps that version
  failing);
* **no false alarm**: a ``faults`` bit rises only if it was ``expected`` the cycle before;
* ``safe`` is high exactly while some fault is latched.

The induction needs invariants tying the watchdog's per-channel ``seen_i``/``missed_i`` to
``ticks_since`` (read by name, as in :mod:`hdl.io.link_formal`): ``seen_i`` is
``ticks_since == 0``; otherwise ``missed_i == ticks_since - 1``; and a channel whose missed
counter sits at its limit after a newer sample has its stale fault latched.

Parameters: the board's (:class:`hdl.board.BoardTop`): 3 channels, 16-bit samples, valid range
1..65 534, ``max_missed_ticks = 2``, a 33-bit disturbance (the width of the simulation preset's
z3) with a limit of 2**20. The channels are copies of one loop body combined by OR, and the
limits are constants compared with, so other values change no structure; the registry of
:mod:`hdl.formal` repeats the proof at the largest parameters the watchdog accepts
(``watchdog_limits``: 8 channels, 24-bit samples, ``max_missed_ticks = 255``; the disturbance
as above).
"""

from amaranth import Cat, Elaboratable, Fragment, Module, Mux, Signal
from amaranth.asserts import AnySeq
from amaranth.hdl import Assert, Cover

from hdl._validating import validating

from .link_format import Fault
from .watchdog import CHANNEL_BITS_OFFSET, Watchdog

__all__ = ["CHANNELS", "SAMPLE_BITS", "MIN_COUNTS", "MAX_COUNTS", "MAX_MISSED_TICKS",
           "DISTURBANCE_BITS", "DISTURBANCE_LIMIT",
           "REACTION_CYCLES", "PROVE_DEPTH", "COVER_DEPTH", "watchdog_internals",
           "WatchdogSpec", "WatchdogCover"]

CHANNELS = 3
SAMPLE_BITS = 16
MIN_COUNTS = 1
MAX_COUNTS = 65534
MAX_MISSED_TICKS = 2
DISTURBANCE_BITS = 33
DISTURBANCE_LIMIT = 1 << 20
#: N: cycles from a fault condition to ``safe`` and its fault bits (the spec's one-cycle-delayed
#: copies state it).
REACTION_CYCLES = 1
#: k of the k-induction. With the invariants the properties are 1-inductive (measured: they
#: close at k = 1); run at 2 so that a change needing one more step still closes.
PROVE_DEPTH = 2
#: A stale fault from reset (2 empty periods: ticks at steps 0 and 1, latched at step 3), a
#: clear, and a range fault after it: about 6 steps; 10 for margin.
COVER_DEPTH = 10


def watchdog_internals(watchdog, platform=None):
    """Elaborate ``watchdog``; return its fragment and its ``seen_i``/``missed_i`` registers."""
    fragment = Fragment.get(watchdog, platform)
    lhs = {}
    for statement in fragment.statements.get("sync", ()):
        for sig in statement._lhs_signals():
            lhs.setdefault(sig.name, sig)
    seen = [lhs[f"seen_{i}"] for i in range(watchdog.channels)]
    missed = [lhs[f"missed_{i}"] for i in range(watchdog.channels)]
    return fragment, seen, missed


class _Harness:
    """The watchdog with free inputs, the spec's conditions and one-cycle-delayed copies."""

    def __init__(self, m, watchdog, platform):
        self.dut = dut = watchdog
        fragment, seen, missed = watchdog_internals(watchdog, platform)
        m.submodules.watchdog = fragment
        n = dut.channels
        limit = dut.max_missed_ticks
        m.d.comb += [dut.samples.eq(AnySeq(len(dut.samples.as_value()))),
                     dut.sample_valid.eq(AnySeq(n)), dut.tick.eq(AnySeq(1)),
                     dut.clear.eq(AnySeq(1))]
        self.dist_bad = Signal(n)
        if dut.disturbance_bits:
            m.d.comb += [dut.disturbance.eq(AnySeq(len(dut.disturbance.as_value()))),
                         dut.disturbance_valid.eq(AnySeq(1))]
            for i in range(n):
                z = dut.disturbance[i]
                m.d.comb += self.dist_bad[i].eq(dut.disturbance_valid
                                                & ((z > dut.disturbance_limit)
                                                   | (z < -dut.disturbance_limit)))

        self.range_bad = Signal(n)
        self.stale = Signal(n)
        self.ticks_since = []
        for i in range(n):
            since = Signal(range(limit + 2), init=1, name=f"ticks_since_{i}")
            self.ticks_since.append(since)
            valid = dut.sample_valid[i]
            with m.If(dut.clear | (dut.tick & valid)):
                m.d.sync += since.eq(1)
            with m.Elif(dut.tick):
                with m.If(since != limit + 1):
                    m.d.sync += since.eq(since + 1)
            with m.Elif(valid):
                m.d.sync += since.eq(0)
            sample = dut.samples[i]
            m.d.comb += [
                self.range_bad[i].eq(valid & ((sample < dut.min_counts)
                                              | (sample > dut.max_counts))),
                self.stale[i].eq(since == limit + 1),
            ]
            # Invariants (see the module docstring).
            stale_bits = int(Fault.SENSOR_STALE) | (1 << (CHANNEL_BITS_OFFSET + i))
            m.d.comb += [
                Assert(since <= limit + 1, f"invariant {i}: ticks_since in range"),
                Assert(seen[i] == (since == 0), f"invariant {i}: seen is a sample this period"),
                Assert((since == 0) | (missed[i] == since - 1),
                       f"invariant {i}: missed is ticks_since - 1"),
                Assert(missed[i] <= limit, f"invariant {i}: missed in range"),
                Assert(~((since == 0) & (missed[i] == limit))
                       | ((dut.faults & stale_bits) == stale_bits),
                       f"invariant {i}: stale at the limit is latched"),
            ]

        self.expected_range = Signal(16)
        self.expected = Signal(16)
        # The bits this cycle must latch: a clear keeps only the range conditions.
        self.due = Signal(16)
        m.d.comb += [
            self.expected_range.eq((self.range_bad.any() * int(Fault.SENSOR_RANGE))
                                   | (self.dist_bad.any() * int(Fault.DISTURBANCE))
                                   | ((self.range_bad | self.dist_bad) << CHANNEL_BITS_OFFSET)),
            self.expected.eq(self.expected_range
                             | (self.stale.any() * int(Fault.SENSOR_STALE))
                             | (self.stale << CHANNEL_BITS_OFFSET)),
            self.due.eq(Mux(dut.clear, self.expected_range, self.expected)),
        ]

        self.past_valid = Signal()
        self.past_clear = Signal()
        self.past_faults = Signal(16)
        self.past_expected = Signal(16)
        self.past_expected_range = Signal(16)
        self.past_due = Signal(16)
        self.past_safe = Signal()
        m.d.sync += [self.past_valid.eq(1), self.past_clear.eq(dut.clear),
                     self.past_faults.eq(dut.faults), self.past_expected.eq(self.expected),
                     self.past_expected_range.eq(self.expected_range),
                     self.past_due.eq(self.due), self.past_safe.eq(dut.safe)]


class WatchdogSpec(Elaboratable):
    """The watchdog with free inputs and the properties of the module docstring.

    Parameters
    ----------
    watchdog_cls : type
        The watchdog class; tests pass a deliberately broken subclass.
    channels, sample_bits, min_counts, max_counts, max_missed_ticks : int
        The watchdog's parameters (:class:`~hdl.io.watchdog.Watchdog` validates them).
    """

    def __init__(self, *, watchdog_cls=Watchdog, channels=CHANNELS, sample_bits=SAMPLE_BITS,
                 min_counts=MIN_COUNTS, max_counts=MAX_COUNTS,
                 max_missed_ticks=MAX_MISSED_TICKS, disturbance_bits=DISTURBANCE_BITS,
                 disturbance_limit=DISTURBANCE_LIMIT):
        with validating(self):
            self.dut = watchdog_cls(channels=channels, sample_bits=sample_bits,
                                    min_counts=min_counts, max_counts=max_counts,
                                    max_missed_ticks=max_missed_ticks,
                                    disturbance_bits=disturbance_bits,
                                    disturbance_limit=disturbance_limit)

    def elaborate(self, platform):
        m = Module()
        h = _Harness(m, self.dut, platform)
        faults = self.dut.faults
        running = h.past_valid & ~h.past_clear
        m.d.comb += [
            Assert(~h.past_valid | ((faults & h.past_due) == h.past_due),
                   "reaction: expected fault bits set 1 cycle after the condition"),
            Assert(~h.past_valid | (h.past_due == 0) | self.dut.safe,
                   "reaction: safe 1 cycle after the condition"),
            Assert(~running | ((faults & h.past_faults) == h.past_faults),
                   "latched: no fault bit falls without clear"),
            Assert(~(h.past_valid & h.past_clear) | (faults == h.past_expected_range),
                   "clear: faults are exactly the range conditions of the clear's cycle"),
            Assert(~h.past_valid | ((faults & ~(h.past_faults | h.past_expected)) == 0),
                   "no false alarm: a fault bit rises only after its condition"),
            Assert(self.dut.safe == (faults != 0), "safe: high exactly while a fault is latched"),
        ]
        return m


class WatchdogCover(Elaboratable):
    """Covers: a range, a stale and a disturbance fault latch ``safe``, ``clear`` releases it,
    a fault latches again after a clear, and a bad sample in the cycle of a clear is latched
    (the properties of :class:`WatchdogSpec` are not vacuous)."""

    def __init__(self, **params):
        with validating(self):
            self.dut = Watchdog(**{"channels": CHANNELS, "sample_bits": SAMPLE_BITS,
                                   "min_counts": MIN_COUNTS, "max_counts": MAX_COUNTS,
                                   "max_missed_ticks": MAX_MISSED_TICKS,
                                   "disturbance_bits": DISTURBANCE_BITS,
                                   "disturbance_limit": DISTURBANCE_LIMIT, **params})

    def elaborate(self, platform):
        m = Module()
        h = _Harness(m, self.dut, platform)
        faults = self.dut.faults
        released = Signal()
        with m.If(h.past_safe & h.past_clear & ~self.dut.safe):
            m.d.sync += released.eq(1)
        rose = h.past_valid & ~h.past_safe & self.dut.safe
        m.d.comb += [
            Cover(rose & ((faults & int(Fault.SENSOR_RANGE)) != 0), "cover: range fault"),
            Cover(rose & ((faults & int(Fault.SENSOR_STALE)) != 0), "cover: stale fault"),
            Cover(rose & ((faults & int(Fault.DISTURBANCE)) != 0), "cover: disturbance fault"),
            Cover(rose & Cat(*(faults[CHANNEL_BITS_OFFSET + i]
                               for i in range(self.dut.channels))).all(),
                  "cover: every channel flagged at once"),
            Cover(h.past_valid & h.past_safe & h.past_clear & ~self.dut.safe,
                  "cover: clear releases safe"),
            Cover(released & rose, "cover: latches again after a clear"),
            Cover(h.past_valid & h.past_safe & h.past_clear
                  & ((faults & int(Fault.SENSOR_RANGE)) != 0),
                  "cover: a bad sample in the cycle of a clear is latched"),
        ]
        return m
