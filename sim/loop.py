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
time, the outputs do not depend on it).

The core presents ``u(k)`` ``latency_cycles`` after the tick (the manifest's figure; 99 cycles
= 1.98 us for 3 channels): the coils hold ``u(k - 1)`` over ``[kT, kT + latency)`` and ``u(k)``
for the rest of the tick. The plant does this (``PlantConfig.input_delay_s``, see
:func:`sim.plant.plant.input_delay_substeps`); :func:`loop_plant_config` builds the loop's
plant with the controller's latency (:func:`controller_latency_s`) by default, and with
``latency=False`` (``--no-latency`` on the command lines) the old loop, which applied ``u(k)``
from ``kT``. The RTL runs check that the plant's delay is the manifest's latency.

A maneuver requested for tick ``k`` is signalled before that tick (``request_start`` / the
``start`` pulse), so the profile's first step is at tick ``k``; ``start_ticks`` in the results
are these ticks, the maneuver's initiation for the section-VI metrics.

:class:`LockstepLoop` is a stepper (``begin`` / ``advance``) so that a cocotb coroutine can
drive it between awaits; :func:`run_loop` drives it with any controller that has the
``request_start`` / ``tick`` API of :mod:`gen.model`.

:func:`run_batch_loop` closes N such loops at once, one controller instance per trial, around
a :class:`sim.plant.batch.BatchPlant`: per tick it ticks every controller, then steps all the
plants in one call; given :class:`sim.rtl.harness.VerilatorCores` (N verilated cores in one
harness) or :class:`FloatModels` (N float twins on arrays) instead of N controllers, one call
ticks all the controllers and the record is kept in arrays, with no per-trial Python in the
tick. With N controllers each trial's record is made by its own :class:`LockstepLoop` (the
same code as the single loop's); with the cores or the float twins, by the same arithmetic
on the arrays. The batch plant is bit-identical to one plant per trial, and the float twins
to one :class:`gen.model.FloatModel` each, so trial ``i`` equals :func:`run_loop` on
``Plant(plant.configs[i])``: the same ``trace_sha256`` (tests/sim/test_loop.py). The single
loop stays the reference.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import pathlib
import time

import numpy as np

from gen import tables as _tables
from gen.checks import check_int, check_real
from gen.design import derive
from gen.model import OUTPUT_KEYS, float_control_law, float_observer_gains, float_observer_step
from gen.schedule import latency_cycles_for
from sim.plant import CENTRE_COUNTS, STROKE_HALF_M, PlantConfig

__all__ = ["controller_latency_s", "loop_plant_config", "check_plant_latency", "Maneuver",
           "fig9_maneuvers", "DEFAULT_STEPS_MM", "default_maneuvers", "read_maneuvers",
           "OutputScale", "LockstepLoop", "run_loop", "replay_check", "run_batch_loop",
           "FloatModels", "LoopMismatch", "batch_results", "check_batch_trials"]


def controller_latency_s(cfg, latency_cycles=None) -> float:
    """Seconds from a tick to the core's outputs: ``latency_cycles`` (a manifest's; default
    the core's schedule for ``cfg``, :func:`gen.schedule.latency_cycles_for`, where the
    manifest's figure comes from) at ``cfg.clock_hz``."""
    cycles = latency_cycles_for(cfg) if latency_cycles is None else latency_cycles
    return cycles / cfg.clock_hz


def loop_plant_config(cfg, *, latency=True, **fields) -> PlantConfig:
    """The plant of a closed loop with the controller ``cfg``:
    ``PlantConfig.for_controller(cfg, **fields)`` with ``input_delay_s`` the controller's
    latency (:func:`controller_latency_s`), or 0 with ``latency=False`` (u(k) from kT)."""
    return PlantConfig.for_controller(
        cfg, input_delay_s=controller_latency_s(cfg) if latency else 0.0, **fields)


def check_plant_latency(plant_config, cfg, latency_cycles) -> None:
    """Refuse a plant whose input delay is neither 0 nor the core's ``latency_cycles`` (the
    manifest's) at ``cfg.clock_hz``: the RTL's own figure rules."""
    delay, expected = plant_config.input_delay_s, controller_latency_s(cfg, latency_cycles)
    if delay not in (0.0, expected):
        raise ValueError(f"plant input_delay_s = {delay} is neither 0 nor the core's latency, "
                         f"{latency_cycles} cycles = {expected} s (the manifest's)")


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


