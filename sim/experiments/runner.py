"""Chunked, parallel, resumable closed-loop runs for the experiments of :mod:`sim.experiments`.

An experiment is a list of maneuvers split into *chunks* of ``chunk_size`` consecutive
maneuvers. Each chunk is a closed-loop run of its own: a fresh plant, at rest at the target of
the maneuver before the chunk (the stroke centre for the first chunk), with its own noise seed
(derived from the experiment seed and the chunk index), and a fresh controller. The chunk
boundaries are part of the experiment's definition, not of the number of worker processes, so
a run with ``jobs=1`` and one with ``jobs=2`` compute the very same chunks and give identical
records (every tick's outputs hash to the same ``trace_sha256``); the order in which chunks
finish does not matter because nothing flows from one chunk to the next.

Inside a chunk the maneuvers are consecutive: maneuver ``j`` starts where maneuver ``j - 1``
ended (the plant is not reset), after ``segment_ticks`` of dwell.

Each finished chunk is written atomically (temporary file, then ``os.replace``) to
``<out_dir>/chunk_<index>.npz`` together with the key of everything that determines it (the
controller configuration, the plant configuration, the chunk's maneuvers and seed, a hash of
the sources of the core, the models, the plant and the loop, and ``RECORD_VERSION``). A rerun
loads the chunks whose key
matches and runs only the others, so an interrupted run resumes without redoing finished
chunks, and a change of code or parameters is never hidden by a stale result.

Executors
---------
Chunks are the unit of work whatever runs them: :func:`run_experiments` submits one task per
chunk (or per ``batch`` of equal-length chunks, run at once by the batched loop of
:mod:`sim.loop`) to a ``concurrent.futures`` executor (:func:`open_executor`), either a local
pool of spawned processes (the default) or :mod:`dask.distributed` (``executor="dask"``:
``Client()`` starts a LocalCluster sized to the machine, ``scheduler="tcp://host:8786"``
joins an existing cluster; ``client.get_executor()`` is the executor). A task returns its
chunks' records as bytes and the client writes them, so workers need no access to ``out_dir``,
and a record depends only on the chunk's spec: the same chunks give the same
``trace_sha256`` on any executor (tests/sim/experiments/test_runner.py runs one chunk set
on both).

How a worker gets the RTL harness (``"rtl"`` specs): for a run of one design the client
builds it once and sends its path (:class:`RtlBuild`); a sweep over many designs (the
robustness search) sends no path, and the workers build each design as its first chunk
arrives, in parallel with chunks of designs already built. A worker that sees the file at the
path (this machine, or a cluster on a shared filesystem mounted at the same path) loads it. A
worker that does not builds it itself from its own checkout, in the client's build cache if
it can write there, else under ``build/experiments/rtl`` of its checkout, after checking that
its :func:`source_hash` equals the client's: a worker on other sources refuses to run, so a
chunk's key always describes the code that computed it. Workers on other machines therefore
need a checkout of the client's commit (``git archive``) with the environment of
``scripts/setup.sh``; the build cache is keyed by content and locked, so the workers of one
machine build once.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import hashlib
import io
import json
import multiprocessing
import os
import pathlib
import sys
import time
import zipfile

import numpy as np
from dask.distributed import Client

from gen.checks import check_int
from gen.design import derive
from gen.model import FloatModel, IntModel
from gen.progress import Progress
from sim.loop import (
    FloatModels,
    Maneuver,
    OutputScale,
    check_plant_latency,
    run_batch_loop,
    run_loop,
)
from sim.native import NativeUnavailable, fallback_note, run_native_batch_loop, run_native_loop
from sim.plant import CENTRE_COUNTS, BatchPlant, Plant, PlantConfig
from sim.rtl import REPO, VerilatorCore, VerilatorCores, build_harness, prepare_rtl

__all__ = ["ChunkSpec", "ExperimentSpec", "RtlBuild", "Pool", "source_hash", "chunk_specs",
           "compute_chunk", "compute_chunks", "batches", "store_chunk", "run_chunk",
           "load_chunk", "open_executor", "run_experiment", "run_experiments", "CONTROLLERS",
           "EXECUTORS", "RTL_BUILD_ROOT"]

#: Controllers a chunk can close the loop with.
CONTROLLERS = ("rtl", "int", "float")
#: What can run the chunks (:func:`open_executor`).
EXECUTORS = ("process", "dask")
#: The RTL build cache of the experiments; a worker without the client's harness builds here.
#: One place whatever an experiment's --out is, so that runs with different outputs share it.
RTL_BUILD_ROOT = REPO / "build" / "experiments" / "rtl"

# Everything a chunk's result depends on besides its parameters: the core's sources (the RTL,
# the IntModel and the FloatModel come from them), the plant, its models and the loop. How the
# Verilator harness is compiled (sim/rtl/harness.py, its flags) is left out on purpose: the harness
# is checked bit-exact against the IntModel (``--check`` here, tests/sim/test_runs.py), so its
# build does not change a record, and a faster build must not throw finished chunks away.
_SOURCE_GLOBS = ("hdl/*.py", "gen/*.py", "gen/schedule/*.py", "hdl/core/*.py", "sim/plant/*.py",
                 "sim/loop.py",
                 "sim/plant/models/*/*.xml")
#: Version of what :func:`run_chunk` records and how it sets a chunk up; part of every chunk's
#: key. Bump it with any change of :func:`run_chunk` or :func:`chunk_specs` that changes a
#: record (this file is not in the source hash, so that edits of the orchestration, progress
#: or loading code do not throw finished chunks away).
RECORD_VERSION = 1


def source_hash() -> str:
    """Hash of the sources that determine a chunk's record (core, tables, plant, loop)."""
    h = hashlib.sha256()
    for pattern in _SOURCE_GLOBS:
        for path in sorted(REPO.glob(pattern)):
            h.update(str(path.relative_to(REPO)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class ExperimentSpec:
    """One experiment: the maneuvers, their timing, the controller and the plant.

    Members
    -------
    name : str
        Label (also the results directory's name).
    cfg : gen.config.AdrcConfig
        Controller configuration (its ``channels`` must match the plant's).
    plant : sim.plant.PlantConfig
        Plant configuration; ``seed`` and ``initial_counts`` are replaced per chunk.
    targets_counts : tuple of tuple of int
        Target of every maneuver, per channel, in counts.
    segment_ticks : int
        Ticks from one maneuver's start to the next (the last one runs as long).
    lead_ticks : int
        Rest ticks at the start of each chunk before its first maneuver (the observer starts).
    chunk_size : int
        Maneuvers per chunk.
    seed : int
        Experiment seed; the chunk's noise seed derives from it and the chunk index.
    controller : str
        ``"rtl"`` (native Verilator harness, the bare core's ticks strobed), ``"int"``
        (:class:`gen.model.IntModel`) or ``"float"`` (:class:`gen.model.FloatModel`).
    check : bool
        With ``"rtl"``: shadow every tick with the bit-exact IntModel and count mismatches.
        Not part of a chunk's key (the shadow does not change the record): a chunk stored by a
        run without the check is reused by one with it, and its ``info["mismatches"]`` stays
        ``None`` (unchecked).
    """

    name: str
    cfg: object
    plant: PlantConfig
    targets_counts: tuple
    segment_ticks: int
    lead_ticks: int = 50
    chunk_size: int = 10
    seed: int = 0
    controller: str = "rtl"
    check: bool = False

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller = {self.controller!r} must be one of {CONTROLLERS}")
        for name in ("segment_ticks", "lead_ticks", "chunk_size"):
            check_int(name, getattr(self, name), 1)
        if self.segment_ticks <= 200:
            raise ValueError(f"segment_ticks = {self.segment_ticks} must exceed the 200-sample "
                             f"steady-state window")
        if self.cfg.channels != self.plant.n_channels:
            raise ValueError(f"cfg.channels = {self.cfg.channels} does not match the plant's "
                             f"{self.plant.n_channels} channels (model {self.plant.model!r})")
        self.plant.check_controller(self.cfg)
        if len(self.targets_counts) == 0:
            raise ValueError("targets_counts must hold at least one maneuver")
        for t in self.targets_counts:
            if len(t) != self.cfg.channels:
                raise ValueError(f"targets_counts entry {t!r} must have {self.cfg.channels} "
                                 f"values")

    @property
    def n(self) -> int:
        return len(self.targets_counts)


@dataclasses.dataclass(frozen=True)
class ChunkSpec:
    """One independent closed-loop run of consecutive maneuvers (see the module docstring)."""

    index: int
    first: int                 # global index of the chunk's first maneuver
    targets_counts: tuple      # of the chunk's maneuvers
    initial_counts: tuple      # where the plant rests at the chunk's start
    seed: int
    key: str


def _chunk_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint64)[0]
               >> np.uint64(1))


