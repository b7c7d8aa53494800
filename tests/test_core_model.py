"""Configuration, gains, tables and models; the Amaranth core in Amaranth's own simulator."""

import math
import random
import sys
import pathlib

import numpy as np
import pytest
from amaranth.hdl import Module, Signal, signed
from amaranth.sim import Simulator

from gen.config import AdrcConfig, ConfigError, preset
from gen.fixed import Q, rescale, saturate, requant
from gen.design import derive
from gen.gains import observer_poles, observer_system, printed_form_wo_t_limit
from gen.model import IntModel, FloatModel
from gen import tables
from hdl.core import AdrcCore
from hdl.standalone import AdrcStandalone
from hdl import fixedpoint as hfx

sys.path.insert(0, str(pathlib.Path(__file__).parent))
sys.path.insert(0, str(pathlib.Path(__file__).parent / "tb"))
from amaranth_harness import run_core_amaranth   # noqa: E402
from gen.stimulus import make_stimulus


# --- bad configurations are rejected with the parameter named -------------------------------
@pytest.mark.parametrize("changes,match", [
    ({"channels": 0}, r"channels = 0 is out of range: allowed 1 <= channels <= 8"),
    ({"period_s": 48.01e-6}, r"period_s = 4\.801e-05 is 2400\.5\d* clock cycles"),
    ({"fal_p_xmax_counts": 1000}, r"fal_p_xmax_counts = 1000 must be a power of two"),
    ({"tf_segments": 3}, r"tf_segments = 3 must be a power of two"),
    ({"observer_form": "predictor"}, r"observer_form = 'predictor' must be one of"),
    ({"wo": -1.0}, r"wo = -1\.0 is out of range"),
    ({"delta_p": 5000.0}, r"delta_p = 5000\.0 is out of range"),
    ({"data_bits": 12}, r"data_bits = 12 is out of range: allowed 18 <= data_bits"),
])
def test_config_rejects(changes, match):
    with pytest.raises(ConfigError, match=match):
        preset("simulation", **changes)


def test_config_type_errors():
    with pytest.raises(TypeError, match="channels must be an integer"):
        AdrcConfig(channels=3.0)
    with pytest.raises(TypeError, match="feedforward must be a bool"):
        AdrcConfig(feedforward=1)


def test_unstable_printed_observer_rejected():
    limit = printed_form_wo_t_limit()
    T = 48e-6
    ok = preset("simulation", observer_form="printed", wo=0.95 * limit / T)
    derive(ok)
    bad = preset("simulation", observer_form="printed", wo=1.05 * limit / T)
    with pytest.raises(ConfigError, match=r"wo = .* makes the printed-form observer unstable.*"
                                          r"allowed wo\*period_s < "):
        derive(bad)


def test_widths_too_small_rejected():
    # the observer innovation needs 19 integer bits for a 16-bit sensor
    with pytest.raises(ConfigError, match=r"data_bits = 18 is too small for observer error e"):
        derive(preset("simulation", data_bits=18))


def test_gamma_does_not_fit_coefficient_port():
    with pytest.raises(ConfigError, match=r"gamma_frac_bits = 16 does not fit coef_bits = 16"):
        derive(preset("simulation", coef_bits=16, phase_frac_bits=20))


def test_tf_table_must_fit_coefficient_port():
    with pytest.raises(ConfigError, match=r"tf_min_s = .* does not fit coef_bits = 14"):
        derive(preset("simulation", coef_bits=14, gamma_frac_bits=12, tf_min_s=1e-3,
                      supply_volts=1000.0))


def test_tick_divider_must_leave_room():
    cfg = preset("simulation")
    lat = AdrcCore.latency_for(cfg)
    with pytest.raises(ConfigError, match=rf"tick_divider = {lat} is out of range: allowed "
                                          rf"{lat + 2} <= tick_divider"):
        AdrcStandalone(cfg, tick_divider=lat)


def test_unknown_preset():
    with pytest.raises(ConfigError, match=r"preset = 'fast' must be one of 'simulation', "):
        preset("fast")


