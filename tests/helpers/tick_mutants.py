"""Deliberately broken cores for the equality benches: each must fail them (a bench that only
compares the values at each ``done`` would pass them all).

``EveryOtherTickCore`` refuses every other tick without a trace (no ``overrun``: the engine
never sees the tick), as a core whose latency had grown past the tick period would, minus its
flag. ``StalledCore`` stops after its first tick (``done`` never comes again): a hang the
benches must turn into a failure within their cycle caps. ``RefusingStandalone`` (the emitted
top) does both: it refuses its second tick, then stops after its third.
"""

from amaranth.hdl import Cat, Mux, Signal

from hdl.core import AdrcCore
from hdl.standalone import AdrcStandalone

__all__ = ["EveryOtherTickCore", "StalledCore", "RefusingStandalone"]


def _gated(name, base, passed, doc):
    """A subclass of ``base`` (a core or a standalone top) whose engine, or core, sees the
    ticks whose index (from 0) ``passed(index)`` is true, of the first 8; after those, every
    other (from the 9th) if ``passed(8)``, else none. A later combinational assignment in the
    same module wins over the product's."""

    class Gated(base):
        def elaborate(self, platform):
            m = super().elaborate(platform)
            inner = self.engine if isinstance(self, AdrcCore) else self.core
            index = Signal(range(10), name="mutant_tick_index")
            with m.If(self.tick):
                m.d.sync += index.eq(Mux(index == 9, 8, index + 1))
            let_through = Signal(name="mutant_let_through")
            # a sum of compares, not an Array: Icarus never evaluates the always @* case an
            # Array becomes while its index is constant (see hdl.core._const_mux)
            m.d.comb += let_through.eq(Cat(*(index == k for k in range(10) if passed(k))).any())
            m.d.comb += inner.tick.eq(self.tick & let_through)
            return m

    Gated.__name__ = Gated.__qualname__ = name
    Gated.__doc__ = doc
    return Gated


EveryOtherTickCore = _gated("EveryOtherTickCore", AdrcCore, lambda k: k % 2 == 0,
                            "AdrcCore whose engine sees every other tick.")
StalledCore = _gated("StalledCore", AdrcCore, lambda k: k == 0,
                     "AdrcCore whose engine sees its first tick only.")
RefusingStandalone = _gated("RefusingStandalone", AdrcStandalone, lambda k: k in (0, 2),
                            "AdrcStandalone whose core sees the timer's first and third ticks "
                            "only: one tick refused without a trace, then a stall.")
