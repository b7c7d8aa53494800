"""The core (``hdl.core.AdrcCore``) in Amaranth's own simulator against the integer model."""

import pytest
from amaranth.sim import Simulator

from gen.config import ConfigError, preset
from gen.design import derive
from gen.stimulus import make_stimulus
from hdl.core import AdrcCore
from tests.helpers.amaranth_core import run_core_amaranth


def test_tick_divider_must_leave_room():
    cfg = preset("simulation")
    lat = AdrcCore.latency_for(cfg)
    with pytest.raises(ConfigError, match=rf"tick_divider = {lat} is out of range: allowed "
                                          rf"{lat + 2} <= tick_divider"):
        AdrcCore(cfg, tick_divider=lat)


@pytest.mark.parametrize("mode,ticks", [pytest.param("loop", 700, marks=pytest.mark.slow),
                                        pytest.param("corner", 300, marks=pytest.mark.slow),
                                        ("random", 200)])
def test_core_amaranth_sim_equals_model(mode, ticks):
    cfg = preset("experiment") if mode == "loop" else preset("simulation")
    r = run_core_amaranth(cfg, make_stimulus(mode, cfg, 21), ticks)
    assert r["mismatches"] == 0, r["first"]
    assert len(r["trace"]) == ticks


def test_core_latency_is_constant():
    """valid comes latency_cycles after every tick, whatever the data."""
    cfg = preset("simulation", channels=2)
    core = AdrcCore(cfg, tick_divider=AdrcCore.latency_for(cfg) + 5)
    stim = make_stimulus("random", cfg, 4)
    next(stim)
    gaps = []

    async def bench(ctx):
        t_tick = None
        cycle = 0
        for _ in range(40 * core.tick_divider):
            ys, start = stim.send(None)
            for i in range(2):
                ctx.set(getattr(core, f"sensor_{i}"), ys[i])
            if ctx.get(core.tick):
                t_tick = cycle
            await ctx.tick()
            cycle += 1
            if ctx.get(core.valid):
                gaps.append(cycle - t_tick)

    sim = Simulator(core)
    sim.add_clock(20e-9)
    sim.add_testbench(bench)
    sim.run()
    assert len(gaps) >= 39 and set(gaps) == {core.latency_cycles}


@pytest.mark.slow
def test_runtime_gains_equal_model():
    """Gains loaded through the port take effect at the next tick, in RTL and model alike, and
    change the outputs (a detuned kp and a slower observer)."""
    cfg = preset("simulation")
    d = derive(cfg)
    slow = preset("simulation", wo=3000.0)
    ds = derive(slow)
    # loaded values are raw integers in the core's fixed coefficient formats
    sched = {150: [("kp_t", d.coefs.kp_t.raw // 2)],
             300: [(k, getattr(d.coefs, k).fmt.from_real(getattr(ds.coefs, k).value))
                   for k in ("l1", "l2", "l3")]}
    # room for three one-cycle writes between valid and the next tick
    div = AdrcCore.latency_for(cfg) + 8
    r = run_core_amaranth(cfg, make_stimulus("loop", cfg, 21), 450, divider=div,
                          gain_schedule=sched)
    assert r["mismatches"] == 0, r["first"]
    plain = run_core_amaranth(cfg, make_stimulus("loop", cfg, 21), 450, divider=div)
    assert plain["trace"][:150] == r["trace"][:150]     # written before tick 150 ...
    assert plain["trace"][150] != r["trace"][150]       # ... applied from tick 150 on