# --- observer poles -----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["simulation", "experiment"])
def test_current_form_poles_at_beta(name):
    cfg = preset(name)
    beta = math.exp(-cfg.wo * cfg.period_s)
    poles = observer_poles(cfg, "current")
    # a triple pole: numerically split by ~sqrt(eps) around beta
    assert np.allclose(poles, beta, atol=1e-4), (poles, beta)


@pytest.mark.parametrize("name", ["simulation", "experiment"])
def test_printed_form_poles_are_not_where_eq13_meant(name):
    cfg = preset(name)
    beta = math.exp(-cfg.wo * cfg.period_s)
    poles = observer_poles(cfg, "printed")
    assert max(abs(poles)) < 1                     # stable for the paper's tunings ...
    assert max(abs(poles - beta)) > 0.02           # ... but not at exp(-wo T)


@pytest.mark.parametrize("form", ["current", "printed"])
def test_observer_matrix_is_what_the_float_model_does(form):
    """The pole analysis uses the same dynamics the model executes: one tick of FloatModel from a
    random state with y = u = 0 equals M z (checked independently of the gain formulas)."""
    cfg = preset("simulation", observer_form=form)
    fm = FloatModel(cfg)
    fm.tick([0] * 3)                    # init
    rng = np.random.default_rng(3)
    z = rng.normal(size=(3, 3)) * [100, 10, 1]
    fm.z = z.copy()
    fm.u[:] = 0
    fm.y_prev[:] = 0
    fm.tick([0] * 3)
    M, _, _ = observer_system(cfg, form)
    assert np.allclose(fm.z, (M @ z.T).T, rtol=1e-12, atol=1e-9)


# --- tables --------------------------------------------------------------------------------
def test_cycloid_lut_fold_and_accuracy():
    a, g = 8, 16
    lut = tables.cycloid_lut(a, g)
    pf = 20
    worst = 0.0
    for phase in range(0, 1 << pf, 97):
        idx = tables.cycloid_lut_index(phase, pf, a)
        x = phase / (1 << pf)
        worst = max(worst, abs(lut[idx] / (1 << g) - tables.gamma(x)))
    # gamma' <= 2 pi; half a bin of 1/2**(a+1) plus rounding
    assert worst <= 2 * math.pi * 0.5 / (2 << a) + 2 ** -g
    assert lut == sorted(lut)                       # first half rises


def test_fal_chords_exact_at_segment_ends():
    slope, icpt = tables.fal_segments(0.5, 50.0, 2048, 8)
    w = 2048 / 256
    for j in (0, 5, 6, 7, 100, 255):
        for x in (j * w, (j + 1) * w):
            assert slope[j] * x + icpt[j] == pytest.approx(float(tables.fal(x, 0.5, 50.0)),
                                                           abs=1e-9)


@pytest.mark.parametrize("name", ["simulation", "experiment"])
def test_tf_table_within_supply(name):
    cfg = preset(name)
    segs = tables.tf_table(cfg)
    assert [s["tf_ticks"] for s in segs] == sorted(s["tf_ticks"] for s in segs)
    for s in segs:
        assert s["peak_volts"] <= cfg.tf_supply_fraction * cfg.supply_volts + 1e-9
        assert s["tf_ticks"] * cfg.period_s >= cfg.tf_min_s


