"""The paper's section-VI experiments with the RTL in the loop: Table IV and Table V.

``python -m sim.experiments table4|table5|report [--n N] [--jobs J] [--variant ...]``

Table IV (``table4``): a Monte-Carlo run of ``--n`` (200) arbitrary maneuvers of the MuJoCo
manipulator with the generated RTL in the loop (native Verilator harness on the bare core, its
ticks strobed back to back: the outputs do not depend on the tick spacing), Table III simulation
tuning (``preset("simulation")``), +-8 counts of uniform sensor noise. Targets are drawn
uniformly (seeded) within +-``--target-mm`` of the stroke centre for each actuator; each
maneuver starts from where the last one ended; the core picks tf from its tf table by the
largest displacement (``gen.tables.tf_table``, read back here for the report). Each maneuver is
followed by ``--segment-ms`` (70 ms, start to start) of dwell before the next, so that
the 200-sample moving variance finds steady state and the steady-state mean has data.

Table V (``table5``): the single voice-coil rig (``PlantConfig(model="single")``) with the
Table III experiment tuning (``preset("experiment", channels=1)``), 2047 ticks (98.26 ms)
logged after each new target, as the paper's DE0-Nano experiment; 200 trials with the nominal
moving mass (24.55 g), then the same trials (same targets, same noise) with 52.45 g, without
retuning. ``--impulse`` adds impulse noise to the sensor (see ``IMPULSE``).

Both score with :mod:`sim.experiments.metrics` exactly as the paper (settling time in a +-30 um
band around
the steady-state value found by the moving variance of 200 samples under 200 counts^2,
``entry_rule="first"``; absolute steady-state error), on the measured sensor signal (what the
paper scores) and on the true slider position (the sensor lags the slider by 300 us). The float
ADRC (:class:`gen.model.FloatModel`) runs the same maneuvers on the same plant and noise for the
RTL vs float comparison (``--no-float`` skips it).

Variants (``--variant``): ``baseline`` (the paper preset: current observer form, no
feed-forward), ``printed`` (eq. (10) as printed) and ``feedforward`` (reference acceleration
added to u0). Results of every run go to ``<out>/results/<table>_<variant>[_n<N>].json``
(``_n<N>`` unless N = 200); ``table4.json`` / ``table5.json`` are the latest baseline run's
(its ``n`` says how many), and ``report`` writes ``report.md`` with figures from whatever results
exist (the main tables from the largest baseline run).

Runs are split into chunks of ``--chunk-size`` maneuvers, one process per core, resumable: see
:mod:`sim.experiments.runner` (and why a parallel run equals a serial one).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import pathlib
import subprocess
import sys
import time

from gen.checks import check_int, check_real
from gen.config import PRESETS, preset
from sim.experiments.analysis import analyse, mean_settling_ratio
from sim.experiments.margins import RATIOS, run_margins
from sim.experiments.paper import PAPER_TABLE4, PAPER_TABLE5, TABLE5_LOG_TICKS
from sim.experiments.report import load_results, write_report
from sim.experiments.robustness import FRICTIONS_N, MASSES_KG, PAYLOADS_KG, SEARCH, run_robustness
from sim.experiments.runner import EXECUTORS, RTL_BUILD_ROOT, open_executor, run_experiments
from sim.experiments.specs import IMPULSE, VARIANTS, table4_specs, table5_specs
from sim.experiments.tune import (
    DEFAULT_FRICTIONS_N,
    DEFAULT_MASSES_KG,
    DEFAULT_SPACE,
    finite,
    run_tuner,
)
from sim.loop import read_maneuvers
from sim.plant.options import (
    add_plant_arguments,
    apply_plant_options,
    grams_to_kg,
    options_tag,
    plant_options,
)
from sim.rtl.cache import REPO

__all__ = ["main", "DEFAULT_OUT", "RTL_BUILD_ROOT", "provenance"]

DEFAULT_OUT = REPO / "build" / "experiments"


# --- provenance ---------------------------------------------------------------------------------


def provenance(argv):
    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                                  check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None
    paths = ["gen", "hdl", "sim"]
    exported = os.environ.get("ADRC_SOURCE_COMMIT")
    if exported and not (REPO / ".git").exists():
        # Run from `git archive <commit>` (a clean tree, no .git): other engineers' edits in
        # the shared checkout cannot reach the run. The launcher names the commit.
        commit, dirty = exported, ""
    else:
        commit, dirty = git("rev-parse", "HEAD"), git("status", "--porcelain", "--", *paths)
    return {"commit": commit,
            "source_tree": "git archive export" if exported and not (REPO / ".git").exists()
            else "working tree",
            # `XY path` lines; git() strips the first line's leading blank, so split instead.
            "dirty_paths": [ln.split(maxsplit=1)[1] for ln in dirty.splitlines()] if dirty
            else [],
            "command": "python -m sim.experiments " + " ".join(argv),
            "cpu_count": os.cpu_count(),
            "load_average": list(os.getloadavg()),
            "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())}


def _stats_line(s):
    if s["mean"] is None:
        return "no settled maneuvers"
    std = "-" if s["std"] is None else f"{s['std']:.2f}"
    return f"mean {s['mean']:.2f} max {s['max']:.2f} min {s['min']:.2f} std {std}"


# --- commands -----------------------------------------------------------------------------------


def _run_specs(specs, out, args, log):
    with contextlib.ExitStack() as stack:
        executor = args.executor
        if executor == "dask":
            # One cluster (or one connection to it) for all the specs of the command.
            executor = stack.enter_context(open_executor("dask", jobs=args.jobs,
                                                         scheduler=args.scheduler))
        # The RTL build cache stays under the repository's build/ whatever --out is: the
        # Verilator waivers (sim/rtl/verilator.vlt) match only files under build/.
        runs = run_experiments(specs, {k: out / "chunks" / s.name for k, s in specs.items()},
                               jobs=args.jobs, build_root=RTL_BUILD_ROOT, log=log,
                               executor=executor, batch=args.batch)
    for key, spec in specs.items():
        log(f"[{spec.name}] ran {len(runs[key]['ran'])} chunks, reused "
            f"{len(runs[key]['reused'])}, {runs[key]['wall_s']:.1f} s on "
            f"{runs[key]['executor']}")
    return runs


def _variant_runs(args, log, make_specs):
    """Run the specs of each ``--variant`` (``make_specs(variant, controllers)``, customised by
    the command line); yields ``(variant, specs, custom tag, runs, main controller, t0)``, the
    main controller being the one the table reports (the RTL unless ``--controller``)."""
    out = pathlib.Path(args.out)
    if args.controller:
        controllers = (args.controller,)
    else:
        controllers = ("rtl",) if args.no_float else ("rtl", "float")
    for variant in args.variant:
        specs, custom = _customise(make_specs(variant, controllers), args)
        tv = time.monotonic()
        yield variant, specs, custom, _run_specs(specs, out, args, log), controllers[0], tv


def cmd_table4(args, argv, log=print):
    out = pathlib.Path(args.out)
    t0 = time.monotonic()
    runs_of = _variant_runs(args, log, lambda variant, controllers: table4_specs(
        args.n, variant=variant, seed=args.seed, segment_ms=args.segment_ms,
        target_half_mm=args.target_mm, chunk_size=args.chunk_size, controllers=controllers,
        check=args.check))
    for variant, specs, custom, runs, main_c, tv in runs_of:
        res = analyse(specs[main_c], runs[main_c], runs.get("float") if main_c != "float"
                      else None)
        res.update({"table": "table4", "variant": variant, "config": specs[main_c].cfg.to_dict(),
                    "plant": dataclasses.asdict(specs[main_c].plant),
                    "segment_ms": args.segment_ms, "target_half_mm": args.target_mm,
                    "seed": args.seed, "chunk_size": args.chunk_size, "jobs": args.jobs,
                    "wall_s": time.monotonic() - tv,
                    "wall_s_runs": {c: r["wall_s"] for c, r in runs.items()},
                    "chunks_ran": {c: len(r["ran"]) for c, r in runs.items()},
                    "spec_names": {c: sp.name for c, sp in specs.items()},
                    "paper": PAPER_TABLE4, **provenance(argv)})
        res["custom"] = custom
        _write(out / "results" / f"table4_{variant}{custom}{_n_tag(specs[main_c].n)}.json", res)
        if variant == "baseline" and main_c == "rtl" and not custom:
            _write(out / "table4.json", {k: res[k] for k in (
                "n", "n_settled", "settled_fraction", "settling_ms", "ess_um", "true_position",
                "variant", "commit", "command")})
        log(f"table4 {variant}: N = {res['n']}, settled {res['n_settled']}, t_sm "
            f"{_stats_line(res['settling_ms'])} ms")
        for ch, e in enumerate(res["ess_um"]):
            log(f"  e_ss{ch + 1} {_stats_line(e)} um")
    log(f"table4 done in {time.monotonic() - t0:.1f} s")


def cmd_table5(args, argv, log=print):
    out = pathlib.Path(args.out)
    t0 = time.monotonic()
    runs_of = _variant_runs(args, log, lambda variant, controllers: table5_specs(
        args.n, variant=variant, seed=args.seed, impulse=args.impulse,
        target_half_mm=args.target_mm, chunk_size=args.chunk_size, controllers=controllers,
        check=args.check))
    for variant, specs, custom, runs, main_c, tv in runs_of:
        res = {"table": "table5", "variant": variant, "impulse": args.impulse,
               "impulse_noise": IMPULSE if args.impulse else None}
        for which in ("nominal", "perturbed"):
            spec = specs[(which, main_c)]
            a = analyse(spec, runs[(which, main_c)],
                        runs.get((which, "float")) if main_c != "float" else None)
            a["ess_um"] = a["ess_um"][0]
            a["moving_mass_kg"] = spec.plant.moving_mass_kg
            res[which] = a
        res["settling_mean_ratio_perturbed_over_nominal"] = mean_settling_ratio(
            res["nominal"], res["perturbed"])
        res["paper_ratio"] = (PAPER_TABLE5["perturbed"]["settling_ms"]["mean"]
                              / PAPER_TABLE5["nominal"]["settling_ms"]["mean"])
        spec0 = specs[("nominal", main_c)]
        res.update({"config": spec0.cfg.to_dict(), "seed": args.seed, "log_ticks":
                    TABLE5_LOG_TICKS, "target_half_mm": args.target_mm,
                    "chunk_size": args.chunk_size, "jobs": args.jobs,
                    "wall_s": time.monotonic() - tv,
                    "wall_s_runs": {"/".join(c): r["wall_s"] for c, r in runs.items()},
                    "spec_names": {"/".join(c): sp.name for c, sp in specs.items()},
                    "paper": PAPER_TABLE5, **provenance(argv)})
        res["custom"] = custom
        tag = variant + ("_impulse" if args.impulse else "") + custom
        _write(out / "results" / f"table5_{tag}{_n_tag(spec0.n)}.json", res)
        if variant == "baseline" and not args.impulse and main_c == "rtl" and not custom:
            _write(out / "table5.json", {
                **{w: {k: res[w][k] for k in ("n", "n_settled", "settled_fraction",
                                              "settling_ms", "ess_um", "true_position")}
                   for w in ("nominal", "perturbed")},
                "settling_mean_ratio_perturbed_over_nominal":
                    res["settling_mean_ratio_perturbed_over_nominal"],
                "variant": variant, "commit": res["commit"], "command": res["command"]})
        for which in ("nominal", "perturbed"):
            r = res[which]
            log(f"table5 {tag} {which}: N = {r['n']}, settled {r['n_settled']}, t_ss "
                f"{_stats_line(r['settling_ms'])} ms; e_ss {_stats_line(r['ess_um'])} um")
        log(f"  ratio of mean settling times perturbed/nominal: "
            f"{res['settling_mean_ratio_perturbed_over_nominal']}")
    log(f"table5 done in {time.monotonic() - t0:.1f} s")


def _customise(specs, args):
    """``specs`` with the command line's plant options and maneuvers file, and the tag that
    keeps their results (and chunks) apart from the defaults' (``""`` for none)."""
    opts = plant_options(args)
    tag = options_tag(opts)
    out = {}
    for key, spec in specs.items():
        changes = {"plant": apply_plant_options(spec.plant, opts)}
        if args.maneuvers:
            cfg = spec.cfg
            changes["targets_counts"] = tuple(m.targets_counts for m in read_maneuvers(
                args.maneuvers, channels=cfg.channels,
                sensor_gain_counts_per_um=cfg.sensor_gain_counts_per_um, tick_s=cfg.period_s,
                lead_ticks=spec.lead_ticks, spacing_ticks=spec.segment_ticks, timed=False))
        out[key] = dataclasses.replace(spec, **changes)
    if args.maneuvers:
        tag += f"_file-{pathlib.Path(args.maneuvers).stem}"
    if tag:
        out = {k: dataclasses.replace(s, name=s.name + tag) for k, s in out.items()}
    return out, tag


