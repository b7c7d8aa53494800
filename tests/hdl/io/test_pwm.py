"""Amaranth simulation tests of the H-bridge PWM (``hdl.io.pwm``) against its code model."""

import random

import pytest
from amaranth.hdl import Fragment
from amaranth.sim import Simulator

from hdl.io.pwm import HBridgePwm

PWM_CLK_HZ = 10e6  # a slower clock keeps the period short (400 cycles) and the tests quick


def record_pwm(dut, code_sets, periods=2):
    """Apply each set of per-channel codes and record ``(a, b)`` over ``periods`` full periods.

    Returns one list per code set of ``[(a_bits, b_bits) per cycle]``, starting at a period start.
    """
    records = []

    async def tb(ctx):
        ctx.set(dut.enable, 1)
        for codes in code_sets:
            for i, c in enumerate(codes):
                ctx.set(dut.code[i], c)
            ctx.set(dut.strobe, 1)
            await ctx.tick()
            ctx.set(dut.strobe, 0)
            # The new code starts at the next period boundary; skip one full period after it.
            await ctx.tick().until(dut.period_start)
            await ctx.tick().repeat(dut.period)
            await ctx.tick().until(dut.period_start)
            samples = []
            for _ in range(periods * dut.period):
                samples.append((ctx.get(dut.a), ctx.get(dut.b)))
                await ctx.tick()
            records.append(samples)

    sim = Simulator(dut)
    sim.add_clock(1 / PWM_CLK_HZ)
    sim.add_testbench(tb)
    sim.run()
    return records


def channel_trace(samples, i):
    return [((a >> i) & 1, (b >> i) & 1) for a, b in samples]


def min_dead_gap(trace):
    """Shortest run of both-off cycles between an ``a`` pulse and a ``b`` pulse (circular)."""
    n = len(trace)
    gaps = []
    # Walk from every falling edge of either gate to the next rising edge of the other.
    for t in range(n):
        for g in (0, 1):
            if trace[t - 1][g] == 1 and trace[t][g] == 0:
                k = 0
                while trace[(t + k) % n] == (0, 0) and k < n:
                    k += 1
                if trace[(t + k) % n][1 - g] == 1:
                    gaps.append(k)
    return min(gaps) if gaps else None


def gate_trace(P, D, on):
    """The exact gates of a period in the linear range: ``a`` on from count ``D`` to the raw
    on-time ``on``, ``b`` from ``on + D`` to the period's end (each rising edge delayed by the
    dead band, each falling edge at once). :func:`record_pwm`'s sample ``t`` holds the gates
    of count ``t + 1`` (the testbench reads them after the clock edge)."""
    return [(int(D <= (t + 1) % P < on), int(on + D <= (t + 1) % P)) for t in range(P)]


