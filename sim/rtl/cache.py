"""The one build cache of the RTL runs: content keys, a directory lock, the emitted core.

Every cached product (the emitted Verilog and manifest, a cocotb build, the native Verilator
harness) lives in a directory named by :func:`content_key` of everything it is made from, so a
changed configuration, parameter or generator source gets a fresh directory and a stale build is
never reused; and every build in such a directory happens under :func:`lock`, because parallel
pytest workers (and concurrent command-line runs) share the directories.
"""

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import pathlib
import threading

from hdl.emit import emit

__all__ = ["REPO", "GENERATOR_DIRS", "LOCK_NAME", "source_digest", "content_key", "keyed_dir",
           "lock", "emit_core", "rtl_dir", "prepare_rtl"]

REPO = pathlib.Path(__file__).resolve().parents[2]
#: Packages whose sources make the emitted Verilog: a key that covers the generator hashes them.
GENERATOR_DIRS = ("gen", "hdl")
#: The lock file every locked build directory holds.
LOCK_NAME = ".lock"
#: Hex digits of a key in a directory name (64 bits: no collision among a cache's few hundred).
KEY_DIGITS = 16


def source_digest() -> str:
    """SHA-256 of the generator's sources (every ``*.py`` under :data:`GENERATOR_DIRS`).

    Each file contributes its path relative to the repository and its bytes, so a renamed or
    moved module changes the digest as an edited one does.
    """
    h = hashlib.sha256()
    for folder in GENERATOR_DIRS:
        for path in sorted((REPO / folder).rglob("*.py")):
            h.update(path.relative_to(REPO).as_posix().encode() + b"\0")
            h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def content_key(cfg=None, *, generator: bool = True, **params) -> str:
    """Key of a build made from ``cfg``, ``params`` and (with ``generator``) the generator.

    Parameters
    ----------
    cfg : gen.config.AdrcConfig or None
        The configuration (its :meth:`to_dict`), or None for a build that does not take one
        directly (the harness, keyed by the Verilog it compiles).
    generator : bool
        Include :func:`source_digest`: True for anything emitted by ``gen``/``hdl``; False when
        the build's inputs already carry it (the harness hashes the Verilog itself).
    **params
        Everything else the build depends on (tick divider, flags, tool versions ...), as
        JSON-serialisable values.

    Returns
    -------
    str
        :data:`KEY_DIGITS` hex digits of the SHA-256 of the canonical JSON of all inputs.
    """
    blob = json.dumps({"cfg": None if cfg is None else cfg.to_dict(), "params": params,
                       "generator": source_digest() if generator else None}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:KEY_DIGITS]


def keyed_dir(root, prefix: str, cfg=None, *, generator: bool = True,
              **params) -> pathlib.Path:
    """``root / f"{prefix}_{content_key(...)}"``: the cache directory of one build."""
    return pathlib.Path(root) / f"{prefix}_{content_key(cfg, generator=generator, **params)}"


@dataclasses.dataclass
class _Held:
    """This process's hold on one directory's lock file (flock is per open file description,
    so a second ``open`` + ``flock`` of the same file by the same process would deadlock)."""
    guard: threading.RLock = dataclasses.field(default_factory=threading.RLock)
    depth: int = 0
    handle: object = None


_HELD: dict[pathlib.Path, _Held] = {}
_HELD_GUARD = threading.Lock()


@contextlib.contextmanager
def lock(directory):
    """Hold the exclusive build lock of ``directory`` (created if missing).

    Exclusive between processes (``flock`` on ``directory / LOCK_NAME``) and between threads;
    re-entrant within one thread, so a caller holding a directory's lock may call a helper that
    takes it again.
    """
    directory = pathlib.Path(directory).resolve()
    directory.mkdir(parents=True, exist_ok=True)
    with _HELD_GUARD:
        held = _HELD.setdefault(directory, _Held())
    with held.guard:
        if held.depth == 0:
            held.handle = open(directory / LOCK_NAME, "w")
            fcntl.flock(held.handle, fcntl.LOCK_EX)
        held.depth += 1
        try:
            yield directory
        finally:
            held.depth -= 1
            if held.depth == 0:
                fcntl.flock(held.handle, fcntl.LOCK_UN)
                held.handle.close()
                held.handle = None


def emit_core(cfg, tick_divider, out_dir, bare=False, **core_args):
    """Emit ``adrc_core.v`` + ``adrc_core.json`` into ``out_dir`` unless they are there: the
    standalone top (its own ``tick_divider``-cycle timer), or with ``bare`` the core itself
    (``tick`` in; ``tick_divider`` must be None); ``core_args`` go to the core (e.g.
    ``pipeline``).

    Under ``out_dir``'s lock; the caller names ``out_dir`` by a key that covers ``cfg``,
    ``tick_divider``, ``bare``, ``core_args`` and the generator (:func:`rtl_dir`, or a
    :func:`keyed_dir` of its own). Returns (Verilog path, manifest).
    """
    out_dir = pathlib.Path(out_dir)
    v = out_dir / "adrc_core.v"
    j = out_dir / "adrc_core.json"
    with lock(out_dir):
        if not (v.exists() and j.exists()):
            emit(cfg, out_dir, tick_divider=tick_divider, bare=bare, **core_args)
        return v, json.loads(j.read_text())


def rtl_dir(cfg, tick_divider, root, bare=False, core=None) -> pathlib.Path:
    """Cache directory of the core emitted for ``cfg``, ``tick_divider``, ``bare`` and
    ``core`` (a :class:`gen.design_file.CoreOptions`; its fields that differ from the defaults
    join the key, so a default core keeps its cache) under ``root``."""
    extra = {"bare": True} if bare else {}
    changes = core.changes() if core is not None else {}
    if changes:
        extra["core"] = changes
    return keyed_dir(root, "rtl", cfg, tick_divider=tick_divider, **extra)


def prepare_rtl(cfg, tick_divider, root, bare=False, core=None):
    """Emit the core for ``cfg`` (and ``core``, a :class:`gen.design_file.CoreOptions`; default
    the defaults), cached by content under ``root``; returns (verilog, manifest)."""
    extra = {} if core is None else {"core": core}
    return emit_core(cfg, tick_divider, rtl_dir(cfg, tick_divider, root, bare, core),
                     bare=bare, **extra)
