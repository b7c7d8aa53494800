"""Studies of the MuJoCo plant: the manipulator's kinematic workspace, the substep convergence and
the time of one :meth:`~sim.plant.plant.Plant.step`.

``python -m sim.plant --workspace`` prints the workspace figures quoted in the model README,
``--convergence`` the substep study (the basis of the plant's default substep count) and
``--bench`` the step time (:mod:`sim.plant.cli`).
"""

import itertools
import math
import time

import numpy as np

from gen.config import AdrcConfig
from sim.plant.plant import (
    STROKE_HALF_M,
    ManipulatorGeometry,
    Plant,
    PlantConfig,
    load_model,
    rotation_from_vector,
)

__all__ = ["workspace_report", "convergence_voltages", "convergence_study", "bench"]


def workspace_report(points_per_axis: int = 9) -> dict:
    """Jacobian condition number and platform tilt over the whole stroke box."""
    model = load_model(PlantConfig())
    geometry = ManipulatorGeometry(model)
    grid = np.linspace(-STROKE_HALF_M, STROKE_HALF_M, points_per_axis)
    conds, tilts_deg, yaws_deg = [], [], []
    for q in itertools.product(grid, grid, grid):
        rotation = geometry.forward_kinematics(q)
        conds.append(np.linalg.cond(geometry.jacobian(rotation)))
        tilts_deg.append(math.degrees(math.acos(min(1.0, rotation[2, 2]))))
        yaws_deg.append(math.degrees(math.atan2(rotation[1, 0] - rotation[0, 1],
                                                rotation[0, 0] + rotation[1, 1])))

    def largest_angle(axis):
        # Bisection on the rotation angle about ``axis`` until a slider leaves the stroke.
        lo, hi = 0.0, 1.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            rotation = rotation_from_vector(mid * np.asarray(axis, dtype=float))
            with np.errstate(invalid="ignore"):
                q = geometry.inverse_kinematics(rotation)
            lo, hi = (mid, hi) if np.all(np.abs(q) <= STROKE_HALF_M) else (lo, mid)
        return math.degrees(lo)

    tilt_by_azimuth = [largest_angle((-math.sin(psi), math.cos(psi), 0.0))
                       for psi in np.deg2rad(np.arange(0.0, 360.0, 2.0))]
    return {
        "cond_max": max(conds), "cond_min": min(conds),
        "tilt_max_deg": max(tilts_deg),
        "tilt_all_directions_deg": min(tilt_by_azimuth),
        "tilt_best_direction_deg": max(tilt_by_azimuth),
        "yaw_range_deg": (min(yaws_deg), max(yaws_deg)),
        "yaw_alone_deg": (-largest_angle((0, 0, -1)), largest_angle((0, 0, 1))),
        "link_length_m": geometry.link_length_m,
        "grid": points_per_axis,
    }


def convergence_voltages(n_channels: int, n_ticks: int, amplitude_volts: float = 12.0,
                         tick_s: float = AdrcConfig().period_s) -> np.ndarray:
    """Test sequence: sines of 60, 85 and 110 Hz, one per channel, phases 0, 1, 2 rad.

    At 12 V the sliders travel millimetres and reverse under Coulomb friction (stick-slip
    events); at 3 V they stay within a fraction of that (docs/measurements.md).
    """
    t_s = np.arange(n_ticks)[:, None] * tick_s
    freq_hz = np.array([60.0, 85.0, 110.0])[None, :n_channels]
    phase = np.arange(n_channels)[None, :]
    return amplitude_volts * np.sin(2 * np.pi * freq_hz * t_s + phase)


def convergence_study(substeps_list=(1, 2, 3, 4, 5, 6, 8, 12, 24), reference_substeps: int = 96,
                      n_ticks: int = 1000, amplitude_volts: float = 12.0,
                      model: str = "manipulator") -> dict[int, float]:
    """Largest slider-position error (m) against ``reference_substeps``, per substep count.

    The same voltage sequence (:func:`convergence_voltages`) drives every run; no sensor noise.
    """
    def trace(substeps):
        plant = Plant(PlantConfig(model=model, substeps=substeps, noise_counts=0.0))
        volts = convergence_voltages(plant.n_channels, n_ticks, amplitude_volts)
        result = np.empty((n_ticks, plant.n_channels))
        for k in range(n_ticks):
            plant.step(volts[k])
            result[k] = plant.slider_position_m
        return result

    reference = trace(reference_substeps)
    return {substeps: float(np.abs(trace(substeps) - reference).max())
            for substeps in substeps_list}


def bench(n_ticks: int = 5000, **config) -> float:
    """Wall time of one :meth:`Plant.step`, seconds."""
    plant = Plant(PlantConfig(**config))
    volts = convergence_voltages(plant.n_channels, n_ticks)
    start = time.perf_counter()
    for k in range(n_ticks):
        plant.step(volts[k])
    return (time.perf_counter() - start) / n_ticks
