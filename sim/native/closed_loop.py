"""The single closed loop in one native call per block of ticks (:func:`run_native_loop`).

:func:`sim.loop.run_loop` around a :class:`sim.rtl.harness.VerilatorCore` pays Python for
every tick: the ctypes call into the core, the record, the plant's glue (the voltages, the
input delay's mix, the sensor lag, noise, rounding) and its call into MuJoCo or the reduced
model's C step. Here ``closed_loop.c`` runs the same tick, operation for operation, with the
core's ``adrc_step`` and the plant's own stepper (MuJoCo's ``mj_step`` on the very
``mjModel`` / ``mjData`` the Python :class:`~sim.plant.Plant` built, or the reduced model's
``rp_tick`` on its state) called through their addresses, on the plant's own buffers. The
sensor noise does not depend on the loop: it is drawn by NumPy beforehand, from the plant's
generator, in the blocks the plant draws. The trace (every output of every tick) is therefore
the Python loop's bit for bit, and so is the plant's state afterwards (tests/sim/test_native.py
compares both on both plants).

Python runs between blocks of ``block_ticks`` ticks (progress) and before and after the run
(the noise, the record's arrays, the shadow check, replayed on the record as the batched loop
does: :func:`sim.loop.replay_check`).

The C file is compiled once per content (source, flags, compiler) under ``build/native/``;
without a C compiler :func:`library` raises :class:`NativeUnavailable`, whose message names
what is missing, and the callers fall back to the Python loop and say so.
"""

from __future__ import annotations

import ctypes
import pathlib
import shutil
import subprocess
import time

import mujoco
import numpy as np

from gen.model import OUTPUT_KEYS
from sim.loop import LoopMismatch, OutputScale, _array_trace_digest, _start_schedule, replay_check
from sim.plant import Plant, ReducedPlant
from sim.plant.plant import NOISE_BLOCK_TICKS, noise_block
from sim.rtl.cache import REPO, keyed_dir, lock
from sim.rtl.harness import VerilatorCore

__all__ = ["SOURCE", "NativeUnavailable", "library", "native_loop_supported", "run_native_loop",
           "core_only_native"]

SOURCE = pathlib.Path(__file__).resolve().parent / "closed_loop.c"
#: The plant's C step's rules (sim.plant.reduced): no contraction into fused multiply-adds,
#: no fast-math, so the glue's operations are Python's IEEE ones on every machine.
_CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99")
#: Ticks per native call: Python reports progress between calls.
BLOCK_TICKS = 2000
_ERRORS = {1: "the verilated core raised no valid within {max_cycles} cycles of a tick",
           3: "a sensor reading is NaN (the plant diverged)"}


class NativeUnavailable(RuntimeError):
    """The native loop cannot run here (no C compiler, a plant or controller it does not
    step); the message says why."""


class _Loop(ctypes.Structure):
    """``nl_loop`` of closed_loop.c, field for field."""

    _p = ctypes.c_void_p
    _fields_ = [(name, kind) for name, kind in (
        ("n", ctypes.c_int32), ("n_out", ctypes.c_int32),
        ("core_step", _p), ("core", _p), ("max_cycles", ctypes.c_int64),
        ("scale_u", ctypes.c_double), ("start_index", _p), ("targets", _p),
        ("kind", ctypes.c_int32), ("ngroups", ctypes.c_int32), ("group_steps", _p),
        ("group_weights", _p), ("substeps", ctypes.c_int32), ("supply_volts", ctypes.c_double),
        ("held", _p), ("qpos", _p), ("qpos_stride", ctypes.c_int64),
        ("mj_step", _p), ("mj_model", _p), ("mj_data", _p), ("mj_ctrl", _p),
        ("site_xpos", _p), ("nloops", ctypes.c_int32), ("loop_offsets", _p),
        ("worst_violation_sq", _p),
        ("rp_tick", _p), ("rp_params", _p), ("rp_state", _p), ("rp_nsteps", _p),
        ("rp_ctrl", _p), ("rp_qpos", _p), ("rp_qvel", _p),
        ("lag_a", ctypes.c_double), ("lag_y_per_m", ctypes.c_double),
        ("lag_r_per_m", ctypes.c_double), ("counts_per_m", ctypes.c_double),
        ("lag_r", _p), ("lagged", _p), ("noise", _p), ("sensors", _p),
        ("outs", _p), ("meas", _p), ("true_counts", _p),
        ("error_tick", ctypes.c_int64), ("wall_plant_s", ctypes.c_double))]


