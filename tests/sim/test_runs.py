"""Closed loop RTL + MuJoCo plant: both simulators, both transports, harness, float, fail-fast.

Every RTL run is checked tick by tick against the bit-exact IntModel fed the same sensors, and
its output digest must equal that of the IntModel closing the same loop on its own: with the same
plant and noise seed, a bit-exact controller gives a bit-identical closed loop, whatever carries
it (cocotb on Icarus or Verilator, the native harness, in-process or socket plant).
"""

import inspect
import os
import signal
import time

import numpy as np
import pytest

from gen.config import preset
from gen.design import derive
from gen.model import FloatModel, IntModel
from hdl.core import AdrcCore
from sim.loop import Maneuver, OutputScale, run_loop
from sim.plant import CENTRE_COUNTS, Plant, PlantConfig
from sim.plant.bridge import PlantBridgeError, spawn_plant_server
from sim.rtl.cache import prepare_rtl, rtl_dir
from sim.rtl.harness import VerilatorCore, build_harness
from sim.runs import run_cocotb_loop, run_float, run_harness

CFG = preset("simulation")
# ~1.6 mm moves, one actuator against the other two; first tf segment (248 ticks, 11.9 ms).
MANEUVERS = [Maneuver(20, (CENTRE_COUNTS + 9000, CENTRE_COUNTS + 9000, CENTRE_COUNTS - 9000))]
# The maneuver ends at tick 268; its settling takes ~220 ticks from the start (make cosim).
TICKS = 400
PLANT = PlantConfig.for_controller(CFG, seed=7)
# Short HDL tick for the cocotb runs (outputs do not depend on it; AdrcCore refuses less than
# its latency + 2 cycles). Icarus runs this core at only ~2-5k cycles/s.
COCOTB_DIVIDER = AdrcCore.latency_for(CFG) + 4


@pytest.fixture(scope="module")
def build(build_root):
    """This module's build cache (the emitted core, the harness, the cocotb builds)."""
    return build_root / "cosim"


@pytest.fixture(scope="module")
def harness_built(build):
    """The emitted core and its harness, built before a plant server is spawned: the server
    gives up after 60 s without a request, and a cold harness build can take longer."""
    verilog, manifest = prepare_rtl(CFG, None, build)
    return build_harness(verilog, manifest, build, log=lambda *a: None), manifest


@pytest.fixture(scope="module")
def strobed_built(build):
    """The bare core (tick in) and its harness, which strobes the ticks back to back."""
    verilog, manifest = prepare_rtl(CFG, None, build, bare=True)
    return build_harness(verilog, manifest, build, log=lambda *a: None), manifest


@pytest.fixture(scope="module")
def reference():
    """IntModel closing the loop alone: the digest every RTL run must reproduce."""
    d = derive(CFG)
    return run_loop(IntModel(CFG, d), Plant(PLANT), MANEUVERS, TICKS, OutputScale.of_int(d),
                    cfg=CFG)


def _check_closed_loop(res, reference):
    assert res["mismatches"] == 0, res["first_mismatches"]
    assert res["trace_sha256"] == reference["trace_sha256"]
    # The loop really closed: the true sliders ended on their targets (+-30 um, the paper's band).
    gain = PLANT.sensor_gain_counts_per_um
    err_um = np.abs(np.asarray(res["true"])[-1] - np.array(MANEUVERS[0].targets_counts)) / gain
    assert err_um.max() < 30.0, err_um


@pytest.mark.slow
@pytest.mark.parametrize("sim", ["icarus", "verilator"])
def test_cocotb_closed_loop_both_transports(build, sim, reference):
    sim_build = build / f"{sim}_{rtl_dir(CFG, COCOTB_DIVIDER, build).name}"
    for transport in ("inproc", "socket"):
        info = run_cocotb_loop(sim, CFG, PLANT, transport, MANEUVERS, TICKS, sim_build,
                               tick_divider=COCOTB_DIVIDER)
        assert info["ok"], info.get("error")
        rec = np.load(sim_build / "record.npz")
        _check_closed_loop({**info, "true": rec["true"]}, reference)
        # HDL time per control tick is the divider's cycles at 20 ns.
        assert info["hdl_ns_per_tick"] == pytest.approx(COCOTB_DIVIDER * 20.0)


