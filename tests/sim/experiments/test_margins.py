"""The linear analysis of the loop (``sim.experiments.margins``) against the project's own
loop: the float controller (:class:`gen.model.FloatModel`) closed around the rig's linear plant
(no Coulomb friction, no saturation), integrated here by Runge-Kutta and not by the analysis's
exact sampling, with the plant's own sensor lag. It must follow the trajectory the analysis
predicts, and where the analysis puts the gain margin at zero it must oscillate at the
analysis's phase crossover, growing on the unstable side and decaying on the stable one."""

import math

import numpy as np
import pytest

from gen.config import preset
from gen.design import derive
from gen.model import FloatModel
from sim.experiments.cli import main
from sim.experiments.margins import (
    closed_loop,
    discrete_plant,
    linear_controller,
    linear_plant,
    margins,
    rig_plant_config,
)
from sim.plant import CENTRE_COUNTS

RK_STEPS = 24        # Runge-Kutta steps per part of a tick (before / after the input delay)


def _rk4(x, u, p, span_s, steps):
    """Integrate the rig's ODE (position, velocity, coil current) over ``span_s`` with u held
    (plain floats: a few microseconds a step)."""
    m, c, k = p.mass_kg, p.viscous_n_s_per_m, p.motor_constant_n_per_a
    r, ind = p.resistance_ohm, p.inductance_h

    def f(q, v, i):
        return v, (k * i - c * v) / m, (u - r * i - k * v) / ind
    h = span_s / steps
    q, v, i = x
    for _ in range(steps):
        a1, b1, c1 = f(q, v, i)
        a2, b2, c2 = f(q + h / 2 * a1, v + h / 2 * b1, i + h / 2 * c1)
        a3, b3, c3 = f(q + h / 2 * a2, v + h / 2 * b2, i + h / 2 * c2)
        a4, b4, c4 = f(q + h * a3, v + h * b3, i + h * c3)
        q += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        v += h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        i += h / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
    return q, v, i


def _float_loop(cfg, p, ticks, start_tick, move_counts):
    """FloatModel closed around the linear plant; the readings unrounded, without noise."""
    ctrl = FloatModel(cfg)
    a, c0, c1 = p.lag
    x, s, u_prev = (0.0, 0.0, 0.0), 0.0, 0.0
    ys, refs, moving = [], [], []
    for k in range(ticks):
        if k == start_tick:
            ctrl.request_start([CENTRE_COUNTS + move_counts])
        out = ctrl.tick([CENTRE_COUNTS + s])
        u = out["u"][0]
        assert abs(u) < cfg.supply_volts         # no saturation: the loop stays linear
        ys.append(s)
        refs.append(out["ref"][0] - CENTRE_COUNTS)
        moving.append(out["moving"])
        q_old = x[0]
        x = _rk4(x, u_prev, p, p.input_delay_s, RK_STEPS)
        x = _rk4(x, u, p, p.tick_s - p.input_delay_s, RK_STEPS)
        s = a * s + p.counts_per_m * (c0 * q_old + c1 * x[0])
        u_prev = u
    return np.array(ys), np.array(refs), np.array(moving)


def _predicted(cfg, p, refs, moving):
    """The analysis's closed loop driven by the same reference (v = p(k) - p(k-1) while
    moving, as the profile makes it)."""
    v = np.where(moving == 1, np.diff(refs, prepend=0.0), 0.0)
    cl = closed_loop(discrete_plant(p), linear_controller(derive(cfg), quantised=False))
    return cl.simulate(np.column_stack([refs, v]))[:, 0]


def test_step_response_of_the_float_loop_is_the_analysis_s():
    # The paper's experiment tuning on the nominal rig; a 20-count move keeps both fal()
    # errors inside their linear zones (delta_p = 30 counts, delta_v = 5 counts/tick).
    cfg = preset("experiment", channels=1)
    p = linear_plant(rig_plant_config(cfg, 24.55e-3))
    move = 20.0
    ys, refs, moving = _float_loop(cfg, p, 700, 5, move)
    pred = _predicted(cfg, p, refs, moving)
    assert np.max(np.abs(ys - pred)) < 1e-6 * move
    # The move overshoots, and by what the analysis says.
    overshoot = ys.max() - move
    assert overshoot > 0.01 * move
    assert overshoot == pytest.approx(pred.max() - move, rel=1e-5)


#: fal() linear everywhere (alpha = 1), so the loop stays linear at any amplitude.
LINEAR_CFG = preset("experiment", channels=1, alpha_p=1.0, alpha_v=1.0)


def _margins_at(mass):
    pss = discrete_plant(linear_plant(rig_plant_config(LINEAR_CFG, mass)))
    return margins(pss, linear_controller(derive(LINEAR_CFG), quantised=False),
                   LINEAR_CFG.period_s)


@pytest.fixture(scope="module")
def critical_mass_kg():
    """The mass at which the analysis's upper gain margin is 0 dB (bisection)."""
    lo, hi = 5e-3, 24.55e-3                 # unstable at 5 g, stable at the nominal mass
    assert _margins_at(lo).gm_up_db < 0 < _margins_at(hi).gm_up_db
    for _ in range(16):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _margins_at(mid).gm_up_db < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def _oscillation(ys, first_tick, tick_s):
    """Frequency (rad/s) from the zero crossings of the mean-free tail, and the ratio of the
    tail's last third's amplitude to its first third's."""
    tail = ys[first_tick:] - ys[first_tick:].mean()
    sign = np.signbit(tail)
    idx = np.nonzero(sign[1:] != sign[:-1])[0]
    frac = tail[idx] / (tail[idx] - tail[idx + 1])
    t = idx + frac
    w = math.pi * (len(t) - 1) / ((t[-1] - t[0]) * tick_s)
    third = len(tail) // 3
    return w, np.abs(tail[-third:]).max() / np.abs(tail[:third]).max()


@pytest.mark.parametrize("mass_factor, grows", [(0.97, True), (1.03, False)])
def test_oscillation_at_zero_margin_is_at_the_phase_crossover(mass_factor, grows,
                                                               critical_mass_kg):
    cfg = LINEAR_CFG
    mass = critical_mass_kg * mass_factor
    predicted = _margins_at(mass)
    assert predicted.stable != grows
    p = linear_plant(rig_plant_config(cfg, mass))
    ys, _, _ = _float_loop(cfg, p, 2600, 5, 10.0)
    w, growth = _oscillation(ys, 600, cfg.period_s)
    assert w == pytest.approx(predicted.w_gm_up_rad_s, rel=0.02)
    assert (growth > 1.0) == grows


@pytest.mark.parametrize("argv, message", [
    (["margins", "--masses-g", "0"], "--masses-g: masses_g = 0.0 is out of range"),
    (["margins", "--b-ratios", "0"], "--b-ratios: b_ratios = 0.0 is out of range"),
    (["margins", "--map", "no/such.json"],
     "--map: map = 'no/such.json' cannot be read: no such file"),
])
def test_bad_margins_arguments_are_one_line_errors(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(argv + ["--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1] and "Traceback" not in "".join(err)
