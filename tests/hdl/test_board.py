"""The board design (``hdl.board.BoardTop``): parameters, and the whole board in
closed loop with the MuJoCo plant on Icarus and Verilator (``tests/tb/board_tb.py``).

Closed-loop settings (measured run times are in the final report):

* Icarus, shortened: 480-cycle tick (the core's per-tick arithmetic does not depend on it; the
  PWM period is the tick, so its resolution is 480 counts instead of 2,400), SPI SCLK = clk/2,
  UART at clk/5 (10 MBd), a 255-entry log (12.2 ms: the 1 mm maneuver's profile is 248 ticks),
  2-cycle dead band;
* Verilator, the real timing except the UART and, in make test, the log's depth: 2,400-cycle
  tick (48 us at 50 MHz), 3.125 MHz SCLK, 10-cycle dead band; UART at clk/16 (3.125 MBd)
  instead of 115,200 baud, because the 18 kB log at 115,200 baud is 1.6 s of board time (80 M
  cycles). The run's cycles are the log's ticks and its readout, so make test logs 511 entries
  (24.5 ms, twice the maneuver's profile) and make soak the paper's 2,047
  (``verilator_full``); the board-simulation tests read the 2,047-entry log out whole at
  115,200 baud through the host tool (``tests/sim/test_board_sim.py``), on the same
  ``BoardTop``.

The plant's tick stays 48 us in both: one plant step per conversion.
"""

import json

import pytest
from amaranth.back import verilog

from gen.board import BoardConfig
from gen.config import preset
from gen.design_file import CoreOptions
from hdl.board import BoardTop
from hdl.io import link_format as fmt
from sim.rtl.cache import keyed_dir
from sim.rtl.hdlsim import run_cocotb

CFG = preset("experiment", channels=1)


# --- board top parameters -------------------------------------------------------------------------


def test_board_with_runtime_gains_elaborates():
    text = verilog.convert(BoardTop(CFG, core=CoreOptions(runtime_gains=True)), name="board",
                           emit_src=False)
    assert "gain_kp_t" in text


def test_board_top_bad_parameters():
    with pytest.raises(ValueError, match=r"sensor 'ext_adc' reads one channel; channels is 3"):
        BoardTop(preset("experiment"), BoardConfig(sensor="ext_adc"))
    with pytest.raises(ValueError, match=r"sensor = 'x' must be one of 'ext_adc', 'onboard'"):
        BoardConfig(sensor="x")
    with pytest.raises(ValueError, match=r"tick_divider = 60 is too short: .* allowed "
                                         r"tick_divider >= \d+"):
        BoardTop(CFG, BoardConfig(tick_divider=60, sclk_div=1))
    with pytest.raises(TypeError, match=r"runtime_gains must be a bool, not 1"):
        CoreOptions(runtime_gains=1)
    with pytest.raises(ValueError, match=r"adc_channels must have 3 entries"):
        BoardTop(preset("experiment"), BoardConfig(sensor="onboard", adc_channels=(0, 1)))
    with pytest.raises(TypeError, match=r"cfg must be an AdrcConfig, not 'experiment'"):
        BoardTop("experiment")
    with pytest.raises(TypeError, match=r"board must be a BoardConfig, not \{\}"):
        BoardTop(CFG, {})


# --- whole board in closed loop -------------------------------------------------------------------


