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
import hashlib
import pathlib
import shutil
import subprocess
import time

import mujoco
import numpy as np

from gen.model import OUTPUT_KEYS
from sim.loop import (
    LoopMismatch,
    OutputScale,
    _start_schedule,
    batch_results,
    check_batch_trials,
    replay_check,
)
from sim.plant import (
    NOISE_BLOCK_TICKS,
    BatchPlant,
    BatchReducedPlant,
    Plant,
    ReducedPlant,
    noise_block,
    slider_joints,
)
from sim.rtl import REPO, VerilatorCore, VerilatorCores, keyed_dir, lock

__all__ = ["SOURCE", "NativeUnavailable", "library", "native_loop_supported", "run_native_loop",
           "native_batch_supported", "run_native_batch_loop",
           "fallback_note", "loop_ctrls", "physics_replay_native", "core_replay_native"]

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


_P = ctypes.c_void_p
#: The fields both structures of closed_loop.c end with: the reduced model's stepper, the
#: sensor, the record (the C structs spell them in this order).
_REDUCED_SENSOR_RECORD = (
    ("rp_tick", _P), ("rp_params", _P), ("rp_state", _P), ("rp_nsteps", _P),
    ("rp_ctrl", _P), ("rp_qpos", _P), ("rp_qvel", _P),
    ("lag_a", ctypes.c_double), ("lag_y_per_m", ctypes.c_double),
    ("lag_r_per_m", ctypes.c_double), ("counts_per_m", ctypes.c_double),
    ("lag_r", _P), ("lagged", _P), ("noise", _P), ("sensors", _P),
    ("outs", _P), ("meas", _P), ("true_counts", _P))


class _Loop(ctypes.Structure):
    """``nl_loop`` of closed_loop.c, field for field."""

    _p = _P
    _fields_ = list((
        ("n", ctypes.c_int32), ("n_out", ctypes.c_int32),
        ("core_step", _p), ("core", _p), ("max_cycles", ctypes.c_int64),
        ("scale_u", ctypes.c_double), ("start_index", _p), ("targets", _p),
        ("kind", ctypes.c_int32), ("ngroups", ctypes.c_int32), ("group_steps", _p),
        ("group_weights", _p), ("substeps", ctypes.c_int32), ("supply_volts", ctypes.c_double),
        ("held", _p), ("qpos", _p), ("qpos_stride", ctypes.c_int64),
        ("mj_step", _p), ("mj_model", _p), ("mj_data", _p), ("mj_ctrl", _p),
        ("site_xpos", _p), ("nloops", ctypes.c_int32), ("loop_offsets", _p),
        ("worst_violation_sq", _p),
    ) + _REDUCED_SENSOR_RECORD + (
        ("error_tick", ctypes.c_int64), ("wall_plant_s", ctypes.c_double)))


class _Batch(ctypes.Structure):
    """``nl_batch`` of closed_loop.c, field for field."""

    _p = _P
    _fields_ = list((
        ("n", ctypes.c_int32), ("n_out", ctypes.c_int32), ("nsim", ctypes.c_int32),
        ("core_step_many", _p), ("cores", _p), ("max_cycles", ctypes.c_int64),
        ("scale_u", ctypes.c_double), ("start_index", _p), ("targets", _p), ("starts", _p),
        ("start_targets", _p), ("kind", ctypes.c_int32), ("ngroups", ctypes.c_int32),
        ("group_steps", _p), ("group_weights", _p), ("substeps", ctypes.c_int32),
        ("supply_volts", ctypes.c_double), ("held", _p),
        ("mj_step", _p), ("mj_set_state", _p), ("mj_get_state", _p),
        ("state_sig", ctypes.c_int32), ("mj_model", _p), ("mj_data", _p), ("mj_ctrl", _p),
        ("mj_qpos", _p), ("mj_site_xpos", _p), ("slider_qpos", _p), ("nloops", ctypes.c_int32),
        ("loop_offsets", _p), ("worst_violation_sq", _p),
    ) + _REDUCED_SENSOR_RECORD + (
        ("error_tick", ctypes.c_int64), ("error_trial", ctypes.c_int32),
        ("wall_controller_s", ctypes.c_double), ("wall_plant_s", ctypes.c_double),
        ("wall_sensor_s", ctypes.c_double)))


