"""The tuner: a tuning for a range of plants, not for one.

``python -m sim.experiments tune`` (``make tune``) searches wo, wc, ``b``, delta_p and
feed-forward for the tuning of the Table V rig that keeps every cell of a range of moving mass
x Coulomb friction settled (every trial) and within :data:`CLAIM_RATIO` of the nominal-mass
cell of its friction, then has the shortest mean settling time. The search (docs/tuning.md
says why this one and not a plain grid):

1. **Screen** every tuning of the space with the linear loop (:mod:`margins`, no simulation):
   drop those whose loop is not stable with :data:`PRUNE` margins at every mass of the range
   (Coulomb friction is outside the linear loop: the screen is per mass).
2. **Rank** the survivors by the linear loop's own settling of a representative cycloid
   (:func:`linear_settling_ms`): predicted worst ratio to the nominal mass first, then the
   mean predicted settling time; then, with ``n_float`` trials, re-rank them all by the
   float twin in the loop (cheap: the batched float models), which has what the linear loop
   leaves out (Coulomb friction, fal() beyond its linear zone, the supply limit).
3. **Simulate** the ``candidates`` best, and the paper's tuning beside them, with the
   bit-exact integer controller (``controller="int"``: no RTL build per tuning) on every cell
   at ``n_search`` trials, then the ``finalists`` best of those at ``n_final`` trials
   (successive halving: most trials go to the tunings that can still win); the best of the
   last round wins.
4. **Confirm** the winner, and the paper's tuning beside it, with the RTL in the loop at
   ``confirm_n`` trials on a fresh seed (the search's own seed would flatter the winner).

Every simulation is a set of :mod:`cells` run by :func:`sim.experiments.runner.run_experiments`
(process pool or Dask; chunks stored and reused). Outputs under ``<out>/tune/``: ``tune.json``
(every stage), ``best.toml`` (the preset's changes), ``pareto.png``; the result also goes to
``<out>/results/tune[_n<N>].json`` for the report's "tuning" section.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import pathlib
import resource
import time

import numpy as np

from gen import tables as _tables
from gen.config import ConfigError
from gen.design import derive
from sim.experiments.cells import (
    CLAIM_RATIO,
    claim_holds,
    single_cell,
    single_template,
    summarise_cell,
    with_design_tag,
    with_plant_options,
    with_ratios,
)
from sim.experiments.margins import (
    Threshold,
    closed_loop,
    discrete_plant,
    linear_controller,
    linear_plant,
    margins,
    rig_plant_config,
)
from sim.experiments.paper import NOMINAL_MASS_KG, PERTURBED_MASS_KG
from sim.experiments.runner import run_experiments

__all__ = ["DEFAULT_SPACE", "DEFAULT_MASSES_KG", "DEFAULT_FRICTIONS_N", "PRUNE",
           "tunings_of", "screen", "linear_settling_ms", "evaluate", "evaluate_cells",
           "score_tunings", "pareto_front", "cell_holds", "largest_subranges", "run_tuner",
           "toml_snippet", "finite", "CLAIM_RATIO"]

#: The search space: every combination is a tuning (changes to the preset).
DEFAULT_SPACE = {"wo": (1700.0, 2500.0, 3400.0, 5000.0), "wc": (400.0, 525.0, 650.0, 800.0),
                 "b": (0.75e8, 1.1e8, 1.5e8, 2.2e8), "delta_p": (15.0, 30.0, 60.0),
                 "feedforward": (False, True)}
#: The range of Table V's rig the issue asks for: 0.5x to 2.14x the nominal mass ...
DEFAULT_MASSES_KG = (0.5 * NOMINAL_MASS_KG, NOMINAL_MASS_KG, PERTURBED_MASS_KG)
#: ... and friction from none to Table I's 0.5 N.
DEFAULT_FRICTIONS_N = (0.0, 0.5)
#: Margins every mass of the range must have to be simulated at all.
PRUNE = Threshold("prune", 3.0, 15.0)
#: The representative move of the ranking: 3 mm (typical of Table V's +-5.5 mm targets).
RANK_MOVE_UM = 3000.0
#: The paper's settling band (section VI).
BAND_UM = 30.0


def tunings_of(space) -> list[dict]:
    """Every combination of ``space`` (``{field: values}``), as preset changes."""
    keys = sorted(space)
    return [dict(zip(keys, values)) for values in itertools.product(*(space[k] for k in keys))]


def _reference(design, displacement_counts, ticks):
    """The profile's p (counts, from 0) and v (counts/tick) of one move, as
    :class:`gen.model.FloatModel` generates them."""
    tf = design.tf_segment(int(round(abs(displacement_counts)))).tf_ticks
    k = displacement_counts / tf
    p, v = np.zeros(ticks), np.zeros(ticks)
    pos, phase = 0.0, 0.5 / tf
    for j in range(ticks):
        if phase < 1.0:
            v[j] = k * float(_tables.gamma(phase))
            pos += v[j]
            phase += 1.0 / tf
        else:
            pos = float(displacement_counts)
        p[j] = pos
    return p, v


def linear_settling_ms(design, plant_config, *, move_um=RANK_MOVE_UM, ticks=2047):
    """Settling time (ms, into a +-30 um band, kept to the end) of the linear loop's reading
    after a cycloid move of ``move_um``; ``inf`` if it never settles."""
    cfg = design.cfg
    gain = cfg.sensor_gain_counts_per_um
    d = move_um * gain
    cl = closed_loop(discrete_plant(linear_plant(plant_config)), linear_controller(design))
    p, v = _reference(design, d, ticks)
    y = cl.simulate(np.column_stack([p, v]))[:, 0]
    outside = np.nonzero(np.abs(y - d) > BAND_UM * gain)[0]
    if len(outside) == 0:
        return 0.0
    if outside[-1] >= ticks - 1 or not np.all(np.isfinite(y)):
        return math.inf
    return (outside[-1] + 1) * cfg.period_s * 1e3


def screen(base_cfg, tunings, masses_kg, *, threshold=PRUNE, log=print) -> list[dict]:
    """Margins and the linear settling time of every tuning at every mass; one row per tuning
    with ``passes`` (``threshold`` met at every mass) and the ranking key's numbers."""
    rows = []
    t0 = time.monotonic()
    # Feed-forward enters only the reference path: the margins of a tuning with and without it
    # are the same, so they are computed once.
    memo = {}
    for j, tuning in enumerate(tunings):
        try:
            cfg = base_cfg.replace(**tuning)
            design = derive(cfg)
        except ConfigError as exc:      # e.g. an observer the coefficient port cannot hold
            rows.append({"tuning": tuning, "passes": False, "error": str(exc),
                         "predicted_worst_ratio": math.inf,
                         "predicted_mean_settling_ms": math.inf, "masses": []})
            continue
        per_mass = []
        for mass in masses_kg:
            pc = rig_plant_config(cfg, mass)
            key = (cfg.replace(feedforward=False), mass)
            if key not in memo:
                pss = discrete_plant(linear_plant(pc))
                memo[key] = margins(pss, linear_controller(design), cfg.period_s)
            m = memo[key]
            ok = threshold.passes(m)
            per_mass.append({"mass_kg": mass, **m.to_dict(), "passes": ok,
                             "settling_ms": linear_settling_ms(design, pc) if ok else math.inf})
        settle = [r["settling_ms"] for r in per_mass]
        nominal = min(range(len(masses_kg)), key=lambda i: abs(masses_kg[i] - NOMINAL_MASS_KG))
        ratios = [s / settle[nominal] if math.isfinite(s) and settle[nominal] > 0 else math.inf
                  for s in settle]
        rows.append({"tuning": tuning, "passes": all(r["passes"] for r in per_mass),
                     "predicted_worst_ratio": max(ratios),
                     "predicted_mean_settling_ms": float(np.mean(settle)),
                     "masses": per_mass})
        if (j + 1) % 50 == 0:
            log(f"[tune] screened {j + 1}/{len(tunings)} tunings, "
                f"{time.monotonic() - t0:.0f} s")
    return rows