WRAPPER = """`timescale 1ns/1ps
module adrc_board_tb;
  reg clk = 1'b0;
{clock}  reg rst = 1'b1;
  reg uart_rx = 1'b1;
  wire uart_tx, adc_sclk, adc_cs, adc_copi;
  wire adc_cipo;
  wire [{n1}:0] pwm_a, pwm_b, pwm_en;
  wire [7:0] leds;
  adrc_board dut (.clk(clk), .rst(rst), .uart_rx(uart_rx), .uart_tx(uart_tx),
    .adc_sclk(adc_sclk), .adc_cs(adc_cs), .adc_copi(adc_copi), .adc_cipo(adc_cipo),
    .pwm_a(pwm_a), .pwm_b(pwm_b), .pwm_en(pwm_en), .leds(leds));
  // 16-bit SPI ADC: MSB while CS is asserted, the next bit after each SCLK falling edge that
  // follows a rising one (SPI mode 3 starts with a falling edge that shifts nothing).
  reg [15:0] adc_value = 16'd32768;
  reg [5:0] falls = 6'd0;
  reg rose = 1'b0;
  always @(posedge adc_sclk or negedge adc_cs)
    if (!adc_cs) rose <= 1'b0; else rose <= 1'b1;
  always @(negedge adc_sclk or negedge adc_cs)
    if (!adc_cs) falls <= 6'd0; else if (rose) falls <= falls + 6'd1;
  assign adc_cipo = (adc_cs && falls < 6'd16) ? adc_value[4'd15 - falls[3:0]] : 1'b0;
  // The host's 8N1 receiver: uart_tx sampled in the middle of each bit (1.5 bit periods after
  // the start bit's falling edge, then one period apart), the byte and its stop bit presented
  // with a one-cycle rx_valid, so that the cocotb side wakes once per byte instead of per bit.
  localparam integer BIT_CYCLES = {bit_cycles};
  reg tx_q = 1'b1, rx_busy = 1'b0, rx_valid = 1'b0, rx_stop = 1'b1;
  reg [31:0] rx_wait = 32'd0;
  reg [3:0] rx_bits = 4'd0;
  reg [7:0] rx_shift = 8'd0, rx_byte = 8'd0;
  always @(posedge clk) begin
    tx_q <= uart_tx;
    rx_valid <= 1'b0;
    if (!rx_busy) begin
      if (tx_q && !uart_tx) begin
        rx_busy <= 1'b1;
        rx_bits <= 4'd0;
        rx_wait <= BIT_CYCLES + BIT_CYCLES / 2 - 2;  // this edge is already a cycle late
      end
    end else if (rx_wait != 0)
      rx_wait <= rx_wait - 32'd1;
    else if (rx_bits != 4'd8) begin
      rx_shift <= {{uart_tx, rx_shift[7:1]}};
      rx_bits <= rx_bits + 4'd1;
      rx_wait <= BIT_CYCLES - 1;
    end else begin
      rx_byte <= rx_shift;
      rx_stop <= uart_tx;
      rx_valid <= 1'b1;
      rx_busy <= 1'b0;
    end
  end
  // Free-running cycle counters of the gate signals (the host side takes differences).
  reg [31:0] cycles = 32'd0;
  always @(posedge clk) cycles <= cycles + 32'd1;
{counters}
endmodule
"""


COUNTER = """  reg [31:0] a_cycles_{i} = 32'd0, b_cycles_{i} = 32'd0;
  always @(posedge clk) begin
    if (pwm_en[{i}] && pwm_a[{i}]) a_cycles_{i} <= a_cycles_{i} + 32'd1;
    if (pwm_en[{i}] && pwm_b[{i}]) b_cycles_{i} <= b_cycles_{i} + 32'd1;
  end
"""


# Icarus: a tick long enough that every PWM pulse of this maneuver lies inside the conversion
# window the check of u below compares it with. The PWM period starts 4 cycles after the core's
# done, conversion + latency = 41 + 77 cycles into the window (the one-channel latency was 31
# cycles before the compact core): with an 81-cycle latency the check failed at 240 and 320
# cycles by 0.31 and 0.22 V.
SETTINGS = {
    "icarus": dict(tick_divider=480, sclk_div=1, baud=50e6 / 5, log_depth=255, dead_cycles=2),
    "verilator": dict(tick_divider=2400, sclk_div=8, baud=50e6 / 16, log_depth=511,
                      dead_cycles=10),
    "verilator_full": dict(tick_divider=2400, sclk_div=8, baud=50e6 / 16, log_depth=2047,
                           dead_cycles=10),
}


def run_board(root, setting):
    """The whole board on the simulator a :data:`SETTINGS` entry names (``verilator_full``:
    Verilator)."""
    s = SETTINGS[setting]
    sim = setting.split("_")[0]
    board = BoardTop(CFG, BoardConfig(**s))
    info = board.describe()
    # The clock is in the HDL on both: driven from cocotb's Clock the Verilator run managed
    # only ~31k cycles/s (measured: 262 s for 8.2 M cycles); Verilator needs --timing for it.
    bench = WRAPPER.format(n1=CFG.channels - 1, clock="  always #10 clk = ~clk;\n",
                           bit_cycles=info["uart_divider"],
                           counters="".join(COUNTER.format(i=i) for i in range(CFG.channels)))
    # the bench is in the key, as the board and its settings are: each bench its own build
    bd = keyed_dir(root, f"board_{setting}", CFG, bench=bench, **s)
    bd.mkdir(parents=True, exist_ok=True)
    v = bd / "adrc_board.v"
    # Always emitted (4 s) and compared: rewriting the same text would force a rebuild.
    text = verilog.convert(board, name="adrc_board", emit_src=False)
    if not v.exists() or v.read_text() != text:
        v.write_text(text)
    w = bd / "adrc_board_tb.v"
    w.write_text(bench)
    args = {"cfg": CFG.to_dict(), "tick_divider": s["tick_divider"], "hdl_clock": True,
            "uart_divider": info["uart_divider"], "log_depth": s["log_depth"], "seed": 3,
            "noise_counts": 8.0, "move_counts": 5460,   # 1 mm at 5.46 counts/um
            "poll_s": 40 * s["tick_divider"] * 20e-9, "slack_s": 200e-6,
            "experiment_timeout_s": 3 * s["log_depth"] * s["tick_divider"] * 20e-9,
            "settle_s": 20 * s["tick_divider"] * 20e-9,
            "fault_s": 6 * s["tick_divider"] * 20e-9}
    build_args = ["--timing", "-CFLAGS", "-std=c++20"] if sim == "verilator" else []
    res = run_cocotb(sim, [v, w], "adrc_board_tb", "tests.tb.board_tb", bd, args,
                     build_args=build_args)
    return res, info, s