def cmd_robustness(args, argv, log=print):
    out = pathlib.Path(args.out)
    search = {} if args.no_search else {
        "wo": tuple(args.search_wo), "delta_p": tuple(args.search_delta_p),
        "feedforward": tuple(v == "on" for v in args.search_ff)}
    res = run_robustness(
        args.n, out, controller=args.controller or "rtl", frictions_n=tuple(args.frictions),
        masses_kg=tuple(grams_to_kg(m) for m in args.masses_g), search=search,
        payloads_kg=() if args.no_manipulator else tuple(grams_to_kg(p) for p in args.payloads_g),
        plant_options=plant_options(args),
        chunk_size=args.chunk_size, log=log, jobs=args.jobs, executor=args.executor,
        scheduler=args.scheduler, batch=args.batch)
    custom = options_tag(plant_options(args))
    res.update({"table": "robustness", "custom": custom, **provenance(argv)})
    _write(out / "results" / f"robustness{custom}{_n_tag(args.n)}.json", res)
    for fc, c in res["claim"].items():
        log(f"robustness Fc = {fc} N: perturbed/nominal ratio {c['perturbed_ratio']}, claim "
            f"holds for 52.45 g: {c['holds_perturbed']}, for every mass: "
            f"{c['holds_every_mass']}")
    if res["search"]:
        best = res["search"][0]
        log(f"search best: {best['tuning']} holds {best['holds']} ratio {best['ratio']}")
    log(f"robustness done in {res['wall_s']:.1f} s ({res['chunks_ran']} chunks ran, "
        f"{res['trial_ticks']} trial-ticks, {res['executor']})")


