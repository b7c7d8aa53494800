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
import socket
import sys
import time

from gen import cli, design_file
from sim.experiments.analysis import analyse, mean_settling_ratio
from sim.experiments.margins import RATIOS, run_margins
from sim.experiments.paper import PAPER_TABLE4, PAPER_TABLE5, TABLE5_LOG_TICKS
from sim.experiments.report import load_results, write_report
from sim.experiments.robustness import FRICTIONS_N, MASSES_KG, PAYLOADS_KG, SEARCH, run_robustness
from sim.experiments.runner import EXECUTORS, RTL_BUILD_ROOT, open_executor, run_experiments
from sim.experiments.specs import (
    IMPULSE,
    VARIANTS,
    perturbed_mass_kg,
    table4_specs,
    table5_specs,
)
from sim.experiments.tune import (
    DEFAULT_FRICTIONS_N,
    DEFAULT_MASSES_KG,
    DEFAULT_SPACE,
    finite,
    run_tuner,
)
from sim.loop import read_maneuvers
from sim.plant import (
    PlantConfig,
    add_plant_arguments,
    apply_plant_options,
    grams_to_kg,
    options_tag,
    plant_options,
)
from sim.rtl import REPO

__all__ = ["main", "build_parser", "DEFAULT_OUT", "RTL_BUILD_ROOT", "provenance", "PROG"]

PROG = "python -m sim.experiments"

DEFAULT_OUT = REPO / "build" / "experiments"


# --- provenance ---------------------------------------------------------------------------------


def provenance(argv):
    """:func:`gen.cli.provenance` of this program's ``argv``."""
    return cli.provenance(argv, PROG)


def _provenance(args, argv):
    """The provenance taken when the command started (:func:`main`), else now."""
    return getattr(args, "provenance", None) or provenance(argv)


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


def _table4_specs(args):
    return lambda variant, controllers: table4_specs(
        args.n, variant=variant, seed=args.seed, segment_ms=args.segment_ms,
        target_half_mm=args.target_mm, chunk_size=args.chunk_size, controllers=controllers,
        check=args.check, design=_design(args))


def _design(args):
    """The design of ``--design``/``--preset`` (``None``: the command's own preset; margins
    and tune: a preset's controller on one channel, the Table V rig)."""
    if args.command in ("margins", "tune") and args.design is None:
        # as before the design file: a preset's controller on the single rig
        name = args.preset or "experiment"
        design = design_file.preset(name, channels=1)
        return design if name == "experiment" else design.replace(
            source=f"{design.source} on one channel")
    design = design_file.resolve_design(args)
    if args.command in ("margins", "tune") and design.controller.channels != 1:
        raise cli.UsageError(f"--design {design.source}: [controller] channels = "
                             f"{design.controller.channels}: {args.command} is of the Table V "
                             f"rig: allowed 1 channel")
    return design


def _design_tag(design, preset_name):
    """``_design-<hash>`` for a design other than the command's own preset (its results and
    chunks are kept apart from the paper's), ``""`` for none or that preset."""
    if design is None:
        return ""
    own = design_file.preset(preset_name)
    if design.hash == own.hash and design.plant == own.plant:
        return ""
    return f"_design-{design.hash}"


def _check_design_plant(design):
    """The design's plant built once (nothing runs), so a user's MJCF that is missing or
    names a wrong part is one usage line naming the file, before anything is built."""
    if design is not None:
        with cli.usage_errors(f"--design {design.source}"):
            PlantConfig.for_design(design)


def _table5_specs(args):
    return lambda variant, controllers: table5_specs(
        args.n, variant=variant, seed=args.seed, impulse=args.impulse,
        target_half_mm=args.target_mm, chunk_size=args.chunk_size, controllers=controllers,
        check=args.check, design=_design(args))


