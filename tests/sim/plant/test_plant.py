"""The MuJoCo plant: models, mechanics against independent references, sensor, configuration."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from gen.config import AdrcConfig, preset
from sim.plant.plant import (
    CENTRE_COUNTS,
    COUNTS_MAX,
    MODELS_DIR,
    STROKE_HALF_M,
    Plant,
    PlantConfig,
)
from sim.plant.studies import convergence_study, workspace_report

TICK_S = 48e-6
GAIN_COUNTS_PER_M = 5.46e6
# Table I and eq. (1), written out here so the references below do not read them from the model.
KT_N_PER_A = 3.31
R_OHM = 8.7
L_H = 327e-6
COULOMB_N = 0.5
VISCOUS_N_S_PER_M = 0.16
G_M_S2 = 9.81

MODEL_FILES = sorted(MODELS_DIR.glob("*/*.xml"))


def quiet(**kwargs):
    return PlantConfig(noise_counts=0.0, **kwargs)


def counts_at(position_m):
    return CENTRE_COUNTS + GAIN_COUNTS_PER_M * position_m


# --- models ---------------------------------------------------------------------------------------

def test_every_model_is_found():
    names = {path.relative_to(MODELS_DIR).as_posix() for path in MODEL_FILES}
    assert {"manipulator/manipulator.xml", "manipulator/scene.xml",
            "voice_coil/voice_coil.xml", "voice_coil/scene.xml"} <= names


@pytest.mark.parametrize("path", MODEL_FILES, ids=lambda p: p.relative_to(MODELS_DIR).as_posix())
def test_model_compiles_and_steps_without_warnings(path):
    # After Menagerie's test/model_test.py: any MuJoCo warning counter > 0 fails.
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    for _ in range(300):
        data.ctrl[:] = rng.uniform(-24.0, 24.0, model.nu)
        mujoco.mj_step(model, data)
    counters = {mujoco.mjtWarning(i).name: data.warning[i].number
                for i in range(mujoco.mjtWarning.mjNWARNING.value)}
    assert not any(counters.values()), counters
    assert np.all(np.isfinite(data.qpos))


@pytest.mark.parametrize("config", [quiet(), quiet(model="single"),
                                    quiet(model="single", moving_mass_kg=52.45e-3)],
                         ids=["manipulator", "single", "single-perturbed"])
def test_plant_runs_without_warnings(config):
    plant = Plant(config)
    volts = 24.0 * np.sign(np.sin(np.arange(2000)[:, None] * 0.01 + np.arange(plant.n_channels)))
    for v in volts:
        plant.step(v)
    assert not any(plant.data.warning[i].number for i in range(mujoco.mjtWarning.mjNWARNING.value))


def test_friction_reaches_the_model():
    """``coulomb_n`` and ``viscous_n_s_per_m`` replace the joints' frictionloss and damping
    (every slider), and a free slider under the same force moves further with less friction."""
    default = Plant(quiet(model="single"))
    assert default.model.joint("slider").frictionloss[0] == pytest.approx(0.5)
    assert default.model.joint("slider").damping[0] == pytest.approx(0.16)
    light = Plant(quiet(model="single", coulomb_n=0.1, viscous_n_s_per_m=0.05))
    assert light.model.joint("slider").frictionloss[0] == pytest.approx(0.1)
    assert light.model.joint("slider").damping[0] == pytest.approx(0.05)
    legs = Plant(quiet(coulomb_n=0.7)).model
    assert [legs.joint(f"slider_{leg}").frictionloss[0] for leg in "abc"] == [0.7] * 3
    for plant in (default, light):
        for _ in range(100):
            plant.step([3.0])
    assert light.true_counts[0] > default.true_counts[0] > CENTRE_COUNTS
    with pytest.raises(ValueError, match=r"coulomb_n = -1 is out of range"):
        quiet(coulomb_n=-1)
    with pytest.raises(ValueError, match=r"viscous_n_s_per_m = 2000 is out of range"):
        quiet(viscous_n_s_per_m=2000)


def test_moving_mass_reaches_the_model():
    assert Plant(quiet(model="single")).model.body("slider").mass[0] == pytest.approx(24.55e-3)
    plant = Plant(quiet(model="single", moving_mass_kg=52.45e-3))
    assert plant.model.body("slider").mass[0] == pytest.approx(52.45e-3)
    manipulator = Plant(quiet())
    masses = [manipulator.model.body(f"slider_{leg}").mass[0] for leg in "abc"]
    assert masses == pytest.approx([31.96e-3] * 3)
    assert manipulator.model.body("platform").mass[0] == pytest.approx(58.46e-3)
    assert manipulator.model.body("link_a").mass[0] == pytest.approx(3.94e-3)


# --- kinematics and loop closure ------------------------------------------------------------------

def test_jacobian_well_conditioned_over_the_stroke_box():
    report = workspace_report(points_per_axis=5)
    print(f"\nworkspace (5^3 grid): {report}")
    assert report["cond_max"] < 1.9
    assert report["tilt_all_directions_deg"] > 15.0
    assert report["link_length_m"] == pytest.approx(0.048, abs=1e-9)


@pytest.mark.parametrize("initial", [(CENTRE_COUNTS,) * 3, (20000.0, 40000.0, 60000.0),
                                     (counts_at(-STROKE_HALF_M),) * 3])
def test_initial_pose_closes_the_loops(initial):
    plant = Plant(quiet(initial_counts=initial))
    assert plant.true_counts == pytest.approx(initial, abs=1e-6)
    assert plant.loop_violation_m < 1e-9


def test_loops_stay_closed_over_full_stroke_excursions():
    plant = Plant(quiet())
    pattern = [(24, -24, 24), (-24, 24, -24), (24, 24, -24), (-24, -24, 24),
               (24, 24, 24), (-24, -24, -24), (24, -24, -24), (-24, 24, 24)]
    reached_top = reached_bottom = 0
    ik_error_m = 0.0
    for volts in pattern:
        for _ in range(300):
            plant.step(volts)
        q = plant.slider_position_m
        reached_top += int(np.sum(q > 0.99 * STROKE_HALF_M))
        reached_bottom += int(np.sum(q < -0.99 * STROKE_HALF_M))
        # The platform orientation MuJoCo reached must map back to MuJoCo's sliders through the
        # independent inverse kinematics of the chosen geometry.
        ik = plant.geometry.inverse_kinematics(plant.platform_rotation())
        ik_error_m = max(ik_error_m, float(np.abs(ik - q).max()))
    violation_um = 1e6 * plant.loop_violation_m
    print(f"\nloop closure: largest violation {violation_um:.4f} um, "
          f"IK vs MuJoCo sliders {1e6 * ik_error_m:.4f} um")
    assert reached_top >= 6 and reached_bottom >= 6  # the excursions did span the stroke
    assert violation_um < 1.0
    assert ik_error_m < 1e-6


# --- single actuator against its ODE --------------------------------------------------------------

def _expm(matrix):
    """Matrix exponential by scaling and squaring of a Taylor series (no scipy)."""
    norm = np.abs(matrix).sum(axis=1).max()
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0 else 0
    scaled = matrix / 2 ** squarings
    result = term = np.eye(len(matrix))
    for k in range(1, 25):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def exact_response(t_s, volts, mass_kg, q0_m):
    """Exact slider position, velocity and coil current from rest under a constant voltage.

    Stuck while Kt i < m g + Fc (current rising as an RL circuit), then moving up: the RL circuit
    with back-EMF plus the mass with constant Coulomb and gravity load is linear.
    """
    load_n = mass_kg * G_M_S2 + COULOMB_N
    tau_e_s = L_H / R_OHM
    t_break_s = -tau_e_s * math.log(1.0 - load_n * R_OHM / (KT_N_PER_A * volts))
    # state (q, v, i, 1)
    a = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [0.0, -VISCOUS_N_S_PER_M / mass_kg, KT_N_PER_A / mass_kg, -load_n / mass_kg],
        [0.0, -KT_N_PER_A / L_H, -R_OHM / L_H, volts / L_H],
        [0.0, 0.0, 0.0, 0.0],
    ])
    start = np.array([q0_m, 0.0, load_n / KT_N_PER_A, 1.0])
    rows = []
    for t in t_s:
        if t <= t_break_s:
            rows.append((q0_m, 0.0, volts / R_OHM * (1.0 - math.exp(-t / tau_e_s))))
        else:
            rows.append(tuple((_expm(a * (t - t_break_s)) @ start)[:3]))
    return np.array(rows)


@pytest.mark.parametrize("mass_kg, volts", [(24.55e-3, 3.0), (52.45e-3, 4.0)])
def test_single_actuator_matches_the_exact_rl_mass_friction_response(mass_kg, volts):
    n_ticks = int(20e-3 / TICK_S)
    plant = Plant(quiet(model="single", moving_mass_kg=mass_kg,
                        initial_counts=counts_at(-5e-3)))
    q0_m = plant.slider_position_m[0]
    sim = np.empty((n_ticks, 3))
    for k in range(n_ticks):
        plant.step(volts)
        sim[k] = plant.slider_position_m[0], plant.slider_velocity_m_s[0], plant.coil_current_a[0]
    ref = exact_response(TICK_S * np.arange(1, n_ticks + 1), volts, mass_kg, q0_m)
    assert np.all(ref[1:, 1] > 0.0)  # it kept moving up: the one-sided friction law held
    travel_mm = 1e3 * (ref[-1, 0] - q0_m)
    position_um = 1e6 * np.abs(sim[:, 0] - ref[:, 0]).max()
    current_ma = 1e3 * np.abs(sim[:, 2] - ref[:, 2]).max()
    print(f"\n{1e3 * mass_kg} g, {volts} V: travel {travel_mm:.3f} mm, position error "
          f"{position_um:.3f} um, velocity error {1e3 * np.abs(sim[:, 1] - ref[:, 1]).max():.3f}"
          f" mm/s, current error {current_ma:.4f} mA")
    assert travel_mm > 0.3
    assert position_um < 3.0
    assert current_ma < 0.05


def test_supply_clamps_the_voltage():
    # Held against the top stop (no back-EMF), the current settles at supply / R.
    plant = Plant(quiet(model="single", supply_volts=12.0,
                        initial_counts=counts_at(STROKE_HALF_M)))
    for _ in range(200):
        plant.step(100.0)
    assert plant.coil_current_a[0] == pytest.approx(12.0 / R_OHM, rel=1e-4)


@pytest.mark.parametrize("delay_s", [1.98e-6, 20e-6, 47e-6])
def test_input_delay_holds_the_previous_voltage_then_switches(delay_s):
    # Held against the top stop (no motion, no back-EMF) the coil is an RL circuit: from 0 A,
    # V applied from delay_s on, the current one tick later is V/R (1 - exp(-(T - d) / tau)).
    # 2 us ends inside the first substep, 20 us inside the third, 47 us inside the last.
    volts, tau = 10.0, L_H / R_OHM
    plant = Plant(quiet(model="single", initial_counts=counts_at(STROKE_HALF_M),
                        input_delay_s=delay_s))
    plant.step(volts)
    exact = volts / R_OHM * -math.expm1(-(TICK_S - delay_s) / tau)
    undelayed = volts / R_OHM * -math.expm1(-TICK_S / tau)
    assert abs(plant.coil_current_a[0] - exact) < 1e-3 * (undelayed - exact)
    # The next tick holds the first tick's voltage for the delay, then the new one (still
    # pushing up into the stop: a pull would move the slider and add back-EMF).
    plant.step(2 * volts)
    i_switch = volts / R_OHM + (exact - volts / R_OHM) * math.exp(-delay_s / tau)
    exact2 = (2 * volts / R_OHM
              + (i_switch - 2 * volts / R_OHM) * math.exp(-(TICK_S - delay_s) / tau))
    assert plant.coil_current_a[0] == pytest.approx(exact2, abs=1e-3 * (undelayed - exact))


@pytest.mark.parametrize("model", ["manipulator", "single"])
def test_input_delay_substeps_get_the_mixed_voltages_bit_for_bit(model, monkeypatch):
    # Plant.step sets the substeps wholly inside (w = 1) or after (w = 0) the delay to the
    # held or new voltages without the mix w h + (1 - w) v when that is exact; every substep
    # must see exactly the mix, signed zeros included (-0 + +0 = +0: the shortcut must not
    # take a zero), which the BatchPlant reproduces (tests/sim/plant/test_batch.py).
    plant = Plant(quiet(model=model, input_delay_s=20e-6))   # groups w = 1, mixed, w = 0
    n, lim = plant.n_channels, plant.config.supply_volts
    seen, step = [], mujoco.mj_step

    def spy(m, d, nstep=1):
        seen.append((nstep, d.ctrl.tobytes()))
        step(m, d, nstep)
    monkeypatch.setattr(mujoco, "mj_step", spy)
    ticks = [[-0.0, 0.0, 1.5], [0.0, -0.0, -2.5], [3.0, -1.0, 2.0], [1e-300, -5.0, 30.0],
             [-0.0, -0.0, -0.0], [0.25, 0.5, -0.75]]
    held, expected = [0.0] * n, []
    for volts in ticks:
        new = [max(-lim, min(lim, v)) for v in volts[:n]]
        for nstep, w in plant._delay_groups:
            expected.append((nstep, np.array([w * h + (1.0 - w) * v
                                              for h, v in zip(held, new)]).tobytes()))
        held = new
        plant.step(volts[:n])
    assert {w for _, w in plant._delay_groups} >= {0.0, 1.0}
    assert seen == expected


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_volts_are_refused(bad):
    plant = Plant(quiet())
    with pytest.raises(ValueError, match=r"volts = \[0.0, .*\] must be finite"):
        plant.step([0.0, bad, 1.0])
    assert plant.time_s == 0.0  # nothing was stepped


# --- friction and end stops -----------------------------------------------------------------------

def _hold_volts(net_force_n, mass_kg):
    # Coil force (at standstill, current = V / R) that leaves net_force_n after gravity.
    return (net_force_n + mass_kg * G_M_S2) * R_OHM / KT_N_PER_A


@pytest.mark.parametrize("net_force_n", [0.45, -0.45, 0.49, -0.49])
def test_friction_holds_below_its_threshold(net_force_n):
    plant = Plant(quiet(model="single"))
    volts = _hold_volts(net_force_n, 24.55e-3)
    q0 = plant.slider_position_m[0]
    for _ in range(int(0.1 / TICK_S)):
        plant.step(volts)
    creep_um = 1e6 * abs(plant.slider_position_m[0] - q0)
    print(f"\n{net_force_n:+.2f} N for 0.1 s: creep {creep_um * 1e3:.3f} nm")
    assert creep_um < 0.01


@pytest.mark.parametrize("net_force_n", [0.55, -0.55])
def test_friction_breaks_away_above_its_threshold(net_force_n):
    plant = Plant(quiet(model="single"))
    volts = _hold_volts(net_force_n, 24.55e-3)
    q0 = plant.slider_position_m[0]
    for _ in range(int(0.05 / TICK_S)):
        plant.step(volts)
    # 0.05 N net on 24.55 g would move it ~2.5 mm in 50 ms without damping; damping halves that.
    assert np.sign(net_force_n) * (plant.slider_position_m[0] - q0) > 0.3e-3


@pytest.mark.parametrize("model", ["single", "manipulator"])
def test_end_stops_hold(model):
    plant = Plant(quiet(model=model))
    n = plant.n_channels
    worst_overrun_m = 0.0
    for sign in (1.0, -1.0):
        for _ in range(int(30e-3 / TICK_S)):
            plant.step([24.0 * sign] * n)
            worst_overrun_m = max(worst_overrun_m,
                                  float(np.abs(plant.slider_position_m).max()) - STROKE_HALF_M)
        # Pushed at 24 V (7.6 N stall force) it rests on the stop.
        assert plant.slider_position_m == pytest.approx([sign * STROKE_HALF_M] * n, abs=1e-6)
    print(f"\n{model}: worst end-stop overrun {1e6 * worst_overrun_m:.2f} um")
    assert worst_overrun_m < 20e-6


# --- sensor ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("position_m", [0.0, 1.234e-3, -4.5e-3, STROKE_HALF_M, -STROKE_HALF_M])
def test_sensor_gain_and_centre(position_m):
    plant = Plant(quiet(model="single", sensor_lag_s=0.0, gravity_m_s2=0.0,
                        initial_counts=counts_at(position_m)))
    expected = round(CENTRE_COUNTS + 5.46 * position_m * 1e6)
    assert plant.reset()[0] == expected
    assert plant.step(0.0)[0] == expected
    if abs(position_m) == STROKE_HALF_M:
        assert expected == (65528 if position_m > 0 else 8)


def _fine_lag_reference(config, volts, n_ticks):
    """The lag integrated on the slider position at every substep (MuJoCo stepped one substep
    at a time), exact for a position linear within each 9.6 us substep."""
    plant = Plant(config)
    model, data = plant.model, plant.data
    dt, tau = model.opt.timestep, config.sensor_lag_s
    a = math.exp(-dt / tau)
    c1 = 1.0 - tau * (1.0 - a) / dt
    c0 = 1.0 - a - c1
    x = plant.true_counts[0]
    y = x
    result = []
    for _ in range(n_ticks):
        data.ctrl[:] = volts
        for _ in range(config.substeps):
            mujoco.mj_step(model, data)
            x_new = plant.true_counts[0]
            y = a * y + c0 * x + c1 * x_new
            x = x_new
        result.append((y, x))
    return np.array(result)


def test_sensor_lag_matches_a_finer_discretisation():
    config = quiet(model="single", initial_counts=counts_at(-5e-3))
    n_ticks = 300
    plant = Plant(config)
    lagged = []
    for _ in range(n_ticks):
        plant.step(6.0)
        lagged.append(plant.lagged_counts[0])
    reference = _fine_lag_reference(config, 6.0, n_ticks)
    lag_error = np.abs(np.array(lagged) - reference[:, 0]).max()
    lead = reference[-1, 1] - reference[-1, 0]
    print(f"\nlag vs per-substep reference: {lag_error:.4f} counts; true leads by {lead:.0f}")
    # A tick of misalignment would be ~v T K = 0.5 m/s * 48 us * 5.46 counts/um = 130 counts.
    assert lead > 100.0
    assert lag_error < 0.2


def test_sensor_lag_settles_on_the_true_position():
    plant = Plant(quiet(model="single", initial_counts=counts_at(-5e-3)))
    for _ in range(100):
        plant.step(6.0)
    # Coast to a stop (friction and gravity stop it within ~25 ms), then rest for far more than
    # the 300 us sensor time constant.
    for _ in range(int(60e-3 / TICK_S)):
        reading = plant.step(0.0)
    assert abs(plant.slider_velocity_m_s[0]) < 1e-6
    assert plant.lagged_counts[0] == pytest.approx(plant.true_counts[0], abs=1e-3)
    assert reading[0] == round(plant.true_counts[0])


def test_sensor_noise_is_uniform_bounded_and_reproducible():
    config = PlantConfig(model="single", sensor_lag_s=0.0, initial_counts=30000.0)
    plant = Plant(config)
    readings = np.array([plant.step(0.0)[0] for _ in range(6000)])
    error = readings - 30000
    assert error.min() == -8 and error.max() == 8
    counts_per_value = np.bincount(error + 8)
    # 17 integer outcomes; the outer two collect half the width of the others.
    assert abs(error.mean()) < 0.3
    assert error.std() == pytest.approx(8 / math.sqrt(3), rel=0.05)
    assert counts_per_value[1:-1].min() > 0.7 * 6000 / 16
    # Same seed, same sequence, after reset or in a new plant; another seed differs.
    plant.reset()
    again = np.array([plant.step(0.0)[0] for _ in range(6000)])
    assert np.array_equal(again, readings)
    fresh = Plant(config)
    assert np.array_equal(np.array([fresh.step(0.0)[0] for _ in range(6000)]), readings)
    other = Plant(PlantConfig(model="single", sensor_lag_s=0.0, initial_counts=30000.0, seed=1))
    assert not np.array_equal(np.array([other.step(0.0)[0] for _ in range(6000)]), readings)


def test_impulse_noise_rate_and_size():
    plant = Plant(PlantConfig(model="single", initial_counts=30000.0, noise_counts=0.0,
                              impulse_noise_prob=0.01, impulse_noise_counts=1000.0))
    error = np.array([plant.step(0.0)[0] for _ in range(20000)]) - 30000
    hits = np.abs(error) == 1000
    assert np.all(hits | (error == 0))
    # Binomial(20000, 0.01): mean 200, sd 14.
    assert 150 < hits.sum() < 250
    assert 0.35 < np.mean(error[hits] > 0) < 0.65


def test_sensor_clamps_to_the_adc_range():
    high = Plant(quiet(model="single", sensor_gain_counts_per_um=10.0, sensor_lag_s=0.0,
                       initial_counts=CENTRE_COUNTS + 59000.0))
    assert high.step(0.0)[0] == COUNTS_MAX
    assert high.true_counts[0] > COUNTS_MAX
    low = Plant(PlantConfig(model="single", initial_counts=8.0, sensor_lag_s=0.0,
                            impulse_noise_prob=1.0, impulse_noise_counts=500.0))
    readings = np.array([low.step(0.0)[0] for _ in range(200)])
    assert readings.min() == 0 and readings.max() <= 8 + 8 + 500


# --- substeps -------------------------------------------------------------------------------------

def test_substep_convergence_supports_the_default():
    study = convergence_study(substeps_list=(1, 2, 5, 12), reference_substeps=48, n_ticks=600,
                              amplitude_volts=12.0)
    print("\nmanipulator, 12 V sines, max |q - q(48 substeps)| um: "
          + ", ".join(f"{n}: {1e6 * e:.3f}" for n, e in study.items()))
    assert study[1] > study[2] > study[5] > study[12]
    default = PlantConfig().substeps
    # The default keeps the integration error an order below the paper's +-30 um settling band
    # and near the +-1.5 um sensor noise, while a single step per tick does not.
    assert study[default] < 5e-6
    assert study[1] > 10e-6


# --- configuration --------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, exc, message", [
    ({"model": "dual"}, ValueError,
     r"model = 'dual' must be one of 'manipulator', 'manipulator_reduced', 'single'"),
    ({"tick_s": -1.0}, ValueError, r"tick_s = -1.0 is out of range: allowed 0.0 < tick_s <= 0.01"),
    ({"tick_s": float("nan")}, ValueError,
     r"tick_s = nan is not finite: allowed 0.0 < tick_s <= 0.01"),
    ({"substeps": 0}, ValueError, r"substeps = 0 is out of range: allowed 1 <= substeps <= 1000"),
    ({"substeps": 2.5}, TypeError, r"substeps must be an integer, not 2.5"),
    ({"supply_volts": 0.0}, ValueError, r"supply_volts = 0.0 is out of range"),
    ({"sensor_lag_s": -3e-4}, ValueError,
     r"sensor_lag_s = -0.0003 is out of range: allowed 0.0 <= sensor_lag_s <= 1.0"),
    ({"sensor_gain_counts_per_um": 0.0}, ValueError,
     r"sensor_gain_counts_per_um = 0.0 is out of range"),
    ({"noise_counts": -8.0}, ValueError, r"noise_counts = -8.0 is out of range"),
    ({"impulse_noise_prob": 1.5}, ValueError,
     r"impulse_noise_prob = 1.5 is out of range: allowed 0.0 <= impulse_noise_prob <= 1.0"),
    ({"impulse_noise_counts": -1.0}, ValueError, r"impulse_noise_counts = -1.0 is out of range"),
    ({"seed": -1}, ValueError, r"seed = -1 is out of range"),
    ({"input_delay_s": -1e-6}, ValueError, r"input_delay_s = -1e-06 is out of range: allowed "
                                           r"0.0 <= input_delay_s < 4.8e-05 \(within one tick\)"),
    ({"seed": "x"}, TypeError, r"seed must be an integer, not 'x'"),
    ({"model": "single", "moving_mass_kg": 0.0}, ValueError,
     r"moving_mass_kg = 0.0 is out of range"),
    ({"initial_counts": 70000.0}, ValueError,
     r"initial_counts = 70000.0 is out of range: allowed 8.0 <= initial_counts <= 65528.0"),
    ({"initial_counts": (1.0, 2.0)}, ValueError,
     r"initial_counts = \(1.0, 2.0\) must have 3 values"),
    ({"gravity_m_s2": -9.81}, ValueError, r"gravity_m_s2 = -9.81 is out of range"),
])
def test_bad_config_raises_naming_the_parameter(kwargs, exc, message):
    with pytest.raises(exc, match=message):
        PlantConfig(**kwargs)


# --- the quantities the plant shares with the controller ------------------------------------------

@pytest.mark.parametrize("cfg", [
    preset("simulation"),
    preset("experiment", channels=1, period_s=40e-6, supply_volts=12.0,
           sensor_gain_counts_per_um=5.43),
])
def test_for_controller_copies_period_supply_and_gain(cfg):
    plant = PlantConfig.for_controller(cfg, model="single", seed=3)
    assert (plant.tick_s, plant.supply_volts, plant.sensor_gain_counts_per_um) == (
        cfg.period_s, cfg.supply_volts, cfg.sensor_gain_counts_per_um)
    assert (plant.model, plant.seed) == ("single", 3)
    plant.check_controller(cfg)   # agrees: no error


def test_for_controller_refuses_a_second_copy():
    with pytest.raises(TypeError, match=r"tick_s comes from the controller \(cfg.period_s = "
                                        r"4.8e-05\)"):
        PlantConfig.for_controller(preset("simulation"), tick_s=48e-6)


def test_default_plant_agrees_with_the_default_controller():
    PlantConfig().check_controller(AdrcConfig())


@pytest.mark.parametrize("changes, message", [
    ({"tick_s": 50e-6}, r"plant tick_s = 5e-05 but controller period_s = 4.8e-05"),
    ({"supply_volts": 12.0}, r"plant supply_volts = 12.0 but controller supply_volts = 24.0"),
    ({"sensor_gain_counts_per_um": 5.43},
     r"plant sensor_gain_counts_per_um = 5.43 but controller sensor_gain_counts_per_um = 5.46"),
])
def test_check_controller_names_both_values(changes, message):
    cfg = preset("simulation")
    plant = dataclasses.replace(PlantConfig.for_controller(cfg), **changes)
    with pytest.raises(ValueError, match=r"the plant and the controller disagree: " + message):
        plant.check_controller(cfg)
