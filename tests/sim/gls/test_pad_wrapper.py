"""The routed netlist's serial pad wrapper and its simulation adapter change no output at any
tick: the RTL core behind them equals the model on the bench of the RTL runs, and with one
input bit flipped on its way through the wrapper it does not."""

import re
import shutil

import pytest

from gen.config import preset
from sim.gls.netlist import TARGETS, Netlist, pad_adapter, pad_wrapper
from sim.gls.run import simulate
from sim.rtl import emit_core

pytestmark = pytest.mark.skipif(shutil.which("iverilog") is None, reason="needs Icarus")

ROUTED = next(t for t in TARGETS if t.name == "hx8k_routed")


def _wrapped_rtl(tmp_path, flip_mask=0):
    cfg = preset("simulation", channels=1)
    v, manifest = emit_core(cfg, None, tmp_path / "rtl", bare=True)
    rtl = v.read_text().replace("module adrc_core(", "module adrc_core_rtl(", 1)
    wrapper = pad_wrapper(manifest, core="adrc_core_rtl")
    if flip_mask:
        wrapper, flipped = re.subn(r"if \(sload\) in_reg <= (shift_in\[\d+:0\]);",
                                   rf"if (sload) in_reg <= \1 ^ {flip_mask};", wrapper)
        assert flipped == 1
    path = tmp_path / "wrapped.v"
    path.write_text(rtl + wrapper + pad_adapter(manifest))
    return cfg, Netlist(ROUTED, path, manifest, {}, {}, (), {})


def test_the_rtl_core_behind_the_pad_wrapper_equals_the_model(tmp_path):
    cfg, netlist = _wrapped_rtl(tmp_path)
    for mode in ("random", "corner"):
        res = simulate(netlist, cfg, mode, 1, 6, "icarus")
        assert res["ticks"] == 6 and res["mismatches"] == 0, res


def test_a_flipped_input_bit_in_the_wrapper_mismatches(tmp_path):
    """The serial word is {tick, start, sensor_0, target_0}: bit 30 is sensor bit 14 (tick is
    kept: the bench waits for done)."""
    cfg, netlist = _wrapped_rtl(tmp_path, flip_mask=1 << 30)
    res = simulate(netlist, cfg, "random", 1, 6, "icarus")
    assert res["mismatches"] > 0, res
