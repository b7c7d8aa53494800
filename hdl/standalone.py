"""The core with today's standalone ports: its own tick timer, ``valid`` and ``tick`` out.

:class:`hdl.core.AdrcCore` computes one tick per ``tick`` strobe and has no timer (the board
owns the control period). :class:`AdrcStandalone` adds the timer for a design that is only the
core: ``make rtl``'s default top (module ``adrc_core``), the cocotb benches and the native
Verilator harness.
"""

from amaranth.hdl import Module, Mux, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from gen.checks import check_int
from gen.config import ConfigError
from hdl._validating import validating

from .core import AdrcCore, core_signature

__all__ = ["AdrcStandalone"]


def standalone_signature(cfg, design, runtime_gains=False):
    """The core's ports with ``tick`` as an output and ``done`` named ``valid``."""
    members = {}
    for name, member in core_signature(cfg, design, runtime_gains).members.items():
        if name in ("tick", "done", "busy", "overrun"):
            continue
        members[name] = member
    members["valid"] = Out(1)
    members["tick"] = Out(1)
    members["overrun"] = Out(1)
    return wiring.Signature(members)


class AdrcStandalone(wiring.Component):
    """:class:`~hdl.core.AdrcCore` with a tick timer of ``tick_divider`` cycles.

    Parameters
    ----------
    cfg : AdrcConfig
    tick_divider : int or None
        Clock cycles per control tick; ``None`` uses ``cfg.tick_cycles`` (2,400 at 50 MHz and
        48 us). A shorter divider only speeds simulation up: the per-tick outputs do not depend
        on it. It must leave room for the computation: ``latency + 2 <= tick_divider``.
    design, runtime_gains, sched, read_ports, ucode
        Passed to :class:`~hdl.core.AdrcCore`.

    Ports
    -----
    The core's, except: ``tick`` is an output (one-cycle strobe on the cycle the sensors are
    latched), ``valid`` (the core's ``done``) a one-cycle strobe when all outputs hold the
    tick's values; ``overrun`` stays 0 with an admissible divider.

    Members
    -------
    core, tick_divider, latency_cycles
    """

    def __init__(self, cfg, tick_divider=None, **core_args):
        core = AdrcCore(cfg, **core_args)
        with validating(self, [core]):
            if tick_divider is None:
                tick_divider = cfg.tick_cycles
            check_int("tick_divider", tick_divider, core.latency_cycles + 2, 1 << 24,
                      note=f"the computation takes {core.latency_cycles} cycles",
                      error=ConfigError)
        self._core = core
        self._tick_divider = tick_divider
        super().__init__(standalone_signature(cfg, core.design, core.runtime_gains))

    core = property(lambda self: self._core)
    cfg = property(lambda self: self._core.cfg)
    design = property(lambda self: self._core.design)
    tick_divider = property(lambda self: self._tick_divider)
    latency_cycles = property(lambda self: self._core.latency_cycles)
    runtime_gains = property(lambda self: self._core.runtime_gains)

    def elaborate(self, platform):
        m = Module()
        m.submodules.core = core = self._core
        T = self._tick_divider
        div = Signal(range(T), init=T - 1)
        tick = Signal()
        m.d.comb += tick.eq(div == 0)
        m.d.sync += div.eq(Mux(tick, T - 1, div - 1))
        m.d.comb += [core.tick.eq(tick), self.tick.eq(tick), self.valid.eq(core.done),
                     self.overrun.eq(core.overrun)]
        for name, member in self.signature.members.items():
            if name in ("tick", "valid", "overrun"):
                continue
            if member.flow == In:
                m.d.comb += getattr(core, name).eq(getattr(self, name))
            else:
                m.d.comb += getattr(self, name).eq(getattr(core, name))
        return m
