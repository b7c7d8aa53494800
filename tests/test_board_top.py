"""The board design: dispatcher (with bad frames), build plan contents, and the whole board in
closed loop with the MuJoCo plant on Icarus and Verilator (``tests/tb/board_tb.py``).

Closed-loop settings (measured run times are in the final report):

* Icarus, shortened: 480-cycle tick (the core's per-tick arithmetic does not depend on it; the
  PWM period is the tick, so its resolution is 480 counts instead of 2,400), SPI SCLK = clk/2,
  UART at clk/5 (10 MBd), a 255-entry log (12.2 ms: the 1 mm maneuver's profile is 248 ticks),
  2-cycle dead band;
* Verilator, the real timing except the UART: 2,400-cycle tick (48 us at 50 MHz), 3.125 MHz
  SCLK, 10-cycle dead band, the paper's 2,047-entry log; UART at clk/16 (3.125 MBd) instead of
  115,200 baud, because the 18 kB log at 115,200 baud is 1.6 s of board time (80 M cycles).
  Measured: ~150 s to build (cached afterwards) and ~100 s to run 8.2 M cycles.

The plant's tick stays 48 us in both: one plant step per conversion.
"""

import json
import random
import re

import pytest
from amaranth.back import verilog
from amaranth.sim import Simulator

from boards.de0_nano import EXT_ADC_PINS, HBRIDGE_PINS, UART_PINS
from gen.board import pwm_code
from hdl.board import BoardTop
from gen.config import preset
from gen.design import derive
from hdl.io import link_format as fmt
from hdl.io.dispatch import Dispatcher
from hdl.io.link import COUNTERS, FrameParser, ResponseFramer
from hdl.io.logger import log_layout
from sim.rtl.hdlsim import REPO, config_key, run_cocotb
from boards.host import protocol

CFG = preset("experiment", channels=1)

# --- dispatcher: parser -> dispatcher -> framer, driven with host frames ---------------------------


def dispatch_run(frames, *, gain_count=0, gain_bits=32, safe=False, status_values=None,
                 log_words=None, depth=40, gap=400):
    """Feed host frames (or ("gap", n)) into parser+dispatcher+framer; return the bytes out,
    the action strobes seen and the parser counters."""
    from amaranth import Module
    from amaranth.lib import wiring
    layout = log_layout(derive(CFG), depth=depth)
    m = Module()
    m.submodules.parser = parser = FrameParser(timeout_cycles=200)
    m.submodules.disp = disp = Dispatcher(channels=1, layout=layout, gain_count=gain_count,
                                          gain_bits=gain_bits)
    m.submodules.framer = framer = ResponseFramer()
    wiring.connect(m, parser.request, disp.request)
    wiring.connect(m, disp.header, framer.header)
    wiring.connect(m, disp.payload, framer.payload)
    out = bytearray()
    actions = []
    counters = {}
    status_values = status_values or {}
    log_words = log_words or {}

    async def feed(ctx):
        ctx.set(disp.safe, int(safe))
        for name, value in status_values.items():
            ctx.set(getattr(disp, name), value)
        for event in frames:
            if isinstance(event, tuple):
                await ctx.tick().repeat(event[1])
                continue
            for byte in event:
                ctx.set(parser.rx.payload, byte)
                ctx.set(parser.rx.valid, 1)
                await ctx.tick()
                ctx.set(parser.rx.valid, 0)
                await ctx.tick().repeat(2)
            await ctx.tick().repeat(gap)
        counters.update({name: ctx.get(getattr(parser, name)) for name in COUNTERS})

    async def sink(ctx):
        ctx.set(framer.tx.ready, 1)
        async for _, _, valid, byte, start, clear, gw, gi, gv, target, addr in ctx.tick().sample(
                framer.tx.valid, framer.tx.payload, disp.start, disp.clear_faults,
                disp.gain_write, disp.gain_index, disp.gain_value, disp.targets[0],
                disp.log_addr):
            if valid:
                out.append(byte)
            if start:
                actions.append(("start", target))
            if clear:
                actions.append(("clear",))
            if gw:
                actions.append(("gain", gi, gv))
            # the logger's read port: one cycle of latency
            ctx.set(disp.log_data, log_words.get(addr, 0))

    sim = Simulator(m)
    sim.add_clock(1e-6)
    sim.add_testbench(feed)
    sim.add_process(sink)
    sim.run()
    dec = protocol.FrameDecoder(max_payload=255, requests=False)
    return dec.feed(out), actions, counters, layout


