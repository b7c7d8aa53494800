"""cocotb test: the emitted core against the integer model, every output of every tick."""

import hashlib
import json
import time

import cocotb
from cocotb.clock import Clock
from cocotb.triggers import ClockCycles, FallingEdge, ReadOnly, RisingEdge

from gen.config import AdrcConfig
from gen.model import OUTPUT_KEYS, FloatModel, IntModel
from gen.stimulus import make_stimulus
from sim.rtl.hdlsim import tb_args


def read_outputs(dut, n):
    out = {k: [getattr(dut, f"{k}_{i}").value.to_signed() for i in range(n)] for k in OUTPUT_KEYS}
    out["moving"] = int(dut.moving.value)
    return out


@cocotb.test()
async def equality(dut):
    a = tb_args()
    cfg = AdrcConfig(**a["cfg"])
    n = cfg.channels
    model = IntModel(cfg)
    fmodel = FloatModel(cfg, model.d)
    stim = make_stimulus(a["mode"], cfg, a["seed"])
    next(stim)
    if not a.get("hdl_clock"):
        cocotb.start_soon(Clock(dut.clk, 20, unit="ns").start())
    dut.rst.value = 1
    dut.start.value = 0
    for i in range(n):
        getattr(dut, f"sensor_{i}").value = 0
        getattr(dut, f"target_{i}").value = 0
    await ClockCycles(dut.clk, 3)
    await FallingEdge(dut.clk)
    dut.rst.value = 0

    u_scale = 1.0 / (1 << cfg.u_frac_bits)
    sha = hashlib.sha256()
    mismatches, first = 0, []
    max_du = 0.0
    saturated = 0
    outputs = None
    t0 = time.time()
    for t in range(a["ticks"]):
        sensors, start = stim.send(outputs)
        for i in range(n):
            getattr(dut, f"sensor_{i}").value = sensors[i]
        if start is not None:
            for i in range(n):
                getattr(dut, f"target_{i}").value = start[i]
            dut.start.value = 1
            model.request_start(start)
            fmodel.request_start(start)
            await FallingEdge(dut.clk)
            dut.start.value = 0
        await RisingEdge(dut.valid)
        await ReadOnly()
        got = read_outputs(dut, n)
        exp = model.tick(sensors)
        fexp = fmodel.tick(sensors)
        for k in OUTPUT_KEYS + ("moving",):
            if got[k] != exp[k]:
                mismatches += 1
                if len(first) < 10:
                    first.append({"tick": t, "key": k, "rtl": got[k], "model": exp[k]})
        for i in range(n):
            max_du = max(max_du, abs(exp["u"][i] * u_scale - fexp["u"][i]))
            saturated += abs(exp["u"][i]) == model.d.u_limit_raw
        sha.update(json.dumps(got, sort_keys=True).encode())
        outputs = got
        await FallingEdge(dut.clk)
    wall = time.time() - t0
    res = {"ticks": a["ticks"], "mismatches": mismatches, "first_mismatches": first,
           "max_u_diff_volts": max_du, "saturated_fraction": saturated / (a["ticks"] * n),
           "trace_sha256": sha.hexdigest(), "wall_s": wall, "ticks_per_s": a["ticks"] / wall}
    with open("results.json", "w") as fh:
        json.dump(res, fh, indent=2)
    assert mismatches == 0, f"{mismatches} mismatches, first: {first}"