def chunk_specs(spec: ExperimentSpec, src_hash: str | None = None) -> list[ChunkSpec]:
    """The chunks of ``spec``, each with its resume key."""
    src_hash = source_hash() if src_hash is None else src_hash
    out = []
    n_ch = spec.cfg.channels
    for index, first in enumerate(range(0, spec.n, spec.chunk_size)):
        targets = tuple(tuple(int(x) for x in t)
                        for t in spec.targets_counts[first:first + spec.chunk_size])
        initial = (tuple(float(x) for x in spec.targets_counts[first - 1]) if first
                   else (float(CENTRE_COUNTS),) * n_ch)
        seed = _chunk_seed(spec.seed, index)
        key_blob = json.dumps({
            "cfg": spec.cfg.to_dict(), "plant": dataclasses.asdict(spec.plant),
            "targets": targets, "initial": initial, "seed": seed,
            "segment_ticks": spec.segment_ticks, "lead_ticks": spec.lead_ticks,
            "controller": spec.controller, "src": src_hash, "record": RECORD_VERSION,
        }, sort_keys=True, default=str)
        key = hashlib.sha256(key_blob.encode()).hexdigest()[:20]
        out.append(ChunkSpec(index, first, targets, initial, seed, key))
    return out


def chunk_ticks(spec: ExperimentSpec, chunk: ChunkSpec) -> int:
    return spec.lead_ticks + len(chunk.targets_counts) * spec.segment_ticks


