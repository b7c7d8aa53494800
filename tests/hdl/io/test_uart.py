"""Amaranth simulation tests of the UART (``hdl.io.uart``) against a behavioural model."""

import random

import pytest
from amaranth import Module
from amaranth.sim import Simulator

from hdl.io.uart import UARTRx, UARTTx, baud_divider
from tests.helpers.amaranth_run import CLK_HZ, run


def uart_bits(byte):
    """Line levels of one 8N1 frame: start, 8 data bits LSB first, stop."""
    return [0] + [(byte >> i) & 1 for i in range(8)] + [1]


async def drive_uart(ctx, line, frames, bit_cycles):
    """Drive ``line`` with ``frames`` (lists of levels), each level for ``bit_cycles`` cycles.

    ``bit_cycles`` may be fractional (a transmitter with a baud error): edges are placed at the
    rounded ideal times, as a real transmitter's edges land on the nearest receiver clock.
    """
    t = 0.0
    now = 0
    for levels in frames:
        for level in levels:
            ctx.set(line, level)
            t += bit_cycles
            await ctx.tick().repeat(round(t) - now)
            now = round(t)
    ctx.set(line, 1)


async def sample_uart(ctx, line, count, bit_cycles, timeout_cycles):
    """Decode ``count`` 8N1 frames from ``line`` by sampling mid-bit; returns (bytes, stop bits)."""
    out, stops = [], []
    waited = 0
    while len(out) < count:
        await ctx.tick()
        waited += 1
        assert waited < timeout_cycles, "no start bit"
        if ctx.get(line) == 0:
            await ctx.tick().repeat(bit_cycles // 2)
            assert ctx.get(line) == 0, "start bit too short"
            value = 0
            for i in range(8):
                await ctx.tick().repeat(bit_cycles)
                value |= ctx.get(line) << i
            await ctx.tick().repeat(bit_cycles)
            stops.append(ctx.get(line))
            out.append(value)
            waited = 0
    return out, stops


@pytest.mark.parametrize("baud", [115200, 1_000_000])
def test_uart_tx_bit_level(baud):
    dut = UARTTx(clk_freq_hz=CLK_HZ, baud=baud)
    data = [0x55, 0x00, 0xFF, 0xA5, 0x3C]
    received = []

    async def feed(ctx):
        for byte in data:
            ctx.set(dut.data.payload, byte)
            ctx.set(dut.data.valid, 1)
            await ctx.tick().until(dut.data.ready)
        ctx.set(dut.data.valid, 0)

    async def check(ctx):
        got, stops = await sample_uart(ctx, dut.tx, len(data), dut.divider, 20 * dut.divider)
        received.extend(got)
        assert stops == [1] * len(data)

    run(dut, feed, check)
    assert received == data
    assert abs(dut.baud - baud) / baud <= 0.02


def test_uart_tx_frame_timing():
    # Back-to-back frames: each frame is exactly 10 bit periods, no gap, idle high after.
    dut = UARTTx(clk_freq_hz=CLK_HZ, baud=1_000_000)
    levels = []

    async def tb(ctx):
        assert ctx.get(dut.tx) == 1
        for byte in (0x0F, 0xF0):
            ctx.set(dut.data.payload, byte)
            ctx.set(dut.data.valid, 1)
            await ctx.tick().until(dut.data.ready)
        ctx.set(dut.data.valid, 0)

    async def record(ctx):
        for _ in range(25 * dut.divider):
            await ctx.tick()
            levels.append(ctx.get(dut.tx))

    run(dut, tb, record)
    start = levels.index(0)
    expected = []
    for byte in (0x0F, 0xF0):
        for level in uart_bits(byte):
            expected += [level] * dut.divider
    assert levels[start:start + len(expected)] == expected
    assert set(levels[start + len(expected):]) == {1}


@pytest.mark.parametrize("baud, skew", [(115200, 1.0), (1_000_000, 1.015), (1_000_000, 0.985)])
def test_uart_rx_bit_level(baud, skew):
    # skew: the sender's bit time relative to nominal (+-1.5 % of baud error is tolerated).
    dut = UARTRx(clk_freq_hz=CLK_HZ, baud=baud)
    rng = random.Random(baud)
    data = [0x00, 0xFF, 0x55, 0xAA] + [rng.randrange(256) for _ in range(4 if baud > 2e5 else 0)]
    got = []

    async def sender(ctx):
        await ctx.tick().repeat(7)
        await drive_uart(ctx, dut.rx, [uart_bits(b) for b in data], dut.divider * skew)
        await ctx.tick().repeat(3 * dut.divider)

    async def receiver(ctx):
        ctx.set(dut.data.ready, 1)
        while len(got) < len(data):
            await ctx.tick()
            assert not ctx.get(dut.framing_error)
            if ctx.get(dut.data.valid):
                got.append(ctx.get(dut.data.payload))

    run(dut, sender, receiver)
    assert got == data


def test_uart_rx_rejects_short_start_glitch():
    dut = UARTRx(clk_freq_hz=CLK_HZ, baud=1_000_000)
    events = []

    async def sender(ctx):
        await ctx.tick().repeat(5)
        # A low pulse of a third of a bit is noise, not a start bit.
        await drive_uart(ctx, dut.rx, [[0, 1, 1]], dut.divider / 3)
        await ctx.tick().repeat(2 * dut.divider)
        await drive_uart(ctx, dut.rx, [uart_bits(0x42)], dut.divider)
        await ctx.tick().repeat(2 * dut.divider)

    async def monitor(ctx):
        ctx.set(dut.data.ready, 1)
        async for _, _, valid, payload, ferr in ctx.tick().sample(
                dut.data.valid, dut.data.payload, dut.framing_error):
            if valid:
                events.append(payload)
            if ferr:
                events.append("framing")

    sim = Simulator(dut)
    sim.add_clock(1 / CLK_HZ)
    sim.add_testbench(sender)
    sim.add_process(monitor)
    sim.run()
    assert events == [0x42]


def test_uart_rx_framing_error_then_recovers():
    dut = UARTRx(clk_freq_hz=CLK_HZ, baud=1_000_000)
    events = []
    bad = uart_bits(0x81)[:-1] + [0, 0, 0]  # stop bit (and beyond) low: a framing error

    async def sender(ctx):
        await ctx.tick().repeat(5)
        await drive_uart(ctx, dut.rx, [bad, [1, 1], uart_bits(0x7E)], dut.divider)
        await ctx.tick().repeat(2 * dut.divider)

    async def monitor(ctx):
        ctx.set(dut.data.ready, 1)
        async for _, _, valid, payload, ferr in ctx.tick().sample(
                dut.data.valid, dut.data.payload, dut.framing_error):
            if valid:
                events.append(payload)
            if ferr:
                events.append("framing")

    sim = Simulator(dut)
    sim.add_clock(1 / CLK_HZ)
    sim.add_testbench(sender)
    sim.add_process(monitor)
    sim.run()
    assert events == ["framing", 0x7E]


def test_uart_loopback():
    m = Module()
    m.submodules.tx = tx = UARTTx(clk_freq_hz=CLK_HZ, baud=1_000_000)
    m.submodules.rx = rx = UARTRx(clk_freq_hz=CLK_HZ, baud=1_000_000)
    m.d.comb += rx.rx.eq(tx.tx)
    data = list(range(0, 256, 37))
    got = []

    async def feed(ctx):
        for byte in data:
            ctx.set(tx.data.payload, byte)
            ctx.set(tx.data.valid, 1)
            await ctx.tick().until(tx.data.ready)
        ctx.set(tx.data.valid, 0)

    async def drain(ctx):
        ctx.set(rx.data.ready, 1)
        while len(got) < len(data):
            await ctx.tick()
            if ctx.get(rx.data.valid):
                got.append(ctx.get(rx.data.payload))

    run(m, feed, drain)
    assert got == data


def test_baud_divider_values():
    assert baud_divider(50e6, 115200) == round(50e6 / 115200) == 434
    assert baud_divider(50e6, 1e6) == 50


@pytest.mark.parametrize("cls", [UARTTx, UARTRx])
def test_uart_bad_parameters(cls):
    # 50 MHz / 7 Mbaud: the nearest divider 7 gives 7.14 Mbaud, 2.04 % off.
    with pytest.raises(ValueError, match=r"baud 7000000 is not reachable .* error 2\.04%; "
                                         r"allowed error <= 2%"):
        cls(clk_freq_hz=CLK_HZ, baud=7_000_000)
    with pytest.raises(ValueError, match=r"baud 20000000 needs a divider of 2 .* allowed baud "
                                         r"<= clk_freq_hz / 4 = 1.25e\+07"):
        cls(clk_freq_hz=CLK_HZ, baud=20_000_000)
    with pytest.raises(ValueError, match=r"baud = 0 is out of range: allowed baud > 0"):
        cls(clk_freq_hz=CLK_HZ, baud=0)
    with pytest.raises(TypeError, match=r"clk_freq_hz must be a real number, not '50e6'"):
        cls(clk_freq_hz="50e6", baud=115200)
