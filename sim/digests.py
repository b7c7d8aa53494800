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
computes the Verilog digests only (about a minute; the closed-loop runs take several).
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import shutil
import subprocess
import sys

from gen import cli
from gen.config import preset
from gen.schedule import SLOW_FABRIC_PIPELINE
from hdl.emit import emit
from sim.experiments import RTL_BUILD_ROOT, run_experiments, table4_specs, table5_specs

__all__ = ["VERILOG_CONFIGS", "verilog_digests", "cosim_digest", "experiment_digests",
           "compute", "compare", "build_parser", "main"]

#: The configurations the equality runs sweep (tests/helpers/configs.py) and the simulation
#: preset: each exercises another part of the generator.
_CONFIGS = {
    "simulation": preset("simulation"),
    "experiment": preset("experiment"),
    "printed": preset("simulation", observer_form="printed", name="printed"),
    "one_channel": preset("experiment", channels=1, name="one_channel"),
    "five_channels": preset("simulation", channels=5, name="five_channels"),
    "small_tables": preset("simulation", cycloid_lut_bits=7, fal_addr_bits=5, tf_segments=8,
                           name="small_tables"),
    "narrow": preset("simulation", state_frac_bits=14, data_bits=22, coef_bits=14,
                     u_frac_bits=8, gamma_frac_bits=12, phase_frac_bits=20, name="narrow"),
    "wide_feedforward": preset("simulation", state_frac_bits=26, data_bits=34, coef_bits=25,
                               feedforward=True, fal_p_xmax_counts=4096, name="wide_ff"),
}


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


def verilog_digests(out_dir, log=print):
    """``{name: sha256}`` of the bare core's Verilog in every :data:`VERILOG_CONFIGS` entry."""
    out = {}
    for name, (cfg, core_args) in VERILOG_CONFIGS.items():
        core_args = dict(core_args)
        runtime_gains = core_args.pop("runtime_gains", False)
        vpath, _ = emit(cfg, pathlib.Path(out_dir) / "verilog" / name.replace("/", "__"),
                        bare=True, runtime_gains=runtime_gains, **core_args)
        out[name] = hashlib.sha256(vpath.read_bytes()).hexdigest()
        log(f"verilog {name}: {out[name][:12]}")
    return out


def cosim_digest(out_dir, log=print):
    """``trace_sha256`` of ``python -m sim.cosim --sim verilator`` (run in a subprocess:
    the cosim's own process pool and plots stay out of this one)."""
    cosim_out = pathlib.Path(out_dir) / "cosim"
    subprocess.run([sys.executable, "-m", "sim.cosim", "--sim", "verilator", "--out",
                    str(cosim_out), "--fst-ticks", "0"], check=True)
    digest = json.loads((cosim_out / "summary.json").read_text())["trace_sha256"]
    log(f"cosim: {digest[:12]}")
    return digest


def experiment_digests(out_dir, n=20, log=print):
    """Per-chunk ``trace_sha256`` of the Table IV and Table V runs (RTL and float) at ``n``
    maneuvers, from a fresh chunk folder."""
    chunks = pathlib.Path(out_dir) / "chunks"
    shutil.rmtree(chunks, ignore_errors=True)
    out = {}
    for table, specs in (("table4", table4_specs(n)), ("table5", table5_specs(n))):
        runs = run_experiments(specs, {k: chunks / s.name for k, s in specs.items()},
                               build_root=RTL_BUILD_ROOT, log=lambda line: None, batch=10)
        entry = {}
        for key, run in runs.items():
            label = "/".join(key) if isinstance(key, tuple) else key
            entry[label] = [r["info"]["trace_sha256"] for r in run["chunks"]]
            log(f"{table} {label}: {' '.join(h[:12] for h in entry[label])}")
        out[table] = entry
    return out


def compute(out_dir, only=None, log=print):
    """Every digest (or only the ``"verilog"`` ones) as one JSON-ready dict."""
    digests = {"verilog": verilog_digests(out_dir, log)}
    if only != "verilog":
        digests["cosim"] = {"trace_sha256": cosim_digest(out_dir, log)}
        digests.update(experiment_digests(out_dir, log=log))
    return digests


def compare(now, stored):
    """The keys (``section/name``) whose digest differs from ``stored``, or is missing on
    either side, for the sections present in ``now``."""
    moved = []
    for section, values in now.items():
        old = stored.get(section)
        if not isinstance(values, dict):
            values, old = {"": values}, {"": old}
        old = old or {}
        for key in sorted(set(values) | set(old)):
            if values.get(key) != old.get(key):
                moved.append(f"{section}/{key}")
    return moved


def build_parser():
    ap = cli.Parser(prog="python -m sim.digests", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build/digests", type=cli.output_dir())
    ap.add_argument("--only", type=cli.choice("verilog"), default=None,
                    help="only the Verilog digests (no closed-loop runs)")
    ap.add_argument("--compare", metavar="FILE", default=None,
                    type=cli.existing_file(".json", json_file=True),
                    help="compare with a stored digests.json; exit 1 if any moved")
    return ap


def main(argv=None):
    return cli.run(build_parser(), _main, argv)


def _main(args):
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # the cosim's harness build is cached under out/ (keyed by its sources); the chunks are not
    digests = compute(out, only=args.only)
    path = out / "digests.json"
    path.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    print(f"wrote {path}")
    if args.compare:
        moved = compare(digests, json.loads(pathlib.Path(args.compare).read_text()))
        if moved:
            print(f"{len(moved)} digests differ from {args.compare}: {', '.join(moved)}")
            return 1
        print(f"every digest equals {args.compare}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