def _check_specs(args):
    """Make every spec the command will run (nothing runs): the configurations check the plant
    options and the maneuvers file, raising ``ValueError`` naming the option."""
    if args.command == "robustness":
        design = _design(args)
        _check_design_plant(design)
        if design is not None:
            plant = PlantConfig.for_design(design)
            apply_plant_options(plant, plant_options(args))
            return
        for model in ("single",) + (() if args.no_manipulator else ("manipulator",)):
            apply_plant_options(PlantConfig(model=model), plant_options(args))
        return
    _check_design_plant(_design(args))
    make = _table4_specs(args) if args.command == "table4" else _table5_specs(args)
    for variant in args.variant:
        _customise(make(variant, ("rtl",)), args)


def cmd_table4(args, argv, log=print):
    out = pathlib.Path(args.out)
    t0 = time.monotonic()
    runs_of = _variant_runs(args, log, _table4_specs(args))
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
                    "paper": PAPER_TABLE4, **_provenance(args, argv)})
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
    runs_of = _variant_runs(args, log, _table5_specs(args))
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
        res["perturbed_moving_mass_kg"] = res["perturbed"]["moving_mass_kg"]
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
                    "paper": PAPER_TABLE5, **_provenance(args, argv)})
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
    tag = options_tag(opts) + _design_tag(_design(args), "simulation" if args.command == "table4"
                                          else "experiment")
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
    design = _design(args)
    single = design is None or design.controller.channels == 1
    if design is not None:
        log(f"robustness of {design.source} (design hash {design.hash}): "
            + ("the map and the search on its rig; the manipulator grid is another design's"
               if single else "the manipulator grid on its plant; the map and the search are "
               "of the one-channel rig"))
    manipulator = not args.no_manipulator and (design is None or not single)
    res = run_robustness(
        args.n, out, controller=args.controller or "rtl", frictions_n=tuple(args.frictions),
        masses_kg=tuple(grams_to_kg(m) for m in args.masses_g) if single else (),
        search=search,
        payloads_kg=tuple(grams_to_kg(p) for p in args.payloads_g) if manipulator else (),
        plant_options=plant_options(args), design=design,
        chunk_size=args.chunk_size, log=log, jobs=args.jobs, executor=args.executor,
        scheduler=args.scheduler, batch=args.batch)
    # any design: its map (or grid) leaves the other rig's part out, so it is kept apart
    custom = options_tag(plant_options(args)) + ("" if design is None
                                                 else f"_design-{design.hash}")
    res.update({"table": "robustness", "custom": custom, **_provenance(args, argv)})
    _write(out / "results" / f"robustness{custom}{_n_tag(args.n)}.json", res)
    for fc, c in res["claim"].items():
        log(f"robustness Fc = {fc} N: perturbed/nominal ratio {c['perturbed_ratio']}, claim "
            f"holds for {res['perturbed_mass_kg'] * 1e3:g} g: {c['holds_perturbed']}, for "
            f"every mass: "
            f"{c['holds_every_mass']}")
    if res["search"]:
        best = res["search"][0]
        log(f"search best: {best['tuning']} holds {best['holds']} ratio {best['ratio']}")
    log(f"robustness done in {res['wall_s']:.1f} s ({res['chunks_ran']} chunks ran, "
        f"{res['trial_ticks']} trial-ticks, {res['executor']})")


# --- margins and tune (sim.experiments.margins, sim.experiments.tune) -----------------------------


