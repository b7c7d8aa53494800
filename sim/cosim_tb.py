"""cocotb test: the emitted core in lockstep with the MuJoCo plant (sim.loop.LockstepLoop).

The DUT is ``adrc_core_tb`` (HDL clock, sim/rtl/wrapper.py). Per control tick: the sensors of plant
time k*T are on the inputs before the tick edge (set at a falling edge after the previous valid),
a start pulse (if a maneuver begins at tick k) lasts one cycle, the outputs are read when
``valid`` rises, and the plant steps over [kT, (k+1)T) with them while the simulator waits
(Python blocks the simulator: HDL time does not advance during the plant step).

Parameters come from ``ADRC_TB_ARGS`` (see sim.cosim.run_cocotb_loop). Writes ``results.json``
(facts, or the error of a failed run) and ``record.npz`` (the loop's record) in its cwd.
"""

import json
import time
import traceback

import cocotb
import numpy as np
from cocotb.triggers import (
    ClockCycles,
    FallingEdge,
    ReadOnly,
    RisingEdge,
    SimTimeoutError,
    with_timeout,
)
from cocotb.utils import get_sim_time

from gen.config import AdrcConfig
from gen.design import derive
from gen.model import OUTPUT_KEYS, IntModel
from sim.loop import LockstepLoop, Maneuver, OutputScale
from sim.plant import Plant, PlantConfig, spawn_plant_server
from sim.rtl import tb_args


def _read(dut, n):
    out = {k: [getattr(dut, f"{k}_{i}").value.to_signed() for i in range(n)] for k in OUTPUT_KEYS}
    out["moving"] = int(dut.moving.value)
    return out


def _open_plant(a, plant_cfg):
    if a["transport"] == "inproc":
        return Plant(plant_cfg), (lambda: None)
    ctx = spawn_plant_server(plant_cfg, timeout_s=a["plant_timeout_s"])
    return ctx.__enter__(), (lambda: ctx.__exit__(None, None, None))


@cocotb.test()
async def closed_loop(dut):
    a = tb_args()
    cfg = AdrcConfig(**a["cfg"])
    design = derive(cfg)
    n = cfg.channels
    pc = dict(a["plant"])
    if isinstance(pc.get("initial_counts"), list):
        pc["initial_counts"] = tuple(pc["initial_counts"])
    plant_cfg = PlantConfig(**pc)
    maneuvers = [Maneuver(s, tuple(t)) for s, t in a["maneuvers"]]
    result = {"ok": False}
    t0 = time.monotonic()
    plant, close = _open_plant(a, plant_cfg)
    try:
        def progress(k, n_ticks, loop):
            # The runner captures this process's output: the caller polls this file instead.
            with open("progress.txt", "w") as fh:
                fh.write(f"{k} {n_ticks} {time.monotonic() - loop.t_begin:.3f}\n")

        loop = LockstepLoop(plant, maneuvers, a["ticks"], OutputScale.of_int(design), cfg=cfg,
                            shadow=IntModel(cfg, design) if a["check"] else None,
                            raise_mismatch=False, progress=progress, progress_every=100)
        dut.rst.value = 1
        dut.start.value = 0
        await ClockCycles(dut.clk, 3)
        await FallingEdge(dut.clk)
        dut.rst.value = 0
        inputs = loop.begin()
        kill_at = a.get("kill_plant_at_tick")
        sim_t0 = None
        while inputs is not None:
            sensors, start = inputs
            for i in range(n):
                getattr(dut, f"sensor_{i}").value = int(sensors[i])
            if start is not None:
                for i in range(n):
                    getattr(dut, f"target_{i}").value = int(start[i])
                dut.start.value = 1
                await FallingEdge(dut.clk)
                dut.start.value = 0
            # a stalled core fails the run instead of hanging it: valid is due within one tick
            # period (the divider, at most the true period cfg.tick_cycles here; the wrapper's
            # clock is 20 ns); four true periods are a stall
            try:
                await with_timeout(RisingEdge(dut.valid), 4 * cfg.tick_cycles * 20, "ns")
            except SimTimeoutError:
                raise RuntimeError(f"no valid within {4 * cfg.tick_cycles} cycles at tick "
                                   f"{loop.k}: the core stalled") from None
            await ReadOnly()
            if sim_t0 is None:
                sim_t0 = get_sim_time(unit="ns")
            outputs = _read(dut, n)
            if kill_at is not None and loop.k == kill_at:
                plant.server_process.kill()   # the plant dies mid-run (test of fail-fast)
            inputs = loop.advance(outputs)
            if inputs is not None:
                await FallingEdge(dut.clk)
        res = loop.results()
        np.savez("record.npz", **{k: res[k] for k in OUTPUT_KEYS + ("meas", "true", "moving")})
        result.update({k: res[k] for k in ("ticks", "start_ticks", "targets_counts",
                                           "mismatches", "first_mismatches", "trace_sha256",
                                           "wall_s", "wall_plant_s")})
        ns_per_tick = (get_sim_time(unit="ns") - sim_t0) / max(1, res["ticks"] - 1)
        result["hdl_ns_per_tick"] = ns_per_tick
        result["loop_violation_m"] = getattr(plant, "loop_violation_m", None)
        result["ok"] = True
    except Exception as error:  # reported to the caller through results.json
        result["error"] = f"{type(error).__name__}: {error}"
        result["traceback"] = traceback.format_exc()
    finally:
        result["wall_total_s"] = time.monotonic() - t0
        try:
            close()
        finally:
            with open("results.json", "w") as fh:
                json.dump(result, fh, indent=2, default=str)
    assert result["ok"], result.get("error")