_LIBRARY = None
_NOTED = set()


def fallback_note(why: str, log=print) -> None:
    """Say (once per reason and process) that the Python loop runs instead of the native
    one, and why."""
    if why not in _NOTED:
        _NOTED.add(why)
        log(f"  native loop unavailable ({why}): the Python loop runs (the same trace)")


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
    lib.nl_run_batch.argtypes = [ctypes.POINTER(_Batch), ctypes.c_int64, ctypes.c_int64]
    lib.nl_run_batch.restype = ctypes.c_int
    lib.nl_batch_states.argtypes = [ctypes.POINTER(_Batch), ctypes.c_void_p, ctypes.c_int64,
                                    ctypes.c_int]
    lib.nl_batch_states.restype = None
    p, i32, i64 = ctypes.c_void_p, ctypes.c_int32, ctypes.c_int64
    lib.nl_core_replay.argtypes = [p, p, i32, i32, p, p, p, i64, p, i64]
    lib.nl_core_replay.restype = i64
    lib.nl_mujoco_replay.argtypes = [p, p, p, p, i32, p, p, i32, i64]
    lib.nl_mujoco_replay.restype = None
    lib.nl_reduced_replay.argtypes = [p, p, p, i32, p, p, i32, i64, p, p]
    lib.nl_reduced_replay.restype = None
    lib.nl_trace_text.argtypes = [p, i64, i32, i32, i64, p]
    lib.nl_trace_text.restype = i64
    _LIBRARY = lib
    return lib


_MUJOCO = None


def _mujoco_address(name: str = "mj_step") -> int:
    """A function of the libmujoco the ``mujoco`` module loaded (the one that made the
    plant's mjModel and mjData: the same library, so the same code)."""
    global _MUJOCO
    if _MUJOCO is None:
        path = next(pathlib.Path(mujoco.__file__).parent.glob("libmujoco.so*"), None)
        if path is None:
            raise NativeUnavailable("the mujoco package ships no libmujoco.so here")
        _MUJOCO = ctypes.CDLL(str(path))
    return ctypes.cast(getattr(_MUJOCO, name), ctypes.c_void_p).value


def _why_not(controller, controller_class, plant, plant_classes) -> str | None:
    if not isinstance(controller, controller_class):
        return (f"the controller is a {type(controller).__name__}, not a "
                f"{controller_class.__name__}")
    if type(plant) not in plant_classes:
        names = " or ".join(c.__name__ for c in plant_classes)
        return f"the plant is a {type(plant).__name__} (in process {names} only)"
    return None


def native_loop_supported(controller, plant) -> str | None:
    """``None`` if :func:`run_native_loop` steps this pair, else why not (one phrase)."""
    return _why_not(controller, VerilatorCore, plant, (Plant, ReducedPlant))


def native_batch_supported(cores, plant) -> str | None:
    """``None`` if :func:`run_native_batch_loop` steps this pair, else why not."""
    return _why_not(cores, VerilatorCores, plant, (BatchPlant, BatchReducedPlant))


def _addr(a: np.ndarray) -> int:
    return a.ctypes.data


def _start_table(maneuvers, n_ticks, n_channels):
    """Per tick the index of the maneuver started there (-1: none), and their targets."""
    starts = _start_schedule(maneuvers, n_ticks)
    index = np.full(n_ticks, -1, dtype=np.int32)
    targets = np.zeros((max(len(starts), 1), n_channels), dtype=np.uint32)
    for j, (tick, tg) in enumerate(sorted(starts.items())):
        index[tick] = j
        targets[j] = tg
    return index, targets


