"""Amaranth simulation tests of the SPI ADC readers (``hdl.io.spi_adc``) against a model of
the converter."""

import random

import pytest
from amaranth.sim import Simulator

from hdl.io.spi_adc import Adc128s022, SpiAdc16Reader, scale_12_to_16
from tests.helpers.amaranth_run import CLK_HZ, run


def spi_adc_model(dut, convert, *, address_bits=True, log=None):
    """Behavioural SPI ADC driving ``dut.cipo``.

    DOUT: bit 15 of the frame word appears when CS is asserted, later bits after each SCLK falling
    edge that follows a rising edge (so mode 3's leading falling edge shifts nothing); DIN is
    latched on rising edges. ``convert(address)`` gives the 16-bit frame word. With
    ``address_bits`` (ADC128S022), DIN bits 13..11 select the address used in the *next* frame.
    """
    async def process(ctx):
        address, next_address = 0, 0
        prev_sclk, prev_cs = 1, 0
        word, bitpos, rises, din = 0, 15, 0, 0
        async for _, _, sclk, cs, copi in ctx.tick().sample(
                dut.sclk, dut.cs, getattr(dut, "copi", dut.cs)):
            if cs and not prev_cs:
                word, bitpos, rises, din = convert(address), 15, 0, 0
                ctx.set(dut.cipo, (word >> 15) & 1)
            elif cs and prev_sclk == 0 and sclk == 1:
                din = (din << 1) | copi
                rises += 1
                if rises == 5 and address_bits:
                    next_address = din & 7
            elif cs and prev_sclk == 1 and sclk == 0 and rises > 0:
                bitpos -= 1
                ctx.set(dut.cipo, (word >> bitpos) & 1 if bitpos >= 0 else 0)
            elif prev_cs and not cs:
                if log is not None:
                    log.append((rises, din))
                address = next_address
            prev_sclk, prev_cs = sclk, cs
    return process


@pytest.mark.parametrize("sclk_div", [2, 8])
def test_adc128s022_scan(sclk_div):
    rng = random.Random(sclk_div)
    channels = (3, 0, 7) if sclk_div == 2 else (1, 2)
    scans = [[rng.randrange(4096) for _ in range(8)] for _ in range(2)]
    scans[0][channels[0]] = 4095  # full scale must map to 65535
    current = {"values": scans[0]}
    dut = Adc128s022(channels=channels, sclk_div=sclk_div)
    frames = []
    results = []

    async def tb(ctx):
        for values in scans:
            current["values"] = values
            ctx.set(dut.start, 1)
            await ctx.tick()
            ctx.set(dut.start, 0)
            got = []
            while len(got) < len(channels):
                await ctx.tick()
                if ctx.get(dut.samples.valid):
                    got.append((ctx.get(dut.samples.payload.channel),
                                ctx.get(dut.samples.payload.counts)))
            await ctx.tick().until(~dut.busy)
            results.append(got)

    sim = Simulator(dut)
    sim.add_clock(1 / CLK_HZ)
    sim.add_process(spi_adc_model(dut, lambda a: current["values"][a] & 0xFFF, log=frames))
    sim.add_testbench(tb)
    sim.run()
    for values, got in zip(scans, results):
        assert got == [(ch, scale_12_to_16(values[ch])) for ch in channels]
    assert results[0][0][1] == 65535
    # Every frame has 16 SCLK rising edges; DIN carries the address in bits 13..11 only.
    assert all(rises == 16 and din & ~(7 << 11) == 0 for rises, din in frames)
    assert len(frames) == 2 * (len(channels) + 1)


def test_scale_12_to_16_is_monotonic_full_range():
    values = [scale_12_to_16(x) for x in range(4096)]
    assert values[0] == 0 and values[-1] == 65535
    assert all(b > a for a, b in zip(values, values[1:]))
    assert all(abs(v - x * 65535 / 4095) < 1 for x, v in enumerate(values))


def test_adc128s022_sclk_timing():
    dut = Adc128s022(channels=(0,), sclk_div=8)
    trace = []

    async def tb(ctx):
        ctx.set(dut.start, 1)
        await ctx.tick()
        ctx.set(dut.start, 0)
        for _ in range(2 * (16 * 16 + 40)):
            trace.append((ctx.get(dut.cs), ctx.get(dut.sclk)))
            await ctx.tick()

    run(dut, tb)
    # SCLK idles high (mode 3) whenever CS is deasserted; while asserted it runs at clk / 16.
    assert all(sclk == 1 for cs, sclk in trace if not cs)
    rising = [t for t in range(1, len(trace))
              if trace[t][1] and not trace[t - 1][1] and trace[t][0]]
    assert len(rising) == 2 * 16
    assert set(b - a for a, b in zip(rising[:16], rising[1:16])) == {16}


@pytest.mark.parametrize("sclk_idle", [1, 0])
def test_spi_adc16_reader(sclk_idle):
    rng = random.Random(sclk_idle)
    words = [0x8000, 0x0001, 0xFFFF] + [rng.randrange(65536) for _ in range(2)]
    dut = SpiAdc16Reader(sclk_div=3, sclk_idle=sclk_idle)
    queue = list(words)
    got = []

    async def tb(ctx):
        for _ in words:
            ctx.set(dut.start, 1)
            await ctx.tick()
            ctx.set(dut.start, 0)
            await ctx.tick().until(dut.sample.valid)
            got.append(ctx.get(dut.sample.payload))
            assert ctx.get(dut.sclk) == sclk_idle

    sim = Simulator(dut)
    sim.add_clock(1 / CLK_HZ)
    sim.add_process(spi_adc_model(dut, lambda _: queue.pop(0), address_bits=False))
    sim.add_testbench(tb)
    sim.run()
    assert got == words


@pytest.mark.parametrize("cls, kwargs, exc, match", [
    (Adc128s022, dict(sclk_div=0), ValueError,
     r"sclk_div = 0 is out of range: allowed 1 <= sclk_div <= 255"),
    (Adc128s022, dict(channels=(0, 8)), ValueError,
     r"channel = 8 is out of range: allowed 0 <= channel <= 7"),
    (Adc128s022, dict(channels=(1, 1)), ValueError, r"channels must be distinct, not \(1, 1\)"),
    (Adc128s022, dict(channels=()), ValueError, r"channels must have 1 to 8 entries, not 0"),
    (SpiAdc16Reader, dict(sclk_idle=2), ValueError,
     r"sclk_idle = 2 is out of range: allowed 0 <= sclk_idle <= 1"),
    (SpiAdc16Reader, dict(sclk_div=2.5), TypeError, r"sclk_div must be an integer, not 2.5"),
])
def test_spi_adc_bad_parameters(cls, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        cls(**kwargs)