def _rank_screened(row):
    return (row["predicted_worst_ratio"] > CLAIM_RATIO, row["predicted_mean_settling_ms"])


def evaluate(tunings, n, out, **options) -> list[dict]:
    """The cells' summaries of :func:`evaluate_cells`."""
    return evaluate_cells(tunings, n, out, **options)[0]


def evaluate_cells(tunings, n, out, *, frictions_n, masses_kg, seed=5, chunk_size=10,
                   controller="int", part="tune", plant_options=None, design=None, log=print,
                   **run_options):
    """Every tuning on every cell (friction x mass, the nominal mass added), ``n`` trials per
    cell with ``controller``: ``(summaries, runs)``, the cells' summaries with their ratios
    (:mod:`cells`) and the runner's runs, in the cells' order.
    ``plant_options`` (:func:`sim.plant.options.plant_options`) apply to every cell and tag
    its name; ``design`` (:class:`gen.design_file.DesignFile`) is the controller and plant the
    tunings change (default the experiment preset's); ``run_options`` go to
    :func:`sim.experiments.runner.run_experiments`."""
    template = single_template(n, seed, chunk_size, controller, design)
    masses = sorted(set(masses_kg) | {NOMINAL_MASS_KG})
    cells = [single_cell(part, template, fc, m, t)
             for t in tunings for fc in frictions_n for m in masses]
    if seed != 5:
        cells = [dataclasses.replace(c, spec=dataclasses.replace(
            c.spec, name=f"{c.spec.name}_seed{seed}")) for c in cells]
    cells = with_design_tag(with_plant_options(cells, plant_options), design)
    specs = {c.name: c.spec for c in cells}
    if len(specs) != len(cells):
        raise ValueError("two cells have the same name: repeated tunings or grid values?")
    out = pathlib.Path(out)
    runs = run_experiments(specs, {k: out / "chunks" / k for k in specs}, log=log,
                           **run_options)
    return (with_ratios([summarise_cell(c, runs[c.name]) for c in cells]),
            [runs[c.name] for c in cells])


