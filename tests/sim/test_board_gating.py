"""The clock-gated board build (:mod:`sim.rtl.board_gating`) against the cycle-by-cycle one.

The gated build is what :class:`sim.board_sim.BoardSimulation` runs by default; the reference is
the FST-capable build, which clocks every block on every cycle (the board simulation's FST test
builds it for the same design, so this test adds no build of its own).
"""

import pytest

from boards.host.tool import Board, run_experiment
from gen.board import BoardConfig
from gen.config import preset
from gen.design import derive
from hdl.io.logger import log_layout
from sim.board_sim import BoardLink, BoardSimulation
from sim.plant import PlantConfig
from sim.rtl.board_gating import gate_blocks
from sim.rtl.cache import REPO

BAUD = 3_125_000
DEPTH = 512
BOARD = BoardConfig(sensor="ext_adc", baud=BAUD, log_depth=DEPTH)
BUILD = REPO / "build" / "tests" / "board_sim"


def _maneuver(trace):
    """One maneuver and its log readout over the UART; everything the board showed."""
    cfg = preset("experiment", channels=1)
    plant = PlantConfig.for_controller(cfg, model="single", seed=3)
    sim = BoardSimulation(cfg, BOARD, plant, BUILD, trace=trace, record=True)
    try:
        board = Board(BoardLink(sim), baud=BAUD)
        board.link.sleep(0.002)
        target = board.status()["sensor_0"] + 2000
        entries, status = run_experiment(board, log_layout(derive(cfg), depth=DEPTH), [target])
        board.link.sleep(0.001)
        return {"entries": entries, "status": status, "records": sim.records(),
                "pin_hash": sim.hw.pin_hash, "cycles": sim.hw.cycles,
                "gated": sim.hw.gate_edges(), "framing_errors": sim.hw.framing_errors}
    finally:
        sim.close()


def test_gated_board_drives_every_pin_on_every_cycle_as_the_cycle_by_cycle_build():
    """A maneuver + readout: the same pins on every cycle (their hash), the same log entries,
    status, ADC words, bridge voltages and LEDs per period; and the gating did skip edges."""
    gated, full = _maneuver(False), _maneuver(True)
    assert full["gated"] == {}
    assert gated["cycles"] == full["cycles"]
    assert gated["pin_hash"] == full["pin_hash"]
    assert gated["entries"] == full["entries"] and len(gated["entries"]) == DEPTH
    assert gated["status"] == full["status"]
    for key in ("adc_words", "bridge_volts", "leds", "true_counts"):
        assert (gated["records"][key] == full["records"][key]).all(), key
    assert gated["framing_errors"] == full["framing_errors"] == 0
    # Each group was clocked on fewer cycles than the board ran (else nothing was gated).
    assert all(0 < n < gated["cycles"] for n in gated["gated"].values()), gated["gated"]


_TOP = """module top(clk, rst, a, y);
  input clk;
  wire clk;
  input rst;
  wire rst;
  input a;
  wire a;
  output y;
  wire y;
  \\top.blk  blk (
    .a(a),
    .clk(clk),
    .rst(rst),
    .y(y)
  );
endmodule
"""


def _block(body):
    return ("module \\top.blk (clk, rst, a, y);\n  input clk;\n  wire clk;\n  input rst;\n"
            "  wire rst;\n  input a;\n  wire a;\n  output y;\n  reg y = 1'h0;\n"
            f"{body}endmodule\n")


def test_gating_pass_gates_a_block_and_refuses_what_it_cannot_prove():
    ok = gate_blocks(_TOP + _block("  always @(posedge clk)\n    y <= a;\n"), "top",
                     {"b": ("blk",)})
    assert "input gclk_b;" in ok and "output gate_b;" in ok and ".clk(gclk_b)" in ok
    assert "(y  != \\gprev$y )" in ok     # the register's change is part of the enable
    with pytest.raises(ValueError, match="another event than posedge clk"):
        gate_blocks(_TOP + _block("  always @(negedge clk)\n    y <= a;\n"), "top",
                    {"b": ("blk",)})
    with pytest.raises(ValueError, match="not declared as a reg"):
        gate_blocks(_TOP + _block("  always @(posedge clk)\n    z <= a;\n"), "top",
                    {"b": ("blk",)})
    with pytest.raises(ValueError, match="'if \\(EN\\) MEM\\[ADDR\\] <= DATA;'"):
        gate_blocks(_TOP + _block("  reg [1:0] m [3:0];\n  always @(posedge clk) begin\n"
                                  "    m[0] <= a;\n  end\n"), "top", {"b": ("blk",)})
