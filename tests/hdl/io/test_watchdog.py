"""Watchdog (stale, range and disturbance faults, latching, clear); expected values come from
the stimulus itself."""

import random

import pytest
from amaranth.sim import Simulator

from hdl import formal
from hdl.io.link_format import Fault
from hdl.io.watchdog import Watchdog
from hdl.io.watchdog_formal import WatchdogSpec


def simulate(dut, testbench):
    """Run ``testbench`` against ``dut`` on a 1 MHz clock."""
    sim = Simulator(dut)
    sim.add_clock(1e-6)
    sim.add_testbench(testbench)
    sim.run()


def run_watchdog(schedule, **params):
    """``schedule``: per tick period, a sample (int) or None (no sample); ("clear",) clears.
    Returns (faults, safe) after each period."""
    dut = Watchdog(**params)
    out = []

    async def tb(ctx):
        for item in schedule:
            if item == ("clear",):
                ctx.set(dut.clear, 1)
                await ctx.tick()
                ctx.set(dut.clear, 0)
                out.append((ctx.get(dut.faults), ctx.get(dut.safe)))
                continue
            await ctx.tick().repeat(3)
            if item is not None:
                ctx.set(dut.samples[0], item)
                ctx.set(dut.sample_valid, 1)
                await ctx.tick()
                ctx.set(dut.sample_valid, 0)
            await ctx.tick().repeat(3)
            ctx.set(dut.tick, 1)
            await ctx.tick()
            ctx.set(dut.tick, 0)
            await ctx.tick()
            out.append((ctx.get(dut.faults), ctx.get(dut.safe)))

    simulate(dut, tb)
    return out


def test_watchdog_quiet_with_good_samples():
    rng = random.Random(4)
    out = run_watchdog([rng.randint(100, 60000) for _ in range(20)], min_counts=100,
                       max_counts=60000)
    assert out == [(0, 0)] * 20


@pytest.mark.parametrize("missed", [1, 2, 3])
def test_watchdog_stale_after_max_missed_ticks(missed):
    schedule = [1000] * 3 + [None] * missed + [1000] * 2
    out = run_watchdog(schedule, max_missed_ticks=missed)
    faults = [f for f, _ in out]
    expected = Fault.SENSOR_STALE | (1 << 8)
    # quiet until the missed-th silent period ends, latched afterwards though samples return
    assert faults[:3 + missed - 1] == [0] * (3 + missed - 1)
    assert faults[3 + missed - 1:] == [expected] * (len(schedule) - 3 - missed + 1)
    assert all(safe == (f != 0) for f, safe in out)


def test_watchdog_fewer_missed_than_limit_is_fine():
    out = run_watchdog([1000, None, 1000, None, 1000, None], max_missed_ticks=2)
    assert all(f == 0 for f, _ in out)


@pytest.mark.parametrize("value,bad", [(99, True), (100, False), (60000, False), (60001, True),
                                       (0, True), (65535, True)])
def test_watchdog_range(value, bad):
    out = run_watchdog([1000, value, 1000], min_counts=100, max_counts=60000)
    expected = (Fault.SENSOR_RANGE | (1 << 8)) if bad else 0
    assert [f for f, _ in out] == [0, expected, expected]


def test_watchdog_clear_then_relatch():
    out = run_watchdog([0, 1000, ("clear",), 1000, 1000, 65535], min_counts=1, max_counts=65534)
    faults = [f for f, _ in out]
    rng_fault = Fault.SENSOR_RANGE | (1 << 8)
    assert faults == [rng_fault, rng_fault, 0, 0, 0, rng_fault]


def test_watchdog_clear_keeps_a_bad_sample_of_its_own_cycle():
    # Channel 0 latches a range fault, channel 1 goes stale; then a clear comes in the cycle of
    # a bad sample on channel 1: only that cycle's range fault survives the clear.
    dut = Watchdog(channels=2, min_counts=10, max_counts=100, max_missed_ticks=1)
    got = []

    async def tb(ctx):
        ctx.set(dut.samples[0], 5)
        ctx.set(dut.sample_valid, 0b01)
        await ctx.tick()
        ctx.set(dut.sample_valid, 0)
        ctx.set(dut.tick, 1)              # channel 1 had no sample this period: stale
        await ctx.tick()
        ctx.set(dut.tick, 0)
        await ctx.tick()
        got.append(ctx.get(dut.faults))
        ctx.set(dut.samples[1], 500)
        ctx.set(dut.sample_valid, 0b10)
        ctx.set(dut.clear, 1)
        await ctx.tick()
        ctx.set(dut.sample_valid, 0)
        ctx.set(dut.clear, 0)
        got.append((ctx.get(dut.faults), ctx.get(dut.safe)))

    simulate(dut, tb)
    channel = [1 << 8, 1 << 9]
    assert got[0] == Fault.SENSOR_RANGE | Fault.SENSOR_STALE | channel[0] | channel[1]
    assert got[1] == (Fault.SENSOR_RANGE | channel[1], 1)


