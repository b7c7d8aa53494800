"""Run the core in Amaranth's own simulator against the integer model (no Verilog involved)."""

from amaranth.sim import Simulator

from gen.model import OUTPUT_KEYS, IntModel
from hdl.core import GAIN_NAMES, AdrcCore


async def strobe_tick(ctx, core, model, sensors, start):
    """Set the sensors, strobe ``start`` with the targets (and tell ``model``) when a maneuver
    starts, then strobe ``tick``: the inputs of one control tick of a core or an engine."""
    n = len(sensors)
    for i in range(n):
        ctx.set(getattr(core, f"sensor_{i}"), sensors[i])
    if start is not None:
        for i in range(n):
            ctx.set(getattr(core, f"target_{i}"), start[i])
        ctx.set(core.start, 1)
        await ctx.tick()
        ctx.set(core.start, 0)
        model.request_start(start)
    ctx.set(core.tick, 1)
    await ctx.tick()
    ctx.set(core.tick, 0)


def run_core_amaranth(cfg, stimulus, ticks, gap=0, gain_schedule=None, **core_args):
    """Drive ``AdrcCore`` with a stimulus generator (:func:`gen.stimulus.make_stimulus`
    protocol), one ``tick`` strobe per control tick, ``gap`` idle cycles after each ``done``.

    ``gain_schedule`` ({tick: [(name, raw), ...]}) builds the core with run-time gains and
    writes them before that tick; ``core_args`` go to :class:`AdrcCore` (e.g. ``sched``), and
    the model runs the core's schedule. Returns a dict with ``mismatches``, ``first``,
    ``trace`` and ``latencies`` (cycles from each tick to its ``done``).
    """
    core = AdrcCore(cfg, runtime_gains=gain_schedule is not None, **core_args)
    model = IntModel(cfg, core.design, core.schedule)
    n = cfg.channels
    result = {"mismatches": 0, "first": [], "trace": [], "latencies": []}
    next(stimulus)

    async def bench(ctx):
        outputs = None
        for t in range(ticks):
            sensors, start = stimulus.send(outputs)
            for name, raw in (gain_schedule or {}).get(t, []):
                ctx.set(core.gain_index, GAIN_NAMES.index(name))
                ctx.set(core.gain_value, raw)
                ctx.set(core.gain_write, 1)
                await ctx.tick()
                ctx.set(core.gain_write, 0)
                model.load_gain(name, raw)
            await strobe_tick(ctx, core, model, sensors, start)
            cycles = 1
            while not ctx.get(core.done):
                await ctx.tick()
                cycles += 1
            result["latencies"].append(cycles)
            got = {k: [ctx.get(getattr(core, f"{k}_{i}")) for i in range(n)] for k in OUTPUT_KEYS}
            got["moving"] = ctx.get(core.moving)
            exp = model.tick(sensors)
            for k in OUTPUT_KEYS + ("moving",):
                if got[k] != exp[k]:
                    result["mismatches"] += 1
                    if len(result["first"]) < 10:
                        result["first"].append({"tick": t, "key": k, "rtl": got[k],
                                                "model": exp[k]})
            result["trace"].append(got)
            outputs = got
            if gap:
                await ctx.tick().repeat(gap)
        result["overrun"] = ctx.get(core.overrun)

    sim = Simulator(core)
    sim.add_clock(20e-9)
    sim.add_testbench(bench)
    sim.run()
    return result
