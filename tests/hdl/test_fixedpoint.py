"""The fixed-point layer (``hdl.fixedpoint``): hardware ops equal the model ops
(``gen.fixed``)."""

import random

from amaranth.hdl import Module, Signal, signed
from amaranth.sim import Simulator

from gen.fixed import Q, requant, saturate
from hdl import fixedpoint as hfx


def test_fixedpoint_ops_hardware_equals_model():
    rng = random.Random(7)
    fmt = Q(True, 6, 5)
    a = Signal(signed(24))
    outs = {(fr, to): Signal(signed(30), name=f"r_{fr}_{to}") for fr, to in
            ((10, 5), (5, 5), (3, 5), (12, 5))}
    sat = Signal(signed(24))
    m = Module()
    for (fr, to), s in outs.items():
        m.d.comb += s.eq(hfx.requant(a, fr, Q(True, 6, to)))
    m.d.comb += sat.eq(hfx.saturate(a, fmt))
    values = [rng.randint(-(1 << 23), (1 << 23) - 1) for _ in range(300)]
    values += [-(1 << 23), (1 << 23) - 1, 0, -1, 1, 512, -512, 511, -513]

    async def bench(ctx):
        for v in values:
            ctx.set(a, v)
            for (fr, to), s in outs.items():
                assert ctx.get(s) == requant(v, fr, Q(True, 6, to)), (v, fr, to)
            assert ctx.get(sat) == saturate(v, fmt)

    sim = Simulator(m)
    sim.add_testbench(bench)
    sim.run()