_LIBRARY = None


def library(log=print) -> ctypes.CDLL:
    """The compiled loop (built once per content under ``build/native/``); raises
    :class:`NativeUnavailable` without a C compiler or when the build fails."""
    global _LIBRARY
    if _LIBRARY is not None:
        return _LIBRARY
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise NativeUnavailable("no C compiler (cc or gcc) on PATH")
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    folder = keyed_dir(REPO / "build" / "native", "closed_loop", generator=False,
                       source=SOURCE.read_text(), cflags=_CFLAGS,
                       cc=version.splitlines()[0] if version else cc)
    folder.mkdir(parents=True, exist_ok=True)
    so = folder / "closed_loop.so"
    with lock(folder):
        if not so.exists():
            tmp = folder / "closed_loop.so.tmp"
            t0 = time.monotonic()
            result = subprocess.run([cc, *_CFLAGS, "-o", str(tmp), str(SOURCE), "-lm"],
                                    capture_output=True, text=True)
            if result.returncode != 0:
                raise NativeUnavailable(f"building {SOURCE.name} failed: "
                                        f"{result.stderr.strip()[-2000:]}")
            tmp.replace(so)
            log(f"  built the native loop in {time.monotonic() - t0:.1f} s (cached in {folder})")
    lib = ctypes.CDLL(str(so))
    lib.nl_run.argtypes = [ctypes.POINTER(_Loop), ctypes.c_int64, ctypes.c_int64]
    lib.nl_run.restype = ctypes.c_int
    lib.nl_core_only.argtypes = [ctypes.c_void_p] * 3 + [ctypes.c_int64] * 2 + \
        [ctypes.c_void_p] * 2 + [ctypes.c_int64]
    lib.nl_core_only.restype = ctypes.c_int64
    _LIBRARY = lib
    return lib


_MJ_STEP = None


def _mj_step_address() -> int:
    """``mj_step`` of the libmujoco the ``mujoco`` module loaded (the one that made the
    plant's mjModel and mjData: the same library, so the same code)."""
    global _MJ_STEP
    if _MJ_STEP is None:
        path = next(pathlib.Path(mujoco.__file__).parent.glob("libmujoco.so*"), None)
        if path is None:
            raise NativeUnavailable("the mujoco package ships no libmujoco.so here")
        _MJ_STEP = ctypes.cast(ctypes.CDLL(str(path)).mj_step, ctypes.c_void_p).value
    return _MJ_STEP


def native_loop_supported(controller, plant) -> str | None:
    """``None`` if :func:`run_native_loop` steps this pair, else why not (one phrase)."""
    if not isinstance(controller, VerilatorCore):
        return f"the controller is a {type(controller).__name__}, not a VerilatorCore"
    if type(plant) not in (Plant, ReducedPlant):
        return f"the plant is a {type(plant).__name__} (in process Plant or ReducedPlant only)"
    return None


def _addr(a: np.ndarray) -> int:
    return a.ctypes.data


def _noise_rows(plant, n_ticks: int) -> np.ndarray:
    """The readings' noise of ticks ``0 .. n_ticks - 1``' steps (``(n_ticks, channels)``), as
    the plant would draw it from now on; the plant is left as if it had drawn it itself."""
    rows = [np.array(plant._noise[plant._noise_row:], dtype=float).reshape(-1, plant.n_channels)]
    have = len(rows[0])
    last = None
    while have < n_ticks:
        last = noise_block(plant._rng, plant.config)
        rows.append(last)
        have += NOISE_BLOCK_TICKS
    if last is None:
        plant._noise_row += n_ticks
    else:
        plant._noise = last.tolist()
        plant._noise_row = NOISE_BLOCK_TICKS - (have - n_ticks)
    return np.ascontiguousarray(np.concatenate(rows)[:n_ticks])