# --- fixed-point layer: hardware ops equal the model ops ----------------------------------
def test_fixedpoint_ops_hardware_equals_model():
    rng = random.Random(7)
    fmt = Q(True, 6, 5)
    a = Signal(signed(24))
    outs = {(fr, to): Signal(signed(30), name=f"r_{fr}_{to}") for fr, to in
            ((10, 5), (5, 5), (3, 5), (12, 5))}
    sat = Signal(signed(24))
    m = Module()
    for (fr, to), s in outs.items():
        m.d.comb += s.eq(hfx.requant(a, fr, Q(True, 6, to)))
    m.d.comb += sat.eq(hfx.saturate(a, fmt))
    values = [rng.randint(-(1 << 23), (1 << 23) - 1) for _ in range(300)]
    values += [-(1 << 23), (1 << 23) - 1, 0, -1, 1, 512, -512, 511, -513]

    async def bench(ctx):
        for v in values:
            ctx.set(a, v)
            for (fr, to), s in outs.items():
                assert ctx.get(s) == requant(v, fr, Q(True, 6, to)), (v, fr, to)
            assert ctx.get(sat) == saturate(v, fmt)

    sim = Simulator(m)
    sim.add_testbench(bench)
    sim.run()


def test_rescale_rounds_half_up():
    assert rescale(3, 1, 0) == 2 and rescale(-3, 1, 0) == -1 and rescale(5, 2, 0) == 1
    assert rescale(3, 0, 2) == 12


# --- models --------------------------------------------------------------------------------
def test_model_rejects_bad_inputs():
    m = IntModel(preset("simulation"))
    with pytest.raises(ValueError, match=r"sensors value 70000 is out of range: allowed "
                                         r"integers 0 <= sensors <= 65535"):
        m.tick([0, 70000, 0])
    with pytest.raises(ValueError, match=r"targets has 2 values; the core has 3 channels"):
        m.request_start([1, 2])


def test_saturation_never_wraps_under_extreme_inputs():
    """Sensors toggling between 0 and full scale drive every state to its limits: the states
    stay inside their formats and u inside +-supply (nothing wraps)."""
    cfg = preset("simulation")
    m = IntModel(cfg)
    f = m.d.fmt
    stim = make_stimulus("corner", cfg, 1)
    next(stim)
    seen_sat = False
    for _ in range(4000):
        ys, start = stim.send(None)
        if start:
            m.request_start(start)
        out = m.tick(ys)
        for i in range(3):
            assert abs(out["u"][i]) <= m.d.u_limit_raw
            seen_sat |= abs(out["u"][i]) == m.d.u_limit_raw
            for k in ("z1", "z2", "z3"):
                assert f[k].min_raw <= out[k][i] <= f[k].max_raw
    assert seen_sat


def test_profile_matches_double_model():
    """A lone maneuver: the fixed-point reference follows the exact cycloid to < 0.05 % of the
    displacement and ends exactly on the target."""
    cfg = preset("simulation")
    im, fm = IntModel(cfg), FloatModel(cfg, derive(cfg))
    ys = [10000, 40000, 60000]
    im.tick(ys), fm.tick(ys)
    tg = [60000, 100, 30000]
    im.request_start(tg), fm.request_start(tg)
    worst = 0.0
    F = cfg.state_frac_bits
    for _ in range(800):
        im.tick(ys), fm.tick(ys)
        for i in range(3):
            worst = max(worst, abs(im.p[i] / 2 ** F - fm.p[i]) / abs(tg[i] - ys[i]))
    assert worst < 5e-4
    assert [p >> F for p in im.p] == tg and not im.moving


# --- the core in Amaranth's simulator against the model ------------------------------------
@pytest.mark.parametrize("mode,ticks", [("loop", 700), ("corner", 300), ("random", 200)])
def test_core_amaranth_sim_equals_model(mode, ticks):
    cfg = preset("experiment") if mode == "loop" else preset("simulation")
    r = run_core_amaranth(cfg, make_stimulus(mode, cfg, 21), ticks)
    assert r["mismatches"] == 0, r["first"]
    assert len(r["trace"]) == ticks