def test_dispatch_actions_and_results():
    frames = [protocol.set_targets(40000, 5, 6), protocol.start(), protocol.clear_faults(),
              protocol.load_gains(0, 7)]
    got, actions, counters, _ = dispatch_run(frames)
    assert [protocol.decode_result(f, c) for f, c in zip(got, (
        fmt.Command.SET_TARGETS, fmt.Command.START, fmt.Command.CLEAR_FAULTS,
        fmt.Command.LOAD_GAINS))] == [fmt.Result.OK, fmt.Result.OK, fmt.Result.OK,
                                      fmt.Result.UNSUPPORTED]
    assert actions == [("start", 40000), ("clear",)]
    assert counters["frames_ok"] == 4


def test_dispatch_start_refused_while_safe():
    got, actions, _, _ = dispatch_run([protocol.start()], safe=True)
    assert protocol.decode_result(got[0], fmt.Command.START) == fmt.Result.FAULT
    assert actions == []


def test_dispatch_gain_writes():
    frames = [protocol.load_gains(2, 0xDEADBEEF), protocol.load_gains(3, 1)]
    got, actions, _, _ = dispatch_run(frames, gain_count=3)
    assert [protocol.decode_result(f, fmt.Command.LOAD_GAINS) for f in got] == [
        fmt.Result.OK, fmt.Result.BAD_ARGUMENT]
    assert actions == [("gain", 2, 0xDEADBEEF)]


def test_dispatch_gain_wider_than_register_refused():
    """With 18-bit gain registers a 32-bit value is refused (BAD_ARGUMENT), never truncated."""
    frames = [protocol.load_gains(1, 1 << 18), protocol.load_gains(1, (1 << 18) - 1)]
    got, actions, _, _ = dispatch_run(frames, gain_count=7, gain_bits=18)
    assert [protocol.decode_result(f, fmt.Command.LOAD_GAINS) for f in got] == [
        fmt.Result.BAD_ARGUMENT, fmt.Result.OK]
    assert actions == [("gain", 1, (1 << 18) - 1)]


def test_board_with_runtime_gains_elaborates():
    from amaranth.back import verilog
    text = verilog.convert(BoardTop(CFG, runtime_gains=True), name="board", emit_src=False)
    assert "gain_kp_t" in text


def test_dispatch_status_snapshot():
    rng = random.Random(3)
    values = {name: rng.randrange(65536) for name in fmt.STATUS_FIELDS
              if name not in COUNTERS}
    got, _, counters, _ = dispatch_run([protocol.read_status()], status_values=values)
    status = protocol.decode_status(got[0])
    assert {k: status[k] for k in values} == values


def test_dispatch_log_blocks():
    depth = 40
    layout = log_layout(derive(CFG), depth=depth)
    rng = random.Random(5)
    words = {a: rng.getrandbits(layout.width) for a in range(depth)}
    E = layout.block_entries
    blocks = [0, 1, 2, 7]
    got, _, _, layout = dispatch_run([protocol.read_log(b) for b in blocks], log_words=words,
                                     depth=depth, gap=3000)
    for block, frame in zip(blocks, got):
        addrs = range(block * E, min(depth, (block + 1) * E))
        expected = b"".join(words[a].to_bytes(layout.entry_bytes, "big") for a in addrs)
        assert protocol.decode_log_block(frame) == expected, block
    assert len(got) == len(blocks)
    assert protocol.decode_log_block(got[-1]) == b""   # past the end: an empty block


def test_dispatch_bad_frames_never_act():
    good = protocol.start()
    bad_crc = bytearray(protocol.set_targets(1, 2, 3))
    bad_crc[6] ^= 0x10
    frames = [bytes(bad_crc), protocol.encode_frame(0x7E, b""),
              protocol.encode_frame(fmt.Command.START, b"\x00"),   # wrong length, good CRC
              protocol.set_targets(1, 2, 3)[:4], ("gap", 300), good]
    got, actions, counters, _ = dispatch_run(frames)
    assert [f.command for f in got] == [fmt.Command.START | fmt.RESPONSE_FLAG]
    assert actions == [("start", 0)]    # targets never set: the corrupt SET_TARGETS was dropped
    expected = protocol.FrameDecoder()
    for event in frames:
        if isinstance(event, tuple):
            expected.timeout()
        else:
            expected.feed(event)
    assert {k: counters[k] for k in expected.counters} == expected.counters


