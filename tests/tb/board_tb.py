"""cocotb test: the whole board design in closed loop with the MuJoCo plant, through its pins.

Around the emitted :class:`hdl.board.BoardTop` the Verilog wrapper (``tests/hdl/test_board.py``
writes it) has a free-running clock (on Icarus; on Verilator cocotb's Clock drives it), a 16-bit
SPI ADC model whose DOUT shifts ``adc_value`` out (MSB first, a new bit after every SCLK falling
edge that follows a rising one) and, per channel, free-running counters of the clock cycles with
gate ``a`` and gate ``b`` on.

This module supplies the rest of the rig:

* the plant: on every rising edge of the ADC's chip select (one conversion per control tick)
  the mean coil voltage of the elapsed window, ``supply * (cycles_a - cycles_b) / cycles``, is
  held on the single-actuator :class:`sim.plant.Plant` for one tick, and its new sensor reading
  becomes ``adc_value`` for this conversion (dead-band intervals count as 0 V);
* a UART model (8N1, bit timing from the board's divider) on ``uart_rx`` / ``uart_tx``;
* the host: :mod:`boards.host.tool` (``Board``, ``run_experiment``) runs in a bridge thread over a
  link that drives the UART model, exactly as it would drive a serial port.

Everything measured is written to ``results.json``; the pytest side makes the checks.
"""

import json
import time

import cocotb
from cocotb.clock import Clock
from cocotb.queue import Queue
from cocotb.task import bridge, resume
from cocotb.triggers import FallingEdge, RisingEdge, SimTimeoutError, Timer, with_timeout

from boards.host import protocol
from boards.host.tool import Board, Link, run_experiment
from gen.config import AdrcConfig
from gen.design import derive
from hdl.io.logger import log_layout
from sim.plant import Plant, PlantConfig
from sim.rtl.hdlsim import tb_args

CLOCK_NS = 20


class UartModel:
    """8N1 line model: ``send`` drives ``uart_rx`` bit by bit; ``monitor`` takes the bytes of
    ``uart_tx`` from the bench's receiver (``rx_valid``, ``rx_byte``, ``rx_stop`` in
    ``tests/hdl/test_board.py``'s wrapper), one wake per byte: the log readout is about 10^4
    bytes, and a wake per bit was most of the Python time of the Verilator run."""

    def __init__(self, dut, bit_cycles):
        self.dut = dut
        self.bit_ns = bit_cycles * CLOCK_NS
        self.received = Queue()
        self.framing_errors = 0

    async def send(self, data):
        for byte in bytes(data):
            for level in [0] + [(byte >> i) & 1 for i in range(8)] + [1]:
                self.dut.uart_rx.value = level
                await Timer(self.bit_ns, unit="ns")

    async def monitor(self):
        while True:
            await RisingEdge(self.dut.rx_valid)
            # read where every register of that edge has settled (not in ReadOnly: the queue
            # wakes the host side, which may write uart_rx at once)
            await FallingEdge(self.dut.clk)
            if not int(self.dut.rx_stop.value):
                self.framing_errors += 1
            self.received.put_nowait(int(self.dut.rx_byte.value))

    async def recv(self, timeout_s):
        try:
            first = await with_timeout(self.received.get(), round(timeout_s * 1e9), "ns")
        except SimTimeoutError:
            return b""
        out = [first]
        while not self.received.empty():
            out.append(self.received.get_nowait())
        return bytes(out)


class SimLink(Link):
    """The host tool's link over the UART model; only usable from a bridge thread."""

    def __init__(self, uart, rig):
        self.rig = rig
        self.start_marks = []        # conversions done when each START frame was fully sent
        self._send = resume(uart.send)
        self._recv = resume(uart.recv)
        self._sleep = resume(self._sleep_async)
        self.sent = bytearray()

    @staticmethod
    async def _sleep_async(seconds):
        await Timer(round(seconds * 1e9), unit="ns")

    def write(self, data):
        self.sent += data
        self._send(data)
        if bytes(data) == protocol.start():
            self.start_marks.append(len(self.rig.fed))

    def read(self, timeout_s):
        return self._recv(timeout_s)

    def sleep(self, seconds):
        self._sleep(seconds)


