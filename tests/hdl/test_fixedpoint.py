"""The fixed-point layer (``hdl.fixedpoint``): hardware ops equal the model ops
(``gen.fixed``)."""

import random

import pytest
from amaranth.hdl import Module, Signal, signed, unsigned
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


@pytest.mark.parametrize("is_signed", [True, False])
@pytest.mark.parametrize("width", [1, 2, 5, 6])
def test_constant_comparisons_are_exact(is_signed, width):
    """gt_const / lt_const (the slow-fabric clamp's LUT trees, with their power-of-two
    shortcuts) against Python's comparison, for every value and every constant in and around
    the value's range."""
    v = Signal(signed(width) if is_signed else unsigned(width))
    lo, hi = ((-(1 << (width - 1)), 1 << (width - 1)) if is_signed else (0, 1 << width))
    m, sigs = Module(), []
    for c in range(lo - 3, hi + 3):
        g, lt = Signal(name=f"gt_{c + 10}"), Signal(name=f"lt_{c + 10}")
        m.d.comb += [g.eq(hfx.gt_const(v, c)), lt.eq(hfx.lt_const(v, c))]
        sigs.append((c, g, lt))
    bad = []

    async def bench(ctx):
        for x in range(lo, hi):
            ctx.set(v, x)
            bad.extend((x, c) for c, g, lt in sigs
                       if (ctx.get(g), ctx.get(lt)) != (int(x > c), int(x < c)))

    sim = Simulator(m)
    sim.add_testbench(bench)
    sim.run()
    assert not bad, bad[:5]