def test_dispatcher_bad_parameters():
    layout = log_layout(derive(CFG))
    with pytest.raises(ValueError, match=r"channels must be in range \[1, 3\], not 4"):
        Dispatcher(channels=4, layout=layout)
    with pytest.raises(TypeError, match=r"layout must be a LogLayout, not 3"):
        Dispatcher(layout=3)
    with pytest.raises(ValueError, match=r"gain_count must be in range \[0, 255\], not 256"):
        Dispatcher(layout=layout, gain_count=256)


# --- board top parameters and PWM scaling ---------------------------------------------------------


def test_board_top_bad_parameters():
    with pytest.raises(ValueError, match=r"sensor 'ext_adc' reads one channel; cfg.channels is 3"):
        BoardTop(preset("experiment"))
    with pytest.raises(ValueError, match=r"sensor must be one of 'ext_adc', 'onboard', not 'x'"):
        BoardTop(CFG, sensor="x")
    with pytest.raises(ValueError, match=r"tick_divider = 60 is too short: .* allowed "
                                         r"tick_divider >= \d+"):
        BoardTop(CFG, tick_divider=60, sclk_div=1)
    with pytest.raises(TypeError, match=r"runtime_gains must be a bool, not 1"):
        BoardTop(CFG, runtime_gains=1)
    with pytest.raises(ValueError, match=r"adc_channels must have 3 entries"):
        BoardTop(preset("experiment"), sensor="onboard", adc_channels=(0, 1))
    with pytest.raises(TypeError, match=r"cfg must be an AdrcConfig, not 'experiment'"):
        BoardTop("experiment")


def test_pwm_code_full_scale_is_supply():
    d = derive(CFG)
    fs = 2 ** 15 - 1
    assert pwm_code(d.u_limit_raw, d.u_limit_raw) == fs
    assert pwm_code(-d.u_limit_raw, d.u_limit_raw) == -fs
    assert pwm_code(0, d.u_limit_raw) == 0
    for u in (1, 4095, 12345, 98303, -777):
        assert abs(pwm_code(u, d.u_limit_raw) - u * fs / d.u_limit_raw) <= 0.5 + 1e-3


# --- build plan ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plan_files():
    from boards.build import make_plan
    plan, _ = make_plan(CFG)
    return plan.files


def _locations(qsf):
    return dict(re.findall(r'set_location_assignment -to "(\S+)" PIN_(\w+)', qsf))


def test_plan_pins(plan_files):
    from tests.test_board_platform import (CLOCK_50, GPIO_0, GPIO_0_IN, LED, header_40)
    qsf = next(v for k, v in plan_files.items() if k.endswith(".qsf"))
    loc = _locations(qsf)
    header = header_40(GPIO_0, GPIO_0_IN)
    by_port = {port: pin for port, pin in loc.items()}

    def pin_of(fragment):
        hits = [pin for port, pin in by_port.items() if fragment in port]
        assert len(hits) == 1, (fragment, hits)
        return hits[0]

    assert pin_of("uart_0__rx") == header[UART_PINS[0]]
    assert pin_of("uart_0__tx") == header[UART_PINS[1]]
    cs, clk, cipo = EXT_ADC_PINS
    assert pin_of("ext_adc_0__cs") == header[cs]
    assert pin_of("ext_adc_0__clk") == header[clk]
    assert pin_of("ext_adc_0__cipo") == header[cipo]
    a, b, en = HBRIDGE_PINS[0]
    assert (pin_of("hbridge_0__a"), pin_of("hbridge_0__b"), pin_of("hbridge_0__en")) == (
        header[a], header[b], header[en])
    assert not any("hbridge_1" in port for port in loc)   # one channel: one bridge
    assert {pin_of(f"led_{k}__io") for k in range(8)} == set(LED)
    assert CLOCK_50 in loc.values()
    assert "EP4CE22F17C6" in qsf