def test_watchdog_channel_bits():
    dut = Watchdog(channels=3, min_counts=10, max_counts=100)
    got = {}

    async def tb(ctx):
        ctx.set(dut.samples[0], 50)
        ctx.set(dut.samples[1], 50)
        ctx.set(dut.samples[2], 500)      # channel 2 out of range
        ctx.set(dut.sample_valid, 0b111)
        await ctx.tick()
        ctx.set(dut.sample_valid, 0)
        await ctx.tick()
        got["faults"] = ctx.get(dut.faults)

    simulate(dut, tb)
    assert got["faults"] == Fault.SENSOR_RANGE | (1 << (8 + 2))


def test_watchdog_bad_parameters():
    with pytest.raises(ValueError,
                       match=r"min_counts = 11 is out of range: allowed 0 <= min_counts <= 10"):
        Watchdog(min_counts=11, max_counts=10)
    with pytest.raises(ValueError,
                       match=r"max_counts = 256 is out of range: allowed 0 <= max_counts <= 255"):
        Watchdog(sample_bits=8, max_counts=256)
    with pytest.raises(ValueError, match=r"max_missed_ticks = 0 is out of range: allowed "
                                         r"1 <= max_missed_ticks <= 255"):
        Watchdog(max_missed_ticks=0)
    with pytest.raises(TypeError, match=r"channels must be an integer, not 1.0"):
        Watchdog(channels=1.0)
    with pytest.raises(ValueError, match=r"disturbance_limit = 128 is out of range: allowed "
                                         r"1 <= disturbance_limit <= 127"):
        Watchdog(disturbance_bits=8, disturbance_limit=128)
    with pytest.raises(ValueError, match=r"disturbance_bits = 49 is out of range: allowed "
                                         r"0 <= disturbance_bits <= 48"):
        Watchdog(disturbance_bits=49)


LIMIT = 1000


@pytest.mark.parametrize("value,bad", [(LIMIT, False), (LIMIT + 1, True), (-LIMIT, False),
                                       (-LIMIT - 1, True), (0, False)])
def test_watchdog_disturbance_limit(value, bad):
    """|disturbance| beyond the limit at a ``disturbance_valid`` strobe latches DISTURBANCE and
    the channel's bit (channel 1 here); the same value without the strobe does nothing."""
    dut = Watchdog(channels=2, disturbance_bits=16, disturbance_limit=LIMIT)
    got = []

    async def tb(ctx):
        ctx.set(dut.disturbance[1], value)
        await ctx.tick().repeat(2)
        got.append(ctx.get(dut.faults))
        ctx.set(dut.disturbance_valid, 1)
        await ctx.tick()
        ctx.set(dut.disturbance_valid, 0)
        got.append((ctx.get(dut.faults), ctx.get(dut.safe)))

    simulate(dut, tb)
    expected = int(Fault.DISTURBANCE) | (1 << 9) if bad else 0
    assert got == [0, (expected, int(bad))]


class LateDisturbanceWatchdog(Watchdog):
    """A watchdog whose disturbance check lets one value past the limit it reports pass."""

    def __init__(self, **params):
        super().__init__(**params)
        self._dist_limit += 1

    disturbance_limit = property(lambda self: self._dist_limit - 1)


def test_reaction_property_catches_a_disturbance_check_off_by_one(tmp_path):
    result = formal.run(WatchdogSpec(watchdog_cls=LateDisturbanceWatchdog), name="late_dist",
                        mode="bmc", depth=3, work_dir=tmp_path)
    assert result.status == "FAIL", result.detail
    assert "reaction: expected fault bits set 1 cycle after the condition" in result.failed
