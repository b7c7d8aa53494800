"""Closed loop RTL + MuJoCo plant: both simulators, both transports, harness, float, fail-fast.

Every RTL run is checked tick by tick against the bit-exact IntModel fed the same sensors, and
its output digest must equal that of the IntModel closing the same loop on its own: with the same
plant and noise seed, a bit-exact controller gives a bit-identical closed loop, whatever carries
it (cocotb on Icarus or Verilator, the native harness, in-process or socket plant).
"""

import dataclasses
import inspect
import os
import signal

import numpy as np
import pytest

from gen.config import preset
from gen.design import derive
from gen.model import FloatModel, IntModel
from gen.schedule import latency_cycles_for
from sim.loop import Maneuver, OutputScale, loop_plant_config, run_batch_loop, run_loop
from sim.plant import CENTRE_COUNTS, Plant
from sim.plant.batch import BatchPlant
from sim.plant.bridge import PlantBridgeError, spawn_plant_server
from sim.rtl.cache import prepare_rtl, rtl_dir
from sim.rtl.harness import VerilatorCore, VerilatorCores, build_harness
from sim.runs import run_cocotb_loop, run_float, run_harness
from tests.helpers.plant_trials import vary_seed_and_start

CFG = preset("simulation")
# ~1.6 mm moves, one actuator against the other two; first tf segment (248 ticks, 11.9 ms).
MANEUVERS = [Maneuver(20, (CENTRE_COUNTS + 9000, CENTRE_COUNTS + 9000, CENTRE_COUNTS - 9000))]
# The maneuver ends at tick 268; its settling takes ~220 ticks from the start (make cosim).
TICKS = 400
# The loop's plant: the core's outputs reach the coils after its latency (the default).
PLANT = loop_plant_config(CFG, seed=7)
# Short HDL tick for the cocotb runs (outputs do not depend on it; AdrcCore refuses less than
# its latency + 2 cycles). Icarus runs this core at only ~2-5k cycles/s.
COCOTB_DIVIDER = latency_cycles_for(CFG) + 4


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
    lat = latency_cycles_for(CFG)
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


def test_n_cores_in_one_harness_equal_the_per_trial_loop(strobed_built):
    """N cores stepped in one call (the batched loop's path) give each trial the trace of
    the per-trial loop with one VerilatorCore, the reference; a shadow replays to 0."""
    lib, manifest = strobed_built
    configs = vary_seed_and_start(PLANT, 3)
    rng = np.random.default_rng(11)
    # Starts at different ticks per trial: one core's start pulse must not reach another.
    maneuvers = [[Maneuver(int(rng.integers(10, 60)), tuple(
        int(x) for x in CENTRE_COUNTS + rng.integers(-9000, 9000, size=3)))] for _ in configs]
    scale = OutputScale.of_int(derive(CFG))
    single = []
    for c, m in zip(configs, maneuvers):
        with VerilatorCore(lib, manifest) as core:
            single.append(run_loop(core, Plant(c), m, TICKS, scale, cfg=CFG))
    with VerilatorCores(lib, manifest, len(configs)) as cores:
        batched = run_batch_loop(cores, BatchPlant(configs), maneuvers, TICKS, scale, cfg=CFG,
                                 shadows=[IntModel(CFG), None, IntModel(CFG)])
        # every core ran its reset, its start pulse and TICKS strobed ticks, no more
        reset = inspect.signature(VerilatorCore).parameters["reset_cycles"].default
        lat = latency_cycles_for(CFG)
        assert cores.cycles == [reset + TICKS * (lat + 1) + len(m) for m in maneuvers]
    assert len({r["trace_sha256"] for r in single}) == 3
    for b, s in zip(batched, single):
        assert b["trace_sha256"] == s["trace_sha256"]
        for key in ("meas", "true", "u", "z1", "moving"):
            np.testing.assert_array_equal(b[key], s[key])
        assert b["start_ticks"] == s["start_ticks"] and b["ticks"] == s["ticks"]
    assert [b["mismatches"] for b in batched] == [0, 0, 0]
    with pytest.raises(ValueError, match=r"n_cores = 0 is out of range"):
        VerilatorCores(lib, manifest, 0)
    with VerilatorCores(lib, manifest, 2) as cores:
        with pytest.raises(ValueError, match="cores.n_cores has 2 entries, must have one per "
                                             "trial \\(3\\)"):
            run_batch_loop(cores, BatchPlant(configs), maneuvers, TICKS, scale, cfg=CFG)