# --- margins and tune (sim.experiments.margins, sim.experiments.tune) -----------------------------


def add_margins_arguments(ap):
    """The ``margins`` command's options (the masses are ``--masses-g``)."""
    g = ap.add_argument_group("margins")
    g.add_argument("--preset", choices=tuple(PRESETS), default="experiment",
                   help="margins, tune: the controller (one channel: the Table V rig)")
    g.add_argument("--b-ratios", type=float, nargs="+", default=list(RATIOS),
                   help="margins: ratios of the plant's true b to the controller's b")
    g.add_argument("--map", default=None, metavar="FILE",
                   help="margins: a robustness result to cross-check (default: the largest "
                        "results/robustness[_n<N>].json under --out, if any)")


def _check_margins_args(args):
    """One-line errors (``--name = value ...``) before anything is built."""
    for m in args.masses_g:
        check_real("--masses-g", m, 0.0, 10e3, low_open=True)
    for r in args.b_ratios:
        check_real("--b-ratios", r, 0.01, 100.0)
    if args.map is not None and not pathlib.Path(args.map).is_file():
        raise ValueError(f"--map = {args.map} is not a file")


def cmd_margins(args, argv, log=print):
    _check_margins_args(args)
    out = pathlib.Path(args.out)
    if args.map is not None:
        rob = json.loads(pathlib.Path(args.map).read_text())
    else:
        found = load_results(out)
        runs = [v for k, v in found.items() if k == "robustness" or k.startswith("robustness_n")]
        rob = max(runs, key=lambda v: v["n"]) if runs else None
    cfg = preset(args.preset, channels=1)
    masses = sorted(set(grams_to_kg(m) for m in args.masses_g))
    res = run_margins(out, cfg, masses, tuple(args.b_ratios), robustness=rob, log=log)
    res.update(provenance(argv))
    _write(out / "margins" / "margins.json", res)
    for name, cc in res.get("cross_check", {}).items():
        log(f"cross-check ({name} threshold) with {res['cross_check_source']['command']}: "
            f"{len(cc['misclassified'])} of {len(cc['cells'])} cells misclassified")


