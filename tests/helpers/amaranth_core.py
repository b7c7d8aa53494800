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


def wait_cycles_cap(core):
    """Most cycles a bench waits for ``done`` after a ``tick`` strobe before it calls the core
    stalled: four latencies and a margin (``done`` is due after exactly one)."""
    return 4 * core.latency_cycles + 16


def run_core_amaranth(cfg, stimulus, ticks, gap=0, gain_schedule=None, core_cls=AdrcCore,
                      **core_args):
    """Drive ``AdrcCore`` with a stimulus generator (:func:`gen.stimulus.make_stimulus`
    protocol), one ``tick`` strobe per control tick, ``gap`` idle cycles after each ``done``.

    ``gain_schedule`` ({tick: [(name, raw), ...]}) builds the core with run-time gains and
    writes them before that tick; ``core_args`` go to ``core_cls`` (:class:`AdrcCore`, or a
    deliberately broken subclass; e.g. ``sched``), and the model runs the core's schedule.

    Besides every output, each tick is a mismatch unless the core took it: ``busy`` high from
    the cycle after the strobe until ``done``, ``done`` exactly ``latency_cycles`` after the
    strobe, ``overrun`` low at ``done``. A tick whose ``done`` does not come within
    :func:`wait_cycles_cap` cycles ends the run (``stalled``: its index).

    Returns a dict with ``ticks`` (ticks compared), ``mismatches``, ``first``, ``trace``,
    ``latencies`` (cycles from each tick to its ``done``), ``stalled`` (None, or the tick
    that never finished) and ``overrun`` (at the end).
    """
    core = core_cls(cfg, runtime_gains=gain_schedule is not None, **core_args)
    model = IntModel(cfg, core.design, core.schedule)
    n = cfg.channels
    lat, cap = core.latency_cycles, wait_cycles_cap(core)
    result = {"ticks": 0, "mismatches": 0, "first": [], "trace": [], "latencies": [],
              "stalled": None}
    next(stimulus)

    def mismatch(t, key, rtl, exp):
        result["mismatches"] += 1
        if len(result["first"]) < 10:
            result["first"].append({"tick": t, "key": key, "rtl": rtl, "model": exp})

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
            idle_while_due = False
            while not ctx.get(core.done):
                idle_while_due |= not ctx.get(core.busy)
                if cycles >= cap:
                    result["stalled"] = t
                    mismatch(t, "done", f"none within {cap} cycles", f"after {lat}")
                    break
                await ctx.tick()
                cycles += 1
            if result["stalled"] is not None:
                break
            result["latencies"].append(cycles)
            if idle_while_due:
                mismatch(t, "busy", "low before done (tick refused)", "high until done")
            if cycles != lat:
                mismatch(t, "latency", cycles, lat)
            if ctx.get(core.overrun):
                mismatch(t, "overrun", 1, 0)
            got = {k: [ctx.get(getattr(core, f"{k}_{i}")) for i in range(n)] for k in OUTPUT_KEYS}
            got["moving"] = ctx.get(core.moving)
            exp = model.tick(sensors)
            for k in OUTPUT_KEYS + ("moving",):
                if got[k] != exp[k]:
                    mismatch(t, k, got[k], exp[k])
            result["ticks"] += 1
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