def run_native_loop(core, plant, maneuvers, n_ticks, scale=None, *, cfg, shadow=None,
                    progress=None, progress_every=BLOCK_TICKS, raise_mismatch=True,
                    log=print) -> dict:
    """:func:`sim.loop.run_loop` of a :class:`~sim.rtl.harness.VerilatorCore` and an
    in-process plant, the ticks in native code: the same results (record, ``trace_sha256``,
    the plant's state after), ``native_loop`` set; ``scale`` defaults to ``OutputScale()``.
    ``shadow`` is checked on the record after the loop (:func:`sim.loop.replay_check`);
    ``progress(k, n_ticks, None)`` is called every ``progress_every`` ticks (whole native
    calls).

    Raises :class:`NativeUnavailable` (before the plant is touched) when this pair or this
    machine cannot run it.
    """
    scale = OutputScale() if scale is None else scale
    why = native_loop_supported(core, plant)
    if why is not None:
        raise NativeUnavailable(why)
    plant.config.check_controller(cfg)
    lib = library(log)
    reduced = isinstance(plant, ReducedPlant)
    mj_step = None if reduced else _mj_step_address()
    n_ticks = int(n_ticks)
    n = plant.n_channels
    maneuvers = list(maneuvers)
    starts = _start_schedule(maneuvers, n_ticks)
    start_index = np.full(n_ticks, -1, dtype=np.int32)
    targets = np.zeros((max(len(starts), 1), n), dtype=np.uint32)
    for j, (tick, tg) in enumerate(sorted(starts.items())):
        start_index[tick] = j
        targets[j] = tg
    t_begin = time.monotonic()
    sensors = np.array(plant.reset(), dtype=np.uint32)
    keep = []      # every array the C side points into, alive until the run's end

    def ptr(a):
        keep.append(a)
        return _addr(a)

    n_out = len(OUTPUT_KEYS) * n + 1
    outs = np.zeros((n_ticks, n_out), dtype=np.int64)
    meas = np.zeros((n_ticks, n), dtype=np.int64)
    true = np.zeros((n_ticks, n))
    groups = plant._delay_groups or []
    lag_r = np.array(plant._lag_r, dtype=float)
    lagged = np.array(plant._lagged, dtype=float)
    held = np.array(plant._held, dtype=float)
    worst = np.array([plant._worst_violation_sq])
    qpos = plant._qpos
    L = _Loop(n=n, n_out=n_out, core_step=ctypes.cast(core._lib.adrc_step, ctypes.c_void_p).value,
              core=core._handle.value, max_cycles=core._max_cycles, scale_u=scale.u,
              start_index=ptr(start_index), targets=ptr(targets),
              kind=1 if reduced else 0, ngroups=len(groups),
              group_steps=ptr(np.array([g[0] for g in groups] or [0], dtype=np.int32)),
              group_weights=ptr(np.array([g[1] for g in groups] or [0.0])),
              substeps=plant.config.substeps, supply_volts=plant._supply_volts, held=ptr(held),
              qpos=ptr(qpos), qpos_stride=qpos.strides[0] // qpos.itemsize,
              lag_a=plant._lag_a, lag_y_per_m=plant._lag_y_per_m,
              lag_r_per_m=plant._lag_r_per_m, counts_per_m=plant._counts_per_m,
              lag_r=ptr(lag_r), lagged=ptr(lagged), noise=ptr(_noise_rows(plant, n_ticks)),
              sensors=ptr(sensors), outs=ptr(outs), meas=ptr(meas), true_counts=ptr(true),
              worst_violation_sq=ptr(worst))
    if reduced:
        _, _, state, _, nsteps, ctrl, q, qdot = plant._tick_args
        L.rp_tick = ctypes.cast(plant._lib.rp_tick, ctypes.c_void_p).value
        L.rp_params = ctypes.addressof(plant.params)
        L.rp_state, L.rp_nsteps, L.rp_ctrl, L.rp_qpos, L.rp_qvel = state, nsteps, ctrl, q, qdot
    else:
        L.mj_step, L.mj_model, L.mj_data = mj_step, plant.model._address, plant.data._address
        L.mj_ctrl = ptr(plant._ctrl)
        L.site_xpos = ptr(plant._site_xyz)
        offsets = np.array(plant._loop_offsets or [(0, 0)], dtype=np.int32)
        L.nloops, L.loop_offsets = len(plant._loop_offsets), ptr(offsets)
    every = max(1, int(progress_every))
    k = 0
    while k < n_ticks:
        k1 = min(n_ticks, k + every)
        status = lib.nl_run(ctypes.byref(L), k, k1)
        if status != 0:
            _sync_plant(plant, reduced, lag_r, lagged, held, worst, L.error_tick)
            if status == 2:
                u = outs[L.error_tick, :n] / scale.u
                raise ValueError(f"volts = {u.tolist()} must be finite (magnitudes below 1e10)")
            raise RuntimeError(f"tick {L.error_tick}: "
                               + _ERRORS.get(status, f"native loop status {status}").format(
                                   max_cycles=core._max_cycles))
        k = k1
        if progress is not None:
            progress(k, n_ticks, None)
    _sync_plant(plant, reduced, lag_r, lagged, held, worst, n_ticks)
    wall = time.monotonic() - t_begin
    res = _results(outs, meas, true, maneuvers, n, scale)
    res.update(wall_s=wall, wall_plant_s=L.wall_plant_s, native_loop=True)
    if shadow is not None:
        check = replay_check(shadow, res, scale)
        res.update(mismatches=check["mismatches"], first_mismatches=check["first_mismatches"])
        if check["mismatches"] and raise_mismatch:
            raise LoopMismatch(f"{check['mismatches']} outputs differ from the shadow model, "
                               f"first: {check['first_mismatches']}")
    return res


