"""Sensor watchdog: drive the bridges to 0 V and flag a fault when the sensor data goes bad.

Three conditions are checked, per channel:

* **stale** - no sample arrived between ``max_missed_ticks`` consecutive ``tick`` strobes (the
  board top strobes ``tick`` once per control period, just before it starts the next
  conversion, so a healthy sensor delivers exactly one sample between two ticks);
* **range** - a sample outside ``[min_counts, max_counts]``: an optical sensor that loses its
  beam, or an ADC whose data line is open, reads at (or near) a rail;
* **disturbance** (with ``disturbance_bits > 0``) - the core's disturbance estimate (the
  observer's z3, checked at each ``disturbance_valid``, the core's ``done``) beyond
  ``+-disturbance_limit``: the loop no longer behaves like the plant the controller was
  designed for (an open coil or a stuck sensor drive z3 to ``-b u`` at the voltage limit; the
  board derives the limit, :class:`hdl.board.BoardTop`).

Range and disturbance are checks of one value at one instant ("range conditions" below); stale
is a count over periods.

Faults are latched (:class:`~hdl.io.link_format.Fault` bits, bits 8+ flag the channels) until
``clear``. On ``clear`` the faults become exactly the range conditions of that cycle: a bad
sample in the very cycle of the clear is latched, not lost (a clear has no priority over a new
fault). The stale count restarts at the clear, as if a sample had just come, so a sensor that
stays silent latches its stale fault again after ``max_missed_ticks`` empty periods.

While any fault is latched ``safe`` is high: the board top then forces every PWM code to 0 (0 V
mean coil voltage: the bridge stays enabled and brakes the coil through its back-EMF instead of
letting the current freewheel into the supply) and refuses START.
"""

from amaranth import Module, Signal, signed
from amaranth.lib import data, wiring
from amaranth.lib.wiring import In, Out

from gen.checks import check_int
from hdl._validating import validating

from .link_format import Fault

__all__ = ["Watchdog"]

CHANNEL_BITS_OFFSET = 8


class Watchdog(wiring.Component):
    """Stale- and range-checks of the sensor samples with latched faults.

    Parameters
    ----------
    channels : int
        1 to 8.
    sample_bits : int
        Width of a sample, 1 to 24.
    min_counts, max_counts : int
        Valid sample range, ``0 <= min_counts <= max_counts < 2**sample_bits``.
    max_missed_ticks : int
        Ticks in a row without a sample that make a stale fault, 1 to 255.
    disturbance_bits : int
        Width of the signed disturbance inputs, 0 (no disturbance check) to 48.
    disturbance_limit : int
        Largest magnitude of a good disturbance value (raw), 1 to ``2**(disturbance_bits - 1)
        - 1``.

    Members
    -------
    samples : In(data.ArrayLayout(sample_bits, channels))
    sample_valid : In(channels)
        Channel ``i``'s sample is new this cycle.
    tick : In(1)
        Check point of the stale test, once per control period.
    clear : In(1)
        Clear the latched faults and the missed-tick counters; a range fault of the same cycle
        is latched (see above).
    faults : Out(16)
        Latched :class:`~hdl.io.link_format.Fault` bits; bit ``8 + i``: channel ``i`` faulted.
    safe : Out(1)
        Any fault latched: drive 0 V.
    disturbance : In(data.ArrayLayout(signed(disturbance_bits), channels));
    disturbance_valid : In(1)
        Only with ``disturbance_bits > 0``: the values and the strobe they are checked at.
    """

    def __init__(self, *, channels=1, sample_bits=16, min_counts=1, max_counts=65534,
                 max_missed_ticks=2, disturbance_bits=0, disturbance_limit=1):
        with validating(self):
            check_int("channels", channels, 1, 8)
            check_int("sample_bits", sample_bits, 1, 24)
            check_int("max_counts", max_counts, 0, (1 << sample_bits) - 1)
            check_int("min_counts", min_counts, 0, max_counts)
            check_int("max_missed_ticks", max_missed_ticks, 1, 255)
            check_int("disturbance_bits", disturbance_bits, 0, 48)
            if disturbance_bits:
                check_int("disturbance_limit", disturbance_limit, 1,
                          (1 << (disturbance_bits - 1)) - 1)
        self._channels = channels
        self._min = min_counts
        self._max = max_counts
        self._max_missed = max_missed_ticks
        self._dist_bits = disturbance_bits
        self._dist_limit = disturbance_limit
        members = {
            "samples": In(data.ArrayLayout(sample_bits, channels)),
            "sample_valid": In(channels),
            "tick": In(1),
            "clear": In(1),
            "faults": Out(16),
            "safe": Out(1),
        }
        if disturbance_bits:
            members["disturbance"] = In(data.ArrayLayout(signed(disturbance_bits), channels))
            members["disturbance_valid"] = In(1)
        super().__init__(members)

    channels = property(lambda self: self._channels)
    min_counts = property(lambda self: self._min)
    max_counts = property(lambda self: self._max)
    max_missed_ticks = property(lambda self: self._max_missed)
    disturbance_bits = property(lambda self: self._dist_bits)
    disturbance_limit = property(lambda self: self._dist_limit)

    def elaborate(self, platform):
        m = Module()
        stale = Signal(self._channels)
        bad = Signal(self._channels)
        for i in range(self._channels):
            seen = Signal(name=f"seen_{i}")
            missed = Signal(range(self._max_missed + 1), name=f"missed_{i}")
            valid = self.sample_valid[i]
            sample = self.samples[i]
            # A sample in the same cycle as the tick counts for the period that ends there.
            with m.If(self.clear):
                m.d.sync += [seen.eq(0), missed.eq(0)]
            with m.Elif(self.tick):
                m.d.sync += seen.eq(0)
                with m.If(seen | valid):
                    m.d.sync += missed.eq(0)
                with m.Elif(missed != self._max_missed):
                    m.d.sync += missed.eq(missed + 1)
            with m.Elif(valid):
                m.d.sync += seen.eq(1)
            m.d.comb += [
                stale[i].eq(missed == self._max_missed),
                bad[i].eq(valid & ((sample < self._min) | (sample > self._max))),
            ]
        dist = Signal(self._channels)
        if self._dist_bits:
            for i in range(self._channels):
                z = self.disturbance[i]
                m.d.comb += dist[i].eq(self.disturbance_valid & ((z > self._dist_limit)
                                                                 | (z < -self._dist_limit)))

        range_new = Signal(16)
        stale_new = Signal(16)
        m.d.comb += [
            range_new.eq((bad.any() * int(Fault.SENSOR_RANGE))
                         | (dist.any() * int(Fault.DISTURBANCE))
                         | ((bad | dist) << CHANNEL_BITS_OFFSET)),
            stale_new.eq((stale.any() * int(Fault.SENSOR_STALE))
                         | (stale << CHANNEL_BITS_OFFSET)),
        ]
        with m.If(self.clear):
            # The clear empties what was latched before, not this cycle's bad samples: were
            # they dropped, a sensor glitching at the moment the host clears would go unseen
            # (found by the formal spec, hdl.io.watchdog_formal). The stale count restarts
            # here (above), so a stale condition of this cycle is not one after it.
            m.d.sync += self.faults.eq(range_new)
        with m.Else():
            m.d.sync += self.faults.eq(self.faults | range_new | stale_new)
        m.d.comb += self.safe.eq(self.faults != 0)
        return m