class Rig:
    """Plant + ADC + PWM averaging, stepped on every conversion."""

    def __init__(self, dut, cfg, args):
        self.dut = dut
        self.n = cfg.channels
        self.supply = cfg.supply_volts
        self.plant = Plant(PlantConfig.for_controller(cfg, model="single", seed=args["seed"],
                                                      noise_counts=args["noise_counts"]))
        self.reading = [int(c) for c in self.plant.reset()]
        self.override = None         # fixed ADC word (fault injection) instead of the plant
        self.fed = []                # ADC word of every conversion
        self.volts = []              # mean coil voltage of the window before each conversion
        self.true_counts = []
        self.windows = []            # (cycles, a_cycles, b_cycles) per conversion
        self._last = None
        self.dut.adc_value.value = self.reading[0]

    def counters(self):
        d = self.dut
        return (int(d.cycles.value),
                [int(getattr(d, f"a_cycles_{i}").value) for i in range(self.n)],
                [int(getattr(d, f"b_cycles_{i}").value) for i in range(self.n)])

    async def run(self):
        while True:
            await RisingEdge(self.dut.adc_cs)
            now = self.counters()
            if self._last is None:
                volts = [0.0] * self.n
                window = (0, [0] * self.n, [0] * self.n)
            else:
                cyc = now[0] - self._last[0]
                da = [a - b for a, b in zip(now[1], self._last[1])]
                db = [a - b for a, b in zip(now[2], self._last[2])]
                volts = [self.supply * (x - y) / cyc for x, y in zip(da, db)]
                window = (cyc, da, db)
            self._last = now
            self.reading = [int(c) for c in self.plant.step(volts)]
            word = self.reading[0] if self.override is None else self.override
            self.dut.adc_value.value = word
            self.fed.append(word)
            self.volts.append(volts[0])
            self.windows.append(window)
            self.true_counts.append(float(self.plant.true_counts[0]))


def host_session(board, layout, args, rig, uart_link):
    """The host's part, blocking calls over the simulated serial link."""
    out = {}
    out["status_idle"] = board.status()
    # Bad frames first: a CRC error, an unknown command and a truncated frame (then the gap the
    # host leaves before retrying). None may be acted on; each must be counted.
    good = protocol.set_targets(1, 2, 3)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x01
    bad = [bytes(bad_crc), protocol.encode_frame(0x7E, b"\x00"), good[:5]]
    for frame in bad:
        uart_link.write(frame)
        uart_link.sleep(board.gap_s)
    decoder = protocol.FrameDecoder()
    for frame in bad:
        decoder.feed(frame)
        decoder.timeout()
    out["bad_expected"] = dict(decoder.counters)
    out["status_after_bad"] = board.status()
    out["load_gain_result"] = int(board.load_gain(0, 1234))
    start_counts = out["status_after_bad"]["sensor_0"]
    target = start_counts + args["move_counts"]
    out["target"] = target
    out["fed_before_start"] = len(rig.fed)
    entries, status = run_experiment(board, layout, [target], poll_s=args["poll_s"],
                                     timeout_s=args["experiment_timeout_s"])
    out["fed_after_full"] = len(rig.fed)
    out["status_full"] = status
    out["log"] = [{k: e[k] for k in layout.names} for e in entries]
    # Let the loop run on; then the watchdog: a rail reading.
    uart_link.sleep(args["settle_s"])
    out["true_counts_before_fault"] = rig.true_counts[-1]
    out["status_settled"] = board.status()
    out["fault_from_conversion"] = len(rig.fed)
    rig.override = 0
    uart_link.sleep(args["fault_s"])
    out["status_fault"] = board.status()
    out["start_during_fault"] = int(board.start())
    out["fault_measured_from"] = len(rig.fed)
    uart_link.sleep(args["fault_s"])
    out["fault_measured_to"] = len(rig.fed)
    rig.override = None
    uart_link.sleep(args["fault_s"])
    out["status_still_latched"] = board.status()
    out["clear_result"] = int(board.clear_faults())
    out["status_cleared"] = board.status()
    return out


@cocotb.test()
async def closed_loop(dut):
    a = tb_args()
    cfg = AdrcConfig(**a["cfg"])
    design = derive(cfg)
    layout = log_layout(design, depth=a["log_depth"])
    rig = Rig(dut, cfg, a)
    uart = UartModel(dut, a["uart_divider"])
    if not a["hdl_clock"]:
        cocotb.start_soon(Clock(dut.clk, CLOCK_NS, unit="ns").start())
    dut.uart_rx.value = 1
    dut.rst.value = 1
    await Timer(10 * CLOCK_NS, unit="ns")
    await FallingEdge(dut.clk)
    dut.rst.value = 0
    cocotb.start_soon(rig.run())
    cocotb.start_soon(uart.monitor())
    link = SimLink(uart, rig)
    board = Board(link, baud=1e9 / (a["uart_divider"] * CLOCK_NS), slack_s=a["slack_s"])
    # Let the board take a few samples before the host talks.
    await Timer(a["tick_divider"] * CLOCK_NS * 5, unit="ns")
    t0 = time.time()
    out = await bridge(host_session)(board, layout, a, rig, link)
    out["wall_s"] = time.time() - t0
    out["sim_time_ns"] = cocotb.simtime.get_sim_time("ns")
    out.update(fed=rig.fed, volts=rig.volts, true_counts=rig.true_counts,
               windows=rig.windows, framing_errors=uart.framing_errors,
               sent_bytes=len(link.sent), start_marks=link.start_marks)
    with open("results.json", "w") as fh:
        json.dump(out, fh)