def chunk_path(out_dir, chunk: ChunkSpec) -> pathlib.Path:
    return pathlib.Path(out_dir) / f"chunk_{chunk.index:04d}.npz"


def load_chunk(out_dir, chunk: ChunkSpec):
    """The stored record of ``chunk`` if its key matches, else ``None``."""
    path = chunk_path(out_dir, chunk)
    if not path.exists():
        return None
    try:
        # Open the file here: np.load(path) leaks its handle when the zip is damaged.
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            if str(z["key"]) != chunk.key:
                return None
            rec = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None   # a damaged file is redone, never trusted
    rec["info"] = json.loads(str(rec.pop("info_json")))
    return rec


# --- the worker ----------------------------------------------------------------------------

_PROGRESS = None     # multiprocessing.Value: ticks done by the pool's workers (set per process)


def _init_worker(counter):
    global _PROGRESS
    _PROGRESS = counter


@dataclasses.dataclass(frozen=True)
class RtlBuild:
    """Where a worker finds the RTL harness of an ``"rtl"`` spec (see the module docstring).

    Members
    -------
    lib_path : str or None
        The built shared library, on the client's filesystem; ``None``: not built by the
        client (a sweep over many designs), the workers build it.
    manifest : dict or None
        The emitted core's manifest (ports, widths, latency), with ``lib_path``.
    src_hash : str
        :func:`source_hash` of the client's tree: a worker whose sources differ refuses to run.
    build_root : str
        The client's build cache; a worker that cannot write there builds under its own
        :data:`RTL_BUILD_ROOT`.
    """

    lib_path: str | None
    manifest: dict | None
    src_hash: str
    build_root: str = str(RTL_BUILD_ROOT)


def _make_controller(spec, lib_manifest):
    design = derive(spec.cfg)
    if spec.controller == "float":
        return FloatModel(spec.cfg, design), OutputScale(), None, None
    scale = OutputScale.of_int(design)
    if spec.controller == "int":
        return IntModel(spec.cfg, design), scale, None, None
    lib, manifest = lib_manifest
    check_plant_latency(spec.plant, spec.cfg, manifest["latency_cycles"])
    core = VerilatorCore(lib, manifest)
    shadow = IntModel(spec.cfg, design) if spec.check else None
    return core, scale, shadow, core


def _stderr(text: str) -> None:
    print(text, file=sys.stderr)


def compute_chunk(spec: ExperimentSpec, chunk: ChunkSpec, rtl=None) -> bytes:
    """Run one chunk; returns its record as the bytes of an ``.npz`` file.

    ``rtl`` is ``(lib_path, manifest)`` for ``"rtl"`` specs. The record is returned rather than
    written so that a worker on another machine needs no access to the client's ``out_dir``.
    """
    plant = Plant(dataclasses.replace(spec.plant, seed=chunk.seed,
                                      initial_counts=chunk.initial_counts))
    maneuvers = [Maneuver(spec.lead_ticks + j * spec.segment_ticks, t)
                 for j, t in enumerate(chunk.targets_counts)]
    n_ticks = chunk_ticks(spec, chunk)
    ctl, scale, shadow, closer = _make_controller(spec, rtl)
    last = [0]

    def progress(k, n, loop):
        if _PROGRESS is not None:
            with _PROGRESS.get_lock():
                _PROGRESS.value += k - last[0]
        last[0] = k

    try:
        res = None
        if spec.controller == "rtl":
            # the ticks in native code where they can run there (the same trace)
            try:
                res = run_native_loop(ctl, plant, maneuvers, n_ticks, scale, cfg=spec.cfg,
                                      shadow=shadow, progress=progress, raise_mismatch=False,
                                      log=_stderr)
            except NativeUnavailable as exc:
                fallback_note(str(exc), _stderr)
        if res is None:
            res = run_loop(ctl, plant, maneuvers, n_ticks, scale, cfg=spec.cfg, shadow=shadow,
                           progress=progress, raise_mismatch=False)
    finally:
        if closer is not None:
            closer.close()
    return _record_bytes(spec, chunk, res, plant.loop_violation_m,
                         shadow is not None)


def compute_chunks(spec: ExperimentSpec, chunks, rtl=None, *, plant_threads=1) -> list[bytes]:
    """Run ``chunks`` (of equal length) at once in the batched loop; their records, in order.

    Each record equals :func:`compute_chunk`'s for the same chunk (same ``trace_sha256``): the
    batched loop and plant are bit-identical to the per-trial ones (:mod:`sim.loop`), and so
    are the RTL's N cores in one harness and the float twins as one model on arrays
    (:class:`sim.loop.FloatModels`).
    ``plant_threads`` are MuJoCo's batch threads (results do not depend on them).
    """
    chunks = list(chunks)
    n_ticks = {chunk_ticks(spec, c) for c in chunks}
    if len(n_ticks) != 1:
        raise ValueError(f"chunks {[c.index for c in chunks]} must have equal lengths to run "
                         f"as one batch, not {sorted(n_ticks)} ticks")
    if len(chunks) == 1:
        return [compute_chunk(spec, chunks[0], rtl)]
    plant = BatchPlant([dataclasses.replace(spec.plant, seed=c.seed,
                                            initial_counts=c.initial_counts) for c in chunks],
                       nthread=plant_threads)
    maneuvers = [[Maneuver(spec.lead_ticks + j * spec.segment_ticks, t)
                  for j, t in enumerate(c.targets_counts)] for c in chunks]
    if spec.controller == "rtl":
        # N cores in one harness, all ticked in one call; the shadows (spec.check) are
        # replayed on each record after the loop.
        design = derive(spec.cfg)
        check_plant_latency(spec.plant, spec.cfg, rtl[1]["latency_cycles"])
        controllers = VerilatorCores(rtl[0], rtl[1], len(chunks))
        scale, closers = OutputScale.of_int(design), [controllers]
        shadows = [IntModel(spec.cfg, design) if spec.check else None for _ in chunks]
    elif spec.controller == "float":
        # The float twins of all the chunks as one model on arrays (its instances are
        # FloatModel's arithmetic, bit for bit): no per-trial Python in the tick.
        controllers = FloatModels(spec.cfg, derive(spec.cfg), len(chunks))
        scale, closers, shadows = OutputScale(), [], [None] * len(chunks)
    else:
        made = [_make_controller(spec, rtl) for _ in chunks]
        controllers, scale = [m[0] for m in made], made[0][1]
        shadows, closers = [m[2] for m in made], [m[3] for m in made if m[3] is not None]
    last = [0]

    def progress(k, n):
        if _PROGRESS is not None:
            with _PROGRESS.get_lock():
                _PROGRESS.value += (k - last[0]) * len(chunks)
        last[0] = k

    ticks = n_ticks.pop()
    try:
        results = None
        if spec.controller == "rtl" and plant_threads <= 1:
            # the ticks in native code where they can run there (the same traces); MuJoCo's
            # threads (plant_threads > 1) only in the Python loop's batch stepper
            try:
                results = run_native_batch_loop(controllers, plant, maneuvers, ticks, scale,
                                                cfg=spec.cfg, shadows=shadows,
                                                progress=progress, raise_mismatch=False,
                                                log=_stderr)
            except NativeUnavailable as exc:
                fallback_note(str(exc), _stderr)
        if results is None:
            results = run_batch_loop(controllers, plant, maneuvers, ticks, scale,
                                     cfg=spec.cfg, shadows=shadows, progress=progress,
                                     raise_mismatch=False)
    finally:
        for closer in closers:
            closer.close()
    violation = plant.loop_violation_m
    return [_record_bytes(spec, c, res, violation[i], shadows[i] is not None)
            for i, (c, res) in enumerate(zip(chunks, results))]


def _record_bytes(spec, chunk, res, loop_violation_m, checked) -> bytes:
    info = {"index": chunk.index, "first": chunk.first, "seed": chunk.seed,
            "controller": spec.controller, "check": spec.check,
            "mismatches": int(res["mismatches"]) if checked else None,
            "first_mismatches": res["first_mismatches"] if checked else [],
            "trace_sha256": res["trace_sha256"], "wall_s": float(res["wall_s"]),
            "wall_plant_s": float(res["wall_plant_s"]), "ticks": int(res["ticks"]),
            "loop_violation_m": float(loop_violation_m)}
    buf = io.BytesIO()
    np.savez_compressed(
        buf, key=np.array(chunk.key), info_json=np.array(json.dumps(info, default=str)),
        meas=res["meas"].astype(np.int32), true=res["true"].astype(np.float64),
        ref=res["ref"].astype(np.float32), z1=res["z1"].astype(np.float32),
        z2=res["z2"].astype(np.float32), z3=res["z3"].astype(np.float32),
        u=res["u"].astype(np.float32),
        start_ticks=np.array(res["start_ticks"], dtype=np.int64),
        targets_counts=np.array(res["targets_counts"], dtype=np.int64))
    return buf.getvalue()


def store_chunk(out_dir, chunk: ChunkSpec, payload: bytes) -> pathlib.Path:
    """Write a chunk's record atomically (temporary file, then ``os.replace``)."""
    path = chunk_path(out_dir, chunk)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_bytes(payload)
    os.replace(tmp, path)
    return path


def run_chunk(spec: ExperimentSpec, chunk: ChunkSpec, out_dir, rtl=None) -> pathlib.Path:
    """Run one chunk and store its record (atomically); returns the file's path."""
    return store_chunk(out_dir, chunk, compute_chunk(spec, chunk, rtl))


# Per worker process: the source hash and the harness it found or built, so that a worker
# hashes its tree and builds (or finds) the harness once, not once per chunk.
_WORKER_CACHE = {}


def _worker_rtl(spec, build: RtlBuild | None):
    """The ``(lib_path, manifest)`` this worker runs ``spec``'s RTL with (module docstring)."""
    if build is None:
        return None
    src = _WORKER_CACHE.get("src")
    if src is None:
        src = _WORKER_CACHE["src"] = source_hash()
    if src != build.src_hash:
        raise RuntimeError(f"this worker's sources (hash {src}, {REPO}) differ from the "
                           f"client's ({build.src_hash}): check out the client's commit")
    if build.lib_path is not None and pathlib.Path(build.lib_path).exists():
        return build.lib_path, build.manifest
    key = ("lib", json.dumps(spec.cfg.to_dict(), sort_keys=True, default=str))
    if key not in _WORKER_CACHE:
        # Not built by the client, or no shared filesystem: build from this worker's own
        # (identical) sources. The build cache is keyed by content and locked, so the workers
        # of one machine build each design once.
        root = pathlib.Path(build.build_root)
        if not (root.exists() and os.access(root, os.W_OK)):
            root = RTL_BUILD_ROOT
        _WORKER_CACHE[key] = prepare_controller(spec, root, log=lambda _: None)
    return _WORKER_CACHE[key]


def _work(spec, chunks, build, plant_threads):
    """One unit of work on any executor: a batch of chunks (often one); returns
    ``[(index, record bytes), ...]``."""
    payloads = compute_chunks(spec, chunks, _worker_rtl(spec, build),
                              plant_threads=plant_threads)
    return [(c.index, p) for c, p in zip(chunks, payloads)]


def batches(spec: ExperimentSpec, chunks, size: int) -> list[list[ChunkSpec]]:
    """``chunks`` in groups of at most ``size`` of equal length (a batch runs one length)."""
    by_length = {}
    for c in chunks:
        by_length.setdefault(chunk_ticks(spec, c), []).append(c)
    return [group[i:i + size] for group in by_length.values()
            for i in range(0, len(group), size)]


def prepare_controller(spec: ExperimentSpec, build_root, log=print):
    """Emit and build the RTL harness for ``"rtl"`` specs; ``(lib_path, manifest)`` or None."""
    if spec.controller != "rtl":
        return None
    # The bare core, its ticks strobed back to back: the outputs do not depend on the tick
    # spacing (tests/sim/test_runs.py), and a tick costs latency + 1 cycles instead of 2,400.
    verilog, manifest = prepare_rtl(spec.cfg, None, build_root, bare=True)
    lib = build_harness(verilog, manifest, build_root, log=log)
    return str(lib), manifest


# --- executors -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Pool:
    """An open executor (:func:`open_executor`).

    Members
    -------
    executor : concurrent.futures.Executor
    workers : int
        Worker processes (process pool) or worker threads of the Dask cluster.
    label : str
        What it is, for logs and results.
    counter : multiprocessing.Value or None
        Ticks done by the pool's workers (process pool only: Dask reports whole chunks).
    """

    executor: concurrent.futures.Executor
    workers: int
    label: str
    counter: object = None


def _check_jobs(jobs):
    if jobs is not None:
        check_int("jobs", jobs, 1)


@contextlib.contextmanager
def open_executor(kind="process", *, jobs=None, scheduler=None):
    """Open what runs the chunks; yields a :class:`Pool`.

    Parameters
    ----------
    kind : str
        ``"process"``: a local pool of ``jobs`` spawned processes (default: one per core).
        ``"dask"``: :mod:`dask.distributed`; with ``scheduler`` (``"tcp://host:8786"``) an
        existing cluster, else a LocalCluster of ``jobs`` single-threaded worker processes, or
        one sized to the machine by Dask (``Client()``) when ``jobs`` is None.
    jobs : int, optional
    scheduler : str, optional
        Dask scheduler address (``kind="dask"`` only).
    """
    if kind not in EXECUTORS:
        raise ValueError(f"executor = {kind!r} must be one of {EXECUTORS}")
    _check_jobs(jobs)
    if scheduler is not None and kind != "dask":
        raise ValueError(f"scheduler = {scheduler!r} needs executor 'dask', not {kind!r}")
    if kind == "process":
        jobs = (os.cpu_count() or 1) if jobs is None else jobs
        ctx = multiprocessing.get_context("spawn")
        counter = ctx.Value("q", 0)
        with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx,
                                                    initializer=_init_worker,
                                                    initargs=(counter,)) as ex:
            yield Pool(ex, jobs, f"local process pool ({jobs} processes)", counter)
        return
    if scheduler is not None:
        client = Client(scheduler)
    elif jobs is not None:
        client = Client(n_workers=jobs, threads_per_worker=1, dashboard_address=None)
    else:
        client = Client(dashboard_address=None)
    try:
        workers = sum(w["nthreads"] for w in client.scheduler_info()["workers"].values())
        yield Pool(client.get_executor(), workers,
                   f"Dask at {client.scheduler.address} ({workers} worker threads)")
    finally:
        client.close()


def run_experiment(spec: ExperimentSpec, out_dir, **options):
    """Run every chunk of ``spec`` not already stored under ``out_dir``; load all of them.

    :func:`run_experiments` for one spec (the same ``options``); returns its run dict.
    """
    return run_experiments({spec.name: spec}, {spec.name: out_dir}, **options)[spec.name]