def add_margins_arguments(ap):
    """The ``margins`` command's options."""
    design_file.add_design_arguments(ap, default_preset="experiment")
    ap.add_argument("--masses-g", type=cli.real_range(0.0, 10e3, low_open=True), nargs="+",
                    default=[round(m * 1e3, 6) for m in MASSES_KG],
                    help="moving masses (g; the nominal 24.55 g is added)")
    ap.add_argument("--b-ratios", type=cli.real_range(0.01, 100.0), nargs="+",
                    default=list(RATIOS),
                    help="ratios of the plant's true b to the controller's b")
    ap.add_argument("--map", default=None, metavar="FILE",
                    type=cli.existing_file(".json", json_file=True),
                    help="a robustness result to cross-check (default: the largest "
                         "results/robustness[_n<N>].json under --out, if any)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), type=cli.output_dir())


def cmd_margins(args, argv, log=print):
    out = pathlib.Path(args.out)
    if args.map is not None:
        rob = json.loads(pathlib.Path(args.map).read_text())
    else:
        found = load_results(out)
        runs = [v for k, v in found.items() if k == "robustness" or k.startswith("robustness_n")]
        rob = max(runs, key=lambda v: v["n"]) if runs else None
    design = _design(args)
    cfg = design.controller
    # a design's own perturbed load joins the masses (the paper's is among the defaults)
    masses = sorted(set(grams_to_kg(m) for m in args.masses_g)
                    | ({perturbed_mass_kg(design)} if args.design else set()))
    res = run_margins(out, cfg, masses, tuple(args.b_ratios), robustness=rob, log=log)
    res.update(_provenance(args, argv))
    _write(out / "margins" / "margins.json", res)
    for name, cc in res.get("cross_check", {}).items():
        log(f"cross-check ({name} threshold) with {res['cross_check_source']['command']}: "
            f"{len(cc['misclassified'])} of {len(cc['cells'])} cells misclassified")


def add_tune_arguments(ap):
    """The ``tune`` command's options."""
    real, count = cli.real_range, cli.int_range
    design_file.add_design_arguments(ap, default_preset="experiment")
    ap.add_argument("--write-design", metavar="FILE", default=None, type=cli.pattern(
        r".*\.toml", "a file path ending in .toml", "best.toml"),
                    help="write the winner as a complete design file (default "
                         "<out>/tune/design.toml)")
    ap.add_argument("--tune-masses-g", type=real(0.0, 10e3, low_open=True), nargs="+",
                    default=[round(m * 1e3, 6) for m in DEFAULT_MASSES_KG],
                    help="moving masses of the range's cells (g; the nominal is added)")
    ap.add_argument("--tune-frictions", type=real(0.0, 100.0), nargs="+",
                    default=list(DEFAULT_FRICTIONS_N),
                    help="Coulomb frictions of the range's cells (N)")
    for key, flag in (("wo", "--space-wo"), ("wc", "--space-wc"), ("b", "--space-b"),
                      ("delta_p", "--space-delta-p")):
        ap.add_argument(flag, type=real(0.0, 1e12, low_open=True, note=(
            "each value is also checked by gen.config")), nargs="+",
                        default=list(DEFAULT_SPACE[key]), help=f"values of {key} to search")
    ap.add_argument("--space-ff", type=cli.choice("off", "on"), nargs="+",
                    default=["off", "on"], help="feed-forward values to search")
    bound = "a bound against a typo starting a days-long run"
    ap.add_argument("--n-float", type=count(0, 100_000, note=bound), default=4,
                    help="float-twin trials per cell on every tuning the margins pass "
                         "(0: rank by the linear loop alone)")
    ap.add_argument("--candidates", type=count(1, 10_000, note=bound), default=4,
                    help="tunings simulated after the margin screen")
    ap.add_argument("--n-search", type=count(1, 100_000, note=bound), default=8,
                    help="trials per cell, first round")
    ap.add_argument("--finalists", type=count(0, 10_000, note=bound), default=2,
                    help="tunings of the second round")
    ap.add_argument("--n-final", type=count(0, 100_000, note=bound), default=24,
                    help="trials per cell, second round (0: none)")
    ap.add_argument("--confirm-n", type=count(0, 100_000, note=bound), default=200,
                    help="RTL trials per cell of the confirmation (0: none)")
    ap.add_argument("--confirm-seed", type=count(0, 2**63 - 1), default=1005,
                    help="seed of the confirmation (not the search's 5)")
    ap.add_argument("--confirm-paper", action=argparse.BooleanOptionalAction, default=True,
                    help="confirm the paper's tuning beside the winner")
    ap.add_argument("--jobs", type=count(1, 1024), default=None,
                    help="workers (default: one per core)")
    ap.add_argument("--executor", type=cli.choice(*EXECUTORS), default="process",
                    help="what runs the chunks: a local process pool or dask.distributed")
    ap.add_argument("--scheduler", default=None, type=cli.pattern(
        r"((tcp|tls)://)?[^\s:/]+:\d{1,5}", "a Dask scheduler address",
        "tcp://127.0.0.1:8786"), help="with --executor dask: address of an existing scheduler")
    ap.add_argument("--connect-timeout-s", type=real(0.1, 600.0), default=10.0,
                    help="--scheduler: how long to try to reach it")
    ap.add_argument("--chunk-size", type=count(1, 10_000), default=10,
                    help="maneuvers per chunk")
    ap.add_argument("--batch", type=count(1, 1000), default=10,
                    help="chunks per task, run at once in the batched loop")
    ap.add_argument("--out", default=str(DEFAULT_OUT), type=cli.output_dir())
    ap.add_argument("--no-report", action="store_true", help="do not rewrite report.md")


def _tune_space(args):
    return {"wo": tuple(args.space_wo), "wc": tuple(args.space_wc), "b": tuple(args.space_b),
            "delta_p": tuple(args.space_delta_p),
            "feedforward": tuple(v == "on" for v in args.space_ff)}


def _check_tune_args(args, base):
    """Checks across options before anything runs (each value's range is its type's)."""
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
    """``tune``, its options checked by :func:`_check_tune_args` first (in ``_main``); the
    winner goes to ``--write-design`` as a complete design file (:func:`gen.design_file.dump`
    of the design with the winner's controller)."""
    design = _design(args)
    base = design.controller
    out = pathlib.Path(args.out)
    with contextlib.ExitStack() as stack:
        executor = args.executor
        if executor == "dask":
            executor = stack.enter_context(open_executor("dask", jobs=args.jobs,
                                                         scheduler=args.scheduler))
        res = run_tuner(
            out, base, preset_name=args.preset or "experiment", space=_tune_space(args),
            masses_kg=tuple(sorted({grams_to_kg(m) for m in args.tune_masses_g}
                                   | ({perturbed_mass_kg(design)} if args.design else set()))),
            frictions_n=tuple(args.tune_frictions), n_float=args.n_float,
            candidates=args.candidates,
            n_search=args.n_search, finalists=args.finalists, n_final=args.n_final,
            confirm_n=args.confirm_n, confirm_seed=args.confirm_seed,
            confirm_paper=args.confirm_paper, chunk_size=args.chunk_size, log=log,
            jobs=args.jobs, executor=executor,
            batch=args.batch, build_root=RTL_BUILD_ROOT,
            design=design if args.design is not None else None)
    best = design.replace(controller=base.replace(**res["best"]["tuning"]),
                          source=f"the tuner's winner on {design.source}")
    path = design_file.dump(best, args.write_design or out / "tune" / "design.toml")
    res["best_design"] = {"path": str(path), **best.describe()}
    log(f"[tune] wrote {path} (design hash {best.hash})")
    res.update(_provenance(args, argv))
    tag = "" if args.design is None else f"_design-{design.hash}"
    _write(out / "results" / f"tune{tag}{_n_tag(args.confirm_n)}.json", finite(res))


def _n_tag(n):
    """Results of a run with other than the paper's 200 maneuvers are kept apart."""
    return "" if n == 200 else f"_n{n}"


def _write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=float))
    os.replace(tmp, path)