def _noise_rows(plant, n_ticks: int, shape: tuple, draw, store) -> np.ndarray:
    """The readings' noise of ticks ``0 .. n_ticks - 1``' steps (``(n_ticks, *shape)``), as
    the plant would draw it from now on (its blocks: ``draw()``, kept as ``store(block)``);
    the plant is left as if it had drawn it itself."""
    rows = [np.asarray(plant._noise[plant._noise_row:], dtype=float).reshape((-1, *shape))]
    have, last = len(rows[0]), None
    while have < n_ticks:
        last = draw()
        rows.append(last)
        have += NOISE_BLOCK_TICKS
    if last is None:
        plant._noise_row += n_ticks
    else:
        plant._noise = store(last)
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
    mj_step = None if reduced else _mujoco_address()
    n_ticks = int(n_ticks)
    n = plant.n_channels
    maneuvers = list(maneuvers)
    start_index, targets = _start_table(maneuvers, n_ticks, n)
    t_begin, cpu_begin = time.monotonic(), time.process_time()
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
              lag_r=ptr(lag_r), lagged=ptr(lagged), noise=ptr(_noise_rows(
                  plant, n_ticks, (n,), lambda: noise_block(plant._rng, plant.config),
                  lambda block: block.tolist())),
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
    wall, cpu = time.monotonic() - t_begin, time.process_time() - cpu_begin
    res = _results(outs, meas, true, maneuvers, n, scale)
    res.update(wall_s=wall, cpu_s=cpu, wall_plant_s=L.wall_plant_s, native_loop=True)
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
            "first_mismatches": [], "trace_sha256": trace_digest(outs, n)}


def trace_digest(outs: np.ndarray, n: int) -> str:
    """:func:`sim.loop._array_trace_digest` of ``outs`` (int64 ``(ticks, 5 n + 1)``), the
    text written in C: the same bytes (the repr of Python ints), ~10x faster."""
    lib = library()
    outs = np.ascontiguousarray(outs, dtype=np.int64)
    sha = hashlib.sha256()
    width = outs.shape[1]
    buf = ctypes.create_string_buffer((22 * width + 16) * _DIGEST_ROWS)
    for k in range(0, len(outs), _DIGEST_ROWS):
        block = outs[k:k + _DIGEST_ROWS]
        size = lib.nl_trace_text(_addr(block), len(block), n, len(OUTPUT_KEYS), width, buf)
        sha.update(memoryview(buf)[:size])
    return sha.hexdigest()


#: Ticks of trace text per C call (bounds the buffer: ~1.5 MB).
_DIGEST_ROWS = 4096