def score_tunings(summaries) -> list[dict]:
    """One row per tuning, best first: ``holds`` (every cell settled every trial and within
    CLAIM_RATIO of its friction's nominal cell), the worst ratio, the mean settling time (mean
    over cells of their means), the lowest settled fraction, and the cells."""
    rows = []
    for key in sorted({json.dumps(s["tuning"], sort_keys=True) for s in summaries}):
        cells = [s for s in summaries if json.dumps(s["tuning"], sort_keys=True) == key]
        nominal = {s["friction_n"]: s for s in cells if s["mass_kg"] == s["nominal_mass_kg"]}
        holds = all(claim_holds(nominal[s["friction_n"]], s) for s in cells)
        ratios = [math.inf if s["ratio"] is None else s["ratio"] for s in cells]
        means = [s["settling_ms"]["mean"] for s in cells]
        rows.append({
            "tuning": json.loads(key), "holds": holds, "worst_ratio": max(ratios),
            "mean_settling_ms": (float(np.mean(means)) if None not in means else math.inf),
            "min_settled_fraction": min(s["settled_fraction"] for s in cells),
            "n": cells[0]["n"],
            "subranges": largest_subranges(cells),
            "cells": [{k: s[k] for k in ("friction_n", "mass_kg", "settled_fraction", "ratio",
                                         "n", "name")} | {"settling_mean_ms":
                                                          s["settling_ms"]["mean"]}
                      for s in cells]})
    return sorted(rows, key=_rank)


def cell_holds(cells) -> dict:
    """``{(friction_n, mass_kg): bool}``: the claim on each cell of one tuning (every trial of
    it and of its friction's nominal cell settled, ratio at most CLAIM_RATIO)."""
    nominal = {c["friction_n"]: c for c in cells if c["mass_kg"] == NOMINAL_MASS_KG}
    return {(c["friction_n"], c["mass_kg"]): bool(
        c["settled_fraction"] == 1.0 and nominal[c["friction_n"]]["settled_fraction"] == 1.0
        and c["ratio"] is not None and c["ratio"] <= CLAIM_RATIO) for c in cells}


def largest_subranges(cells) -> list[dict]:
    """For each friction prefix [0, Fc] of the grid, the widest mass interval around the
    nominal mass on which the claim holds at every friction of the prefix (``None`` once
    the nominal cell itself fails)."""
    holds = cell_holds(cells)
    frictions = sorted({f for f, _ in holds})
    masses = sorted({m for _, m in holds})
    i0 = masses.index(NOMINAL_MASS_KG)
    out = []
    for j, fc in enumerate(frictions):
        def ok(m, prefix=frictions[:j + 1]):
            return all(holds[(f, m)] for f in prefix)
        if not ok(masses[i0]):
            out.append({"friction_max_n": fc, "mass_min_kg": None, "mass_max_kg": None})
            continue
        lo = hi = i0
        while lo > 0 and ok(masses[lo - 1]):
            lo -= 1
        while hi < len(masses) - 1 and ok(masses[hi + 1]):
            hi += 1
        out.append({"friction_max_n": fc, "mass_min_kg": masses[lo], "mass_max_kg": masses[hi]})
    return out