def test_core_latency_is_constant():
    """done comes latency_cycles after every tick, whatever the data, in the bare core (ticks
    back to back) and in the standalone wrapper (its own timer)."""
    cfg = preset("simulation", channels=2)
    r = run_core_amaranth(cfg, make_stimulus("random", cfg, 4), 40)
    assert r["mismatches"] == 0, r["first"]
    lat = AdrcCore.latency_for(cfg)
    assert set(r["latencies"]) == {lat}
    top = AdrcStandalone(cfg, tick_divider=lat + 5)
    stim = make_stimulus("random", cfg, 4)
    next(stim)
    gaps = []

    async def bench(ctx):
        t_tick = None
        cycle = 0
        for _ in range(40 * top.tick_divider):
            ys, start = stim.send(None)
            for i in range(2):
                ctx.set(getattr(top, f"sensor_{i}"), ys[i])
            if ctx.get(top.tick):
                t_tick = cycle
            await ctx.tick()
            cycle += 1
            if ctx.get(top.valid):
                gaps.append(cycle - t_tick)

    sim = Simulator(top)
    sim.add_clock(20e-9)
    sim.add_testbench(bench)
    sim.run()
    assert len(gaps) >= 39 and set(gaps) == {top.latency_cycles}


def test_tick_during_computation_is_refused_and_flagged():
    """A tick while busy changes nothing of the computation and sets the sticky overrun."""
    cfg = preset("simulation", channels=1)
    core = AdrcCore(cfg)
    model = IntModel(cfg, core.design, core.schedule)
    seen = {}

    async def bench(ctx):
        for t, extra in enumerate((None, None, 30, None, 2)):
            ctx.set(core.sensor_0, 30000 + 100 * t)
            ctx.set(core.tick, 1)
            await ctx.tick()
            ctx.set(core.tick, 0)
            cycles = 1
            while not ctx.get(core.done):
                if extra is not None and cycles == extra:
                    ctx.set(core.sensor_0, 1)      # a stray tick with another sample
                    ctx.set(core.tick, 1)
                    await ctx.tick()
                    ctx.set(core.tick, 0)
                    cycles += 1
                    seen.setdefault("overrun_at", (t, ctx.get(core.overrun)))
                    continue
                await ctx.tick()
                cycles += 1
            got = ctx.get(core.u_0), ctx.get(core.z1_0)
            exp = model.tick([30000 + 100 * t])
            seen.setdefault("ticks", []).append((cycles, got == (exp["u"][0], exp["z1"][0]),
                                                 ctx.get(core.overrun)))

    sim = Simulator(core)
    sim.add_clock(20e-9)
    sim.add_testbench(bench)
    sim.run()
    lat = core.latency_cycles
    assert seen["overrun_at"] == (2, 1)
    # every tick equal to the model, each in latency cycles, overrun sticky from tick 2 on
    assert seen["ticks"] == [(lat, True, 0), (lat, True, 0), (lat, True, 1), (lat, True, 1),
                             (lat, True, 1)]


def test_runtime_gains_equal_model():
    """Gains loaded through the port take effect at the next tick, in RTL and model alike, and
    change the outputs (a detuned kp and a slower observer)."""
    cfg = preset("simulation")
    d = derive(cfg)
    slow = preset("simulation", wo=3000.0)
    ds = derive(slow)
    # loaded values are raw integers in the core's fixed coefficient formats
    sched = {150: [("kp_t", d.coefs["kp_t"].raw // 2)],
             300: [(k, d.coefs[k].fmt.from_real(ds.coefs[k].value)) for k in ("l1", "l2", "l3")]}
    r = run_core_amaranth(cfg, make_stimulus("loop", cfg, 21), 450, gain_schedule=sched)
    assert r["mismatches"] == 0, r["first"]
    plain = run_core_amaranth(cfg, make_stimulus("loop", cfg, 21), 450)
    assert plain["trace"][:150] == r["trace"][:150]     # written before tick 150 ...
    assert plain["trace"][150] != r["trace"][150]       # ... applied from tick 150 on



def test_load_gain_rejects_bad_values():
    m = IntModel(preset("simulation"))
    with pytest.raises(ValueError, match=r"gain name 'kp' must be one of"):
        m.load_gain("kp", 5)
    with pytest.raises(ValueError, match=r"gain l1 = -1 is out of range: allowed integers "
                                         r"0 <= raw < 2\*\*18"):
        m.load_gain("l1", -1)
