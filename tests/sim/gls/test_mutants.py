"""Mutant netlists: the edits do what they say, and the gate-level run catches them."""

import pytest

from gen.config import preset
from sim.gls.mutants import MUTANTS, Mutant, apply_mutant, instances, write_mutant
from sim.gls.netlist import build_netlist
from sim.gls.run import simulate
from tests.sim.gls.test_netlist import HX8K_1CH

NETLIST = """module top (a, b, y);
  SB_LUT4 #(
    .LUT_INIT(16'h6996)
  ) \\engine.s_SB_DFF_Q_3_D_SB_LUT4_O  (
    .I0(1'h0),
    .I1(a),
    .I2(b),
    .I3(c),
    .O(y)
  );
  SB_RAM40_4K #(
    .INIT_0(256'h00000000000000000000000000000000000000000000000000000000000a0001),
    .READ_MODE(2'h1)
  ) \\engine.rf.0.0  (
    .RADDR({ 2'h0, r8, r7, r6, r5, r4, r3, r2, r1, r0 }),
    .RDATA(q)
  );
endmodule
"""


def test_a_lut_bit_flip_changes_one_readable_bit():
    text, what = apply_mutant(NETLIST, Mutant("m", "lut_bit", "SB_LUT4", r"engine\.s_",
                                              ("LUT_INIT", 6)))
    (lut,) = instances(text, "SB_LUT4")
    assert lut.params["LUT_INIT"] == "16'h69d6" and "bit 6" in what
    assert lut.conns == next(instances(NETLIST, "SB_LUT4")).conns
    # bit 7 needs I0 = 1, but I0 is tied to 0: the LUT never reads it, so it is not chosen
    with pytest.raises(ValueError, match="no SB_LUT4 instance matches"):
        apply_mutant(NETLIST, Mutant("m", "lut_bit", "SB_LUT4", r".", ("LUT_INIT", 7)))


def test_a_ram_edit_changes_the_word_or_the_address_order():
    text, _ = apply_mutant(NETLIST, Mutant("m", "init_word", "SB_RAM40_4K", r"rf",
                                           ("INIT_0", 1, 0xFFFF)))
    (ram,) = instances(text, "SB_RAM40_4K")
    assert ram.params["INIT_0"].endswith("fff50001")
    text, _ = apply_mutant(NETLIST, Mutant("m", "swap_bus_bits", "SB_RAM40_4K", r"rf",
                                           ("RADDR", 0, 1)))
    (ram,) = instances(text, "SB_RAM40_4K")
    assert ram.conns["RADDR"].replace(" ", "").endswith("r2,r0,r1}")


def test_a_cleared_lane_clears_that_bit_of_every_word():
    text, what = apply_mutant(NETLIST, Mutant("m", "clear_lane", "SB_RAM40_4K", r"rf", (3,)))
    (ram,) = instances(text, "SB_RAM40_4K")
    assert ram.params["INIT_0"].endswith("00020001") and "bit 3" in what
    # lane 2 holds no 1: clearing it would change nothing, so no instance is chosen
    with pytest.raises(ValueError, match="no SB_RAM40_4K instance matches"):
        apply_mutant(NETLIST, Mutant("m", "clear_lane", "SB_RAM40_4K", r"rf", (2,)))


def test_a_tied_pin_takes_the_constant():
    text, what = apply_mutant(NETLIST, Mutant("m", "tie_pin", "SB_LUT4", r"engine\.s_",
                                              ("I2", "1'h0")))
    (lut,) = instances(text, "SB_LUT4")
    assert lut.conns["I2"] == "1'h0" and lut.conns["I1"] == "a" and "I2 b -> 1'h0" in what


def test_every_family_has_lut_and_ram_mutants():
    """Each has a LUT mutant, a ROM-init mutant (the ECP5 LUT-RAM netlist's ROMs are LUTs:
    its LUT mutant is their kind) and at least three kinds."""
    for name, mutants in MUTANTS.items():
        kinds = {m.kind for m in mutants}
        rom = "lut_bit" if name == "ecp5_lutram_synth" else "init_word"
        assert "lut_bit" in kinds and rom in kinds and len(kinds) >= 3, name


def _run_mutant(build_root, mutant_name, ticks):
    cfg = preset("simulation", channels=1)
    nl = build_netlist(HX8K_1CH, cfg, build_root)
    mutant = next(m for m in MUTANTS["hx8k_synth"] if m.name == mutant_name)
    path, _ = write_mutant(nl.verilog, mutant, nl.verilog.parent)
    return simulate(nl, cfg, mutant.stimulus, 601, ticks, "icarus", verilog=path,
                    tag=f"_{mutant.name}")


#: Ticks each mutant runs (Icarus simulates the netlist at about a hundred cycles a second):
#: about twice the tick of its first mismatch with the seed and stimulus below (4, 2 and 10
#: with this netlist), so a mutant caught later than that fails the test rather than passing.
MUTANT_TICKS = {"lut_init_bit": 10, "rf_raddr_swap": 8, "rom_init_word": 20}


def test_the_lut_mutant_is_caught(build_root):
    """A sum bit of the adder with one init bit flipped: the run shows mismatches."""
    res = _run_mutant(build_root, "lut_init_bit", MUTANT_TICKS["lut_init_bit"])
    assert res["mismatches"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("mutant", ["rom_init_word", "rf_raddr_swap"])
def test_the_ram_mutants_are_caught(build_root, mutant):
    res = _run_mutant(build_root, mutant, MUTANT_TICKS[mutant])
    assert res["mismatches"] > 0