def _add_run_options(ap, *, exclude_plant=()):
    """The options of every command that runs experiments."""
    ap.add_argument("--n", type=cli.int_range(1, 100_000, note=(
        "the paper's tables have 200; a bound against a typo starting a days-long run")),
                    default=200, help="maneuvers (trials per plant)")
    ap.add_argument("--jobs", type=cli.int_range(1, 1024), default=None,
                    help="workers (default: one per core; with --executor dask and no "
                         "--scheduler, a LocalCluster Dask sizes to the machine)")
    ap.add_argument("--executor", type=cli.choice(*EXECUTORS), default="process",
                    help="what runs the chunks: a local process pool or dask.distributed")
    ap.add_argument("--scheduler", default=None, type=cli.pattern(
        r"((tcp|tls)://)?[^\s:/]+:\d{1,5}", "a Dask scheduler address",
        "tcp://127.0.0.1:8786"), help="with --executor dask: address of an existing scheduler")
    ap.add_argument("--connect-timeout-s", type=cli.real_range(0.1, 600.0), default=10.0,
                    help="--scheduler: how long to try to reach it")
    ap.add_argument("--controller", type=cli.choice("rtl", "int", "float"), default=None,
                    help="run only this controller (default: the RTL and the float twin)")
    ap.add_argument("--check", action="store_true",
                    help="shadow the RTL with the bit-exact IntModel on every tick")
    ap.add_argument("--chunk-size", type=cli.int_range(1, 10_000), default=10,
                    help="maneuvers per chunk")
    # 10 chunks per task: Table IV's 20 chunks per controller make one task per core of
    # this 2-core machine; the batched loop and the per-trial loop (--batch 1, the
    # reference) give the same trace hashes (tests/sim/experiments/test_runner.py).
    ap.add_argument("--batch", type=cli.int_range(1, 1000), default=10,
                    help="chunks per task, run at once in the batched loop (1: the per-trial "
                         "loop; results do not depend on it)")
    add_plant_arguments(ap, exclude=exclude_plant)
    ap.add_argument("--out", default=str(DEFAULT_OUT), type=cli.output_dir())
    ap.add_argument("--no-report", action="store_true", help="do not rewrite report.md")


