"""The lockstep closed loop shared by every controller: RTL (harness or cocotb), IntModel,
FloatModel.

Time mapping
------------
Control tick ``k`` of the controller <-> plant time ``k * T`` (T = ``cfg.period_s``, 48 us).
At tick ``k`` the controller samples the sensor reading the plant produced at time ``k T``
(``plant.reset()`` for k = 0, else the result of the previous ``plant.step``); its voltages
``u(k)`` are then held by the plant over ``[k T, (k + 1) T)`` (zero-order hold, ``Plant.step``)
and the reading at ``(k + 1) T`` goes back to the controller before tick ``k + 1``. In simulated
HDL time, tick ``k`` is the rising clock edge where the core's ``tick`` strobe latches the
sensors, ``k * tick_divider`` clock cycles after the first tick (``tick_divider`` = 2,400 at
50 MHz: 48 us, the same clock as the plant's; a shorter divider in tests only compresses the HDL
time, the outputs do not depend on it). One simplification: the core presents ``u(k)``
``latency_cycles`` (99 for 3 channels: 1.98 us) after the tick, but the plant applies it from
``k T``, i.e. the loop ignores the controller's computation delay (4 % of T).

A maneuver requested for tick ``k`` is signalled before that tick (``request_start`` / the
``start`` pulse), so the profile's first step is at tick ``k``; ``start_ticks`` in the results
are these ticks, the maneuver's initiation for the section-VI metrics.

:class:`LockstepLoop` is a stepper (``begin`` / ``advance``) so that a cocotb coroutine can
drive it between awaits; :func:`run_loop` drives it with any controller that has the
``request_start`` / ``tick`` API of :mod:`gen.model`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time

import numpy as np

from gen.model import OUTPUT_KEYS
from sim.plant import CENTRE_COUNTS

__all__ = ["Maneuver", "fig9_maneuvers", "OutputScale", "LockstepLoop", "run_loop",
           "LoopMismatch"]


@dataclasses.dataclass(frozen=True)
class Maneuver:
    """A maneuver initiated at ``start_tick`` towards ``targets_counts`` (one per channel)."""

    start_tick: int
    targets_counts: tuple


def fig9_maneuvers(cfg, *, ticks_per_maneuver: int, lead_ticks: int,
                   positions_mm=((1.5, 1.5, -2.0), (-1.5, 2.5, -0.5), (1.0, -2.0, 1.0))):
    """Three consecutive maneuvers in which one actuator moves opposite to the other two.

    From the stroke centre: (+1.5, +1.5, -2.0) mm (actuator 3 against 1 and 2), then by
    (-3.0, +1.0, +1.5) mm (actuator 1 against 2 and 3), then by (+2.5, -4.5, +1.5) mm (actuator 2
    against 1 and 3): the case of strongest coupling the paper shows in Fig. 9, once for each
    actuator. The paper gives no numbers for its Fig. 9 moves; these stay well inside the
    +-6 mm stroke.
    """
    gain = cfg.sensor_gain_counts_per_um * 1000.0
    result = []
    for k, pos in enumerate(positions_mm):
        targets = tuple(int(round(CENTRE_COUNTS + p * gain)) for p in pos)
        result.append(Maneuver(lead_ticks + k * ticks_per_maneuver, targets))
    return result


@dataclasses.dataclass(frozen=True)
class OutputScale:
    """Divisors from controller outputs to real units (volts, counts, counts/tick, counts/tick^2).

    ``OutputScale.of_int(design)`` for raw integer outputs (RTL, IntModel); ``OutputScale()``
    (all 1) for the float model.
    """

    u: float = 1.0
    ref: float = 1.0
    z1: float = 1.0
    z2: float = 1.0
    z3: float = 1.0

    @classmethod
    def of_int(cls, design):
        f = design.fmt
        return cls(u=2.0 ** f.u.frac_bits, ref=2.0 ** f.ref.frac_bits, z1=2.0 ** f.z1.frac_bits,
                   z2=2.0 ** f.z2.frac_bits, z3=2.0 ** f.z3.frac_bits)


class LoopMismatch(AssertionError):
    """The controller and its bit-exact shadow model disagreed."""


class LockstepLoop:
    """One closed-loop run: the plant, the maneuver schedule and the per-tick record.

    Parameters
    ----------
    plant : sim.plant.Plant or sim.plant.bridge.RemotePlant
    maneuvers : list of Maneuver
    n_ticks : int
        Control ticks to run.
    scale : OutputScale
        Converts the controller's outputs to real units.
    cfg : gen.config.AdrcConfig
        The controller's configuration. The plant's control period, supply and sensor gain
        must equal the controller's (``ValueError`` naming both values otherwise; build the
        plant with ``PlantConfig.for_controller(cfg)``).
    shadow : object with ``request_start`` / ``tick``, optional
        A bit-exact model fed the same sensors and starts; every output of every tick must
        equal the controller's (``LoopMismatch`` otherwise, raised at the end with the first
        differences, or at once with ``stop_on_mismatch``).
    progress : callable(k, n_ticks, loop), optional
        Called every ``progress_every`` ticks.
    """

    def __init__(self, plant, maneuvers, n_ticks, scale=OutputScale(), *, cfg, shadow=None,
                 progress=None, progress_every=500, stop_on_mismatch=False,
                 raise_mismatch=True):
        # The plant and the controller share the control period, the supply and the sensor
        # gain; a pair that disagrees would run, just not as the system it claims to be.
        plant.config.check_controller(cfg)
        self.plant = plant
        self.maneuvers = list(maneuvers)
        self.n_ticks = int(n_ticks)
        self.scale = scale
        self.shadow = shadow
        self.progress = progress
        self.progress_every = progress_every
        self.stop_on_mismatch = stop_on_mismatch
        self.raise_mismatch = raise_mismatch
        self._starts = {m.start_tick: list(m.targets_counts) for m in self.maneuvers}
        if any(not 0 < t < self.n_ticks for t in self._starts):
            raise ValueError(f"maneuver start ticks {sorted(self._starts)} must lie in "
                             f"[1, {self.n_ticks - 1}]")
        n = plant.n_channels
        self.n = n
        # Plain lists per tick, converted to arrays once at the end: per-tick numpy stores cost
        # more than the loop's own arithmetic (~100 us per tick measured with numpy rows).
        self._rows = []
        self.mismatches = 0
        self.first_mismatches = []
        self.k = 0
        self._sensors = None
        self.wall_plant_s = 0.0
        self.t_begin = None

    def begin(self):
        """Reset the plant; returns ``(sensors, start_targets_or_None)`` for tick 0."""
        self.t_begin = time.monotonic()
        self._sensors = [int(c) for c in self.plant.reset()]
        self.k = 0
        return self._inputs()

    def _inputs(self):
        start = self._starts.get(self.k)
        if start is not None and self.shadow is not None:
            self.shadow.request_start(start)
        return self._sensors, start

    def advance(self, outputs, step_hook=None):
        """Record tick ``k``'s outputs, step the plant over ``[kT, (k+1)T)`` with its voltages.

        ``step_hook`` is called right before the plant step (the harness starts its idle
        cycles there). Returns the inputs of tick ``k + 1``, or ``None`` after the last tick.
        """
        k, rec, sc = self.k, self._rows, self.scale
        if self.shadow is not None:
            expected = self.shadow.tick(self._sensors)
            self._compare(k, outputs, expected)
        row = [outputs[key] for key in OUTPUT_KEYS] + [outputs["moving"]]
        row.append(self._sensors)
        row.append(self.plant.true_counts)
        rec.append(row)
        volts = [u / sc.u for u in outputs["u"]]
        if step_hook is not None:
            step_hook()
        t0 = time.perf_counter()
        self._sensors = [int(c) for c in self.plant.step(volts)]
        self.wall_plant_s += time.perf_counter() - t0
        self.k = k + 1
        if self.progress is not None and (self.k % self.progress_every == 0
                                          or self.k == self.n_ticks):
            self.progress(self.k, self.n_ticks, self)
        if self.k >= self.n_ticks:
            if self.mismatches and self.raise_mismatch:
                raise LoopMismatch(f"{self.mismatches} outputs differ from the shadow model, "
                                   f"first: {self.first_mismatches}")
            return None
        return self._inputs()

    def _compare(self, k, got, expected):
        for key in OUTPUT_KEYS + ("moving",):
            g, e = got[key], expected[key]
            if (list(g) != list(e)) if key != "moving" else (int(g) != int(e)):
                self.mismatches += 1
                if len(self.first_mismatches) < 5:
                    self.first_mismatches.append({"tick": k, "key": key, "rtl": g, "model": e})
                if self.stop_on_mismatch:
                    raise LoopMismatch(f"tick {k}: {key} = {g}, model {e}")

    @property
    def trace_sha256(self) -> str:
        """Digest of every output of every tick (equal digests: identical runs)."""
        sha = hashlib.sha256()
        for row in self._rows:
            sha.update(repr(row[:len(OUTPUT_KEYS) + 1]).encode())
        return sha.hexdigest()

    def results(self) -> dict:
        """Record (numpy arrays, real units) plus run facts."""
        wall = time.monotonic() - self.t_begin
        rows, rec = self._rows, {}
        for j, key in enumerate(OUTPUT_KEYS):
            rec[key] = np.array([r[j] for r in rows], dtype=float) / getattr(self.scale, key)
        rec["moving"] = np.array([r[len(OUTPUT_KEYS)] for r in rows], dtype=np.int8)
        rec["meas"] = np.array([r[len(OUTPUT_KEYS) + 1] for r in rows], dtype=np.int64)
        rec["true"] = np.array([np.asarray(r[len(OUTPUT_KEYS) + 2], dtype=float) for r in rows])
        return {**rec, "ticks": self.k, "start_ticks": [m.start_tick for m in self.maneuvers],
                "targets_counts": [list(m.targets_counts) for m in self.maneuvers],
                "mismatches": self.mismatches, "first_mismatches": self.first_mismatches,
                "trace_sha256": self.trace_sha256, "wall_s": wall,
                "wall_plant_s": self.wall_plant_s}


def run_loop(controller, plant, maneuvers, n_ticks, scale=OutputScale(), *, cfg, shadow=None,
             progress=None, overlap=False, **kwargs) -> dict:
    """Close the loop around ``controller`` (``request_start`` / ``tick`` API) synchronously.

    ``cfg`` is the controller's configuration (checked against the plant's, see
    :class:`LockstepLoop`). ``overlap=True`` (Verilator harness only) clocks the core's idle
    cycles in a C++ thread while the plant steps.
    """
    loop = LockstepLoop(plant, maneuvers, n_ticks, scale, cfg=cfg, shadow=shadow,
                        progress=progress, **kwargs)
    hook = controller.idle_async if overlap else None
    inputs = loop.begin()
    while inputs is not None:
        sensors, start = inputs
        if start is not None:
            controller.request_start(start)
        inputs = loop.advance(controller.tick(sensors), step_hook=hook)
    return loop.results()
