"""The Icarus half of ``make soak``: the bare core on Icarus with its ticks back to back,
compared in the HDL with the IntModel's outputs on every tick (:mod:`sim.rtl.icarus_soak`)."""

import json

import pytest

from gen.config import preset
from sim.rtl.cache import REPO
from sim.rtl.icarus_soak import run_bench, run_icarus_soak

#: 10^5 Icarus ticks in total (the issue's floor); Verilator's 10^6 are in tests/hdl.
SOAK_RUNS = [("random", 30_000, 201), ("loop", 40_000, 202), ("corner", 30_000, 203)]


@pytest.mark.slow
def test_short_run_equals_the_model_and_a_wrong_expectation_is_caught(build_root):
    """Every output of 200 closed-loop ticks equal; one expected bit flipped in a second run is
    exactly one mismatching tick, reported at its tick (the comparison is not vacuous)."""
    cfg = preset("simulation")
    res = run_icarus_soak(cfg, "loop", 41, 200, build_root)
    assert (res["ticks"], res["mismatches"], res["overrun"]) == (200, 0, 0)
    assert (res["late"], res["stalled"]) == (0, None)
    bad = run_icarus_soak(cfg, "random", 42, 40, build_root, corrupt_tick=17)
    assert bad["mismatches"] == 1 and [t for t, _ in bad["first_mismatches"]] == [17]


def test_the_bench_times_every_tick_and_ends_a_stall_within_its_cap(build_root):
    """The bench's tick timing is not vacuous: told the core's latency is one cycle longer than
    it is, every tick is late (and the outputs still equal); told it is 10 cycles, the wait
    cap (4 x 10 + 16 cycles) ends the run at tick 0 as a stall, with nothing compared."""
    cfg = preset("simulation")
    res = run_bench(cfg, "random", 43, 6, build_root)
    assert (res["ticks"], res["late"], res["stalled"], res["mismatches"]) == (6, 0, None, 0)
    late = run_bench(cfg, "random", 43, 6, build_root, latency_cycles=res["latency_cycles"] + 1)
    assert (late["ticks"], late["late"], late["mismatches"]) == (6, 6, 0)
    stall = run_bench(cfg, "random", 43, 6, build_root, latency_cycles=10)
    assert (stall["ticks"], stall["stalled"], stall["mismatches"]) == (0, 0, 0)


@pytest.mark.soak
@pytest.mark.parametrize("mode,ticks,seed", SOAK_RUNS)
def test_icarus_soak(build_root, mode, ticks, seed):
    res = run_icarus_soak(preset("simulation"), mode, seed, ticks, build_root)
    out = REPO / "build" / "reports" / "equality"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"icarus_soak_{mode}.json").write_text(json.dumps(res, indent=1))
    assert res["ticks"] == ticks and res["overrun"] == 0
    assert (res["late"], res["stalled"]) == (0, None)
    assert res["mismatches"] == 0, res["first_mismatches"]