def run_native_batch_loop(cores, plant, maneuvers, n_ticks, scale=None, *, cfg, shadows=None,
                          progress=None, progress_every=BLOCK_TICKS, raise_mismatch=True,
                          log=print) -> list[dict]:
    """:func:`sim.loop.run_batch_loop` of :class:`~sim.rtl.harness.VerilatorCores` and a
    :class:`~sim.plant.batch.BatchPlant` (or the reduced model's), the ticks in native code:
    per trial the same results (``trace_sha256``, record, the plant's state after), with
    ``native_loop`` set. The MuJoCo trials step one ``mjData`` each (loaded from the batch's
    state rows and saved back to them: the batch is bit-identical to one mjData per trial) on
    this thread; ``progress(k, n_ticks)`` between native calls. :class:`NativeUnavailable`
    as :func:`run_native_loop`.
    """
    scale = OutputScale() if scale is None else scale
    why = native_batch_supported(cores, plant)
    if why is not None:
        raise NativeUnavailable(why)
    N, n, n_ticks = plant.n_trials, plant.n_channels, int(n_ticks)
    maneuvers = [list(m) for m in maneuvers]
    shadows = [None] * N if shadows is None else list(shadows)
    check_batch_trials(cfg, cores, plant, maneuvers, shadows)
    lib = library(log)
    reduced = isinstance(plant, BatchReducedPlant)
    start_index = np.full((n_ticks, N), -1, dtype=np.int32)
    tables = []
    for j, ms in enumerate(maneuvers):
        index, targets = _start_table(ms, n_ticks, n)
        start_index[:, j] = np.where(index >= 0, index + sum(len(t) for t in tables), -1)
        tables.append(targets)
    targets = np.ascontiguousarray(np.concatenate(tables))
    t_begin = time.monotonic()
    sensors = np.ascontiguousarray(plant.reset(), dtype=np.uint32)
    keep = []

    def ptr(a):
        keep.append(a)
        return _addr(a)

    def pointers(values):
        arr = (ctypes.c_void_p * N)(*values)
        keep.append(arr)
        return ctypes.addressof(arr)

    n_out = len(OUTPUT_KEYS) * n + 1
    outs = np.zeros((n_ticks, N, n_out), dtype=np.int64)
    meas = np.zeros((n_ticks, N, n), dtype=np.int64)
    true = np.zeros((n_ticks, N, n))
    groups = plant._delay_groups or []
    lag_r = np.ascontiguousarray(plant._lag_r, dtype=float)
    lagged = np.ascontiguousarray(plant._lagged, dtype=float)
    held = np.ascontiguousarray(plant._held, dtype=float)
    worst = np.ascontiguousarray(plant._worst_violation_sq, dtype=float)
    B = _Batch(n=n, n_out=n_out, nsim=N,
               core_step_many=ctypes.cast(cores._lib.adrc_step_many, ctypes.c_void_p).value,
               cores=ctypes.addressof(cores._handles), max_cycles=cores._max_cycles,
               scale_u=scale.u, start_index=ptr(start_index), targets=ptr(targets),
               starts=ptr(np.zeros(N, dtype=np.int32)),
               start_targets=ptr(np.zeros((N, n), dtype=np.uint32)),
               kind=1 if reduced else 0, ngroups=len(groups),
               group_steps=ptr(np.array([g[0] for g in groups] or [0], dtype=np.int32)),
               group_weights=ptr(np.array([g[1] for g in groups] or [0.0])),
               substeps=plant.configs[0].substeps, supply_volts=plant._supply_volts,
               held=ptr(held), worst_violation_sq=ptr(worst),
               lag_a=plant._lag_a, lag_y_per_m=plant._lag_y_per_m,
               lag_r_per_m=plant._lag_r_per_m, counts_per_m=plant._counts_per_m,
               lag_r=ptr(lag_r), lagged=ptr(lagged), noise=ptr(_noise_rows(
                   plant, n_ticks, (N, n), lambda: np.stack(
                       [noise_block(rng, c) for rng, c in zip(plant._rngs, plant.configs)],
                       axis=1), lambda block: block)),
               sensors=ptr(sensors), outs=ptr(outs), meas=ptr(meas), true_counts=ptr(true))
    rows = None
    if reduced:
        B.rp_tick = ctypes.cast(plant._lib.rp_tick, ctypes.c_void_p).value
        B.rp_params = ctypes.addressof(plant.params)
        for name, a in (("rp_state", plant._state), ("rp_nsteps", plant._nsteps),
                        ("rp_ctrl", plant._ctrl), ("rp_qpos", plant._q),
                        ("rp_qvel", plant._qdot)):
            if not a.flags.c_contiguous:
                raise NativeUnavailable(f"the reduced batch's {name} is not contiguous")
            setattr(B, name, ptr(a))
    else:
        rows = plant.batch.state
        sig = int(mujoco.mjtState.mjSTATE_INTEGRATION)
        if (rows.strides[1] != rows.itemsize
                or rows.shape[1] != mujoco.mj_stateSize(plant.model, sig)):
            raise NativeUnavailable("the batch's state rows are not mjSTATE_INTEGRATION rows")
        datas = [mujoco.MjData(plant.model) for _ in range(N)]
        keep.append(datas)
        B.mj_step, B.mj_model = _mujoco_address(), plant.model._address
        B.mj_set_state = _mujoco_address("mj_setState")
        B.mj_get_state = _mujoco_address("mj_getState")
        B.state_sig = sig
        B.mj_data = pointers([d._address for d in datas])
        B.mj_ctrl = pointers([_addr(d.ctrl) for d in datas])
        B.mj_qpos = pointers([_addr(d.qpos) for d in datas])
        B.mj_site_xpos = pointers([_addr(d.site_xpos) for d in datas])
        B.slider_qpos = ptr(np.array(slider_joints(plant.model, plant.configs[0])[0],
                                     dtype=np.int32))
        if plant.geometry is not None:
            offsets = np.array([(3 * plant.model.site(f"link_{leg}_tip").id,
                                 3 * plant.model.site(f"platform_{leg}").id) for leg in "abc"],
                               dtype=np.int32)
            B.nloops, B.loop_offsets = len(offsets), ptr(offsets)
        lib.nl_batch_states(ctypes.byref(B), _addr(rows), rows.strides[0] // rows.itemsize, 0)
    every = max(1, int(progress_every))
    k = 0
    try:
        while k < n_ticks:
            k1 = min(n_ticks, k + every)
            status = lib.nl_run_batch(ctypes.byref(B), k, k1)
            if status == 2:
                u = outs[B.error_tick, B.error_trial, :n] / scale.u
                raise ValueError(f"volts of trials [{B.error_trial}] = [{u.tolist()}] must be "
                                 f"finite (magnitudes below 1e10)")
            if status != 0:
                raise RuntimeError(f"tick {B.error_tick}, trial {B.error_trial}: " + _ERRORS.get(
                    status, f"native loop status {status}").format(max_cycles=cores._max_cycles))
            k = k1
            if progress is not None:
                progress(k, n_ticks)
    finally:
        if rows is not None:
            lib.nl_batch_states(ctypes.byref(B), _addr(rows), rows.strides[0] // rows.itemsize,
                                1)
        plant._lag_r, plant._lagged, plant._held = lag_r, lagged, held
        plant._worst_violation_sq = worst
        plant.wall_mujoco_s += B.wall_plant_s
        plant.wall_sensor_s += B.wall_sensor_s
    wall = time.monotonic() - t_begin
    results = batch_results(outs, meas, true, maneuvers, scale, shadows=shadows,
                            raise_mismatch=raise_mismatch, wall_s=wall,
                            wall_plant_s=B.wall_plant_s + B.wall_sensor_s,
                            wall_controller_s=B.wall_controller_s)
    for res in results:
        res["native_loop"] = True
    return results


# --- the loop's parts alone (make bench) ------------------------------------------------------

def loop_ctrls(plant, volts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The coils' voltages of every substep group of a run whose ticks held ``volts``
    ``(ticks, channels)``, as ``plant`` (fresh, a :class:`~sim.plant.Plant`) derives them
    (its input delay): ``(ticks, groups, channels)``, and each group's substeps."""
    groups = plant._delay_groups
    if groups is None:
        return (np.ascontiguousarray(volts[:, None, :], dtype=float),
                np.array([plant.config.substeps], dtype=np.int32))
    out = np.empty((len(volts), len(groups), volts.shape[1]))
    for k, v in enumerate(volts.tolist()):
        for g, (_, group_volts) in enumerate(plant._delayed(v)):
            out[k, g] = group_volts
    return out, np.array([g[0] for g in groups], dtype=np.int32)


def physics_replay_native(plant, ctrls: np.ndarray, steps: np.ndarray) -> None:
    """The plant's substeps alone, natively, holding ``ctrls`` (:func:`loop_ctrls`): the
    physics engine's cost of a recorded run, without the sensor model or any glue."""
    lib = library()
    ctrls = np.ascontiguousarray(ctrls, dtype=float)
    steps = np.ascontiguousarray(steps, dtype=np.int32)
    ticks, ngroups, n = ctrls.shape
    if isinstance(plant, ReducedPlant):
        _, _, state, _, _, _, q, qdot = plant._tick_args
        lib.nl_reduced_replay(ctypes.cast(plant._lib.rp_tick, ctypes.c_void_p).value,
                              ctypes.addressof(plant.params), state, n, _addr(ctrls),
                              _addr(steps), ngroups, ticks, q, qdot)
    else:
        lib.nl_mujoco_replay(_mujoco_address(), plant.model._address, plant.data._address,
                             _addr(plant._ctrl), n, _addr(ctrls), _addr(steps), ngroups, ticks)


def core_replay_native(core, meas: np.ndarray, maneuvers) -> None:
    """``core`` fed a recorded run's sensors ``meas`` ``(ticks, channels)`` and its
    maneuvers' starts, natively: the RTL's cost of that run, alone."""
    lib = library()
    sensors = np.ascontiguousarray(meas, dtype=np.uint32)
    index, targets = _start_table(maneuvers, len(sensors), core.n)
    out = np.zeros(len(OUTPUT_KEYS) * core.n + 1, dtype=np.int64)
    status = lib.nl_core_replay(ctypes.cast(core._lib.adrc_step, ctypes.c_void_p).value,
                                core._handle.value, core.n, len(out), _addr(sensors),
                                _addr(index), _addr(targets), len(sensors), _addr(out),
                                core._max_cycles)
    if status < 0:
        raise RuntimeError(f"tick {-status - 1}: the verilated core raised no valid")