#: The default maneuvers of a design that is not the three-channel manipulator, mm from the
#: stroke centre, every channel alike: 1 mm up, back to the centre, 1 mm down.
DEFAULT_STEPS_MM = (1.0, 0.0, -1.0)


def default_maneuvers(cfg, *, ticks_per_maneuver: int, lead_ticks: int):
    """The maneuvers a design runs when none are given: Fig. 9's (:func:`fig9_maneuvers`) for
    three channels; for any other channel count every channel steps to each of
    :data:`DEFAULT_STEPS_MM` in turn (a user's rig: one actuator or several alike)."""
    if cfg.channels == 3:
        return fig9_maneuvers(cfg, ticks_per_maneuver=ticks_per_maneuver,
                              lead_ticks=lead_ticks)
    gain = cfg.sensor_gain_counts_per_um * 1000.0
    return [Maneuver(lead_ticks + k * ticks_per_maneuver,
                     (int(round(CENTRE_COUNTS + p * gain)),) * cfg.channels)
            for k, p in enumerate(DEFAULT_STEPS_MM)]


def read_maneuvers(path, *, channels, sensor_gain_counts_per_um, tick_s, lead_ticks,
                   spacing_ticks, timed=True):
    """Maneuvers from a JSON file, validated.

    The file holds a list (or ``{"maneuvers": [...]}``) of objects, each with the targets of
    every channel, either ``"targets_mm"`` (from the stroke centre, within +-6 mm) or
    ``"targets_counts"`` (sensor counts), and optionally ``"start_ms"`` (plant time of the
    start, increasing). Maneuvers without a start follow ``spacing_ticks`` after the previous
    one (the first at ``lead_ticks``). ``timed=False`` (the experiments, which time the
    maneuvers themselves) refuses ``start_ms``.

    Raises ``ValueError`` (``TypeError`` for a value of the wrong type) naming the entry, the
    parameter, its value and the allowed range, in :mod:`gen.checks`' words.
    """
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"maneuvers file {str(path)!r} cannot be read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"maneuvers file {str(path)!r} is not valid JSON: {exc}") from None
    entries = data.get("maneuvers") if isinstance(data, dict) else data
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"maneuvers file {str(path)!r} must hold a non-empty list of "
                         f"maneuvers (or {{\"maneuvers\": [...]}})")
    span_mm = STROKE_HALF_M * 1e3
    span_counts = int(math.floor(STROKE_HALF_M * 1e6 * sensor_gain_counts_per_um))
    out, prev = [], None
    for i, e in enumerate(entries):
        where = f"maneuvers[{i}]"
        keys = {"targets_mm", "targets_counts", "start_ms"}
        if not isinstance(e, dict) or set(e) - keys or ("targets_mm" in e) == (
                "targets_counts" in e):
            raise ValueError(f"{where} = {e!r} must be an object with exactly one of "
                             f"targets_mm, targets_counts (and optionally start_ms)")
        unit = "targets_mm" if "targets_mm" in e else "targets_counts"
        values = e[unit]
        if not isinstance(values, list) or len(values) != channels:
            raise ValueError(f"{where}.{unit} = {values!r} must be a list of {channels} "
                             f"values (one per channel)")
        targets = []
        for j, v in enumerate(values):
            name = f"{where}.{unit}[{j}]"
            if unit == "targets_mm":
                check_real(name, v, -span_mm, span_mm, note="mm from the centre: the stroke")
                targets.append(int(round(CENTRE_COUNTS + v * 1e3 * sensor_gain_counts_per_um)))
            else:
                check_int(name, v, CENTRE_COUNTS - span_counts, CENTRE_COUNTS + span_counts,
                          note="sensor counts: the +-6 mm stroke")
                targets.append(int(v))
        if "start_ms" in e:
            if not timed:
                raise ValueError(f"{where}.start_ms = {e['start_ms']!r}: the experiments time "
                                 f"the maneuvers themselves (--segment-ms); leave start_ms out")
            lo_tick = 1 if prev is None else prev + 1
            v = check_real(f"{where}.start_ms", e["start_ms"], round(lo_tick * tick_s * 1e3, 6),
                           note="a tick after the previous start at least")
            start = max(lo_tick, int(round(v * 1e-3 / tick_s)))
        else:
            start = lead_ticks if prev is None else prev + spacing_ticks
        out.append(Maneuver(start, tuple(targets)))
        prev = start
    return out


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


