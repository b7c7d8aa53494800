"""The Verilator waivers (``sim/rtl/verilator.vlt``) apply to the emitted Verilog wherever its
build folder is: here a folder with no ``build`` component in its path (pytest's ``tmp_path``),
where waivers matching ``*/build/*.v`` left 36 fatal warnings."""

import os
import subprocess

import pytest

from gen.config import preset
from sim.rtl import link_fuzz as lf
from sim.rtl.cache import emit_core
from sim.rtl.hdlsim import WAIVERS, setup_toolchain


def test_build_folder_outside_build_has_no_build_component(tmp_path):
    # The premise of the tests below: the old pattern could not match this folder.
    assert "build" not in tmp_path.parts


def test_core_lints_clean_outside_build(tmp_path):
    """The core emitted into ``tmp_path``: ``-Wall`` clean apart from the waivers."""
    setup_toolchain()
    v, _ = emit_core(preset("simulation"), None, tmp_path / "rtl")
    out = subprocess.run(["verilator", "--lint-only", "-Wall", str(WAIVERS), str(v),
                          "--top-module", "adrc_core"], capture_output=True, text=True,
                         env=os.environ)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "%Warning" not in out.stderr and "%Error" not in out.stderr, out.stderr[-3000:]


@pytest.mark.slow   # a Verilator build (about 20 s), never cached: tmp_path is new every run
def test_harness_builds_and_runs_outside_build(tmp_path):
    """A native Verilator harness (the link fuzz loop, the smallest design) built and run in
    ``tmp_path``: the build fails on any warning the waivers miss."""
    result = lf.fuzz(200, seed=3, build_root=tmp_path, log=lambda *_: None)
    assert result["passed"], result["first_mismatches"]
    assert result["frames"] >= 200
    built = list(tmp_path.glob("link_fuzz_*/liblink_fuzz.so"))
    assert len(built) == 1, built
