"""The fast board build (:mod:`sim.rtl.board_gating`: clock gating and closed-form counter
skips) against the cycle-by-cycle one.

The fast build is what :class:`sim.board_sim.BoardSimulation` runs by default. The references
clock every block on every cycle: for the one-channel design the FST-capable build (the board
simulation's FST test builds it for the same design, so that case adds no build of its own),
for the three-channel ADC128S022 design the ungated build (``gated=False``; the fast build is
the one the board simulation's three-channel test uses).
"""

import pytest

from boards.host.tool import Board, run_experiment
from gen.board import BoardConfig
from gen.config import preset
from gen.design import derive
from hdl.io.logger import log_layout
from sim.board_sim import BoardLink, BoardSimulation
from sim.plant import PlantConfig
from sim.rtl.board_gating import gate_blocks, skip_counters
from sim.rtl.cache import REPO

BAUD = 3_125_000
DEPTH = 512
BOARD = BoardConfig(sensor="ext_adc", baud=BAUD, log_depth=DEPTH)
BUILD = REPO / "build" / "tests" / "board_sim"
#: The three-channel case: the board of tests/sim/test_board_sim.py's three-channel test (its
#: fast build is shared), a shorter log, and the reduced plant (cheap to step).
DEPTH_3 = 300
BOARD_3 = BoardConfig(sensor="onboard", baud=BAUD, log_depth=DEPTH_3)


def _maneuver(channels, board_cfg, depth, model, reference):
    """One maneuver and its log readout over the UART; everything the board showed.
    ``reference``: the cycle-by-cycle build (for one channel the FST build)."""
    cfg = preset("experiment", channels=channels)
    plant = PlantConfig.for_controller(cfg, model=model, seed=3)
    trace = reference and channels == 1
    sim = BoardSimulation(cfg, board_cfg, plant, BUILD, trace=trace, record=True,
                          gated=False if reference else None)
    try:
        board = Board(BoardLink(sim), baud=BAUD)
        board.link.sleep(0.002)
        start = board.status()["sensor_0"]
        targets = [start + 2000, 32768 - 2000, 32768 - 4000][:channels]
        entries, status = run_experiment(board, log_layout(derive(cfg), depth=depth), targets)
        board.link.sleep(0.001)
        return {"entries": entries, "status": status, "records": sim.records(),
                "pin_hash": sim.hw.pin_hash, "cycles": sim.hw.cycles,
                "gated": sim.hw.gate_edges(), "skipped": sim.hw.skipped_cycles,
                "framing_errors": sim.hw.framing_errors}
    finally:
        sim.close()


@pytest.mark.parametrize("channels, board_cfg, depth, model", [
    (1, BOARD, DEPTH, "single"), (3, BOARD_3, DEPTH_3, "manipulator_reduced")],
    ids=["1ch-ext-adc", "3ch-adc128s022"])
def test_fast_board_drives_every_pin_on_every_cycle_as_the_cycle_by_cycle_build(
        channels, board_cfg, depth, model):
    """A maneuver + readout: the same pins on every cycle (their hash), the same log entries,
    status, ADC words, bridge voltages and LEDs per period; and the gating did skip edges and
    the counters were advanced in closed form."""
    fast = _maneuver(channels, board_cfg, depth, model, False)
    full = _maneuver(channels, board_cfg, depth, model, True)
    assert full["gated"] == {} and full["skipped"] == 0
    assert fast["cycles"] == full["cycles"]
    assert fast["pin_hash"] == full["pin_hash"]
    assert fast["entries"] == full["entries"] and len(fast["entries"]) == depth
    assert fast["status"] == full["status"]
    for key in ("adc_words", "bridge_volts", "leds", "true_counts"):
        assert (fast["records"][key] == full["records"][key]).all(), key
    assert fast["framing_errors"] == full["framing_errors"] == 0
    # Each group was clocked on fewer cycles than the board ran (else nothing was gated).
    assert all(0 < n < fast["cycles"] for n in fast["gated"].values()), fast["gated"]
    # And the closed-form skips advanced part of the run (else they were not exercised).
    assert 0 < fast["skipped"] < fast["cycles"], fast["skipped"]


_PORTS = """module top(clk, rst, a, y);
  input clk;
  wire clk;
  input rst;
  wire rst;
  input a;
  wire a;
  output y;
"""
_TOP = _PORTS + """  wire y;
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


_COUNTER_TOP = _PORTS + """  reg [3:0] phase = 4'h0;
  reg y = 1'h0;
  wire \\$1 ;
  wire [4:0] \\$2 ;
  wire \\$3 ;
  assign \\$1  = phase == 4'h9;
  assign \\$2  = phase + 1'h1;
  assign \\$3  = ! phase;
  always @(posedge clk)
    phase <= \\$4 ;
  always @(posedge clk)
    y <= \\$3 ;
@READ@  always @* begin
    \\$4  = \\$2 [3:0];
    if (\\$1 ) begin
      \\$4  = 4'h0;
    end
  end
endmodule
"""


def test_skip_pass_finds_the_counters_events_and_refuses_reads_it_cannot_bound():
    text, events, exclude = skip_counters(_COUNTER_TOP.replace("@READ@", ""), "top",
                                 {"c": (None, "phase")}, rest=(), observed={})
    assert events == {"c": [0, 9]} and exclude == {}   # phase == 9 and ! phase
    assert "phase <= skip  ? skipval_c  : \\$4 ;" in text
    assert "output gate_rest;" in text and "(y  != \\gprev$y )" in text
    assert "(phase  != " not in text       # the counter is not part of "the rest changed"
    with pytest.raises(ValueError, match="not a comparison with a constant"):
        skip_counters(_COUNTER_TOP.replace("@READ@", "  assign y2 = phase < a;\n"), "top",
                      {"c": (None, "phase")}, rest=(), observed={})
    # the driver's skip ports are 32 bits: a wider counter would be cut, so it is refused
    wide = _COUNTER_TOP.replace("@READ@", "").replace("reg [3:0] phase", "reg [32:0] phase")
    with pytest.raises(ValueError, match="counter c \\(phase\\) is 33 bits wide"):
        skip_counters(wide, "top", {"c": (None, "phase")}, rest=(), observed={})