def _start_schedule(maneuvers, n_ticks) -> dict:
    """``{start tick: targets}`` of ``maneuvers``; every start must lie in [1, n_ticks - 1]."""
    starts = {m.start_tick: list(m.targets_counts) for m in maneuvers}
    if any(not 0 < t < n_ticks for t in starts):
        raise ValueError(f"maneuver start ticks {sorted(starts)} must lie in "
                         f"[1, {n_ticks - 1}]")
    return starts


def _trace_digest(rows) -> str:
    """sha256 over the ``repr`` of each tick's ``[u, ref, z1, z2, z3, moving]`` (lists of
    Python ints per channel, ``moving`` an int): the one definition of ``trace_sha256``."""
    sha = hashlib.sha256()
    # The same bytes in blocks of rows (one join and one update per block instead of per
    # row; blocks bound the text of a long run).
    rows = iter(rows)
    while block := "".join(map(repr, itertools.islice(rows, _DIGEST_BLOCK_ROWS))):
        sha.update(block.encode())
    return sha.hexdigest()


_DIGEST_BLOCK_ROWS = 4096


def _flat_trace_digest(blocks, channels, moving="%r") -> str:
    """:func:`_trace_digest` of ticks given flat: each of ``blocks`` a sequence of whole
    ticks' numbers, ``[u_0, ..., ref_0, ..., z3_last, moving]`` per tick; the same bytes.

    A tick's row ``[[u_0, ...], [ref_0, ...], ..., moving]`` of lists of ``channels`` numbers
    has for ``repr`` a ``%`` format with the ``repr`` of every number (``%r``), so a block of
    ticks is one format call on a flat tuple: faster than ``repr`` per row for ints
    (docs/measurements.md), as Python builds no list per row and ``repr`` no nested
    lists. ``moving="%d"`` writes ``moving`` as the int the controllers return when the
    record holds it as a float (0.0 / 1.0 in a float array).
    """
    one = ("[" + ", ".join("[" + ", ".join(["%r"] * channels) + "]" for _ in OUTPUT_KEYS)
           + ", " + moving + "]")
    width = len(OUTPUT_KEYS) * channels + 1
    sha = hashlib.sha256()
    for block in blocks:
        sha.update(((one * (len(block) // width)) % tuple(block)).encode())
    return sha.hexdigest()


def _array_trace_digest(outputs, channels) -> str:
    """:func:`_trace_digest` of the ticks in ``outputs`` (ticks, ``len(OUTPUT_KEYS) *
    channels + 1``: the keys' columns per channel, then ``moving``), the same bytes."""
    return _flat_trace_digest(
        (outputs[i:i + _DIGEST_BLOCK_ROWS].ravel().tolist()
         for i in range(0, len(outputs), _DIGEST_BLOCK_ROWS)), channels, moving="%d")


def _ints(readings) -> list:
    """Sensor readings as a list of Python ints (what the controllers are fed)."""
    # ndarray.tolist() is much faster than int() per NumPy element (docs/measurements.md).
    if isinstance(readings, np.ndarray):
        return readings.astype(np.int64, copy=False).tolist()
    return [int(c) for c in readings]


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
        self._starts = _start_schedule(self.maneuvers, self.n_ticks)
        n = plant.n_channels
        self.n = n
        # Plain lists per tick, converted to arrays once at the end: per-tick numpy stores cost
        # more than the loop's own arithmetic (docs/measurements.md).
        # ``_flat`` holds every tick's outputs in one list, [u_0, ..., z3_last, moving] per
        # tick, while each output is a list of n numbers (the record and the digest are then
        # made from it in C-level calls: :func:`_flat_trace_digest`); from the first tick with
        # another shape (a tuple, say: its repr differs) the rows are kept as they come, in
        # ``_rows``. ``_meas``, ``_true``: the plant's side.
        self._flat, self._rows, self._meas, self._true = [], None, [], []
        self.mismatches = 0
        self.first_mismatches = []
        self.k = 0
        self._sensors = None
        self.wall_plant_s = 0.0
        self.t_begin = self.cpu_begin = None

    def begin(self, sensors=None):
        """Reset the plant; returns ``(sensors, start_targets_or_None)`` for tick 0.

        ``sensors``: the readings at time 0 when the caller reset the plant itself (a trial of
        a :class:`sim.plant.batch.BatchPlant`, see :func:`run_batch_loop`).
        """
        self.t_begin = time.monotonic()
        self.cpu_begin = time.process_time()
        readings = self.plant.reset() if sensors is None else sensors
        self._sensors = _ints(readings)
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
        volts = self.record(outputs, self.plant.true_counts)
        if step_hook is not None:
            step_hook()
        t0 = time.perf_counter()
        sensors = self.plant.step(volts)
        self.wall_plant_s += time.perf_counter() - t0
        return self.receive(sensors)

    def record(self, outputs, true_counts):
        """First half of :meth:`advance`: check and record tick ``k``'s outputs (with the
        plant's ``true_counts`` at ``kT``); returns the voltages to hold over the tick."""
        if self.shadow is not None:
            expected = self.shadow.tick(self._sensors)
            self._compare(self.k, outputs, expected)
        u, ref, z1, z2, z3 = (outputs["u"], outputs["ref"], outputs["z1"], outputs["z2"],
                              outputs["z3"])
        flat, n = self._flat, self.n
        if (flat is not None and type(u) is type(ref) is type(z1) is type(z2) is type(z3)
                is list and len(u) == len(ref) == len(z1) == len(z2) == len(z3) == n):
            flat += u
            flat += ref
            flat += z1
            flat += z2
            flat += z3
            flat.append(outputs["moving"])
        else:
            self._rows_from_flat().append([u, ref, z1, z2, z3, outputs["moving"]])
        self._meas.append(self._sensors)
        self._true.append(true_counts)
        scale_u = self.scale.u
        return [x / scale_u for x in u]

    def receive(self, sensors):
        """Second half of :meth:`advance`: take the readings at ``(k+1)T``; returns the inputs
        of tick ``k + 1``, or ``None`` after the last tick."""
        self._sensors = _ints(sensors)
        self.k += 1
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
        if self._flat is not None:
            width = len(OUTPUT_KEYS) * self.n + 1
            step = width * _DIGEST_BLOCK_ROWS
            flat = self._flat
            return _flat_trace_digest((flat[i:i + step] for i in range(0, len(flat), step)),
                                      self.n)
        return _trace_digest(self._rows)

    def _rows_from_flat(self) -> list:
        """The record as rows (``_rows``), the ticks so far rebuilt from ``_flat``."""
        if self._flat is not None:
            n, width = self.n, len(OUTPUT_KEYS) * self.n + 1
            flat = self._flat
            self._rows = [[flat[t + j * n:t + (j + 1) * n] for j in range(len(OUTPUT_KEYS))]
                          + [flat[t + width - 1]] for t in range(0, len(flat), width)]
            self._flat = None
        return self._rows

    def results(self) -> dict:
        """Record (numpy arrays, real units) plus run facts."""
        wall = time.monotonic() - self.t_begin
        cpu = time.process_time() - self.cpu_begin
        rec, n = {}, self.n
        if self._flat:
            # The same float conversions as from the rows, on one array.
            table = np.array(self._flat, dtype=float).reshape(-1, len(OUTPUT_KEYS) * n + 1)
            for j, key in enumerate(OUTPUT_KEYS):
                rec[key] = table[:, j * n:(j + 1) * n] / getattr(self.scale, key)
            rec["moving"] = np.array(table[:, -1], dtype=np.int8)
        else:
            rows = self._rows or []
            for j, key in enumerate(OUTPUT_KEYS):
                rec[key] = (np.array([r[j] for r in rows], dtype=float)
                            / getattr(self.scale, key))
            rec["moving"] = np.array([r[len(OUTPUT_KEYS)] for r in rows], dtype=np.int8)
        rec["meas"] = np.array(self._meas, dtype=np.int64)
        rec["true"] = np.array(self._true, dtype=float)
        return {**rec, "ticks": self.k, "start_ticks": [m.start_tick for m in self.maneuvers],
                "targets_counts": [list(m.targets_counts) for m in self.maneuvers],
                "mismatches": self.mismatches, "first_mismatches": self.first_mismatches,
                "trace_sha256": self.trace_sha256, "wall_s": wall, "cpu_s": cpu,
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


def replay_check(model, record, scale=OutputScale(), *, max_report=5) -> dict:
    """Check a finished run against a bit-exact ``model`` by replaying its inputs.

    ``model`` (``request_start`` / ``tick``, e.g. a fresh :class:`gen.model.IntModel`) is fed
    the recorded sensor readings of every tick (``record["meas"]``) and the maneuver starts
    at their ticks, exactly what a ``shadow`` in the loop is fed, so the check is the same;
    it only runs after the loop, or beside it in another process, instead of inside every
    tick. Recorded outputs are compared in real units (the scales are powers of two, so the
    division is exact).

    Returns ``{"ticks", "mismatches", "first_mismatches"}``.
    """
    starts = {int(t): list(c) for t, c in zip(record["start_ticks"], record["targets_counts"])}
    meas = np.asarray(record["meas"]).tolist()
    got = {key: np.asarray(record[key]) for key in OUTPUT_KEYS}
    moving = np.asarray(record["moving"]).tolist()
    mismatches, first = 0, []
    for k, sensors in enumerate(meas):
        if k in starts:
            model.request_start(starts[k])
        out = model.tick(sensors)
        for key in OUTPUT_KEYS:
            expected = np.asarray(out[key], dtype=float) / getattr(scale, key)
            if not np.array_equal(expected, got[key][k]):
                mismatches += 1
                if len(first) < max_report:
                    first.append({"tick": k, "key": key, "rtl": got[key][k].tolist(),
                                  "model": expected.tolist()})
        if int(out["moving"]) != int(moving[k]):
            mismatches += 1
            if len(first) < max_report:
                first.append({"tick": k, "key": "moving", "rtl": moving[k],
                              "model": int(out["moving"])})
    return {"ticks": len(meas), "mismatches": mismatches, "first_mismatches": first}


@dataclasses.dataclass(frozen=True)
class _Trial:
    """What a trial's :class:`LockstepLoop` needs of its plant when a batch steps it."""

    config: object

    @property
    def n_channels(self) -> int:
        return self.config.n_channels


def run_batch_loop(controllers, plant, maneuvers, n_ticks, scale=OutputScale(), *, cfg,
                   shadows=None, progress=None, progress_every=500,
                   raise_mismatch=True) -> list[dict]:
    """Close ``plant.n_trials`` loops at once; one results dict per trial, as :func:`run_loop`.

    Parameters
    ----------
    controllers : sequence, or a batch of cores
        One controller per trial (``request_start`` / ``tick`` API), all of one kind; or one
        object that steps every trial's controller in one call
        (:class:`sim.rtl.harness.VerilatorCores`: N verilated cores in one harness;
        :class:`FloatModels`: N float twins), whose record is kept in arrays
        (:func:`_run_cores_batch`).
    plant : sim.plant.batch.BatchPlant
    maneuvers : sequence of list of Maneuver
        Per trial.
    n_ticks : int
        Ticks of every trial.
    scale : OutputScale
    cfg : gen.config.AdrcConfig
        The controllers' configuration (checked against every trial's plant, as
        :class:`LockstepLoop` does).
    shadows : sequence, optional
        Per trial, a bit-exact model to check the controller against (as ``run_loop``'s
        ``shadow``).
    progress : callable(k, n_ticks), optional
        Called every ``progress_every`` ticks.

    Returns
    -------
    list of dict
        Per trial, :meth:`LockstepLoop.results`; ``wall_s`` and ``wall_plant_s`` are the
        batch's shared equally among its trials, ``batch_trials`` is ``plant.n_trials``, and
        ``wall_controller_s`` the time spent in this trial's controller.
    """
    n = plant.n_trials
    shadows = [None] * n if shadows is None else list(shadows)
    if getattr(controllers, "n_cores", None) is not None:
        return _run_cores_batch(controllers, plant, list(maneuvers), int(n_ticks), scale,
                                cfg=cfg, shadows=shadows, progress=progress,
                                progress_every=progress_every, raise_mismatch=raise_mismatch)
    controllers, maneuvers = list(controllers), list(maneuvers)
    for name, seq in (("controllers", controllers), ("maneuvers", maneuvers),
                      ("shadows", shadows)):
        if len(seq) != n:
            raise ValueError(f"{name} has {len(seq)} entries, must have one per trial ({n})")
    loops = [LockstepLoop(_Trial(c), m, n_ticks, scale, cfg=cfg, shadow=sh,
                          raise_mismatch=raise_mismatch)
             for c, m, sh in zip(plant.configs, maneuvers, shadows)]
    t_begin = time.monotonic()
    wall_plant0 = plant.wall_mujoco_s + plant.wall_sensor_s
    wall_ctl = [0.0] * n
    inputs = [loop.begin(r) for loop, r in zip(loops, plant.reset().tolist())]
    clock = time.perf_counter
    for k in range(1, int(n_ticks) + 1):
        true = plant.true_counts
        volts = []
        for i, (ctl, loop, (sensors, start)) in enumerate(zip(controllers, loops, inputs)):
            t0 = clock()
            if start is not None:
                ctl.request_start(start)
            out = ctl.tick(sensors)
            wall_ctl[i] += clock() - t0
            volts.append(loop.record(out, true[i]))
        inputs = [loop.receive(r) for loop, r in zip(loops, plant.step(volts).tolist())]
        if progress is not None and (k % progress_every == 0 or k == n_ticks):
            progress(k, n_ticks)
    wall = time.monotonic() - t_begin
    wall_plant = plant.wall_mujoco_s + plant.wall_sensor_s - wall_plant0
    out = []
    for loop, w in zip(loops, wall_ctl):
        res = loop.results()
        res.update(wall_s=wall / n, wall_plant_s=wall_plant / n, wall_controller_s=w,
                   batch_trials=n)
        out.append(res)
    return out


def check_batch_trials(cfg, cores, plant, maneuvers, shadows) -> None:
    """One core, one maneuver list and one shadow per trial of ``plant``, and every trial's
    plant made for ``cfg`` (the Python and the native batch loops both start with it)."""
    n = plant.n_trials
    for name, size in (("cores.n_cores", cores.n_cores), ("maneuvers", len(maneuvers)),
                       ("shadows", len(shadows))):
        if size != n:
            raise ValueError(f"{name} has {size} entries, must have one per trial ({n})")
    for c in plant.configs:
        c.check_controller(cfg)


def _run_cores_batch(cores, plant, maneuvers, n_ticks, scale, *, cfg, shadows, progress,
                     progress_every, raise_mismatch) -> list[dict]:
    """:func:`run_batch_loop` with one controller for all trials (``cores``: the
    :class:`sim.rtl.harness.VerilatorCores` API: ``n_cores``, ``request_start(i, targets)``,
    ``tick(sensors (N, n)) -> (N, 5 n + 1)``, columns ``OUTPUT_KEYS`` x channels then
    ``moving``; int64 for the cores, float64 for :class:`FloatModels`).

    The record is kept in arrays, one row per tick for all trials, and each trial's results
    are built from them at the end exactly as :meth:`LockstepLoop.results` builds them from
    its rows (the same divisions, dtypes and ``trace_sha256`` text), so nothing per trial runs
    in Python per tick. A trial's ``shadow`` is checked after the loop by
    :func:`replay_check` on its record (the same inputs a shadow in the loop is fed; its
    ``first_mismatches`` are in real units).
    """
    n, ch = plant.n_trials, plant.n_channels
    check_batch_trials(cfg, cores, plant, maneuvers, shadows)
    starts = {}
    for i, ms in enumerate(maneuvers):
        for tick, targets in _start_schedule(ms, n_ticks).items():
            starts.setdefault(tick, []).append((i, targets))
    n_out = len(OUTPUT_KEYS) * ch + 1
    outs = None
    meas = np.empty((n_ticks, n, ch), dtype=np.int64)
    true = np.empty((n_ticks, n, ch))
    u_cols = slice(OUTPUT_KEYS.index("u") * ch, (OUTPUT_KEYS.index("u") + 1) * ch)
    clock = time.perf_counter
    t_begin = time.monotonic()
    wall_plant0 = plant.wall_mujoco_s + plant.wall_sensor_s
    wall_ctl = 0.0
    sensors = plant.reset()
    for k in range(n_ticks):
        for i, targets in starts.get(k, ()):
            cores.request_start(i, targets)
        t0 = clock()
        out = cores.tick(sensors)
        wall_ctl += clock() - t0
        if outs is None:
            # The controller's own type: int64 (raw integers) or float64 (the float twin).
            outs = np.empty((n_ticks, n, n_out), dtype=out.dtype)
        outs[k] = out
        meas[k] = sensors
        true[k] = plant.true_counts
        # int64 / float is the per-trial loop's int / float: the same IEEE quotient.
        sensors = plant.step(out[:, u_cols] / scale.u)
        if progress is not None and ((k + 1) % progress_every == 0 or k + 1 == n_ticks):
            progress(k + 1, n_ticks)
    wall = time.monotonic() - t_begin
    wall_plant = plant.wall_mujoco_s + plant.wall_sensor_s - wall_plant0
    return batch_results(outs, meas, true, maneuvers, scale, shadows=shadows,
                         raise_mismatch=raise_mismatch, wall_s=wall, wall_plant_s=wall_plant,
                         wall_controller_s=wall_ctl)


def batch_results(outs, meas, true, maneuvers, scale, *, shadows, raise_mismatch, wall_s,
                  wall_plant_s, wall_controller_s) -> list[dict]:
    """Per trial, :meth:`LockstepLoop.results` of a batched record kept in arrays: ``outs``
    ``(ticks, N, len(OUTPUT_KEYS) * channels + 1)`` (the controllers' own dtype), ``meas``
    and ``true`` ``(ticks, N, channels)``; the batch's wall times are shared equally among
    its trials; a trial's ``shadow`` is checked by :func:`replay_check` on its record."""
    n_ticks, n, n_out = outs.shape
    ch = (n_out - 1) // len(OUTPUT_KEYS)
    wall, wall_plant, wall_ctl = wall_s, wall_plant_s, wall_controller_s
    results = []
    for i in range(n):
        o = outs[:, i, :]
        rec = {key: o[:, j * ch:(j + 1) * ch].astype(float) / getattr(scale, key)
               for j, key in enumerate(OUTPUT_KEYS)}
        rec["moving"] = o[:, -1].astype(np.int8)
        rec["meas"] = meas[:, i, :].copy()
        rec["true"] = true[:, i, :].copy()
        res = {**rec, "ticks": n_ticks, "start_ticks": [m.start_tick for m in maneuvers[i]],
               "targets_counts": [list(m.targets_counts) for m in maneuvers[i]],
               "mismatches": 0, "first_mismatches": [],
               "trace_sha256": _array_trace_digest(o, ch),
               "wall_s": wall / n, "wall_plant_s": wall_plant / n,
               "wall_controller_s": wall_ctl / n, "batch_trials": n}
        if shadows[i] is not None:
            check = replay_check(shadows[i], res, scale)
            res.update(mismatches=check["mismatches"],
                       first_mismatches=check["first_mismatches"])
            if check["mismatches"] and raise_mismatch:
                raise LoopMismatch(f"trial {i}: {check['mismatches']} outputs differ from the "
                                   f"shadow model, first: {check['first_mismatches']}")
        results.append(res)
    return results


class FloatModels:
    """``n_cores`` :class:`gen.model.FloatModel` controllers stepped as one, on
    ``(n_cores, channels)`` arrays: the batched loop's float twin (the API of
    :class:`sim.rtl.harness.VerilatorCores`, so :func:`run_batch_loop` keeps its record in
    arrays as for the cores).

    Instance ``i`` gives exactly the outputs of a ``FloatModel`` fed the same inputs: the
    observer and the control law are the per-trial model's own functions
    (:func:`gen.model.float_observer_step`, :func:`gen.model.float_control_law`), element-wise
    on arrays with one more axis; the profile's starts and stops, per trial there, are masks
    here, each line the per-trial arithmetic operand for operand and in its order
    (tests/sim/test_loop.py compares the trace hashes). Elementwise
    ``+ - * /``, ``floor``, ``abs``, ``sign``, ``minimum``, ``clip`` are exact whatever the
    array length; the two transcendental calls (``cos`` in the cycloid, ``power`` in fal())
    go through the same NumPy functions on longer arrays, which gave the same bits as the
    per-trial calls here (NumPy 2.4, AVX2; a build whose SIMD loops round differently by
    length fails the hash tests rather than changing a record unseen).

    Parameters
    ----------
    cfg : gen.config.AdrcConfig
    design : gen.design.Design, optional
    n_cores : int
        Trials, >= 1.

    Members
    -------
    n, n_cores, n_outputs : int
        Channels, trials, output columns (``OUTPUT_KEYS`` x channels, key-major, then
        ``moving``; float64, ``moving`` as 0.0 / 1.0).
    """

    def __init__(self, cfg, design=None, n_cores=1):
        check_int("n_cores", n_cores, 1, 1 << 16)
        self.cfg = cfg
        self.d = derive(cfg) if design is None else design
        self.n = n = cfg.channels
        self.n_cores = n_cores
        self.n_outputs = len(OUTPUT_KEYS) * n + 1
        self._observer_gains = float_observer_gains(self.d.tick_gains)
        shape = (n_cores, n)
        self.init_done = False
        self.z1, self.z2, self.z3 = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        self.p, self.v, self.v_prev = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        self.k, self.target = np.zeros(shape), np.zeros(shape)
        self.u, self.y_prev = np.zeros(shape), np.zeros(shape)
        self.phase = np.zeros(n_cores)
        self.tf_ticks = np.ones(n_cores, dtype=np.int64)
        self.moving = np.zeros(n_cores, dtype=bool)
        self._pending = {}
        self._out = np.empty((n_cores, self.n_outputs))

    def request_start(self, i: int, targets) -> None:
        """Start a maneuver of instance ``i`` towards ``targets`` at its next tick."""
        self._pending[i] = np.asarray(targets, dtype=float)

    def tick(self, sensors) -> np.ndarray:
        """One tick of every instance with ``sensors`` ``(n_cores, n)``; returns the outputs,
        ``(n_cores, n_outputs)`` float64 (a new array)."""
        cfg, tg = self.cfg, self.d.tick_gains
        y = np.array(sensors, dtype=float)
        if not self.init_done:
            self.z1[:], self.z2[:], self.z3[:] = y, 0.0, 0.0
            self.p[:], self.target[:] = y, y
            self.v[:], self.v_prev[:], self.u[:] = 0.0, 0.0, 0.0
            self.y_prev = y
            self.init_done = True
            return self._outputs()
        bu = tg.bt2 * self.u
        self.z1, self.z2, self.z3 = float_observer_step(
            cfg.observer_form, self._observer_gains, bu, y, self.y_prev, self.z1, self.z2,
            self.z3)
        if cfg.observer_form != "current":
            self.y_prev = y

        # Starts are rare: per instance, as FloatModel does them.
        for i, targets in self._pending.items():
            starts = np.floor(self.p[i] + 0.5)
            disp = targets - starts
            tf = self.d.tf_segment(int(np.max(np.abs(disp)))).tf_ticks
            self.tf_ticks[i] = tf
            self.target[i] = targets
            self.k[i] = disp / tf
            self.p[i] = starts
            self.phase[i] = 0.5 / tf
            self.moving[i] = True
        self._pending.clear()
        self.v_prev = self.v
        # FloatModel's v[:] = 0: +0.0 for the instances at rest and those that stop.
        self.v = np.zeros_like(self.v_prev)
        if self.moving.any():
            stop = self.moving & (self.phase >= 1.0)
            if stop.any():
                self.moving[stop] = False
                self.p[stop] = self.target[stop]
            run = np.flatnonzero(self.moving & ~stop)
            if run.size:
                v = self.k[run] * _tables.gamma(self.phase[run])[:, None]
                self.v[run] = v
                self.p[run] = self.p[run] + v
                self.phase[run] += 1.0 / self.tf_ticks[run]

        self.u = float_control_law(cfg, tg, self.p, self.v, self.v_prev, self.z1, self.z2,
                                   self.z3)
        return self._outputs()

    def _outputs(self) -> np.ndarray:
        n, out = self.n, self._out
        for j, value in enumerate((self.u, self.p, self.z1, self.z2, self.z3)):
            out[:, j * n:(j + 1) * n] = value
        out[:, -1] = self.moving
        return out.copy()