def test_pwm_duty_and_dead_band():
    dut = HBridgePwm(channels=3, code_width=16, clk_freq_hz=PWM_CLK_HZ, pwm_freq_hz=25e3,
                     dead_cycles=5)
    P, D, FS = dut.period, dut.dead_cycles, dut.full_scale
    assert P == 400
    rng = random.Random(5)
    codes = [0, 1, -1, FS // 2, -FS // 2, FS // 3, 1000, -1000, 12345]
    codes += [rng.randrange(-FS, FS + 1) for _ in range(6)]
    code_sets = [codes[k:k + 3] for k in range(0, len(codes), 3)]
    checked = 0
    for codes, samples in zip(code_sets, record_pwm(dut, code_sets)):
        for i, code in enumerate(codes):
            trace = channel_trace(samples, i)
            assert all(not (a and b) for a, b in trace), "both diagonals on"
            exact_on = P * (FS + code) / (2 * FS)
            t_a = sum(a for a, _ in trace[:P])
            t_b = sum(b for _, b in trace[:P])
            assert trace[:P] == trace[P:], "period-to-period jitter"
            if D + 1 < exact_on < P - D - 1:
                # Raw on-time of each diagonal equals the code within one count ...
                assert abs(t_a + D - exact_on) <= 1, (code, t_a)
                assert abs(t_b + D - (P - exact_on)) <= 1, (code, t_b)
                # ... so the mean voltage (t_a - t_b)/P is the code within two counts of P.
                assert abs((t_a - t_b) - P * code / FS) <= 2
                assert min_dead_gap(trace) >= D
                assert trace[:P] == gate_trace(P, D, dut.on_cycles(code)), code
                checked += 1
    assert checked == sum(len(c) for c in code_sets)  # every code was in the linear range


def test_pwm_saturation_at_full_scale():
    dut = HBridgePwm(channels=3, code_width=12, clk_freq_hz=PWM_CLK_HZ, pwm_freq_hz=50e3,
                     dead_cycles=4)
    FS = dut.full_scale
    (samples,) = record_pwm(dut, [[FS, -FS, -FS - 1]])
    positive, negative, most_negative = (channel_trace(samples, i) for i in range(3))
    assert positive == [(1, 0)] * len(samples)
    assert negative == [(0, 1)] * len(samples)
    assert most_negative == negative  # -2**(w-1) saturates to -FS


def test_pwm_near_full_scale_never_overlaps():
    # Close to the rails the short pulse is swallowed by the dead band, but never overlaps.
    dut = HBridgePwm(channels=3, code_width=8, clk_freq_hz=PWM_CLK_HZ, pwm_freq_hz=50e3,
                     dead_cycles=6)
    FS = dut.full_scale
    for samples in record_pwm(dut, [[FS - 1, FS - 2, -FS + 1], [FS - 5, -FS + 3, 2]]):
        for i in range(3):
            trace = channel_trace(samples, i)
            assert all(not (a and b) for a, b in trace)
            gap = min_dead_gap(trace)
            assert gap is None or gap >= dut.dead_cycles


def test_pwm_enable_low_turns_everything_off():
    dut = HBridgePwm(channels=2, clk_freq_hz=PWM_CLK_HZ, pwm_freq_hz=50e3, dead_cycles=2)
    seen = []

    async def tb(ctx):
        ctx.set(dut.code[0], 5000)
        ctx.set(dut.strobe, 1)
        ctx.set(dut.enable, 1)
        await ctx.tick().repeat(3 * dut.period)
        assert ctx.get(dut.en) == 0b11
        ctx.set(dut.enable, 0)
        await ctx.tick()
        for _ in range(2 * dut.period):
            await ctx.tick()
            seen.append((ctx.get(dut.a), ctx.get(dut.b), ctx.get(dut.en)))

    sim = Simulator(dut)
    sim.add_clock(1 / PWM_CLK_HZ)
    sim.add_testbench(tb)
    sim.run()
    assert set(seen) == {(0, 0, 0)}


def test_pwm_on_cycles_model_matches_formula():
    dut = HBridgePwm(channels=1, code_width=16, clk_freq_hz=50e6, pwm_freq_hz=25e3)
    Fragment.get(dut, None)  # elaborated, so Amaranth does not warn about an unused component
    P, FS = dut.period, dut.full_scale
    for code in range(-FS, FS + 1, 97):
        assert abs(dut.on_cycles(code) - P * (FS + code) / (2 * FS)) <= 0.5 + 1 / 32


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(channels=0), ValueError, r"channels = 0 is out of range: allowed 1 <= channels <= 8"),
    (dict(channels=2.0), TypeError, r"channels must be an integer, not 2.0"),
    (dict(code_width=3), ValueError,
     r"code_width = 3 is out of range: allowed 4 <= code_width <= 24"),
    (dict(pwm_freq_hz=4.2e3), ValueError,
     r"pwm_freq_hz = 4200.0 is out of range: allowed 20000.0 <= pwm_freq_hz <= 500000.0 "
     r"\(20 kHz to clk_freq_hz / 100\)"),
    (dict(pwm_freq_hz=1e6), ValueError,
     r"pwm_freq_hz = 1000000.0 is out of range: allowed 20000.0 <= pwm_freq_hz <= 500000.0"),
    (dict(pwm_freq_hz="25k"), TypeError, r"pwm_freq_hz must be a real number, not '25k'"),
    (dict(dead_cycles=251), ValueError,
     r"dead_cycles = 251 is out of range: allowed 0 <= dead_cycles <= 250"),
    (dict(dead_cycles=-1), ValueError,
     r"dead_cycles = -1 is out of range: allowed 0 <= dead_cycles <= 250"),
])
def test_pwm_bad_parameters(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        HBridgePwm(**kwargs)


def test_pwm_on_time_is_the_model_for_every_code():
    """Every code of a narrow PWM, the saturated -2**(w-1) included: with no dead band the on
    time of ``a`` is exactly :meth:`HBridgePwm.on_cycles`, and ``b`` has the rest. (At 6 bits
    and 100 cycles the on-time product's constant K = 1,652 exceeds its rounding half 2**9,
    so the offset-binary form's constant 2**9 - K is negative: the case it must get right.)"""
    dut = HBridgePwm(channels=1, code_width=6, clk_freq_hz=PWM_CLK_HZ, pwm_freq_hz=100e3,
                     dead_cycles=0)
    P = dut.period
    codes = list(range(-(1 << 5), 1 << 5))
    for code, samples in zip(codes, record_pwm(dut, [[c] for c in codes], periods=1)):
        trace = channel_trace(samples, 0)
        assert sum(a for a, _ in trace) == dut.on_cycles(code), code
        assert sum(b for _, b in trace) == P - dut.on_cycles(code), code