def _offset(haystack, needle):
    """Index of ``needle`` as a contiguous run in ``haystack`` (all matches)."""
    n = len(needle)
    return [k for k in range(len(haystack) - n + 1) if haystack[k:k + n] == needle]


@pytest.mark.parametrize("setting", [
    pytest.param("icarus", marks=pytest.mark.slow),
    pytest.param("verilator", marks=pytest.mark.slow),
    pytest.param("verilator_full", marks=pytest.mark.soak)])
def test_whole_board_closed_loop(build_root, setting):
    res, info, s = run_board(build_root, setting)
    log = res["log"]
    fed = res["fed"]
    supply = CFG.supply_volts
    period = info["pwm_period_cycles"]

    # Link: nothing lost on the line; the bad frames were counted exactly as the host's own
    # decoder counts them, and not acted on (the status still shows no maneuver).
    assert res["framing_errors"] == 0
    idle, after_bad = res["status_idle"], res["status_after_bad"]
    for name, count in res["bad_expected"].items():
        if name != "frames_ok":
            assert after_bad[name] - idle[name] == count, name
    assert res["bad_expected"]["crc_errors"] == 1 and res["bad_expected"]["unknown_commands"] == 1
    assert res["bad_expected"]["timeouts"] == 1
    assert idle["faults"] == 0 and after_bad["faults"] == 0
    assert res["load_gain_result"] == fmt.Result.UNSUPPORTED

    # Logger: a full record, and its y column is exactly the ADC words the plant produced, in
    # order, starting at the core tick after the START frame arrived: that tick latches the
    # last conversion started before the frame's end (index mark - 1) or the next one.
    assert len(log) == s["log_depth"]
    assert res["status_full"]["log_count"] == s["log_depth"]
    ys = [int(e["y"]) for e in log]
    hits = _offset(fed, ys)
    assert hits, "logged y is not the sequence the ADC delivered"
    first = hits[0]
    start_mark = res["start_marks"][0]
    assert start_mark - 1 <= first <= start_mark, (first, start_mark)

    # u: the PWM mean voltage over the window after the conversion that fed entry k is the
    # logged u of entry k, within the PWM's resolution (one count of 1/period each side, and
    # the on-time rounding); dead band cancels between the diagonals.
    tol = 2 * supply / period + 1e-9
    us = [e["u"] for e in log]
    volts = res["volts"]
    err = [abs(volts[first + k + 1] - us[k]) for k in range(len(us) - 1)]
    assert max(err) <= tol, (max(err), tol)
    assert max(abs(u) for u in us) > 1.0          # the maneuver did drive the coil

    # Profile: the reference ends on the target; the true slider settles in the paper's
    # +-30 um band around it (164 counts at 5.46 counts/um).
    target = res["target"]
    assert log[-1]["z2"] == pytest.approx(0.0, abs=2.0)
    band = 30 * CFG.sensor_gain_counts_per_um
    assert abs(res["true_counts_before_fault"] - target) < band, \
        res["true_counts_before_fault"] - target
    assert not res["status_settled"]["flags"] & fmt.Flag.MOVING

    # Watchdog: a rail reading latches SENSOR_RANGE, START is refused, the coil sees exactly
    # 0 V mean (equal a and b on-times) in every window after the fault, and the fault stays
    # latched after the sensor recovers until CLEAR_FAULTS.
    fault = res["status_fault"]["faults"]
    assert fault & fmt.Fault.SENSOR_RANGE and fault & (1 << 8)
    assert res["start_during_fault"] == fmt.Result.FAULT
    lo, hi = res["fault_measured_from"], res["fault_measured_to"]
    assert hi - lo >= 3
    for cyc, da, db in res["windows"][lo:hi]:
        assert da[0] == db[0] and cyc == period
    assert res["status_still_latched"]["faults"] == fault
    assert res["clear_result"] == fmt.Result.OK
    assert res["status_cleared"]["faults"] == 0
    print(json.dumps({"setting": setting, "wall_s": res["wall_s"],
                      "sim_time_ns": res["sim_time_ns"],
                      "settle_error_counts": res["true_counts_before_fault"] - target,
                      "max_u_err_volts": max(err), "ticks": len(fed)}))