def test_rtl_runs_refuse_a_plant_delay_other_than_the_manifest_latency(build, strobed_built):
    lat = strobed_built[1]["latency_cycles"]
    assert PLANT.input_delay_s == lat / CFG.clock_hz > 0.0
    plant = Plant(dataclasses.replace(PLANT, input_delay_s=(lat + 1) / CFG.clock_hz))
    with pytest.raises(ValueError, match=rf"plant input_delay_s = .* is neither 0 nor the "
                                         rf"core's latency, {lat} cycles"):
        run_harness(CFG, plant, MANEUVERS, TICKS, build, log=lambda *a: None)


def test_latency_changes_the_loop_and_off_is_the_old_loop(build, strobed_built, reference):
    # Without the delay the RTL closes the IntModel's old loop (u(k) from kT); the delay
    # changes the trajectory (a different digest), and the RTL equals the IntModel in both.
    old = dataclasses.replace(PLANT, input_delay_s=0.0)
    d = derive(CFG)
    ref_old = run_loop(IntModel(CFG, d), Plant(old), MANEUVERS, TICKS, OutputScale.of_int(d),
                       cfg=CFG)
    res = run_harness(CFG, Plant(old), MANEUVERS, TICKS, build, log=lambda *a: None)
    assert res["mismatches"] == 0 and res["trace_sha256"] == ref_old["trace_sha256"]
    assert ref_old["trace_sha256"] != reference["trace_sha256"]


def test_harness_in_process_plant(build, reference):
    res = run_harness(CFG, Plant(PLANT), MANEUVERS, TICKS, build, log=lambda *a: None)
    _check_closed_loop(res, reference)


def test_float_controller_closes_the_same_loop(reference):
    flt = run_float(CFG, Plant(PLANT), MANEUVERS, TICKS)
    gain = PLANT.sensor_gain_counts_per_um
    # Fixed point vs double: the same loop within a few um (measured ~0.6 um on make cosim).
    assert np.abs(flt["true"] - reference["true"]).max() / gain < 10.0
    assert flt["trace_sha256"] != reference["trace_sha256"]


# "Fast" is counted in ticks, not seconds (a wall-clock bound flakes on a loaded machine): the
# loop fails at the first step after the plant dies or hangs, so no progress report comes
# after the one that killed it, and by the error it names (a closed connection, not the
# timeout; a hang: the bridge's timeout, not a wait without end, which pytest's per-test
# timeout would end as a failure too).


def test_dead_plant_fails_fast():
    reported = []
    with pytest.raises(PlantBridgeError, match="closed the connection"):
        with spawn_plant_server(PLANT, timeout_s=2.0) as plant:
            def progress(k, n, loop):
                reported.append(k)
                if k == 100:
                    plant.server_process.kill()
            run_loop(FloatModel(CFG), plant, MANEUVERS, TICKS, cfg=CFG, progress=progress,
                     progress_every=50)
    assert reported[-1] == 100, reported


def test_hung_plant_fails_fast():
    reported = []
    with pytest.raises(PlantBridgeError, match="stopped answering"):
        with spawn_plant_server(PLANT, timeout_s=1.0) as plant:
            proc = plant.server_process
            try:
                def progress(k, n, loop):
                    reported.append(k)
                    if k == 100:
                        os.kill(proc.pid, signal.SIGSTOP)
                run_loop(FloatModel(CFG), plant, MANEUVERS, TICKS, cfg=CFG, progress=progress,
                         progress_every=50)
            finally:
                os.kill(proc.pid, signal.SIGCONT)
    assert reported[-1] == 100, reported


def test_dead_plant_fails_the_cocotb_run_fast(build):
    dead_build = build / f"icarus_dead_{rtl_dir(CFG, COCOTB_DIVIDER, build).name}"
    info = run_cocotb_loop("icarus", CFG, PLANT, "socket", MANEUVERS, TICKS, dead_build,
                           tick_divider=COCOTB_DIVIDER, kill_plant_at_tick=30)
    assert not info["ok"]
    # the next step's error, not the plant timeout's (3 s), nor the bench's wait on a valid
    assert "closed the connection" in info["error"], info["error"]
    assert "stopped answering" not in info["error"] and "stalled" not in info["error"]
