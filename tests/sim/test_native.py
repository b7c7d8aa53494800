"""The native closed loops (sim.native) against the Python loops: the same traces, bit for bit.

Per plant (the full MuJoCo model and the reduced one), with and without the input delay, the
native loop must give every output of every tick, the sensor readings and the true positions
of :func:`sim.loop.run_loop` on the same core build, plant and seed, and leave the plant in
the state the Python loop leaves it (the next step reads the same); the batched loops the
same per trial. The full ``make cosim`` hash is the digest fixture's (``make digests``).
"""

import dataclasses

import numpy as np
import pytest

from gen.config import preset
from gen.design import derive
from gen.model import FloatModel, IntModel
from sim.loop import (
    Maneuver,
    OutputScale,
    _array_trace_digest,
    loop_plant_config,
    run_batch_loop,
    run_loop,
)
from sim.native import NativeUnavailable, run_native_batch_loop, run_native_loop
from sim.native import closed_loop as native
from sim.plant import CENTRE_COUNTS, Plant
from sim.plant.batch import BatchPlant
from sim.rtl.cache import prepare_rtl
from sim.rtl.harness import VerilatorCore, VerilatorCores, build_harness
from sim.runs import run_harness

CFG = preset("simulation")
SCALE = OutputScale.of_int(derive(CFG))
# Two moves, one actuator against the other two, the second to an end stop's neighbourhood.
MANEUVERS = [Maneuver(20, (CENTRE_COUNTS + 9000, CENTRE_COUNTS + 9000, CENTRE_COUNTS - 9000)),
             Maneuver(300, (CENTRE_COUNTS - 30000, CENTRE_COUNTS + 2000, CENTRE_COUNTS))]
TICKS = 600
KEYS = ("u", "ref", "z1", "z2", "z3", "moving", "meas", "true")


@pytest.fixture(scope="module")
def strobed(build_root):
    """The bare core's harness of tests/sim/test_runs.py (the same cache: no extra build)."""
    build = build_root / "cosim"
    verilog, manifest = prepare_rtl(CFG, None, build, bare=True)
    return build_harness(verilog, manifest, build, log=lambda *a: None), manifest


def _both(strobed, plant_cfg, maneuvers, ticks, **native_kw):
    """The Python and the native loop on fresh plants; both results and plants."""
    lib, manifest = strobed
    out = []
    for native_loop in (False, True):
        plant = Plant(plant_cfg)
        with VerilatorCore(lib, manifest) as core:
            if native_loop:
                res = run_native_loop(core, plant, maneuvers, ticks, SCALE, cfg=CFG,
                                      log=lambda *a: None, **native_kw)
            else:
                res = run_loop(core, plant, maneuvers, ticks, SCALE, cfg=CFG)
        out.append((res, plant))
    return out


@pytest.mark.parametrize("model", ["manipulator", "manipulator_reduced"])
@pytest.mark.parametrize("latency", [True, False], ids=["delay", "no-delay"])
def test_native_loop_equals_the_python_loop(strobed, model, latency):
    plant_cfg = loop_plant_config(CFG, latency=latency, seed=7, model=model)
    (py, p_py), (nat, p_nat) = _both(strobed, plant_cfg, MANEUVERS, TICKS, progress_every=97)
    assert nat["native_loop"] and nat["ticks"] == py["ticks"] == TICKS
    assert nat["trace_sha256"] == py["trace_sha256"]
    for key in KEYS:
        assert nat[key].dtype == py[key].dtype, key
        assert np.array_equal(nat[key], py[key]), key
    # the plant is left as the Python loop leaves it: the next step reads the same
    assert p_nat.time_s == p_py.time_s
    assert p_nat.loop_violation_m == p_py.loop_violation_m
    assert np.array_equal(p_nat.step([1.5, -2.0, 0.5]), p_py.step([1.5, -2.0, 0.5]))
    assert np.array_equal(p_nat.true_counts, p_py.true_counts)


def test_native_loop_noise_across_blocks_and_impulses(strobed):
    """A run past the plant's first noise block (4,096 ticks), with impulse noise."""
    plant_cfg = loop_plant_config(CFG, seed=3, model="manipulator_reduced",
                                  impulse_noise_prob=0.01, impulse_noise_counts=40.0)
    (py, p_py), (nat, p_nat) = _both(strobed, plant_cfg, MANEUVERS[:1], 4200)
    assert nat["trace_sha256"] == py["trace_sha256"]
    assert np.array_equal(nat["meas"], py["meas"])
    assert np.array_equal(p_nat.step([0.0, 0.0, 0.0]), p_py.step([0.0, 0.0, 0.0]))


