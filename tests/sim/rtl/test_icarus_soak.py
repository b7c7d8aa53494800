"""The Icarus half of ``make soak``: the bare core on Icarus with its ticks back to back,
compared in the HDL with the IntModel's outputs on every tick (:mod:`sim.rtl.icarus_soak`)."""

import json

import pytest

from gen.config import preset
from sim.rtl.cache import REPO
from sim.rtl.icarus_soak import run_icarus_soak

#: 10^5 Icarus ticks in total (the issue's floor); Verilator's 10^6 are in tests/hdl.
SOAK_RUNS = [("random", 30_000, 201), ("loop", 40_000, 202), ("corner", 30_000, 203)]


@pytest.mark.slow
def test_short_run_equals_the_model_and_a_wrong_expectation_is_caught(build_root):
    """Every output of 200 closed-loop ticks equal; one expected bit flipped in a second run is
    exactly one mismatching tick, reported at its tick (the comparison is not vacuous)."""
    cfg = preset("simulation")
    res = run_icarus_soak(cfg, "loop", 41, 200, build_root)
    assert (res["ticks"], res["mismatches"], res["overrun"]) == (200, 0, 0)
    bad = run_icarus_soak(cfg, "random", 42, 40, build_root, corrupt_tick=17)
    assert bad["mismatches"] == 1 and [t for t, _ in bad["first_mismatches"]] == [17]


@pytest.mark.soak
@pytest.mark.parametrize("mode,ticks,seed", SOAK_RUNS)
def test_icarus_soak(build_root, mode, ticks, seed):
    res = run_icarus_soak(preset("simulation"), mode, seed, ticks, build_root)
    out = REPO / "build" / "reports" / "equality"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"icarus_soak_{mode}.json").write_text(json.dumps(res, indent=1))
    assert res["ticks"] == ticks and res["overrun"] == 0
    assert res["mismatches"] == 0, res["first_mismatches"]
