"""GTKWave save files: every ``.gtkw`` the project writes next to an FST names only signals of
that FST (with their widths), and shows the fixed-point signals with their format's binary
point. FST files are read with pywellen."""

import subprocess
import sys

import pywellen

from gen.config import preset
from gen.design import derive
from sim.plant import Plant, PlantConfig
from sim.rtl.board_harness import wave_groups
from sim.rtl.cache import REPO
from sim.rtl.waves import CORE_HARNESS_SCOPE, core_groups, gtkw_path, gtkw_signals, write_gtkw
from sim.runs import run_harness

BOARD_BUILD = REPO / "build" / "tests" / "board_sim"
CORE_BUILD = REPO / "build" / "tests" / "cosim"


def fst_vars(path):
    return {v.full_name: v.bitwidth for v in pywellen.Waveform(str(path)).all_vars()}


def check_gtkw_against_fst(fst, groups):
    gtkw = gtkw_path(fst)
    assert gtkw.exists()
    have = fst_vars(fst)
    named = gtkw_signals(gtkw)
    assert len(named) == sum(len(traces) for _, traces in groups)
    missing = [(n, w) for n, w in named if have.get(n) != w]
    assert not missing, f"named in {gtkw.name} but not in the FST (or another width): {missing}"
    text = gtkw.read_text()
    assert f'[dumpfile] "{fst.resolve()}"' in text
    return text


def shifts(text):
    """``{signal: fpshift_count}`` of a save file."""
    out, pending = {}, None
    for line in text.splitlines():
        if line.startswith("[fpshift_count]"):
            pending = int(line.split()[1])
        elif line and line[0] not in "@-[*":
            out[line.split("[")[0]] = pending
            pending = None
    return out


def test_board_sim_fst_has_a_matching_gtkw(tmp_path):
    fst = tmp_path / "board.fst"
    res = subprocess.run(
        [sys.executable, "-m", "sim.board_sim", "--baud", "3125000", "--log-depth", "512",
         "--build", str(BOARD_BUILD), "--fst", str(fst), "--fst-periods", "2:12",
         "--max-board-s", "0.001"],
        cwd=REPO, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"wrote {fst} and {gtkw_path(fst)}" in res.stdout
    cfg = preset("experiment", channels=1)
    d = derive(cfg)
    text = check_gtkw_against_fst(fst, wave_groups(d))
    got = shifts(text)
    for key in ("u", "z1", "z2", "z3"):
        frac_bits = getattr(d.fmt, key).frac_bits
        assert got[f"board.adrc_board_harness.dut.core.{key}_0"] == frac_bits, key


def test_cosim_fst_has_a_matching_gtkw(tmp_path):
    """The harness FST behind ``make cosim``'s ``rtl_window.fst``, with the groups it gets."""
    cfg = preset("simulation")
    fst = tmp_path / "rtl_window.fst"
    plant = Plant(PlantConfig.for_controller(cfg, seed=1))
    run_harness(cfg, plant, [], 12, CORE_BUILD, check=False, fst_path=fst, fst_ticks=(2, 12))
    groups = core_groups(derive(cfg), CORE_HARNESS_SCOPE)
    write_gtkw(fst, groups)
    text = check_gtkw_against_fst(fst, groups)
    # One group per channel, opened and closed.
    assert sum(line.startswith("-channel ") for line in text.splitlines()) == 2 * cfg.channels
    assert shifts(text)[f"{CORE_HARNESS_SCOPE}.u_2"] == cfg.u_frac_bits