def _add_table_options(ap, table):
    """The options of table4 and table5."""
    design_file.add_design_arguments(ap, default_preset=None)
    ap.add_argument("--variant", nargs="+", type=cli.choice(*VARIANTS), default=["baseline"])
    ap.add_argument("--no-float", action="store_true", help="skip the float twin")
    ap.add_argument("--seed", type=cli.int_range(0, 2**63 - 1), default=4 if table == 4 else 5,
                    help="targets and noise seed")
    ap.add_argument("--target-mm", type=cli.real_range(0.0, 6.0, low_open=True, note=(
        "the stroke is +-6 mm")), default=5.5,
                    help="targets lie within +- this of the stroke centre")
    ap.add_argument("--maneuvers", default=None, metavar="FILE",
                    type=cli.existing_file(".json", json_file=True),
                    help="targets from a JSON file (sim.loop.read_maneuvers; no start_ms: "
                         "the segments time them), instead of drawn ones")


def build_parser():
    tick_ms = 48e-3
    ap = cli.Parser(prog=PROG, description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    t4 = sub.add_parser("table4", help="Table IV: the manipulator, --n maneuvers",
                        description="Table IV: a Monte-Carlo run of --n maneuvers of the "
                                    "MuJoCo manipulator with the RTL in the loop.")
    _add_table_options(t4, 4)
    t4.add_argument("--segment-ms", type=cli.real_range(10 * tick_ms, 10e3, note=(
        "at least ten ticks; at most 10 s, a bound against a typo")), default=70.0,
                    help="time from one maneuver's start to the next")
    _add_run_options(t4)
    t5 = sub.add_parser("table5", help="Table V: the single rig, nominal and heavy mass",
                        description="Table V: the single voice-coil rig with the nominal and "
                                    "the 52.45 g moving mass, without retuning.")
    _add_table_options(t5, 5)
    t5.add_argument("--impulse", action="store_true", help="impulse noise on the sensor")
    # The two rigs' masses are the table's own.
    _add_run_options(t5, exclude_plant=("--moving-mass-g",))
    rob = sub.add_parser("robustness", help="the robustness map over friction and mass",
                         description="The robustness map: the Table V rig over a grid of "
                                     "Coulomb friction and moving mass, a tuning search and "
                                     "the manipulator over payloads.")
    real = cli.real_range
    design_file.add_design_arguments(rob, default_preset=None)
    rob.add_argument("--frictions", type=real(0.0, 100.0), nargs="+",
                     default=list(FRICTIONS_N), help="Coulomb friction values (N)")
    rob.add_argument("--masses-g", type=real(0.0, 10e3, low_open=True), nargs="+",
                     default=[round(m * 1e3, 6) for m in MASSES_KG],
                     help="moving masses (g; the nominal 24.55 g is added)")
    rob.add_argument("--payloads-g", type=real(0.0, 10e3), nargs="+",
                     default=[p * 1e3 for p in PAYLOADS_KG],
                     help="manipulator payloads (g; Table II's 50 g is added)")
    rob.add_argument("--search-wo", type=real(0.0, 1e6, low_open=True, note="gen.config"),
                     nargs="+", default=list(SEARCH["wo"]), help="observer bandwidths, rad/s")
    rob.add_argument("--search-delta-p", type=real(0.0, 2**20, low_open=True,
                                                   note="within the fal() table's range"),
                     nargs="+", default=list(SEARCH["delta_p"]),
                     help="position fal() deltas, counts")
    rob.add_argument("--search-ff", type=cli.choice("off", "on"), nargs="+",
                     default=["off", "on"], help="reference feed-forward in the search")
    rob.add_argument("--no-search", action="store_true", help="leave the tuning search out")
    rob.add_argument("--no-manipulator", action="store_true",
                     help="leave the manipulator grid out")
    # The grid sets these itself.
    _add_run_options(rob, exclude_plant=("--moving-mass-g", "--payload-g", "--coulomb-n"))
    mar = sub.add_parser("margins", help="the loop's margins as built, over b ratio and mass",
                         description="The linear loop's gain and phase margins, sensitivity "
                                     "peak and bandwidth as built, cross-checked with the "
                                     "robustness map.")
    add_margins_arguments(mar)
    mar.add_argument("--no-report", action="store_true", help="do not rewrite report.md")
    tun = sub.add_parser("tune", help="a tuning for a range of plants",
                         description="Search wo, wc, b, delta_p and feed-forward for the "
                                     "tuning that holds the Table V claim over a mass x "
                                     "friction range; confirm it on the RTL.")
    add_tune_arguments(tun)
    rep = sub.add_parser("report", help="write report.md from the results there are",
                         description="Write report.md with figures from whatever results exist.")
    rep.add_argument("--out", default=str(DEFAULT_OUT), type=cli.output_dir())
    return ap


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    return cli.run(build_parser(), lambda args: _main(args, argv), argv)


def _probe_scheduler(address, timeout_s):
    """:class:`gen.cli.UserError` unless something listens at the scheduler's address, so an
    unreachable one fails in ``timeout_s``, before anything is built."""
    host, _, port = address.split("://")[-1].rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise cli.UserError(f"--scheduler {address}: cannot reach it ({exc}); start one "
                            f"(dask scheduler, then dask worker {address}) or check the "
                            f"address, or drop --scheduler for a local cluster") from exc


def _main(args, argv):
    args.provenance = provenance(argv)      # the sources as the run starts
    design = None if args.command == "report" else _design(args)
    if design is not None:
        args.provenance["design"] = design.describe()
    _check_design_plant(design)
    if args.command == "report":
        print(f"wrote {write_report(pathlib.Path(args.out), argv=argv)}")
        return 0
    if args.command == "margins":
        cmd_margins(args, argv)
        return _maybe_report(args, argv)
    if getattr(args, "scheduler", None) is not None:
        if args.executor != "dask":
            raise cli.UsageError(f"--scheduler {args.scheduler}: it needs --executor dask")
        _probe_scheduler(args.scheduler, args.connect_timeout_s)
    if args.command == "tune":
        with cli.usage_errors(None):
            _check_tune_args(args, design.controller)
        cmd_tune(args, argv)
        return _maybe_report(args, argv)
    # A plant option the configuration refuses, or a bad maneuvers file: exit 2 before any run.
    with cli.usage_errors(None):
        _check_specs(args)
    if args.command == "table4":
        cmd_table4(args, argv)
    elif args.command == "table5":
        cmd_table5(args, argv)
    else:
        cmd_robustness(args, argv)
    return _maybe_report(args, argv)


def _maybe_report(args, argv):
    if not args.no_report:
        path = write_report(pathlib.Path(args.out), argv=argv)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