def add_tune_arguments(ap):
    """The ``tune`` command's options (with ``--preset``, ``--jobs``, ``--executor``)."""
    g = ap.add_argument_group("tune")
    g.add_argument("--tune-masses-g", type=float, nargs="+",
                   default=[round(m * 1e3, 6) for m in DEFAULT_MASSES_KG],
                   help="tune: moving masses of the range's cells (g; the nominal is added)")
    g.add_argument("--tune-frictions", type=float, nargs="+",
                   default=list(DEFAULT_FRICTIONS_N),
                   help="tune: Coulomb frictions of the range's cells (N)")
    for key, flag in (("wo", "--space-wo"), ("wc", "--space-wc"), ("b", "--space-b"),
                      ("delta_p", "--space-delta-p")):
        g.add_argument(flag, type=float, nargs="+", default=list(DEFAULT_SPACE[key]),
                       help=f"tune: values of {key} to search")
    g.add_argument("--space-ff", choices=("off", "on"), nargs="+", default=["off", "on"],
                   help="tune: feed-forward values to search")
    g.add_argument("--n-float", type=int, default=4,
                   help="tune: float-twin trials per cell on every tuning the margins pass "
                        "(0: rank by the linear loop alone)")
    g.add_argument("--candidates", type=int, default=4,
                   help="tune: tunings simulated after the margin screen")
    g.add_argument("--n-search", type=int, default=8, help="tune: trials per cell, first round")
    g.add_argument("--finalists", type=int, default=2, help="tune: tunings of the second round")
    g.add_argument("--n-final", type=int, default=24,
                   help="tune: trials per cell, second round (0: none)")
    g.add_argument("--confirm-n", type=int, default=200,
                   help="tune: RTL trials per cell of the confirmation (0: none)")
    g.add_argument("--confirm-seed", type=int, default=1005,
                   help="tune: seed of the confirmation (not the search's 5)")
    g.add_argument("--confirm-paper", action=argparse.BooleanOptionalAction, default=True,
                   help="tune: confirm the paper's tuning beside the winner")