def _rank(r):
    # The claim over the range first, then every trial settling, then the speed.
    return (not r["holds"], -r["min_settled_fraction"], r["mean_settling_ms"], r["worst_ratio"])


def pareto_front(rows) -> list[dict]:
    """The rows no other row beats on both the mean settling time and the worst ratio."""
    def beaten(r):
        return any(o is not r and o["mean_settling_ms"] <= r["mean_settling_ms"]
                   and o["worst_ratio"] <= r["worst_ratio"]
                   and (o["mean_settling_ms"], o["worst_ratio"])
                   != (r["mean_settling_ms"], r["worst_ratio"]) for o in rows)
    return sorted((r for r in rows if not beaten(r) and math.isfinite(r["mean_settling_ms"])),
                  key=lambda r: r["mean_settling_ms"])


def _pareto_figure(path, rows, front):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    finite = [r for r in rows if math.isfinite(r["mean_settling_ms"])
              and math.isfinite(r["worst_ratio"])]
    ax.scatter([r["mean_settling_ms"] for r in finite], [r["worst_ratio"] for r in finite],
               c=["tab:green" if r["holds"] else "tab:gray" for r in finite], s=18)
    ax.plot([r["mean_settling_ms"] for r in front], [r["worst_ratio"] for r in front], "r.-",
            label="Pareto front")
    ax.axhline(CLAIM_RATIO, color="k", lw=0.5, ls="--", label=f"CLAIM_RATIO {CLAIM_RATIO}")
    ax.set_xlabel("mean settling time over the cells (ms)")
    ax.set_ylabel("worst ratio to the nominal cell")
    ax.set_title("Simulated tunings (green: the claim holds on every cell)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def toml_snippet(preset_name, tuning, base_cfg) -> str:
    """The winner as changes to the preset (the design file does not exist yet)."""
    lines = [f"# changes to preset {preset_name!r} (python -m sim.experiments tune)",
             "[controller]"]
    for k in sorted(tuning):
        v = tuning[k]
        if v == getattr(base_cfg, k):
            continue
        lines.append(f"{k} = {str(v).lower() if isinstance(v, bool) else repr(float(v))}")
    return "\n".join(lines) + "\n"


def run_tuner(out, base_cfg, *, preset_name="experiment", space=None, masses_kg=None,
              frictions_n=None, n_float=4, candidates=4, n_search=8, finalists=2,
              n_final=24,
              confirm_n=200, confirm_seed=1005, confirm_paper=True, seed=5, chunk_size=10,
              design=None, log=print,
              **run_options) -> dict:
    """The whole tuner (module docstring); writes ``<out>/tune/`` and returns the result.

    ``design`` (:class:`gen.design_file.DesignFile`, one channel): the simulated cells run its
    plant (``base_cfg`` is then its controller); the linear screen keeps the shipped rig's
    linear model (:func:`sim.experiments.margins.rig_plant_config`)."""
    out = pathlib.Path(out)
    space = DEFAULT_SPACE if space is None else space
    masses = tuple(sorted(set(DEFAULT_MASSES_KG if masses_kg is None else masses_kg)
                          | {NOMINAL_MASS_KG}))
    frictions = tuple(DEFAULT_FRICTIONS_N if frictions_n is None else frictions_n)
    walls, t0 = {}, time.monotonic()
    cpu0, child0 = time.process_time(), _children_cpu_s()
    tunings = tunings_of(space)
    screened = screen(base_cfg, tunings, masses, log=log)
    walls["screen_s"] = time.monotonic() - t0
    survivors = sorted((r for r in screened if r["passes"]), key=_rank_screened)
    log(f"[tune] {len(survivors)} of {len(tunings)} tunings pass the {PRUNE.name} margins "
        f"({PRUNE.gain_margin_db} dB, {PRUNE.phase_margin_deg} deg) at every mass")
    common = {"frictions_n": frictions, "masses_kg": masses, "chunk_size": chunk_size,
              "design": design, "log": log, **run_options}
    stages = []
    chosen = [r["tuning"] for r in survivors[:candidates]]
    if n_float and survivors:
        # The float twin (batched, much faster than the IntModel) on every survivor: it has the
        # friction, fal() and the supply limit that the linear ranking leaves out, and gives the
        # same settled fraction as the RTL on every cell of the map (docs/tuning.md).
        t1 = time.monotonic()
        rows_fl = score_tunings(evaluate([r["tuning"] for r in survivors], n_float, out,
                                         seed=seed, controller="float", **common))
        stages.append({"n": n_float, "controller": "float", "rows": rows_fl})
        walls["float_s"] = time.monotonic() - t1
        chosen = [r["tuning"] for r in rows_fl][:candidates]
    common["controller"] = "int"
    t1 = time.monotonic()
    rows = score_tunings(evaluate([{}] + [t for t in chosen if t], n_search, out, seed=seed,
                                  **common))
    stages.append({"n": n_search, "controller": "int", "rows": rows})
    walls["search_s"] = time.monotonic() - t1
    # The finalists are the best of the first round, the paper's tuning among them if it ranks.
    final = [r["tuning"] for r in rows][:finalists]
    if n_final > n_search and final:
        t1 = time.monotonic()
        rows_f = score_tunings(evaluate(final, n_final, out, seed=seed, **common))
        stages.append({"n": n_final, "controller": "int", "rows": rows_f})
        walls["final_s"] = time.monotonic() - t1
    best = stages[-1]["rows"][0]
    # Every simulated tuning at its last round (the IntModel's before the float twin's).
    seen, simulated = set(), []
    for st in reversed(stages):
        for r in st["rows"]:
            key = json.dumps(r["tuning"], sort_keys=True)
            if key not in seen:
                seen.add(key)
                simulated.append(r)
    front = pareto_front(simulated)
    res = {"preset": preset_name, "space": {k: list(v) for k, v in space.items()},
           "masses_kg": list(masses), "frictions_n": list(frictions),
           "claim_ratio": CLAIM_RATIO, "prune": dataclasses.asdict(PRUNE), "seed": seed,
           "n_tunings": len(tunings), "n_pass_screen": len(survivors),
           "screened": screened, "stages": stages, "best": best, "pareto": front}
    confirm = None
    if confirm_n:
        t1 = time.monotonic()
        confirm_opts = {**common, "controller": "rtl"}
        both = ([{}] if confirm_paper or not best["tuning"] else []) + (
            [best["tuning"]] if best["tuning"] else [])
        rows_c = score_tunings(evaluate(both, confirm_n, out, seed=confirm_seed,
                                        **confirm_opts))
        confirm = {"n": confirm_n, "seed": confirm_seed, "controller": "rtl", "rows": rows_c}
        walls["confirm_s"] = time.monotonic() - t1
    res["confirm"] = confirm
    walls["total_s"] = time.monotonic() - t0
    walls["client_cpu_s"] = time.process_time() - cpu0
    # The workers' CPU: a process pool's workers are this process's children, reaped when the
    # pool closes (a Dask cluster's are not, and are not counted).
    walls["workers_cpu_s"] = _children_cpu_s() - child0
    res["wall"] = walls
    d = out / "tune"
    d.mkdir(parents=True, exist_ok=True)
    (d / "best.toml").write_text(toml_snippet(preset_name, best["tuning"], base_cfg))
    _pareto_figure(d / "pareto.png", simulated, front)
    (d / "tune.json").write_text(json.dumps(finite(res), indent=1, default=float))
    log(f"[tune] best {best['tuning']}: holds {best['holds']}, worst ratio "
        f"{best['worst_ratio']:.3f}, mean settling {best['mean_settling_ms']:.2f} ms "
        f"(int, N = {best['n']})")
    if confirm:
        for r in confirm["rows"]:
            log(f"[tune] confirm (RTL, N = {confirm_n}, seed {confirm_seed}) "
                f"{r['tuning'] or 'paper'}: holds {r['holds']}, worst ratio "
                f"{r['worst_ratio']:.3f}, mean settling {r['mean_settling_ms']:.2f} ms")
    return res


def _children_cpu_s():
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def finite(obj):
    """``obj`` with every non-finite float replaced by ``None`` (JSON has no infinity)."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj
