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
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing
import os
import pathlib
import sys
import time
import zipfile

import numpy as np

from gen.design import derive
from gen.model import FloatModel, IntModel
from sim.loop import Maneuver, OutputScale, run_loop
from sim.plant import CENTRE_COUNTS, Plant, PlantConfig
from sim.rtl.cache import REPO, prepare_rtl
from sim.rtl.harness import VerilatorCore, build_harness

__all__ = ["ChunkSpec", "ExperimentSpec", "source_hash", "chunk_specs", "run_chunk",
           "load_chunk", "run_experiment", "CONTROLLERS"]

#: Controllers a chunk can close the loop with.
CONTROLLERS = ("rtl", "int", "float")

# Everything a chunk's result depends on besides its parameters: the core's sources (the RTL,
# the IntModel and the FloatModel come from them), the plant, its models and the loop. How the
# Verilator harness is compiled (sim/rtl/harness.py, its flags) is left out on purpose: the harness
# is checked bit-exact against the IntModel (``--check`` here, tests/sim/test_runs.py), so its
# build does not change a record, and a faster build must not throw finished chunks away.
_SOURCE_GLOBS = ("hdl/*.py", "gen/*.py", "sim/plant/*.py", "sim/loop.py",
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
        ``"rtl"`` (native Verilator harness, true 2,400-cycle tick), ``"int"``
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
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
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

_PROGRESS = None     # multiprocessing.Value: ticks done by all workers (set per process)


def _init_worker(counter):
    global _PROGRESS
    _PROGRESS = counter


def _make_controller(spec, rtl):
    design = derive(spec.cfg)
    if spec.controller == "float":
        return FloatModel(spec.cfg, design), OutputScale(), None, None
    scale = OutputScale.of_int(design)
    if spec.controller == "int":
        return IntModel(spec.cfg, design), scale, None, None
    lib, manifest = rtl
    core = VerilatorCore(lib, manifest)
    shadow = IntModel(spec.cfg, design) if spec.check else None
    return core, scale, shadow, core


def run_chunk(spec: ExperimentSpec, chunk: ChunkSpec, out_dir, rtl=None) -> pathlib.Path:
    """Run one chunk and store its record (atomically); returns the file's path."""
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
        res = run_loop(ctl, plant, maneuvers, n_ticks, scale, cfg=spec.cfg, shadow=shadow,
                       progress=progress, raise_mismatch=False)
    finally:
        if closer is not None:
            closer.close()
    info = {"index": chunk.index, "first": chunk.first, "seed": chunk.seed,
            "controller": spec.controller, "check": spec.check,
            "mismatches": int(res["mismatches"]) if shadow is not None else None,
            "first_mismatches": res["first_mismatches"] if shadow is not None else [],
            "trace_sha256": res["trace_sha256"], "wall_s": float(res["wall_s"]),
            "wall_plant_s": float(res["wall_plant_s"]), "ticks": int(res["ticks"]),
            "loop_violation_m": float(plant.loop_violation_m)}
    path = chunk_path(out_dir, chunk)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        np.savez_compressed(
            fh, key=np.array(chunk.key), info_json=np.array(json.dumps(info, default=str)),
            meas=res["meas"].astype(np.int32), true=res["true"].astype(np.float64),
            ref=res["ref"].astype(np.float32), z1=res["z1"].astype(np.float32),
            z2=res["z2"].astype(np.float32), z3=res["z3"].astype(np.float32),
            u=res["u"].astype(np.float32),
            start_ticks=np.array(res["start_ticks"], dtype=np.int64),
            targets_counts=np.array(res["targets_counts"], dtype=np.int64))
    os.replace(tmp, path)
    return path


def _worker(args):
    spec, chunk, out_dir, rtl = args
    t0 = time.monotonic()
    run_chunk(spec, chunk, out_dir, rtl)
    return chunk.index, time.monotonic() - t0


def _fmt_s(s):
    s = int(round(s))
    return f"{s // 60}:{s % 60:02d}"


def prepare_controller(spec: ExperimentSpec, build_root, log=print):
    """Emit and build the RTL harness once (in the parent) for ``"rtl"`` specs."""
    if spec.controller != "rtl":
        return None
    verilog, manifest = prepare_rtl(spec.cfg, None, build_root)
    lib = build_harness(verilog, manifest, build_root, log=log)
    return str(lib), manifest


def run_experiment(spec: ExperimentSpec, out_dir, *, jobs=None, build_root=None, log=print,
                   progress_every_s=10.0):
    """Run every chunk of ``spec`` not already stored under ``out_dir``; load all of them.

    Parameters
    ----------
    spec : ExperimentSpec
    out_dir : path
        Chunk files go here (see the module docstring for the resume rule).
    jobs : int, optional
        Worker processes (default: one per core). ``1`` runs in this process.
    build_root : path, optional
        Cache of the emitted RTL and the Verilator build (``"rtl"`` only).
    log : callable
        Receives progress lines (chunks done, ticks done, elapsed, ETA).

    Returns
    -------
    dict
        ``chunks`` (list of records in chunk order, each with ``info``), ``ran`` (indices
        run now), ``reused`` (indices loaded), ``wall_s`` (running the chunks, build excluded),
        ``jobs``.
    """
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = (os.cpu_count() or 1) if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    chunks = chunk_specs(spec)
    done = {c.index for c in chunks if load_chunk(out_dir, c) is not None}
    todo = [c for c in chunks if c.index not in done]
    (out_dir / "spec.json").write_text(json.dumps({
        "name": spec.name, "n": spec.n, "chunks": len(chunks), "chunk_size": spec.chunk_size,
        "segment_ticks": spec.segment_ticks, "lead_ticks": spec.lead_ticks,
        "controller": spec.controller, "check": spec.check, "seed": spec.seed,
        "cfg": spec.cfg.to_dict(), "plant": dataclasses.asdict(spec.plant)},
        indent=1, default=str))
    total_ticks = sum(chunk_ticks(spec, c) for c in todo)
    log(f"[{spec.name}] {len(chunks)} chunks of <= {spec.chunk_size} maneuvers: "
        f"{len(done)} stored, {len(todo)} to run ({total_ticks} ticks) on "
        f"{min(jobs, max(len(todo), 1))} process(es)")
    t_run = time.monotonic()
    if todo:
        rtl = prepare_controller(spec, build_root or out_dir / "build", log=log)
        t_run = time.monotonic()
        if jobs == 1 or len(todo) == 1:
            counter = None
            finished_ticks = 0
            for k, c in enumerate(todo):
                run_chunk(spec, c, out_dir, rtl)
                finished_ticks += chunk_ticks(spec, c)
                el = time.monotonic() - t_run
                eta = el / finished_ticks * (total_ticks - finished_ticks)
                log(f"[{spec.name}] chunk {k + 1}/{len(todo)} done, {el:.0f} s elapsed, "
                    f"ETA {_fmt_s(eta)}")
        else:
            ctx = multiprocessing.get_context("spawn")
            counter = ctx.Value("q", 0)
            with ctx.Pool(min(jobs, len(todo)), initializer=_init_worker,
                          initargs=(counter,)) as pool:
                pending = [pool.apply_async(_worker, ((spec, c, out_dir, rtl),)) for c in todo]
                last_print = 0.0
                while True:
                    ready = sum(p.ready() for p in pending)
                    now = time.monotonic()
                    if ready == len(pending) or now - last_print >= progress_every_s:
                        ticks = counter.value
                        el = now - t_run
                        eta = (el / ticks * (total_ticks - ticks)) if ticks else float("nan")
                        log(f"[{spec.name}] {ready}/{len(todo)} chunks, "
                            f"{100 * ticks / total_ticks:5.1f} % of ticks, {el:.0f} s elapsed, "
                            f"ETA {_fmt_s(eta) if ticks else '?'}")
                        last_print = now
                    if ready == len(pending):
                        break
                    time.sleep(0.5)
                for p in pending:
                    p.get()   # re-raise a worker's exception here
    wall = time.monotonic() - t_run
    records = []
    for c in chunks:
        rec = load_chunk(out_dir, c)
        if rec is None:
            raise RuntimeError(f"chunk {c.index} of {spec.name} has no valid result in {out_dir}")
        records.append(rec)
    return {"chunks": records, "ran": [c.index for c in todo], "reused": sorted(done),
            "wall_s": wall, "jobs": jobs}


if __name__ == "__main__":   # pragma: no cover
    sys.exit("use python -m sim.experiments")
