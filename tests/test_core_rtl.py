"""The emitted Verilog against the integer model, every output of every tick, on both simulators.

At the true 2,400 cycles per tick Icarus manages ~1 tick/s under cocotb, so the equality runs use
the shortest tick divider the core accepts (latency + 2 cycles); ``test_outputs_do_not_depend_on
_tick_divider`` shows the per-tick outputs are identical at 2,400. Each run writes its figures
(ticks compared, speed, largest |u_int - u_float|) to ``build/reports/equality/``.
"""

import json
import os
import subprocess

import pytest

from gen.config import preset
from hdl.core import AdrcCore
from sim.rtl.hdlsim import REPO, config_key, dir_lock, emit_core, run_cocotb, setup_toolchain, WAIVERS

from sim.rtl.wrapper import write_clock_wrapper

REPORT_DIR = REPO / "build" / "reports" / "equality"


def fast_divider(cfg):
    return AdrcCore.latency_for(cfg) + 2


def run_equality(sim, cfg, mode, ticks, seed=1, divider=None, tag=""):
    divider = fast_divider(cfg) if divider is None else divider
    key = config_key(cfg, divider)
    if sim == "icarus":
        # Icarus: the clock in the HDL saves a Python round trip per edge. Verilator would need
        # --timing for the wrapper's delay; cocotb's clock costs it little. Icarus compiles in
        # a second, so each run gets its own build.
        bd = REPO / "build" / "tests" / f"core_{sim}_{key}_{mode}{tag}"
        v, man = emit_core(cfg, divider, bd)
        w = write_clock_wrapper(man["ports"], "adrc_core", bd / "adrc_core_tb.v")
        sources, top, hdl_clock, td = [v, w], "adrc_core_tb", True, None
    else:
        # Verilator builds take ~30 s: one build per design, shared (under a lock) by its runs
        bd = REPO / "build" / "tests" / f"core_{sim}_{key}"
        with dir_lock(bd):
            v, man = emit_core(cfg, divider, bd)
        sources, top, hdl_clock, td = [v], "adrc_core", False, bd / f"run_{mode}{tag}"
    res = run_cocotb(sim, sources, top, "core_tb", bd,
                     {"cfg": cfg.to_dict(), "mode": mode, "seed": seed, "ticks": ticks,
                      "hdl_clock": hdl_clock}, test_dir=td)
    res.update(simulator=sim, mode=mode, config=cfg.name, tick_divider=divider,
               latency_cycles=man["latency_cycles"])
    REPORT_DIR.mkdir(parents=True, exist_ok=True)
    name = f"{sim}_{cfg.name}_{key}_{mode}{tag}.json"
    (REPORT_DIR / name).write_text(json.dumps(res, indent=2))
    return res


# 22,000 ticks per simulator for the simulation preset (the issue asks for >= 20,000).
MAIN_RUNS = [("random", 7000, 11), ("loop", 9000, 12), ("corner", 6000, 13)]


@pytest.mark.parametrize("sim", ["icarus", "verilator"])
@pytest.mark.parametrize("mode,ticks,seed", MAIN_RUNS)
def test_equality_simulation_preset(sim, mode, ticks, seed):
    res = run_equality(sim, preset("simulation"), mode, ticks, seed)
    assert res["ticks"] == ticks
    assert res["mismatches"] == 0, res["first_mismatches"]
    if mode == "loop":
        # In the realistic regime the fixed-point u follows the double model: the largest gap
        # (~0.6 V measured, median ~0.02 V, see make report) comes from the cycloid LUT's
        # velocity error (0.07 % of peak) times the steep alpha_v = 2 fal(). A wrong format or
        # gain gives volts to tens of volts.
        assert res["max_u_diff_volts"] < 1.0, res["max_u_diff_volts"]


SWEEP = {
    "experiment": preset("experiment"),
    "printed": preset("simulation", observer_form="printed", name="printed"),
    "one_channel": preset("experiment", channels=1, name="one_channel"),
    "five_channels": preset("simulation", channels=5, name="five_channels"),
    "small_tables": preset("simulation", cycloid_lut_bits=7, fal_addr_bits=5, tf_segments=8,
                           name="small_tables"),
    "narrow": preset("simulation", state_frac_bits=14, data_bits=22, coef_bits=14,
                     u_frac_bits=8, gamma_frac_bits=12, phase_frac_bits=20, name="narrow"),
    "wide_feedforward": preset("simulation", state_frac_bits=26, data_bits=34, coef_bits=25,
                               feedforward=True, fal_p_xmax_counts=4096, name="wide_ff"),
}


@pytest.mark.parametrize("name", sorted(SWEEP))
def test_equality_sweep(name):
    cfg = SWEEP[name]
    res = run_equality("icarus", cfg, "loop", 900, seed=21)
    assert res["mismatches"] == 0, res["first_mismatches"]
    res2 = run_equality("icarus", cfg, "random", 300, seed=22)
    assert res2["mismatches"] == 0, res2["first_mismatches"]


def test_outputs_do_not_depend_on_tick_divider():
    cfg = preset("simulation")
    # its own tag: the main random run has the same design and mode, and may run in parallel
    fast = run_equality("verilator", cfg, "random", 400, seed=5, tag="_div_fast")
    slow = run_equality("verilator", cfg, "random", 400, seed=5, divider=cfg.tick_cycles,
                        tag="_div2400")
    assert slow["tick_divider"] == 2400 and fast["tick_divider"] == fast_divider(cfg) < 2400
    assert fast["mismatches"] == slow["mismatches"] == 0
    assert fast["trace_sha256"] == slow["trace_sha256"]


@pytest.mark.parametrize("name", ["simulation", "printed", "five_channels"])
def test_verilator_lint_clean(name):
    """-Wall is clean apart from the documented waivers for Amaranth's output."""
    setup_toolchain()
    cfg = SWEEP.get(name) or preset(name)
    bd = REPO / "build" / "tests" / f"lint_{config_key(cfg, None)}"
    v, _ = emit_core(cfg, None, bd)
    out = subprocess.run(["verilator", "--lint-only", "-Wall", str(WAIVERS), str(v),
                          "--top-module", "adrc_core"], capture_output=True, text=True,
                         env=os.environ)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "%Warning" not in out.stderr and "%Error" not in out.stderr, out.stderr[-3000:]


@pytest.mark.soak
@pytest.mark.parametrize("sim", ["icarus", "verilator"])
@pytest.mark.parametrize("mode", ["random", "loop", "corner"])
def test_soak(sim, mode):
    """10^6 ticks per simulator in total (make soak)."""
    ticks = {"random": 300_000, "loop": 400_000, "corner": 300_000}[mode]
    res = run_equality(sim, preset("simulation"), mode, ticks, seed=101, tag="_soak")
    assert res["mismatches"] == 0, res["first_mismatches"]