def _tune_space(args):
    return {"wo": tuple(args.space_wo), "wc": tuple(args.space_wc), "b": tuple(args.space_b),
            "delta_p": tuple(args.space_delta_p),
            "feedforward": tuple(v == "on" for v in args.space_ff)}


def _check_tune_args(args, base):
    """One-line errors (``--name ...``) before anything runs."""
    for m in args.tune_masses_g:
        check_real("--tune-masses-g", m, 0.0, 10e3, low_open=True)
    for f in args.tune_frictions:
        check_real("--tune-frictions", f, 0.0, 100.0)
    for name, low in (("n_float", 0), ("candidates", 1), ("n_search", 1), ("finalists", 0),
                      ("n_final", 0),
                      ("confirm_n", 0), ("confirm_seed", 0)):
        check_int("--" + name.replace("_", "-"), getattr(args, name), low, 10**9)
    if args.confirm_seed == 5:
        raise ValueError("--confirm-seed = 5 is the search's seed: allowed any other seed "
                         "(a fresh one)")
    for key, values in _tune_space(args).items():
        for v in values:
            try:
                base.replace(**{key: v})
            except (TypeError, ValueError) as exc:
                raise ValueError(f"--space-{key.replace('_', '-')}: {exc}") from None


def cmd_tune(args, argv, log=print):
    base = preset(args.preset, channels=1)
    _check_tune_args(args, base)
    out = pathlib.Path(args.out)
    with contextlib.ExitStack() as stack:
        executor = args.executor
        if executor == "dask":
            executor = stack.enter_context(open_executor("dask", jobs=args.jobs,
                                                         scheduler=args.scheduler))
        res = run_tuner(
            out, base, preset_name=args.preset, space=_tune_space(args),
            masses_kg=tuple(grams_to_kg(m) for m in args.tune_masses_g),
            frictions_n=tuple(args.tune_frictions), n_float=args.n_float,
            candidates=args.candidates,
            n_search=args.n_search, finalists=args.finalists, n_final=args.n_final,
            confirm_n=args.confirm_n, confirm_seed=args.confirm_seed,
            confirm_paper=args.confirm_paper, chunk_size=args.chunk_size, log=log,
            jobs=args.jobs, executor=executor,
            batch=args.batch, build_root=RTL_BUILD_ROOT)
    res.update(provenance(argv))
    _write(out / "results" / f"tune{_n_tag(args.confirm_n)}.json", finite(res))


def _n_tag(n):
    """Results of a run with other than the paper's 200 maneuvers are kept apart."""
    return "" if n == 200 else f"_n{n}"