def _sync_plant(plant, reduced, lag_r, lagged, held, worst, ticks) -> None:
    """The Python plant's own state after ``ticks`` native steps (its mechanics' buffers were
    stepped in place): the sensor lag, the held voltages, the worst loop, the clock."""
    plant._lag_r = lag_r.tolist()
    plant._lagged = lagged.tolist()
    if plant._delay_groups is not None:
        plant._held = held.tolist()
    plant._worst_violation_sq = float(worst[0])
    if reduced:
        plant._ticks += ticks
        plant._time_s = plant._ticks * plant._tick_s


def _results(outs, meas, true, maneuvers, n, scale) -> dict:
    """:meth:`sim.loop.LockstepLoop.results` of the native record (the same conversions)."""
    rec = {key: outs[:, j * n:(j + 1) * n].astype(float) / getattr(scale, key)
           for j, key in enumerate(OUTPUT_KEYS)}
    rec["moving"] = outs[:, -1].astype(np.int8)
    rec["meas"] = meas
    rec["true"] = true
    return {**rec, "ticks": len(outs), "start_ticks": [m.start_tick for m in maneuvers],
            "targets_counts": [list(m.targets_counts) for m in maneuvers], "mismatches": 0,
            "first_mismatches": [], "trace_sha256": _array_trace_digest(outs, n)}


def core_only_native(core, n_ticks, sensors, start_tick, targets) -> None:
    """``n_ticks`` ticks of ``core`` with fixed ``sensors`` (a start at ``start_tick``) in one
    native call: the core's cost per tick without Python (``make bench``)."""
    lib = library()
    s = np.array(sensors, dtype=np.uint32)
    t = np.array(targets, dtype=np.uint32)
    out = np.zeros(len(OUTPUT_KEYS) * core.n + 1, dtype=np.int64)
    status = lib.nl_core_only(ctypes.cast(core._lib.adrc_step, ctypes.c_void_p).value,
                              core._handle.value, _addr(s), n_ticks, start_tick, _addr(t),
                              _addr(out), core._max_cycles)
    if status < 0:
        raise RuntimeError(f"tick {-status - 1}: the verilated core raised no valid")