def test_native_shadow_check_finds_a_changed_model(strobed):
    lib, manifest = strobed
    plant_cfg = loop_plant_config(CFG, seed=7, model="manipulator_reduced")
    with VerilatorCore(lib, manifest) as core:
        res = run_native_loop(core, Plant(plant_cfg), MANEUVERS[:1], 200, SCALE, cfg=CFG,
                              shadow=IntModel(CFG), log=lambda *a: None)
    assert res["mismatches"] == 0
    other = dataclasses.replace(CFG, wc=CFG.wc * 1.1)
    with VerilatorCore(lib, manifest) as core:
        res = run_native_loop(core, Plant(plant_cfg), MANEUVERS[:1], 200, SCALE, cfg=CFG,
                              shadow=IntModel(other), raise_mismatch=False, log=lambda *a: None)
    assert res["mismatches"] > 0


def test_native_loop_refuses_what_it_does_not_step():
    plant = Plant(loop_plant_config(CFG, seed=7))
    with pytest.raises(NativeUnavailable, match="FloatModel, not a VerilatorCore"):
        run_native_loop(FloatModel(CFG), plant, MANEUVERS, 10, cfg=CFG)


def test_run_harness_falls_back_to_the_python_loop_and_says_so(build_root, monkeypatch):
    plant_cfg = loop_plant_config(CFG, seed=7, model="manipulator_reduced")
    build = build_root / "cosim"
    kw = dict(check=False, pgo=False)
    res = run_harness(CFG, Plant(plant_cfg), MANEUVERS[:1], 150, build, log=lambda *a: None, **kw)
    assert res["loop"] == "native"

    def missing(log=print):
        raise NativeUnavailable("no C compiler (cc or gcc) on PATH")
    monkeypatch.setattr(native, "library", missing)
    monkeypatch.setattr(native, "_NOTED", set())     # the note is said once per process
    lines = []
    fallback = run_harness(CFG, Plant(plant_cfg), MANEUVERS[:1], 150, build, log=lines.append,
                           **kw)
    assert fallback["loop"] == "python"
    assert any("native loop unavailable (no C compiler" in line and "Python loop" in line
               for line in lines)
    assert fallback["trace_sha256"] == res["trace_sha256"]


@pytest.mark.parametrize("model", ["manipulator", "manipulator_reduced"])
def test_native_batch_loop_equals_the_batched_python_loop(strobed, model):
    """Three trials (seeds, starting points and maneuvers differ) in both batched loops: every
    trial's record, and the batch plant left in the same state."""
    lib, manifest = strobed
    configs = [loop_plant_config(CFG, seed=s, model=model, initial_counts=CENTRE_COUNTS + 90 * s)
               for s in range(3)]
    maneuvers = [MANEUVERS, MANEUVERS[:1], [Maneuver(45, (CENTRE_COUNTS - 7000,) * 3)]]
    out = []
    for native_loop in (False, True):
        plant = BatchPlant(configs, nthread=1)
        with VerilatorCores(lib, manifest, 3) as cores:
            if native_loop:
                res = run_native_batch_loop(cores, plant, maneuvers, 400, SCALE, cfg=CFG,
                                            progress_every=150, log=lambda *a: None)
            else:
                res = run_batch_loop(cores, plant, maneuvers, 400, SCALE, cfg=CFG)
        out.append((res, plant))
    (py, p_py), (nat, p_nat) = out
    assert len({r["trace_sha256"] for r in py}) == 3
    for a, b in zip(py, nat):
        assert b["native_loop"] and b["trace_sha256"] == a["trace_sha256"]
        for key in KEYS:
            assert np.array_equal(a[key], b[key]), key
    assert np.array_equal(p_nat.loop_violation_m, p_py.loop_violation_m)
    volts = np.tile([1.5, -2.0, 0.5], (3, 1))
    assert np.array_equal(p_nat.step(volts), p_py.step(volts))


def test_trace_text_written_in_c_is_the_python_digest():
    """Over more than one block of text, with the extremes of int64 and zeros."""
    rng = np.random.default_rng(1)
    outs = rng.integers(-(2 ** 40), 2 ** 40, size=(4200, 16), dtype=np.int64)
    outs[:5, 0] = [np.iinfo(np.int64).min, np.iinfo(np.int64).max, 0, -1, 9]
    outs[:, -1] = rng.integers(0, 2, size=4200)
    assert native.trace_digest(outs, 3) == _array_trace_digest(outs, 3)
    assert native.trace_digest(outs[:7], 3) != native.trace_digest(outs[:6], 3)