def run_experiments(specs, out_dirs, *, jobs=None, build_root=None, log=print,
                    progress_every_s=10.0, executor="process", scheduler=None, batch=1,
                    plant_threads=1):
    """Run the chunks of many specs on one executor at once (a sweep); load all of them.

    Parameters
    ----------
    specs : dict
        ``{key: ExperimentSpec}``.
    out_dirs : dict
        ``{key: path}``: each spec's chunk files (see the module docstring for the resume rule).
    jobs : int, optional
        Workers (default: one per core; with Dask and no ``jobs``, Dask sizes the cluster).
        ``1`` with the process executor runs in this process.
    build_root : path, optional
        Cache of the emitted RTL and the Verilator builds (``"rtl"`` only; default
        :data:`RTL_BUILD_ROOT`).
    log : callable
        Receives progress lines (chunks done, ticks done, elapsed, ETA).
    executor : str or Pool
        ``"process"`` (local process pool) or ``"dask"``, opened for this call (see
        :func:`open_executor`), or a :class:`Pool` already open (one cluster for many calls).
    scheduler : str, optional
        Address of an existing Dask scheduler (``executor="dask"``).
    batch : int
        Chunks per task, run at once by the batched loop (:func:`compute_chunks`); 1 runs
        each chunk in the per-trial loop. Records do not depend on it.
    plant_threads : int
        Threads of each batch's MuJoCo stepper (``batch`` > 1).

    Returns
    -------
    dict
        Per key: ``chunks`` (records in chunk order, each with ``info``), ``ran`` (indices run
        now), ``reused`` (indices loaded), ``wall_s`` (from the start of the runs, builds
        excluded, to this spec's last chunk), ``jobs``, ``executor`` (what ran them).
    """
    if not isinstance(executor, Pool) and executor not in EXECUTORS:
        raise ValueError(f"executor = {executor!r} must be one of {EXECUTORS} or a Pool")
    _check_jobs(jobs)
    check_int("batch", batch, 1)
    check_int("plant_threads", plant_threads, 1)
    src = source_hash()
    plans = {key: _plan(spec, pathlib.Path(out_dirs[key]), src, log)
             for key, spec in specs.items()}
    work = [(key, group) for key, plan in plans.items()
            for group in batches(specs[key], plan["todo"], batch)]
    total_ticks = sum(chunk_ticks(specs[k], c) for k, g in work for c in g)
    serial = executor == "process" and (jobs == 1 or len(work) <= 1)
    build_root = pathlib.Path(build_root or RTL_BUILD_ROOT)
    designs = {json.dumps(specs[k].cfg.to_dict(), sort_keys=True, default=str)
               for k, p in plans.items() if p["todo"] and specs[k].controller == "rtl"}
    # One design: the client builds it (its log shows the build) and sends the path. A sweep
    # over many designs: the workers build them as their chunks arrive, in parallel with the
    # chunks of designs already built, instead of the client building all of them first.
    lazy = not serial and len(designs) > 1
    if lazy:
        build_root.mkdir(parents=True, exist_ok=True)
        log(f"{len(designs)} RTL designs: the workers build their harnesses (cached in "
            f"{build_root})")
    builds = {}
    for key, plan in plans.items():
        if plan["todo"] and specs[key].controller == "rtl" and lazy:
            builds[key] = RtlBuild(None, None, src, str(build_root))
        elif plan["todo"]:
            rtl = prepare_controller(specs[key], build_root, log=log)
            builds[key] = None if rtl is None else RtlBuild(rtl[0], rtl[1], src,
                                                            str(build_root))
    t_run = time.monotonic()
    finish = {key: t_run for key in specs}
    label = "this process"
    if work and serial:
        finished_ticks, finished = 0, 0
        n_chunks = sum(len(g) for _, g in work)
        with Progress(_progress_name(specs), total_ticks, unit="tick",
                      interval_s=progress_every_s,
                      extra=lambda *_: f"{finished}/{n_chunks} chunks") as bar:
            for key, group in work:
                spec, build = specs[key], builds[key]
                rtl = None if build is None else (build.lib_path, build.manifest)
                for c, payload in zip(group, compute_chunks(spec, group, rtl,
                                                            plant_threads=plant_threads)):
                    store_chunk(plans[key]["out_dir"], c, payload)
                    finished_ticks += chunk_ticks(spec, c)
                finished += len(group)
                finish[key] = time.monotonic()
                bar.set(finished_ticks)
    elif work:
        label = _run_on_executor(specs, plans, work, builds, executor, jobs, scheduler,
                                 total_ticks, t_run, progress_every_s, log, plant_threads,
                                 finish)
    out = {}
    for key, plan in plans.items():
        records = []
        for c in plan["chunks"]:
            rec = load_chunk(plan["out_dir"], c)
            if rec is None:
                raise RuntimeError(f"chunk {c.index} of {specs[key].name} has no valid result "
                                   f"in {plan['out_dir']}")
            records.append(rec)
        out[key] = {"chunks": records, "ran": [c.index for c in plan["todo"]],
                    "reused": sorted(plan["done"]), "wall_s": finish[key] - t_run,
                    "jobs": jobs, "executor": label}
    return out


