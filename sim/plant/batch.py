"""Many trials of one plant at once: MuJoCo's batch stepper plus the sensor model on arrays.

:class:`BatchPlant` runs ``N`` simulations of one :class:`~sim.plant.PlantConfig` that differ
only in their noise ``seed`` and ``initial_counts`` (the chunks of one experiment). The
mechanics step in :class:`mujoco.batch.Batch`, which runs the simulations on a thread pool and
is bit-identical to one ``MjData`` per simulation at any thread count; the sensor model (lag,
noise, rounding, clamping) works on ``(N, channels)`` arrays with the same floating-point
operations in the same order as :class:`~sim.plant.Plant`'s per-trial Python floats, and each
trial draws its noise from its own generator seeded as the per-trial plant's. Trial ``i`` of a
batch therefore gives exactly the readings of ``Plant(configs[i])``
(tests/sim/plant/test_batch.py compares them; tests/sim/test_loop.py the closed loops' trace
hashes).

The per-trial :class:`~sim.plant.Plant` stays the reference; this is a faster way to compute
the same thing.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import mujoco
import numpy as np
from mujoco.batch import Batch

from gen.checks import check_int
from sim.plant.plant import (
    COUNTS_MAX,
    NOISE_BLOCK_TICKS,
    OWN_INTEGRATORS,
    ManipulatorGeometry,
    PlantConfig,
    coil_time_constant_s,
    initial_qpos,
    input_delay_substeps,
    load_model,
    noise_block,
    sensor_lag_coefficients,
    slider_joints,
)

__all__ = ["BatchPlant", "BATCH_PLANT_CLASSES"]

#: model -> BatchPlant subclass that steps it (filled in by sim.plant.reduced).
BATCH_PLANT_CLASSES = {}

_LEGS = ("a", "b", "c")


def _shared(config: PlantConfig) -> PlantConfig:
    """``config`` without the fields a batch lets differ per trial."""
    return dataclasses.replace(config, seed=0, initial_counts=config.sensor_offset_counts)


def one_plant(configs: Sequence[PlantConfig]) -> tuple:
    """``configs`` as a tuple, checked to describe one plant: at least one, differing only in
    the fields a batch lets differ per trial (``seed``, ``initial_counts``)."""
    configs = tuple(configs)
    if not configs:
        raise ValueError("configs must hold at least one PlantConfig, got none")
    base = _shared(configs[0])
    for i, c in enumerate(configs):
        if _shared(c) != base:
            raise ValueError(f"configs[{i}] = {c!r} differs from configs[0] in more than "
                             f"seed and initial_counts: a batch runs one plant")
    return configs


class BatchPlant:
    """``len(configs)`` plants stepped together, one per trial.

    Parameters
    ----------
    configs : sequence of PlantConfig
        One per trial; equal except for ``seed`` and ``initial_counts``.
    nthread : int
        Threads of MuJoCo's batch stepper (0: one per CPU).

    Members
    -------
    configs : tuple of PlantConfig
    n_trials, n_channels : int
    wall_mujoco_s, wall_sensor_s : float
        Wall time spent in the MuJoCo steps and in the sensor model since construction.
    """

    def __new__(cls, configs: Sequence[PlantConfig] = (), *, nthread: int = 0):
        # A model with its own integrator has its own batch stepper (BATCH_PLANT_CLASSES):
        # BatchPlant(configs) builds it.
        sub = None
        if cls is BatchPlant and isinstance(configs, Sequence) and configs:
            sub = BATCH_PLANT_CLASSES.get(configs[0].model)
        return super().__new__(sub or cls)

    def __init__(self, configs: Sequence[PlantConfig], *, nthread: int = 0):
        self.configs = one_plant(configs)
        check_int("nthread", nthread, 0)
        config = self.configs[0]
        if config.model in OWN_INTEGRATORS:
            raise ValueError(f"configs of model {config.model!r} must come as a list or tuple "
                             f"(BatchPlant builds its own stepper for them)")
        self.model = load_model(config)
        self.geometry = ManipulatorGeometry(self.model) if config.n_channels == 3 else None
        self.n_trials = len(self.configs)
        self.n_channels = config.n_channels
        self.batch = Batch(self.model, nsim=self.n_trials, nthread=nthread)
        self._qpos = self.batch.bind("qpos")
        self._ctrl = self.batch.bind("ctrl")
        self._slider_qpos = _index(slider_joints(self.model, config)[0])
        if self.geometry is not None:
            self._site_xpos = self.batch.bind("site_xpos")
            self._tips = _index([self.model.site(f"link_{leg}_tip").id for leg in _LEGS])
            self._platforms = _index([self.model.site(f"platform_{leg}").id for leg in _LEGS])
        self._setup_sensor(config)
        self.reset()

    def _setup_sensor(self, config: PlantConfig) -> None:
        """The sensor lag's coefficients, the input delay's substep groups, the supply and the
        wall-time counters (as :meth:`sim.plant.Plant._setup_sensor`, on arrays)."""
        a, c0, c1 = sensor_lag_coefficients(config)
        self._counts_per_m = config.counts_per_m
        self._lag_a, self._lag_c1 = a, c1
        self._lag_y_per_m = c1 * self._counts_per_m
        self._lag_r_per_m = (a * c1 + c0) * self._counts_per_m
        self._delay_groups = input_delay_substeps(config, coil_time_constant_s(self.model))
        self._supply_volts = config.supply_volts
        self.wall_mujoco_s = 0.0
        self.wall_sensor_s = 0.0

    # --- state ---------------------------------------------------------------------------------

    @property
    def true_counts(self) -> np.ndarray:
        """True slider positions in counts, ``(n_trials, n_channels)`` (a new array)."""
        return self.configs[0].sensor_offset_counts + self._counts_per_m * self._slider()

    @property
    def loop_violation_m(self) -> np.ndarray:
        """Per trial, the largest loop-closure error seen so far (m); see
        :attr:`sim.plant.Plant.loop_violation_m`."""
        return np.sqrt(self._worst_violation_sq)

    def _slider(self) -> np.ndarray:
        return self._qpos[:, self._slider_qpos]

    def _violation_sq(self) -> np.ndarray:
        if self.geometry is None:
            return np.zeros(self.n_trials)
        d = self._site_xpos[:, self._tips, :] - self._site_xpos[:, self._platforms, :]
        # Summed in the per-trial plant's order: (dx^2 + dy^2) + dz^2.
        sq = d * d
        return (sq[..., 0] + sq[..., 1] + sq[..., 2]).max(axis=1)

    # --- stepping ------------------------------------------------------------------------------

    def reset(self) -> np.ndarray:
        """Restart every trial at rest at its ``initial_counts``, its noise from its ``seed``.

        Returns the sensor readings at time 0, ``(n_trials, n_channels)`` int64.
        """
        self.batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        qpos = np.array(self._qpos)
        for i, config in enumerate(self.configs):
            initial_qpos(config, self.model, self.geometry, qpos[i])
        self._qpos[:] = qpos
        self._ctrl[:] = 0.0
        self._held = np.zeros((self.n_trials, self.n_channels))
        self.batch.forward()
        self._worst_violation_sq = self._violation_sq()
        return self._start_sensor()

    def _start_sensor(self) -> np.ndarray:
        """The sensors at time 0 (after the sliders are placed): each trial's noise from its
        seed, the lags settled (they have been looking at the resting sliders for ever); the
        first readings."""
        self._rngs = [np.random.default_rng(c.seed) for c in self.configs]
        self._noise_row = NOISE_BLOCK_TICKS
        x = self._counts_per_m * self._slider()
        self._lagged = x
        self._lag_r = (1.0 - self._lag_c1) * x
        return self._quantise(self._lagged + self._next_noise())

    def step(self, volts) -> np.ndarray:
        """Hold ``volts`` ``(n_trials, n_channels)`` (clamped to the supply) for one tick.

        Returns the integer sensor readings at the end of the tick, ``(n_trials, n_channels)``.
        """
        volts = np.asarray(volts, dtype=float)
        if volts.shape != (self.n_trials, self.n_channels):
            raise ValueError(f"volts has shape {volts.shape}, must be "
                             f"({self.n_trials}, {self.n_channels})")
        magnitude = np.abs(volts).sum(axis=1)
        if not (magnitude < 1e10).all():
            bad = np.flatnonzero(~(magnitude < 1e10))
            raise ValueError(f"volts of trials {bad.tolist()} = {volts[bad].tolist()} must be "
                             f"finite (magnitudes below 1e10)")
        t0 = time.perf_counter()
        self._advance(volts)
        t1 = time.perf_counter()
        if self.geometry is not None:
            np.maximum(self._worst_violation_sq, self._violation_sq(),
                       out=self._worst_violation_sq)
        counts = self._sense()
        self.wall_mujoco_s += t1 - t0
        self.wall_sensor_s += time.perf_counter() - t1
        return counts

    def _advance(self, volts: np.ndarray) -> None:
        """The mechanics of one tick."""
        if self._delay_groups is None:
            self._ctrl[:] = volts
            self.batch.step(nstep=self.configs[0].substeps)
        else:
            for nstep, group_volts in self._delayed(volts):
                self._ctrl[:] = group_volts
                self.batch.step(nstep=nstep)

    def _delayed(self, volts: np.ndarray):
        """``(substeps, volts)`` of each group of this tick's substeps under the input delay;
        then the new voltages are the held ones."""
        # The per-trial plant's input delay, the same float operations on arrays (its clamp
        # too: max then min keeps a -0.0 and every other value as its comparisons do), and its
        # shortcut of the substeps wholly after (w = 0) or inside (w = 1) the delay when no
        # voltage is a zero (see sim.plant.Plant._delayed).
        lim = self._supply_volts
        new = np.minimum(np.maximum(volts, -lim), lim)
        held = self._held
        for nstep, w in self._delay_groups:
            if w == 0.0 and new.all():
                yield nstep, new
            elif w == 1.0 and held.all():
                yield nstep, held
            else:
                yield nstep, w * held + (1.0 - w) * new
        self._held = new

    def _next_noise(self) -> np.ndarray:
        if self._noise_row == NOISE_BLOCK_TICKS:
            self._noise = np.stack([noise_block(rng, c) for rng, c in
                                    zip(self._rngs, self.configs)], axis=1)
            self._noise_row = 0
        noise = self._noise[self._noise_row]
        self._noise_row += 1
        return noise

    def _sense(self) -> np.ndarray:
        q = self._slider()
        # The per-trial plant's float operations, in its order (see sim.plant.Plant._sense).
        y = self._lag_r + self._lag_y_per_m * q
        self._lag_r = self._lag_a * self._lag_r + self._lag_r_per_m * q
        self._lagged = y
        return self._quantise(y + self._next_noise())

    @staticmethod
    def _quantise(x: np.ndarray) -> np.ndarray:
        # np.rint rounds half to even, as Python's round() in the per-trial plant; the
        # clamp as two ufuncs in place (np.clip's Python wrapper costs more than both).
        c = np.rint(x)
        np.maximum(c, 0.0, out=c)
        np.minimum(c, COUNTS_MAX, out=c)
        return c.astype(np.int64)


def _index(indices: list[int]):
    """``indices`` as a slice when evenly spaced (a view of the bound arrays, no gather),
    else the list itself."""
    stride = indices[1] - indices[0] if len(indices) > 1 else 1
    if stride > 0 and all(b - a == stride for a, b in zip(indices, indices[1:])):
        return slice(indices[0], indices[-1] + 1, stride)
    return indices
