"""Digests of everything a refactor of the core must leave unchanged (``make digests``).

``python -m sim.digests --out build/digests`` writes ``digests.json``:

- ``verilog``: the sha256 of the bare core's Verilog (:func:`hdl.emit.emit` with ``bare=True``)
  in every configuration of :data:`VERILOG_CONFIGS`: 18 of the default pipeline, 16 of the
  slow-fabric one;
- ``cosim``: the ``trace_sha256`` of ``make cosim`` (Verilator; every tick's outputs);
- ``table4`` and ``table5``: the per-chunk ``trace_sha256`` of the Table IV and Table V runs at
  N = 20 (two chunks of 10 maneuvers per run), of the RTL and of the float twin, each run from
  a fresh chunk folder (no chunk is reused from an earlier run).

``--compare FILE`` then compares with a stored set (``tests/fixtures/digests.json``, produced on
the commit before a refactor) and exits 1 naming every digest that moved. ``--only verilog``
computes the Verilog digests only (about a minute; the closed-loop runs take several);
``--only`` takes any of :data:`PIECES`.

``--design FILE`` (or ``--preset NAME``) digests that design instead: the Verilog of its core
(named as the :data:`VERILOG_CONFIGS` entry it equals, else ``design/<hash>``), ``sim.cosim
--design FILE`` and the table of its rig (Table IV for the manipulator's three channels, Table V
for one; ``--only`` picks others). With ``--compare``, a piece is compared only with a stored
digest of the same design (:data:`PIECE_PRESETS`: the stored closed-loop digests are of the
presets); the others are written and listed as not compared. A design file equal to a preset
gives that preset's stored digests: the design file's loading path changes nothing built.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import shutil
import subprocess
import sys

from gen import cli, design_file
from gen.config import preset, swept_configs
from gen.schedule import SLOW_FABRIC_PIPELINE
from hdl.emit import emit
from sim.experiments import RTL_BUILD_ROOT, run_experiments, table4_specs, table5_specs
from sim.plant import PlantConfig

__all__ = ["VERILOG_CONFIGS", "PIECES", "PIECE_PRESETS", "verilog_digests", "cosim_digest",
           "experiment_digests", "design_pieces", "compute", "compare", "comparable",
           "build_parser", "main"]

#: What a digest run computes (``--only``): the core's Verilog, the cosim trace, the tables.
PIECES = ("verilog", "cosim", "table4", "table5")
#: The design preset each stored closed-loop digest is of (without ``--design``: what
#: ``sim.cosim`` and ``table4_specs``/``table5_specs`` run by default).
PIECE_PRESETS = {"cosim": "simulation", "table4": "simulation", "table5": "experiment"}

#: The configurations the equality runs sweep (gen.config.swept_configs) and the simulation
#: preset: each exercises another part of the generator.
_CONFIGS = {"simulation": preset("simulation"), **swept_configs()}


def _enumerate():
    """``{name: (cfg, core_args)}``: the default pipeline in 18 configurations (every swept
    configuration with two and with one register-file read port, the runtime gains, the
    microcode in logic), the slow-fabric pipeline in 16 (every swept configuration with two
    read ports and with the runtime gains)."""
    out = {}
    for name, cfg in _CONFIGS.items():
        out[f"default/{name}"] = (cfg, {})
        out[f"default/{name}/read_ports1"] = (cfg, {"read_ports": 1})
    out["default/simulation/runtime_gains"] = (_CONFIGS["simulation"], {"runtime_gains": True})
    out["default/simulation/ucode_logic"] = (_CONFIGS["simulation"], {"ucode": "logic"})
    slow = {"pipeline": SLOW_FABRIC_PIPELINE}
    for name, cfg in _CONFIGS.items():
        out[f"slow_fabric/{name}"] = (cfg, slow)
        out[f"slow_fabric/{name}/runtime_gains"] = (cfg, {**slow, "runtime_gains": True})
    return out


#: ``{name: (AdrcConfig, AdrcCore keyword arguments)}`` of every digested Verilog.
VERILOG_CONFIGS = _enumerate()


def _core_options(core_args):
    """The :class:`gen.design_file.CoreOptions` of a :data:`VERILOG_CONFIGS` entry's keyword
    arguments."""
    args = dict(core_args)
    if "pipeline" in args:
        args["pipeline"] = next(n for n in design_file.PIPELINE_NAMES
                                if design_file.pipeline_named(n) == args["pipeline"])
    return design_file.CoreOptions(**args)


def design_verilog_name(design):
    """The :data:`VERILOG_CONFIGS` name of ``design``'s controller and core (its label
    ``name`` aside), else ``design/<hash>``."""
    for name, (cfg, core_args) in VERILOG_CONFIGS.items():
        if (cfg.replace(name=design.controller.name) == design.controller
                and _core_options(core_args) == design.core):
            return name
    return f"design/{design.hash}"


def verilog_digests(out_dir, log=print, design=None):
    """``{name: sha256}`` of the bare core's Verilog in every :data:`VERILOG_CONFIGS` entry
    (``design``: of that design's core only, named by :func:`design_verilog_name`)."""
    out = {}
    configs = VERILOG_CONFIGS
    if design is not None:
        configs = {design_verilog_name(design): (design.controller, design.core.core_args())}
    for name, (cfg, core_args) in configs.items():
        core_args = dict(core_args)
        runtime_gains = core_args.pop("runtime_gains", False)
        vpath, _ = emit(cfg, pathlib.Path(out_dir) / "verilog" / name.replace("/", "__"),
                        bare=True, runtime_gains=runtime_gains, **core_args)
        out[name] = hashlib.sha256(vpath.read_bytes()).hexdigest()
        log(f"verilog {name}: {out[name][:12]}")
    return out


def cosim_digest(out_dir, log=print, design_args=()):
    """``trace_sha256`` of ``python -m sim.cosim --sim verilator`` (run in a subprocess:
    the cosim's own process pool and plots stay out of this one; ``design_args``:
    ``["--design", FILE]`` or ``["--preset", NAME]``, none: the cosim's default)."""
    cosim_out = pathlib.Path(out_dir) / "cosim"
    subprocess.run([sys.executable, "-m", "sim.cosim", *design_args, "--sim", "verilator",
                    "--out", str(cosim_out), "--fst-ticks", "0"], check=True)
    digest = json.loads((cosim_out / "summary.json").read_text())["trace_sha256"]
    log(f"cosim: {digest[:12]}")
    return digest


def experiment_digests(out_dir, n=20, log=print, design=None, tables=("table4", "table5")):
    """Per-chunk ``trace_sha256`` of the Table IV and Table V runs (RTL and float) at ``n``
    maneuvers (``design``: the protocol on that design, else each table's preset), from a
    fresh chunk folder."""
    chunks = pathlib.Path(out_dir) / "chunks"
    shutil.rmtree(chunks, ignore_errors=True)
    out = {}
    make = {"table4": table4_specs, "table5": table5_specs}
    for table in tables:
        specs = make[table](n, design=design)
        runs = run_experiments(specs, {k: chunks / s.name for k, s in specs.items()},
                               build_root=RTL_BUILD_ROOT, log=lambda line: None, batch=10)
        entry = {}
        for key, run in runs.items():
            label = "/".join(key) if isinstance(key, tuple) else key
            entry[label] = [r["info"]["trace_sha256"] for r in run["chunks"]]
            log(f"{table} {label}: {' '.join(h[:12] for h in entry[label])}")
        out[table] = entry
    return out


def design_pieces(design):
    """The pieces a ``--design`` run computes by default: the Verilog, the cosim and the
    table of the design's rig (Table V for one channel, Table IV otherwise)."""
    return ("verilog", "cosim", "table5" if design.controller.channels == 1 else "table4")


def compute(out_dir, only=None, log=print, design=None, design_args=()):
    """The digests of ``only`` (a sequence of :data:`PIECES`; ``"verilog"`` alone is
    accepted; default every piece, or :func:`design_pieces`) as one JSON-ready dict."""
    if isinstance(only, str):
        only = (only,)
    pieces = only or (PIECES if design is None else design_pieces(design))
    digests = {}
    if "verilog" in pieces:
        digests["verilog"] = verilog_digests(out_dir, log, design=design)
    if "cosim" in pieces:
        digests["cosim"] = {"trace_sha256": cosim_digest(out_dir, log, design_args)}
    tables = tuple(t for t in ("table4", "table5") if t in pieces)
    if tables:
        digests.update(experiment_digests(out_dir, log=log, design=design, tables=tables))
    return digests


def comparable(design, section):
    """Whether the stored digests of ``section`` are of ``design`` (``None``: the defaults,
    always): the closed-loop pieces' stored design is their :data:`PIECE_PRESETS` preset,
    the Verilog's is each entry's own (:func:`design_verilog_name` names it)."""
    if design is None or section == "verilog":
        return True
    stored = design_file.preset(PIECE_PRESETS[section])
    return design.hash == stored.hash and design.plant == stored.plant


def compare(now, stored, *, only_present=False):
    """The keys (``section/name``) whose digest differs from ``stored``, or is missing on
    either side, for the sections present in ``now`` (``only_present``: the keys of ``now``
    only, for a run of one design)."""
    moved = []
    for section, values in now.items():
        old = stored.get(section)
        if not isinstance(values, dict):
            values, old = {"": values}, {"": old}
        old = old or {}
        keys = set(values) if only_present else set(values) | set(old)
        for key in sorted(keys):
            if values.get(key) != old.get(key):
                moved.append(f"{section}/{key}")
    return moved


def build_parser():
    ap = cli.Parser(prog="python -m sim.digests", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build/digests", type=cli.output_dir())
    design_file.add_design_arguments(ap, default_preset=None)
    ap.add_argument("--only", type=cli.choice(*PIECES), nargs="+", default=None,
                    help="only these pieces (verilog: no closed-loop runs; default all, with "
                         "--design the Verilog, the cosim and the table of its rig)")
    ap.add_argument("--compare", metavar="FILE", default=None,
                    type=cli.existing_file(".json", json_file=True),
                    help="compare with a stored digests.json; exit 1 if any moved")
    return ap


def main(argv=None):
    return cli.run(build_parser(), _main, argv)


def _design_args(args, design):
    """The cosim's design options: the file given, else the preset given, else none."""
    if design is None:
        return []
    if args.design is not None:
        return ["--design", design.source]
    return ["--preset", args.preset]


def _main(args):
    design = design_file.resolve_design(args)
    if design is not None:
        with cli.usage_errors(f"--design {design.source}"):     # a user's MJCF, checked
            PlantConfig.for_design(design)
    if design is not None and design.core.changes() and set(args.only or design_pieces(
            design)) & {"table4", "table5"}:
        raise cli.UsageError(f"--design {design.source}: [core] {design.core.changes()}: the "
                             f"tables build the default core (--only verilog cosim)")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # the cosim's harness build is cached under out/ (keyed by its sources); the chunks are not
    digests = compute(out, only=args.only, design=design,
                      design_args=_design_args(args, design))
    path = out / "digests.json"
    record = dict(digests)
    if design is not None:
        record["design"] = design.describe()
    path.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    print(f"wrote {path}")
    if args.compare:
        stored = json.loads(pathlib.Path(args.compare).read_text())
        compared = {k: v for k, v in digests.items() if comparable(design, k)}
        skipped = sorted(set(digests) - set(compared))
        if design is not None and "verilog" in compared:
            # a design's core that is none of the stored configurations has no stored digest
            known = {k: v for k, v in compared["verilog"].items() if k in stored["verilog"]}
            skipped += [f"verilog/{k}" for k in sorted(set(compared["verilog"]) - set(known))]
            compared["verilog"] = known
            if not known:
                del compared["verilog"]
        if skipped:
            print(f"not compared ({args.compare} has them for another design): "
                  f"{', '.join(skipped)}")
        moved = compare(compared, stored, only_present=design is not None)
        if moved:
            print(f"{len(moved)} digests differ from {args.compare}: {', '.join(moved)}")
            return 1
        if compared:
            print(f"every digest compared ({', '.join(sorted(compared))}) equals "
                  f"{args.compare}")
        else:
            print(f"nothing compared with {args.compare}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
