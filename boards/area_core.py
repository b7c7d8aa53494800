"""``make area``: open-tool area estimate of the core (and Fmax on an iCE40).

Emits the core for a preset, runs :func:`boards.area_flow.estimate_intel` (EP4CE22 counts from
Yosys's max10/cycloneive runs) and :func:`boards.area_flow.ice40_fmax` (place and route on an
iCE40 HX8K), and writes ``build/reports/area.md`` and ``area.json``.

The core measured is :class:`hdl.core.AdrcCore` itself (``tick`` in, no timer). No iCE40
package has pads for its ~400 port bits, so place and route uses :class:`PadWrapper`: the inputs
arrive through a serial shift register and every output bit is captured on ``done`` into a
shift register read out on one pin. Nothing of the core can be
optimised away, and the wrapper adds one register per port bit (reported separately, as it is
not part of the core).
"""

import argparse
import pathlib
import time

from amaranth.back import verilog
from amaranth.hdl import Cat, Module, Shape, Signal
from amaranth.lib import wiring
from amaranth.lib.wiring import Flow, In, Out

from boards.area_flow import estimate_intel, ice40_fmax, write_area_report
from gen.config import PRESETS, preset
from hdl.core import AdrcCore
from hdl.emit import emit

__all__ = ["PadWrapper", "main"]


class PadWrapper(wiring.Component):
    """The core behind a 1-bit serial input and a 1-bit serial output (for pad-limited P&R)."""

    sin: In(1)
    sout: Out(1)

    def __init__(self, cfg):
        self._core = AdrcCore(cfg)
        super().__init__()

    def elaborate(self, platform):
        m = Module()
        m.submodules.core = core = self._core
        ins = [(n, mem) for n, mem in core.signature.members.items() if mem.flow == Flow.In]
        outs = [getattr(core, n) for n, mem in core.signature.members.items()
                if mem.flow == Flow.Out]
        width_in = sum(Shape.cast(mem.shape).width for _, mem in ins)
        sreg_in = Signal(width_in)
        m.d.sync += sreg_in.eq(Cat(self.sin, sreg_in[:-1]))
        pos = 0
        for n, mem in ins:
            w = Shape.cast(mem.shape).width
            m.d.comb += getattr(core, n).eq(sreg_in[pos:pos + w])
            pos += w
        flat = Cat(*outs)
        sreg_out = Signal(len(flat))
        with m.If(core.done):
            m.d.sync += sreg_out.eq(flat)
        with m.Else():
            m.d.sync += sreg_out.eq(sreg_out[1:])
        m.d.comb += self.sout.eq(sreg_out[0])
        return m


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="simulation", choices=sorted(PRESETS))
    ap.add_argument("--out", default="build/reports")
    ap.add_argument("--no-ice40", action="store_true", help="skip the iCE40 place and route")
    ap.add_argument("--no-cycloneive", action="store_true",
                    help="skip the slow all-soft-multiplier cycloneive run")
    args = ap.parse_args(argv)
    cfg = preset(args.preset)
    out = pathlib.Path(args.out)
    work = pathlib.Path("build/area")
    v, j = emit(cfg, work / "rtl", bare=True)
    t0 = time.time()
    res = estimate_intel([v], "adrc_core", work / "intel",
                         include_cycloneive=not args.no_cycloneive)
    print(f"intel estimate: {time.time() - t0:.1f} s")
    fmax = None
    if not args.no_ice40:
        t0 = time.time()
        pv = work / "rtl" / "adrc_core_pads.v"
        pv.write_text(verilog.convert(PadWrapper(cfg), name="adrc_core_pads", emit_src=False))
        fmax = ice40_fmax([pv], "adrc_core_pads", work / "ice40", device="hx8k",
                          clock_mhz=50.0)
        fmax["note"] = ("core behind a serial pad wrapper (one register per port bit added); "
                        "iCE40 HX8K, nextpnr-ice40, seed 1")
        print(f"ice40 place and route: {time.time() - t0:.1f} s")
    res["design"] = {"preset": args.preset, "channels": cfg.channels, "top": "adrc_core"}
    md, js = write_area_report(res, out, fmax=fmax)
    print(f"wrote {md} and {js}")
    print(md.read_text())


if __name__ == "__main__":
    main()