def _plan(spec, out_dir, src, log):
    """The chunks of ``spec``, those stored under ``out_dir`` and those to run."""
    out_dir.mkdir(parents=True, exist_ok=True)
    chunks = chunk_specs(spec, src)
    done = {c.index for c in chunks if load_chunk(out_dir, c) is not None}
    todo = [c for c in chunks if c.index not in done]
    (out_dir / "spec.json").write_text(json.dumps({
        "name": spec.name, "n": spec.n, "chunks": len(chunks), "chunk_size": spec.chunk_size,
        "segment_ticks": spec.segment_ticks, "lead_ticks": spec.lead_ticks,
        "controller": spec.controller, "check": spec.check, "seed": spec.seed,
        "cfg": spec.cfg.to_dict(), "plant": dataclasses.asdict(spec.plant)},
        indent=1, default=str))
    log(f"[{spec.name}] {len(chunks)} chunks of <= {spec.chunk_size} maneuvers: "
        f"{len(done)} stored, {len(todo)} to run "
        f"({sum(chunk_ticks(spec, c) for c in todo)} ticks)")
    return {"out_dir": out_dir, "chunks": chunks, "done": done, "todo": todo}


def _run_on_executor(specs, plans, work, builds, executor, jobs, scheduler, total_ticks,
                     t_run, progress_every_s, log, plant_threads, finish):
    """Submit every batch of ``work``; store each record as it arrives (so a run killed half
    way keeps what finished). Returns the executor's label."""
    if isinstance(executor, Pool):
        opened = contextlib.nullcontext(executor)
    else:
        if executor == "process" and jobs is None:
            jobs = min(os.cpu_count() or 1, len(work))
        opened = open_executor(executor, jobs=jobs, scheduler=scheduler)
    n_chunks = sum(len(g) for _, g in work)
    name = _progress_name(specs)
    with opened as pool:
        label, counter = pool.label, pool.counter
        log(f"{name} running on {label}")
        # The pool's counter is shared by every call the pool serves: count from here.
        ticks0 = counter.value if counter is not None else 0
        pending = {pool.executor.submit(_work, specs[key], group, builds[key],
                                        plant_threads): (key, group) for key, group in work}
        finished_ticks, n_done = 0, 0
        with Progress(name, total_ticks, unit="tick", interval_s=progress_every_s,
                      extra=lambda *_: f"{n_done}/{n_chunks} chunks") as bar:
            while pending:
                done, _ = concurrent.futures.wait(
                    pending, timeout=progress_every_s,
                    return_when=concurrent.futures.FIRST_COMPLETED)
                for fut in done:
                    key, group = pending.pop(fut)
                    by_index = {c.index: c for c in group}
                    for index, payload in fut.result():   # re-raises a worker's exception here
                        store_chunk(plans[key]["out_dir"], by_index[index], payload)
                        finished_ticks += chunk_ticks(specs[key], by_index[index])
                        n_done += 1
                    finish[key] = time.monotonic()
                # The pool's counter sees ticks of unfinished chunks too; Dask reports whole
                # chunks.
                bar.set(max(finished_ticks,
                            counter.value - ticks0 if counter is not None else 0))
    return label


def _progress_name(specs):
    """The progress line's label: the spec's name, or how many specs run together."""
    return (f"[{next(iter(specs.values())).name}]" if len(specs) == 1
            else f"[{len(specs)} specs]")


if __name__ == "__main__":   # pragma: no cover
    sys.exit("use python -m sim.experiments")