def test_plan_sdc_clock(plan_files):
    from tests.test_board_platform import CLOCK_50
    qsf = next(v for k, v in plan_files.items() if k.endswith(".qsf"))
    sdc = next(v for k, v in plan_files.items() if k.endswith(".sdc"))
    clk_port = next(port for port, pin in _locations(qsf).items() if pin == CLOCK_50)
    assert re.search(rf'create_clock .*-period 20(\.0+)? \[get_ports "{clk_port}"\]', sdc)


def test_plan_has_verilog_and_script(plan_files):
    names = set(plan_files)
    assert {"adrc_board.v", "adrc_board.qsf", "adrc_board.sdc"} <= names
    assert any(n.startswith("build_adrc_board") for n in names)
    assert "module adrc_board" in plan_files["adrc_board.v"]


def test_build_without_quartus_writes_project(tmp_path, monkeypatch, capsys):
    from boards import build
    for var in ("AMARANTH_ENV_QUARTUS", "QUARTUS_MAP"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    rc = build.main(["--out", str(tmp_path / "de0")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Quartus is needed" in text
    for name in ("adrc_board.v", "adrc_board.qsf", "adrc_board.sdc", "adrc_board_plan.zip"):
        assert (tmp_path / "de0" / name).exists(), name


# --- whole board in closed loop ---------------------------------------------------------------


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
# done, conversion + latency = 41 + 81 cycles into the window (the one-channel latency was 31
# cycles before the compact core): at 240 and 320 cycles the check failed by 0.31 and 0.22 V.
SETTINGS = {
    "icarus": dict(tick_divider=480, sclk_div=1, baud=50e6 / 5, log_depth=255, dead_cycles=2),
    "verilator": dict(tick_divider=2400, sclk_div=8, baud=50e6 / 16, log_depth=2047,
                      dead_cycles=10),
}


def run_board(sim):
    s = SETTINGS[sim]
    board = BoardTop(CFG, **s)
    info = board.describe()
    key = config_key(CFG, s["tick_divider"], json.dumps(s, sort_keys=True))
    bd = REPO / "build" / "tests" / f"board_{sim}_{key}"
    bd.mkdir(parents=True, exist_ok=True)
    v = bd / "adrc_board.v"
    # Always emitted (4 s): the cache key does not cover the sources of the core and the blocks.
    text = verilog.convert(board, name="adrc_board", emit_src=False)
    if not v.exists() or v.read_text() != text:
        v.write_text(text)
    n = CFG.channels
    w = bd / "adrc_board_tb.v"
    # The clock is in the HDL on both: driven from cocotb's Clock the Verilator run managed
    # only ~31k cycles/s (measured: 262 s for 8.2 M cycles); Verilator needs --timing for it.
    clock = "  always #10 clk = ~clk;\n"
    w.write_text(WRAPPER.format(n1=n - 1, clock=clock,
                                counters="".join(COUNTER.format(i=i) for i in range(n))))
    args = {"cfg": CFG.to_dict(), "tick_divider": s["tick_divider"], "hdl_clock": True,
            "uart_divider": info["uart_divider"], "log_depth": s["log_depth"], "seed": 3,
            "noise_counts": 8.0, "move_counts": 5460,   # 1 mm at 5.46 counts/um
            "poll_s": 40 * s["tick_divider"] * 20e-9, "slack_s": 200e-6,
            "experiment_timeout_s": 3 * s["log_depth"] * s["tick_divider"] * 20e-9,
            "settle_s": 20 * s["tick_divider"] * 20e-9,
            "fault_s": 6 * s["tick_divider"] * 20e-9}
    build_args = ["--timing", "-CFLAGS", "-std=c++20"] if sim == "verilator" else []
    res = run_cocotb(sim, [v, w], "adrc_board_tb", "board_tb", bd, args, build_args=build_args)
    return res, info, s


def _offset(haystack, needle):
    """Index of ``needle`` as a contiguous run in ``haystack`` (all matches)."""
    n = len(needle)
    return [k for k in range(len(haystack) - n + 1) if haystack[k:k + n] == needle]


@pytest.mark.parametrize("sim", ["icarus", "verilator"])
def test_whole_board_closed_loop(sim):
    res, info, s = run_board(sim)
    layout = log_layout(derive(CFG), depth=s["log_depth"])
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
    print(json.dumps({"sim": sim, "wall_s": res["wall_s"], "sim_time_ns": res["sim_time_ns"],
                      "settle_error_counts": res["true_counts_before_fault"] - target,
                      "max_u_err_volts": max(err), "ticks": len(fed)}))