@pytest.mark.parametrize("overlap", [False, True])
def test_harness_closed_loop_true_tick(build, harness_built, overlap, reference):
    """Native harness, standalone top at the true 2,400-cycle tick, socket plant."""
    with spawn_plant_server(PLANT) as plant:
        res = run_harness(CFG, plant, MANEUVERS, TICKS, build, overlap=overlap, strobe=False,
                          log=lambda *a: None)
    _check_closed_loop(res, reference)
    assert res["tick_divider"] == CFG.tick_cycles == 2400


def test_harness_strobed_ticks_same_loop(build, strobed_built, reference):
    """Native harness on the bare core, ticks strobed back to back: the same closed loop."""
    with spawn_plant_server(PLANT) as plant:
        res = run_harness(CFG, plant, MANEUVERS, TICKS, build, log=lambda *a: None)
    _check_closed_loop(res, reference)
    assert res["tick_divider"] is None
    # the harness's reset, one start pulse cycle per maneuver, then per tick the strobe and
    # the computation: nothing else is clocked
    reset = inspect.signature(VerilatorCore).parameters["reset_cycles"].default
    lat = AdrcCore.latency_for(CFG)
    assert res["cycles"] == reset + TICKS * (lat + 1) + len(MANEUVERS)


def test_harness_runs_exactly_one_divider_per_tick(harness_built):
    lib, manifest = harness_built
    with VerilatorCore(lib, manifest) as core:
        core.tick([CENTRE_COUNTS] * 3)
        c0 = core.cycles
        for k in range(50):
            if k == 10:
                core.request_start([CENTRE_COUNTS + 500] * 3)
            core.tick([CENTRE_COUNTS] * 3)
            if k % 2 and k < 49:   # the idle run before tick k+1 (none after the last)
                core.idle_async()
        assert core.cycles - c0 == 50 * 2400


def test_harness_in_process_plant(build, reference):
    res = run_harness(CFG, Plant(PLANT), MANEUVERS, TICKS, build, log=lambda *a: None)
    _check_closed_loop(res, reference)


def test_float_controller_closes_the_same_loop(reference):
    flt = run_float(CFG, Plant(PLANT), MANEUVERS, TICKS)
    gain = PLANT.sensor_gain_counts_per_um
    # Fixed point vs double: the same loop within a few um (measured ~0.6 um on make cosim).
    assert np.abs(flt["true"] - reference["true"]).max() / gain < 10.0
    assert flt["trace_sha256"] != reference["trace_sha256"]


def test_dead_plant_fails_fast():
    t0 = time.monotonic()
    with pytest.raises(PlantBridgeError, match="closed the connection"):
        with spawn_plant_server(PLANT, timeout_s=2.0) as plant:
            def progress(k, n, loop):
                if k == 100:
                    plant.server_process.kill()
            run_loop(FloatModel(CFG), plant, MANEUVERS, TICKS, cfg=CFG, progress=progress,
                     progress_every=50)
    assert time.monotonic() - t0 < 10.0


def test_hung_plant_fails_fast():
    t0 = time.monotonic()
    with pytest.raises(PlantBridgeError, match="stopped answering"):
        with spawn_plant_server(PLANT, timeout_s=1.0) as plant:
            proc = plant.server_process
            try:
                def progress(k, n, loop):
                    if k == 100:
                        os.kill(proc.pid, signal.SIGSTOP)
                run_loop(FloatModel(CFG), plant, MANEUVERS, TICKS, cfg=CFG, progress=progress,
                         progress_every=50)
            finally:
                os.kill(proc.pid, signal.SIGCONT)
    assert time.monotonic() - t0 < 12.0


def test_dead_plant_fails_the_cocotb_run_fast(build):
    dead_build = build / f"icarus_dead_{rtl_dir(CFG, COCOTB_DIVIDER, build).name}"
    t0 = time.monotonic()
    info = run_cocotb_loop("icarus", CFG, PLANT, "socket", MANEUVERS, TICKS, dead_build,
                           tick_divider=COCOTB_DIVIDER, kill_plant_at_tick=30)
    assert not info["ok"]
    assert "closed the connection" in info["error"]
    assert info["wall_total_s"] < 15.0
    assert time.monotonic() - t0 < 60.0