def _write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=float))
    os.replace(tmp, path)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("command", choices=("table4", "table5", "robustness", "report", "margins",
                                        "tune"))
    ap.add_argument("--n", type=int, default=200, help="maneuvers (trials per plant)")
    ap.add_argument("--jobs", type=int, default=None,
                    help="workers (default: one per core; with --executor dask and no "
                         "--scheduler, a LocalCluster Dask sizes to the machine)")
    ap.add_argument("--executor", choices=EXECUTORS, default="process",
                    help="what runs the chunks: a local process pool or dask.distributed")
    ap.add_argument("--scheduler", default=None,
                    help="with --executor dask: address of an existing scheduler "
                         "(tcp://host:8786)")
    ap.add_argument("--variant", nargs="+", choices=tuple(VARIANTS), default=["baseline"])
    ap.add_argument("--controller", choices=("rtl", "int", "float"), default=None,
                    help="run only this controller (default: the RTL and the float twin)")
    ap.add_argument("--no-float", action="store_true", help="skip the float twin")
    ap.add_argument("--check", action="store_true",
                    help="shadow the RTL with the bit-exact IntModel on every tick")
    ap.add_argument("--seed", type=int, default=None, help="targets and noise seed")
    ap.add_argument("--segment-ms", type=float, default=70.0,
                    help="table4: time from one maneuver's start to the next")
    ap.add_argument("--target-mm", type=float, default=5.5,
                    help="targets lie within +- this of the stroke centre (stroke +-6 mm)")
    ap.add_argument("--chunk-size", type=int, default=10, help="maneuvers per chunk")
    ap.add_argument("--impulse", action="store_true", help="table5: impulse noise on the sensor")
    # 10 chunks per task: Table IV's 20 chunks per controller make one task per core of
    # this 2-core machine; the batched loop and the per-trial loop (--batch 1, the
    # reference) give the same trace hashes (tests/sim/experiments/test_runner.py).
    ap.add_argument("--batch", type=int, default=10,
                    help="chunks per task, run at once in the batched loop (default 10; 1: "
                         "the per-trial loop; results do not depend on it)")
    rob = ap.add_argument_group("robustness")
    rob.add_argument("--frictions", type=float, nargs="+", default=list(FRICTIONS_N),
                     help="Coulomb friction values (N)")
    rob.add_argument("--masses-g", type=float, nargs="+",
                     default=[round(m * 1e3, 6) for m in MASSES_KG],
                     help="moving masses (g; the nominal 24.55 g is added)")
    rob.add_argument("--payloads-g", type=float, nargs="+",
                     default=[p * 1e3 for p in PAYLOADS_KG],
                     help="manipulator payloads (g; Table II's 50 g is added)")
    rob.add_argument("--search-wo", type=float, nargs="+", default=list(SEARCH["wo"]))
    rob.add_argument("--search-delta-p", type=float, nargs="+",
                     default=list(SEARCH["delta_p"]))
    rob.add_argument("--search-ff", choices=("off", "on"), nargs="+", default=["off", "on"])
    rob.add_argument("--no-search", action="store_true", help="leave the tuning search out")
    rob.add_argument("--no-manipulator", action="store_true",
                     help="leave the manipulator grid out")
    ap.add_argument("--maneuvers", default=None, metavar="FILE",
                    help="table4/table5: targets from a JSON file (sim.loop.read_maneuvers; "
                         "no start_ms: --segment-ms times them), instead of drawn ones")
    add_margins_arguments(ap)
    add_tune_arguments(ap)
    add_plant_arguments(ap)
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    ap.add_argument("--no-report", action="store_true", help="do not rewrite report.md")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error(f"--n must be >= 1, got {args.n}")
    if args.jobs is not None and args.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.batch < 1:
        ap.error(f"--batch must be >= 1, got {args.batch}")
    if args.scheduler is not None and args.executor != "dask":
        ap.error(f"--scheduler {args.scheduler} needs --executor dask")
    given = plant_options(args)
    fixed = {"table5": ("--moving-mass-g",),
             "robustness": ("--moving-mass-g", "--payload-g", "--coulomb-n")}
    for flag in fixed.get(args.command, ()):
        if flag in given:
            ap.error(f"{flag}: {args.command} sets it itself (its grid or its two rigs)")
    if args.maneuvers and args.command not in ("table4", "table5"):
        ap.error(f"--maneuvers is for table4 and table5, not {args.command}")
    try:
        if args.command == "table4":
            args.seed = 4 if args.seed is None else args.seed
            cmd_table4(args, argv)
        elif args.command == "table5":
            args.seed = 5 if args.seed is None else args.seed
            cmd_table5(args, argv)
        elif args.command == "margins":
            cmd_margins(args, argv)
        elif args.command == "tune":
            cmd_tune(args, argv)
        elif args.command == "robustness":
            if args.seed is not None:
                ap.error("robustness uses the Table IV / V seeds (4 and 5); --seed is not "
                         "taken")
            cmd_robustness(args, argv)
    except (TypeError, ValueError) as exc:
        if not str(exc).startswith(("--", "maneuvers")):
            raise
        ap.error(str(exc))     # a bad plant option or maneuvers file: usage error, exit 2
    if args.command == "report" or not args.no_report:
        path = write_report(pathlib.Path(args.out), argv=argv)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
