"""The loop's margins as built: the discrete closed loop's frequency response.

``python -m sim.experiments margins`` (``make margins``) linearises the single-actuator loop
(the Table V rig) exactly as the time-domain experiments close it, and reports its gain and
phase margins, sensitivity peak and closed-loop bandwidth over the ratio of the plant's true
``b`` to the controller's ``b`` and over moving mass. ``docs/tuning.md`` derives every matrix.

What is in the linear loop
--------------------------
- **Plant** (:func:`linear_plant`, parameters read from the compiled MJCF model, the plant's
  source of truth): moving mass ``m``, viscous friction ``c``, the coil (``L di/dt = u - R i
  - K v``, force ``K i``: back-EMF and motor constant are the ``<dcmotor>``'s one ``K``),
  sampled exactly (zero-order hold) with the core's **latency** as a fractional input delay
  ``d``: over ``[kT, kT + d)`` the coil holds ``u(k-1)``, then ``u(k)`` (what
  :class:`sim.plant.Plant` does with ``input_delay_s``, :func:`sim.loop.loop_plant_config`).
- **Sensor**: the plant's own discretisation of the 300 us lag
  (:func:`sim.plant.plant.sensor_lag_coefficients`, first-order hold on the tick samples) and
  its gain; noise, rounding and the 16-bit clamp are left out.
- **Controller** (:func:`linear_controller`): the current-form ESO (or eq. (10) as printed)
  and the control law of :mod:`gen.model`, with the gains as quantised on the coefficient port
  (``design.coefs``) and fal() in its linear zone (the slope of the first ROM chord, i.e.
  ``delta**(alpha - 1)`` as stored); the reference enters as position ``p`` and velocity
  ``v = p(k) - p(k-1)`` (the profile's), plus ``v(k) - v(k-1)`` with feed-forward.
- **Left out**: saturation of u (and of fal()'s input at x_max), fal() outside its linear zone,
  Coulomb friction (a relay in the velocity: a bounded force the ESO sees as disturbance; see
  docs/tuning.md for how the cross-check with the map treats it) and gravity (a constant force:
  the ESO's z3 cancels it, and it changes no transfer function).

Outputs of the command: ``<out>/margins/margins.json`` (every table), ``bode_*.png`` (loop gain
with the margins marked) and ``margins_vs_ratio.png``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from gen import gains as _gains
from gen.design import derive
from sim.loop import loop_plant_config
from sim.plant import load_model, sensor_lag_coefficients

__all__ = ["LinearPlant", "StateSpace", "Margins", "linear_plant", "plant_b_counts",
           "discrete_plant", "linear_controller", "closed_loop", "loop_response", "margins",
           "analyse_loop", "expm", "RATIOS", "Threshold", "THRESHOLD", "TEXTBOOK",
           "margin_tables", "cross_check", "run_margins", "rig_plant_config", "margins_of",
           "markdown_tables"]

#: Ratios of the plant's true b to the controller's b swept by the command.
RATIOS = (0.25, 0.35, 0.5, 0.71, 1.0, 1.41, 2.0, 2.83, 4.0)


@dataclasses.dataclass(frozen=True)
class Threshold:
    """A margin threshold: a cell is predicted to settle when its linear loop is stable with at
    least ``gain_margin_db`` of gain margin either way and ``phase_margin_deg`` of phase
    margin (docs/tuning.md states both thresholds and why before the cross-check)."""

    name: str
    gain_margin_db: float
    phase_margin_deg: float

    def passes(self, m) -> bool:
        """Whether the margins ``m`` (a :class:`Margins` or its ``to_dict()``) meet it."""
        m = m.to_dict() if isinstance(m, Margins) else m

        def at_least(x, low):
            return x is None or x >= low          # None: no crossover, an infinite margin
        return bool(m["stable"] and at_least(m["gm_up_db"], self.gain_margin_db)
                    and at_least(m["gm_down_db"], self.gain_margin_db)
                    and at_least(m["pm_deg"], self.phase_margin_deg))


#: The threshold of the cross-check: the linear loop is stable (every margin positive). The
#: settling rule (a +-30 um band and a 200 counts^2 moving variance within 98 ms) asks for a
#: loop that converges, not for a well-damped one.
THRESHOLD = Threshold("stable", 0.0, 0.0)
#: The textbook threshold (6 dB, 30 deg), reported beside it.
TEXTBOOK = Threshold("textbook", 6.0, 30.0)


@dataclasses.dataclass(frozen=True)
class LinearPlant:
    """The single actuator's linear parameters (SI units).

    Members
    -------
    mass_kg, viscous_n_s_per_m : float
    motor_constant_n_per_a : float
        K: force per ampere and back-EMF per m/s (the ``<dcmotor>``'s one constant).
    resistance_ohm, inductance_h : float
    counts_per_m : float
        Sensor gain.
    tick_s, input_delay_s : float
        Control period and the core's latency (the fractional input delay).
    lag : tuple of float
        ``(a, c0, c1)`` of the sensor lag over one tick (:func:`sensor_lag_coefficients`).
    """

    mass_kg: float
    viscous_n_s_per_m: float
    motor_constant_n_per_a: float
    resistance_ohm: float
    inductance_h: float
    counts_per_m: float
    tick_s: float
    input_delay_s: float
    lag: tuple

    def continuous(self):
        """``(A, B)`` of x = [position m, velocity m/s, current A], input volts."""
        m, c, k = self.mass_kg, self.viscous_n_s_per_m, self.motor_constant_n_per_a
        r, ind = self.resistance_ohm, self.inductance_h
        a = np.array([[0.0, 1.0, 0.0], [0.0, -c / m, k / m], [0.0, -k / ind, -r / ind]])
        return a, np.array([0.0, 0.0, 1.0 / ind])


@functools.lru_cache(maxsize=256)
def linear_plant(plant_config) -> LinearPlant:
    """The :class:`LinearPlant` of a single-actuator :class:`sim.plant.PlantConfig`: mass,
    friction and coil from the compiled MJCF model (with the config's overrides), sensor and
    delay from the config."""
    if plant_config.model != "single":
        raise ValueError(f"model = {plant_config.model!r}: the margins are of the single "
                         f"actuator ('single'); the manipulator couples its legs")
    model = load_model(plant_config)
    body = model.jnt_bodyid[model.joint("slider").id]
    r_ohm, k = float(model.actuator_gainprm[0, 0]), float(model.actuator_gainprm[0, 1])
    return LinearPlant(
        mass_kg=float(model.body_mass[body]), viscous_n_s_per_m=float(model.dof_damping[0]),
        motor_constant_n_per_a=k, resistance_ohm=r_ohm,
        inductance_h=float(model.actuator_dynprm[0, 0]) * r_ohm,
        counts_per_m=plant_config.counts_per_m, tick_s=plant_config.tick_s,
        input_delay_s=plant_config.input_delay_s, lag=sensor_lag_coefficients(plant_config))


def plant_b_counts(p: LinearPlant) -> float:
    """The plant's true b in the controller's units (counts/s^2 per volt): the acceleration per
    volt with the coil current settled and the slider at rest, K_S K / (m R)."""
    return p.counts_per_m * p.motor_constant_n_per_a / (p.mass_kg * p.resistance_ohm)


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices; numpy
    only, the project has no scipy)."""
    a = np.asarray(a, dtype=float)
    norm = np.abs(a).sum(axis=1).max()
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0 else 0
    x = a / 2.0 ** s
    term = np.eye(len(a))
    out = term.copy()
    for j in range(1, 30):
        term = term @ x / j
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def _zoh(a, b, tau_s):
    """``(exp(A tau), int_0^tau exp(A s) ds B)`` (Van Loan's block exponential)."""
    n = len(a)
    blk = np.zeros((n + 1, n + 1))
    blk[:n, :n] = a * tau_s
    blk[:n, n] = b * tau_s
    e = expm(blk)
    return e[:n, :n], e[:n, n]


@dataclasses.dataclass(frozen=True)
class StateSpace:
    """x(k+1) = A x(k) + B w(k), out(k) = C x(k) + D w(k) (discrete, one tick)."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray

    def response(self, z: np.ndarray) -> np.ndarray:
        """Frequency response at the points ``z``: shape (len(z), outputs, inputs)."""
        z = np.asarray(z)
        m = z[:, None, None] * np.eye(len(self.a)) - self.a
        x = np.linalg.solve(m, np.broadcast_to(self.b, (len(z),) + self.b.shape))
        return self.c @ x + self.d

    def simulate(self, w: np.ndarray, x0=None) -> np.ndarray:
        """Outputs for the input sequence ``w`` (ticks x inputs), from ``x0`` (default 0)."""
        x = np.zeros(len(self.a)) if x0 is None else np.array(x0, dtype=float)
        out = np.empty((len(w), self.c.shape[0]))
        for k, wk in enumerate(w):
            out[k] = self.c @ x + self.d @ wk
            x = self.a @ x + self.b @ wk
        return out


def discrete_plant(p: LinearPlant) -> StateSpace:
    """The plant from the tick's voltage u(k) to the sensor reading y(k) (counts).

    State [q, v, i, u(k-1), s]: the coil holds u(k-1) over ``[kT, kT + d)`` and u(k) over
    ``[kT + d, (k+1)T)``; s is the sensor's lagged reading, s(k+1) = a s(k) + c0 K_S q(k)
    + c1 K_S q(k+1), and y(k) = s(k).
    """
    a, b = p.continuous()
    t, d = p.tick_s, p.input_delay_s
    phi, gam_new = _zoh(a, b, t - d)            # u(k) over the last T - d of the tick
    e_d, gam_d = _zoh(a, b, d) if d > 0 else (np.eye(3), np.zeros(3))
    gam_old = phi @ gam_d                       # u(k-1) over the first d, then carried
    phi = phi @ e_d
    lag_a, c0, c1 = p.lag
    ks = p.counts_per_m
    q_row = np.array([1.0, 0.0, 0.0])
    big_a = np.zeros((5, 5))
    big_a[:3, :3] = phi
    big_a[:3, 3] = gam_old
    big_a[4, :3] = c0 * ks * q_row + c1 * ks * (q_row @ phi)
    big_a[4, 3] = c1 * ks * (q_row @ gam_old)
    big_a[4, 4] = lag_a
    big_b = np.zeros((5, 1))
    big_b[:3, 0] = gam_new
    big_b[3, 0] = 1.0
    big_b[4, 0] = c1 * ks * (q_row @ gam_new)
    c = np.zeros((1, 5))
    c[0, 4] = 1.0
    return StateSpace(big_a, big_b, c, np.zeros((1, 1)))


def _linear_zone_slope(rom):
    """fal()'s slope in its linear zone as stored: the first chord of the ROM."""
    if rom.icpt_raw[0] != 0:
        raise ValueError("the first fal() chord does not pass through 0: delta is inside the "
                         "first ROM segment, fal() has no linear zone on the ROM")
    return rom.slope_raw[0] / 2.0 ** rom.slope_fmt.frac_bits


def linear_controller(design, *, quantised=True) -> StateSpace:
    """The core from inputs [y(k) counts, p(k) counts, v(k) counts/tick] to u(k) volts.

    State [z(k-1), u(k-1), v(k-1), y(k-1)] (the last only used by the printed form). With
    ``quantised=False`` the gains and fal() slopes are the exact ones of
    :class:`gen.model.FloatModel`.
    """
    cfg = design.cfg
    if quantised:
        c = design.coefs
        g = {k: getattr(c, k).quantised for k in ("l1", "l2", "l3", "kp_t", "kd_t", "bt2",
                                                  "inv_bt2")}
        sp, sv = _linear_zone_slope(design.fal_p), _linear_zone_slope(design.fal_v)
    else:
        g = dataclasses.asdict(design.tick_gains)
        sp = cfg.delta_p ** (cfg.alpha_p - 1.0)
        sv = cfg.delta_v ** (cfg.alpha_v - 1.0)
    tg = dataclasses.replace(design.tick_gains, **g)
    m, ny, nu = _gains.observer_system(cfg, gains=tg)
    nu = nu * (g["bt2"] / (cfg.b * cfg.period_s ** 2))     # the stored b T^2
    printed = cfg.observer_form == "printed"
    ff = 1.0 if cfg.feedforward else 0.0
    inv = g["inv_bt2"]
    kz = -inv * np.array([g["kp_t"] * sp, g["kd_t"] * sv, 1.0])
    # z(k) = M z(k-1) + Ny y_obs + Nu u(k-1), y_obs = y(k) (current) or y(k-1) (printed)
    # u(k) = Kz z(k) + inv (kp' p + kd' v + ff (v - v(k-1)))
    n = 6
    a = np.zeros((n, n))
    b = np.zeros((n, 3))
    z_a = np.zeros((3, n))
    z_a[:, :3] = m
    z_a[:, 3] = nu
    z_b = np.zeros((3, 3))
    if printed:
        z_a[:, 5] = ny
    else:
        z_b[:, 0] = ny
    u_a = kz @ z_a
    u_a[4] -= inv * ff
    u_b = kz @ z_b + inv * np.array([0.0, g["kp_t"] * sp, g["kd_t"] * sv + ff])
    a[:3], b[:3] = z_a, z_b
    a[3], b[3] = u_a, u_b
    b[4, 2] = 1.0
    b[5, 0] = 1.0
    return StateSpace(a, b, u_a[None, :], u_b[None, :])


def closed_loop(plant: StateSpace, ctrl: StateSpace) -> StateSpace:
    """The loop from [p, v] to [y, u] (the plant has no feedthrough)."""
    ap, bp, cp = plant.a, plant.b, plant.c
    ac, bc, cc, dc = ctrl.a, ctrl.b, ctrl.c, ctrl.d
    np_, nc = len(ap), len(ac)
    a = np.zeros((np_ + nc, np_ + nc))
    a[:np_, :np_] = ap + bp @ dc[:, :1] @ cp
    a[:np_, np_:] = bp @ cc
    a[np_:, :np_] = bc[:, :1] @ cp
    a[np_:, np_:] = ac
    b = np.vstack([bp @ dc[:, 1:], bc[:, 1:]])
    c = np.vstack([np.hstack([cp, np.zeros((1, nc))]),
                   np.hstack([dc[:, :1] @ cp, cc])])
    d = np.vstack([np.zeros((1, 2)), dc[:, 1:]])
    return StateSpace(a, b, c, d)


@dataclasses.dataclass(frozen=True)
class Margins:
    """Stability margins of one loop (loop broken at the plant input).

    Members
    -------
    stable : bool
        All closed-loop poles inside the unit circle.
    pole_radius : float
        Largest closed-loop pole magnitude.
    gm_up_db, w_gm_up_rad_s : float
        How much the loop gain may grow before instability, and the phase crossover where it
        would oscillate (inf / nan: no such crossover).
    gm_down_db, w_gm_down_rad_s : float
        How much it may shrink (the loop is conditionally stable: the ESO's integrator).
    pm_deg, w_pm_rad_s : float
        Phase margin and the gain crossover (the smallest over crossovers).
    ms_db, w_ms_rad_s : float
        Peak of the sensitivity 1/(1 + L) and where.
    bandwidth_hz : float
        -3 dB bandwidth of the reference (p with v = p(k) - p(k-1)) to the reading.
    """

    stable: bool
    pole_radius: float
    gm_up_db: float
    w_gm_up_rad_s: float
    gm_down_db: float
    w_gm_down_rad_s: float
    pm_deg: float
    w_pm_rad_s: float
    ms_db: float
    w_ms_rad_s: float
    bandwidth_hz: float

    def to_dict(self):
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in dataclasses.asdict(self).items()}


def frequencies(tick_s, points=2400):
    """Log-spaced frequencies (rad/s) from 1 rad/s to just below Nyquist."""
    return np.logspace(0.0, math.log10(0.999 * math.pi / tick_s), points)


def loop_response(plant: StateSpace, ctrl: StateSpace, w_rad_s, tick_s):
    """Loop gain L (broken at the plant input: u -> y -> u with the sign of the feedback),
    and the reference-to-reading response, at ``w_rad_s``."""
    z = np.exp(1j * w_rad_s * tick_s)
    p = plant.response(z)[:, 0, 0]
    cy = ctrl.response(z)[:, 0, 0]
    loop = -cy * p
    cl = closed_loop(plant, ctrl).response(z)[:, 0, :]
    ref = cl[:, 0] + cl[:, 1] * (1.0 - 1.0 / z)        # v = p(k) - p(k-1)
    return loop, ref


def _crossings(x, y):
    """Indices i where y changes sign between i and i + 1, and the fraction into the step."""
    out = []
    for i in np.nonzero(np.sign(y[:-1]) * np.sign(y[1:]) < 0)[0]:
        out.append((int(i), float(y[i] / (y[i] - y[i + 1]))))
    return out


def margins(plant: StateSpace, ctrl: StateSpace, tick_s, w_rad_s=None) -> Margins:
    """The :class:`Margins` of the loop (frequency grid ``w_rad_s``, default
    :func:`frequencies`; crossovers interpolated linearly in log frequency)."""
    w = frequencies(tick_s) if w_rad_s is None else np.asarray(w_rad_s)
    loop, ref = loop_response(plant, ctrl, w, tick_s)
    cl = closed_loop(plant, ctrl)
    radius = float(max(abs(np.linalg.eigvals(cl.a))))
    lw = np.log(w)
    mag_db = 20 * np.log10(np.abs(loop))
    phase = np.unwrap(np.angle(loop))
    # Phase crossovers: the phase through an odd multiple of -180 deg.
    shifted = np.mod(phase, 2 * np.pi) - np.pi          # 0 at -180 deg (mod 360)
    found = []                              # (frequency, |L| in dB) of each phase crossover
    for i, f in _crossings(lw, shifted):
        if max(abs(shifted[i]), abs(shifted[i + 1])) > np.pi / 2:     # the wrap, not a crossing
            continue
        found.append((math.exp(lw[i] + f * (lw[i + 1] - lw[i])),
                      mag_db[i] + f * (mag_db[i + 1] - mag_db[i])))
    # The highest crossover is where the loop rolls off: the gain may grow by -|L| there
    # (negative: it is already too high, the loop is unstable). The ones below it are where
    # the loop is conditionally stable: the gain may shrink by |L| there.
    gm_up, w_up, gm_down, w_down = math.inf, math.nan, math.inf, math.nan
    if found:
        w_up, g = found[-1]
        gm_up = -g
        for wx, g in found[:-1]:
            if g < gm_down:
                gm_down, w_down = g, wx
    pm, w_pm = math.inf, math.nan
    for i, f in _crossings(lw, mag_db):
        ph = phase[i] + f * (phase[i + 1] - phase[i])
        margin = math.degrees(np.mod(ph, 2 * np.pi) - np.pi)      # 180 deg + phase, wrapped
        if abs(margin) < abs(pm):
            pm, w_pm = margin, math.exp(lw[i] + f * (lw[i + 1] - lw[i]))
    sens = 1.0 / np.abs(1.0 + loop)
    j = int(np.argmax(sens))
    ref_db = 20 * np.log10(np.abs(ref) / abs(ref[0]))
    below = np.nonzero(ref_db < -3.0103)[0]
    bw = math.nan
    if len(below):
        i = int(below[0])
        if i > 0:
            f = (ref_db[i - 1] + 3.0103) / (ref_db[i - 1] - ref_db[i])
            bw = math.exp(lw[i - 1] + f * (lw[i] - lw[i - 1])) / (2 * math.pi)
    return Margins(stable=radius < 1.0, pole_radius=radius, gm_up_db=gm_up,
                   w_gm_up_rad_s=w_up, gm_down_db=gm_down, w_gm_down_rad_s=w_down,
                   pm_deg=pm, w_pm_rad_s=w_pm, ms_db=float(20 * np.log10(sens[j])),
                   w_ms_rad_s=float(w[j]), bandwidth_hz=bw)


def analyse_loop(cfg, plant_config, *, quantised=True, design=None):
    """``(margins, plant_ss, ctrl_ss, linear_plant)`` of the controller ``cfg`` around the
    single-actuator plant ``plant_config``."""
    lp = linear_plant(plant_config)
    d = derive(cfg) if design is None else design
    pss, css = discrete_plant(lp), linear_controller(d, quantised=quantised)
    return margins(pss, css, cfg.period_s), pss, css, lp


# --- the command: tables, cross-check, plots ---------------------------------------------------


def rig_plant_config(cfg, mass_kg):
    """The Table V rig's plant as the experiments build it (:func:`sim.loop.loop_plant_config`,
    the core's latency as the input delay) with moving mass ``mass_kg``."""
    return loop_plant_config(cfg, model="single", noise_counts=0.0, moving_mass_kg=mass_kg)


def margins_of(cfg, mass_kg, *, quantised=True):
    """:class:`Margins` of the controller ``cfg`` on the rig of moving mass ``mass_kg``, with
    the plant's true b / the controller's b."""
    m, _, _, lp = analyse_loop(cfg, rig_plant_config(cfg, mass_kg), quantised=quantised)
    return m, plant_b_counts(lp) / cfg.b


def margin_tables(cfg, masses_kg, ratios=RATIOS):
    """Rows of margins: ``as_built`` (the controller's own b, one row per mass) and ``sweep``
    (per mass and ratio rho, the controller's b set to true b / rho)."""
    as_built, sweep = [], []
    for mass in masses_kg:
        m, rho = margins_of(cfg, mass)
        as_built.append({"mass_kg": mass, "b_ratio": rho, "b": cfg.b, **m.to_dict()})
        b_true = rho * cfg.b
        for r in ratios:
            c = cfg.replace(b=b_true / r)
            m, _ = margins_of(c, mass)
            sweep.append({"mass_kg": mass, "b_ratio": r, "b": c.b, **m.to_dict()})
    return as_built, sweep


def cross_check(as_built, map_cells, threshold=THRESHOLD):
    """Classify each cell of the robustness map by the margins of its mass under
    ``threshold``; observed: the cell settles when every trial settled. Coulomb friction is
    outside the linear loop: a mass has one prediction for every friction. Returns
    ``{"threshold", "cells": [...], "misclassified": [...]}``."""
    by_mass = {round(r["mass_kg"], 9): r for r in as_built}
    cells = []
    for c in sorted(map_cells, key=lambda c: (c["friction_n"], c["mass_kg"])):
        r = by_mass.get(round(c["mass_kg"], 9))
        if r is None:
            continue
        predicted = threshold.passes(r)
        observed = c["settled_fraction"] == 1.0
        cells.append({"friction_n": c["friction_n"], "mass_kg": c["mass_kg"],
                      "settled_fraction": c["settled_fraction"], "predicted": predicted,
                      "observed": observed, "agrees": predicted == observed})
    return {"threshold": dataclasses.asdict(threshold), "cells": cells,
            "misclassified": [c for c in cells if not c["agrees"]]}


def bode_figure(path, cfg, mass_kg, title):
    """Bode plot of the loop gain with the margins marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    m, pss, css, _ = analyse_loop(cfg, rig_plant_config(cfg, mass_kg))
    w = frequencies(cfg.period_s)
    loop, _ = loop_response(pss, css, w, cfg.period_s)
    mag = 20 * np.log10(np.abs(loop))
    ph = np.degrees(np.unwrap(np.angle(loop)))
    ph -= 360 * np.ceil(ph[0] / 360)           # the low end in (-360, 0]: -180 is the line
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    hz = w / (2 * np.pi)
    a1.semilogx(hz, mag)
    a1.axhline(0, color="k", lw=0.5)
    a2.semilogx(hz, ph)
    a2.axhline(-180, color="k", lw=0.5)
    for wx, g, lab in ((m.w_gm_up_rad_s, -m.gm_up_db, "GM up"),
                       (m.w_gm_down_rad_s, m.gm_down_db, "GM down")):
        if math.isfinite(g) and math.isfinite(wx):
            a1.plot([wx / (2 * np.pi)] * 2, [0, g], "r-", lw=2)
            a1.annotate(f"{lab} {abs(g):.1f} dB", (wx / (2 * np.pi), g), fontsize=8)
    if math.isfinite(m.pm_deg):
        f = m.w_pm_rad_s / (2 * np.pi)
        a2.plot([f, f], [-180, -180 + m.pm_deg], "r-", lw=2)
        a2.annotate(f"PM {m.pm_deg:.1f} deg at {f:.0f} Hz", (f, -180 + m.pm_deg), fontsize=8)
    a1.set_ylabel("|L| (dB)")
    a2.set_ylabel("phase (deg)")
    a2.set_xlabel("frequency (Hz)")
    a1.set_title(title + ("" if m.stable else " (closed loop UNSTABLE)"), fontsize=9)
    a1.grid(True, which="both", lw=0.3)
    a2.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def ratio_figure(path, sweep):
    """Gain margin (up), phase margin and sensitivity peak against the b ratio, per mass."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    for mass in sorted({r["mass_kg"] for r in sweep}):
        rows = sorted((r for r in sweep if r["mass_kg"] == mass), key=lambda r: r["b_ratio"])
        x = [r["b_ratio"] for r in rows]
        for ax, key in zip(axes, ("gm_up_db", "pm_deg", "ms_db")):
            y = [np.nan if r[key] is None or not r["stable"] else r[key] for r in rows]
            ax.semilogx(x, y, "o-", ms=3, label=f"{mass * 1e3:.2f} g")
    for ax, lab in zip(axes, ("gain margin up (dB)", "phase margin (deg)",
                              "sensitivity peak (dB)")):
        ax.set_xlabel("true b / controller b")
        ax.set_ylabel(lab)
        ax.axhline(0, color="k", lw=0.5)
        ax.grid(True, which="both", lw=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Margins of the stable loops (unstable: no point)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_margins(out, cfg, masses_kg, ratios=RATIOS, robustness=None, log=print) -> dict:
    """The ``margins`` command: tables, plots and (given a robustness result) the
    cross-check; writes ``<out>/margins/`` and returns the summary."""
    import json
    import pathlib
    d = pathlib.Path(out) / "margins"
    d.mkdir(parents=True, exist_ok=True)
    as_built, sweep = margin_tables(cfg, masses_kg, ratios)
    res = {"config": cfg.to_dict(), "threshold": dataclasses.asdict(THRESHOLD),
           "as_built": as_built, "sweep": sweep, "ratios": list(ratios)}
    if robustness is not None:
        res["cross_check"] = {t.name: cross_check(as_built, robustness["map"], t)
                              for t in (THRESHOLD, TEXTBOOK)}
        res["cross_check_source"] = {k: robustness.get(k) for k in ("n", "controller",
                                                                     "commit", "command")}
    for mass in masses_kg:
        bode_figure(d / f"bode_m{mass * 1e3:.2f}g.png", cfg, mass,
                    f"loop gain, {cfg.name} tuning, {mass * 1e3:.2f} g")
    ratio_figure(d / "margins_vs_ratio.png", sweep)
    (d / "margins.json").write_text(json.dumps(res, indent=1, default=float))
    for r in as_built:
        log(f"margins {r['mass_kg'] * 1e3:.2f} g (b ratio {r['b_ratio']:.3f}): stable "
            f"{r['stable']} (pole radius {r['pole_radius']:.5f}), GM up {_db(r['gm_up_db'])}, "
            f"GM down {_db(r['gm_down_db'])}, PM {_num(r['pm_deg'], 1)} deg, Ms "
            f"{_db(r['ms_db'])}, bandwidth {_num(r['bandwidth_hz'], 0)} Hz")
    return res


def _num(x, digits):
    return "-" if x is None else f"{x:.{digits}f}"


def _db(x):
    return "inf" if x is None else f"{x:.2f} dB"


def markdown_tables(res) -> list[str]:
    """The margins result as markdown: the as-built table (the controller's own b, per
    mass) and the sweep (gain margin up / phase margin per b ratio x mass)."""
    md = ["| mass (g) | true b / b | stable | pole radius | GM up (dB) | at (Hz) | GM down (dB) "
          "| PM (deg) | Ms (dB) | bandwidth (Hz) |", "|---:|---:|:-:|---:|---:|---:|---:|---:|"
          "---:|---:|"]
    for r in res["as_built"]:
        hz = None if r["w_gm_up_rad_s"] is None else r["w_gm_up_rad_s"] / (2 * math.pi)
        md.append(f"| {r['mass_kg'] * 1e3:.2f} | {r['b_ratio']:.3f} | "
                  f"{'yes' if r['stable'] else '**no**'} | {r['pole_radius']:.5f} | "
                  f"{_num(r['gm_up_db'], 2)} | {_num(hz, 0)} | {_num(r['gm_down_db'], 2)} | "
                  f"{_num(r['pm_deg'], 1)} | {_num(r['ms_db'], 2)} | "
                  f"{_num(r['bandwidth_hz'], 0)} |")
    ratios = res["ratios"]
    masses = sorted({r["mass_kg"] for r in res["sweep"]})
    cell = {(r["mass_kg"], r["b_ratio"]): r for r in res["sweep"]}
    md += ["", "GM up (dB) / PM (deg) with the controller's b set to true b / ratio "
           "(unstable: the pole radius):", "",
           "| mass (g) | " + " | ".join(f"{x:g}" for x in ratios) + " |",
           "|---:|" + "---:|" * len(ratios)]
    for m in masses:
        row = []
        for x in ratios:
            r = cell[(m, x)]
            row.append(f"{_num(r['gm_up_db'], 1)} / {_num(r['pm_deg'], 0)}" if r["stable"]
                       else f"unstable ({r['pole_radius']:.4f})")
        md.append(f"| {m * 1e3:.2f} | " + " | ".join(row) + " |")
    return md
