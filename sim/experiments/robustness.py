"""The robustness map: the paper's Table V claim over a grid of plants, and a tuning search.

``python -m sim.experiments robustness [--n N]`` (``make robustness``) runs, with the
controller in the loop (the RTL by default) and one executor for every cell (:mod:`runner`):

- the **single-actuator rig** (Table V's: ``preset("experiment", channels=1)``, 2047 ticks
  logged per trial) over Coulomb friction x moving mass (:data:`FRICTIONS_N` x
  :data:`MASSES_KG`: 0.5x to 3x the nominal 24.55 g, and the perturbed 52.45 g);
- the **tuning search** at :data:`SEARCH_FRICTION_N` (Table I's friction): wo x feed-forward
  x delta_p (:data:`SEARCH`), each tuning on the nominal and the perturbed mass, one call of
  the tuner's evaluation (:func:`sim.experiments.tune.evaluate_cells`, a plain grid);
- the **manipulator** (Table IV's: ``preset("simulation")``, 70 ms per maneuver) over
  payload (:data:`PAYLOADS_KG`) x Coulomb friction, with Table IV's statistics.

Every cell is ``N`` trials with the same targets and the same noise (one seed), so cells
differ only in the plant (or the tuning). Per cell: settled fraction, settling-time and
steady-state-error statistics (the paper's metrics, on the measured signal), and the ratio of
its mean settling time to that of the nominal cell of the same friction (nominal mass 24.55 g;
the manipulator's nominal payload is Table II's 50 g). The paper's claim (section VI) holds
for a friction when the perturbed 52.45 g cell settles every trial, as does the nominal one,
and its ratio is at most :data:`CLAIM_RATIO`.

Outputs: ``<out>/robustness/cells/<cell>.json`` (each cell's summary and its maneuvers),
``<out>/results/robustness[_n<N>].json`` (the map, the search, the claim, wall times), from
which :mod:`sim.experiments.report` draws the heatmaps and writes its robustness section.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

from sim.experiments import tune as _tune
from sim.experiments.cells import (
    CLAIM_RATIO,
    Cell,
    claim_holds,
    grams_tag,
    single_cell,
    single_template,
    summarise_cell,
    with_design_tag,
    with_plant_options,
    with_ratios,
)
from sim.experiments.paper import NOMINAL_MASS_KG, PERTURBED_MASS_KG
from sim.experiments.runner import run_experiments
from sim.experiments.specs import perturbed_mass_kg, table4_specs
from sim.plant import PAYLOAD_TABLE2_KG

__all__ = ["FRICTIONS_N", "MASSES_KG", "PAYLOADS_KG", "SEARCH", "SEARCH_FRICTION_N",
           "CLAIM_RATIO", "Cell", "map_cells", "manipulator_cells",
           "summarise_cell", "run_robustness"]

#: Coulomb friction of the grid (N); Table I assumes 0.5 N.
FRICTIONS_N = (0.0, 0.1, 0.25, 0.5, 1.0)
#: Moving masses of the grid (kg): 0.5x, 1x, 1.5x, 2x and 3x the nominal 24.55 g, and the
#: perturbed rig's 52.45 g (2.14x).
MASSES_KG = tuple(sorted({NOMINAL_MASS_KG * f for f in (0.5, 1.0, 1.5, 2.0, 3.0)}
                         | {PERTURBED_MASS_KG}))
#: Manipulator payloads (kg); Table II's platform carries 50 g.
PAYLOADS_KG = (0.0, 0.05, 0.1, 0.2)
#: The tuning search, at Table I's friction.
SEARCH = {"wo": (850.0, 1700.0, 3400.0), "feedforward": (False, True),
          "delta_p": (15.0, 30.0, 60.0)}
SEARCH_FRICTION_N = 0.5


def map_cells(n, *, frictions_n=FRICTIONS_N, masses_kg=MASSES_KG, seed=5, chunk_size=10,
              controller="rtl", design=None) -> list[Cell]:
    """The single rig over friction x moving mass (the nominal mass is always included;
    ``design``: its controller and plant, default the experiment preset's)."""
    template = single_template(n, seed, chunk_size, controller, design)
    return with_design_tag([single_cell("map", template, fc, m, {}) for fc in frictions_n
                            for m in sorted(set(masses_kg) | {NOMINAL_MASS_KG})], design)


def manipulator_cells(n, *, frictions_n=FRICTIONS_N, payloads_kg=PAYLOADS_KG, seed=4,
                      chunk_size=10, controller="rtl", design=None) -> list[Cell]:
    """The manipulator (Table IV's runs) over payload x friction (Table II's 50 g included;
    ``design``: its controller and plant, default the simulation preset's)."""
    template = table4_specs(n, seed=seed, chunk_size=chunk_size,
                            controllers=(controller,), design=design)[controller]
    cells = []
    for fc in frictions_n:
        for payload in sorted(set(payloads_kg) | {PAYLOAD_TABLE2_KG}):
            plant = dataclasses.replace(template.plant, payload_mass_kg=payload,
                                        coulomb_n=fc)
            spec = dataclasses.replace(
                template, plant=plant,
                name=f"robust_manipulator_fc{fc:g}_p{grams_tag(payload)}_{controller}")
            cells.append(Cell("manipulator", fc, payload, PAYLOAD_TABLE2_KG, {}, spec))
    return with_design_tag(cells, design)


def _is_perturbed(s, perturbed_kg=PERTURBED_MASS_KG):
    return s["mass_kg"] == perturbed_kg


def claim_by_friction(summaries, perturbed_kg=PERTURBED_MASS_KG) -> dict:
    """Per friction of the map: whether the claim holds for the perturbed rig (moving mass
    ``perturbed_kg``), and for every mass of the grid."""
    out = {}
    for fc in sorted({s["friction_n"] for s in summaries}):
        row = [s for s in summaries if s["friction_n"] == fc]
        nominal = next(s for s in row if s["mass_kg"] == s["nominal_mass_kg"])
        pert = [s for s in row if _is_perturbed(s, perturbed_kg)]
        others = [s for s in row if s is not nominal]
        out[f"{fc:g}"] = {
            "friction_n": fc,
            "perturbed_ratio": pert[0]["ratio"] if pert else None,
            "holds_perturbed": claim_holds(nominal, pert[0]) if pert else None,
            "holds_every_mass": all(claim_holds(nominal, s) for s in others) if others else None}
    return out


def search_table(summaries, perturbed_kg=PERTURBED_MASS_KG) -> list[dict]:
    """One row per tuning of the search, best first (see :func:`run_robustness`)."""
    rows = []
    tunings = {json.dumps(s["tuning"], sort_keys=True) for s in summaries}
    for t in sorted(tunings):
        cells = [s for s in summaries if json.dumps(s["tuning"], sort_keys=True) == t]
        nominal = next(s for s in cells if s["mass_kg"] == s["nominal_mass_kg"])
        pert = next(s for s in cells if _is_perturbed(s, perturbed_kg))
        rows.append({"tuning": json.loads(t), "holds": claim_holds(nominal, pert),
                     "ratio": pert["ratio"],
                     "settled_fraction_nominal": nominal["settled_fraction"],
                     "settled_fraction_perturbed": pert["settled_fraction"],
                     "settling_mean_ms_nominal": nominal["settling_ms"]["mean"],
                     "settling_mean_ms_perturbed": pert["settling_ms"]["mean"],
                     "mean_ess_um_nominal": nominal["mean_ess_um"],
                     "mean_ess_um_perturbed": pert["mean_ess_um"]})

    def rank(r):
        # The claim first, then every trial settling, then the ratio closest to 1, then speed.
        worst = min(r["settled_fraction_nominal"], r["settled_fraction_perturbed"])
        ratio = float("inf") if r["ratio"] is None else abs(r["ratio"] - 1.0)
        speed = r["settling_mean_ms_nominal"] or float("inf")
        return (not r["holds"], -worst, ratio, speed)
    return sorted(rows, key=rank)


def run_robustness(n, out, *, controller="rtl", frictions_n=FRICTIONS_N,
                   masses_kg=MASSES_KG, search=None, payloads_kg=PAYLOADS_KG,
                   manipulator_frictions_n=None, chunk_size=10, plant_options=None,
                   design=None, log=print, **run_options) -> dict:
    """Run the map, the search and the manipulator grid; write the cells' JSON; return the
    summary (also what ``results/robustness[_n<N>].json`` holds).

    ``search={}`` or ``payloads_kg=()`` leave the search or the manipulator out;
    ``plant_options`` (:func:`sim.plant.options.plant_options`: noise, gravity, viscous
    friction) apply to every cell, and tag the cells' names;
    ``design`` (:class:`gen.design_file.DesignFile`): a one-channel design is the single rig
    of the map and the search (its perturbed load, ``[plant] perturbed_moving_mass_kg``,
    joins the grid and is the claim's), a three-channel one the manipulator of its grid;
    ``masses_kg=()`` or ``payloads_kg=()`` leave the map or the manipulator grid out;
    ``run_options`` go to :func:`sim.experiments.runner.run_experiments` (executor, jobs,
    batch, ...).
    """
    out = pathlib.Path(out)
    common = {"chunk_size": chunk_size, "controller": controller}
    single = design if design is not None and design.controller.channels == 1 else None
    legs = design if design is not None and design.controller.channels != 1 else None
    perturbed = perturbed_mass_kg(single)
    masses_kg = tuple(sorted(set(masses_kg) | {perturbed})) if masses_kg else ()
    cells = []
    if masses_kg:
        cells += map_cells(n, frictions_n=frictions_n, masses_kg=masses_kg, design=single,
                           **common)
    if payloads_kg:
        cells += manipulator_cells(
            n, frictions_n=frictions_n if manipulator_frictions_n is None
            else manipulator_frictions_n, payloads_kg=payloads_kg, design=legs, **common)
    cells = with_plant_options(cells, plant_options)
    specs = {c.name: c.spec for c in cells}
    if len(specs) != len(cells):
        raise ValueError("two cells of the grid have the same name: repeated grid values?")
    t0 = time.monotonic()
    runs = run_experiments(specs, {k: out / "chunks" / k for k in specs}, log=log,
                           **run_options)
    summaries = with_ratios([summarise_cell(c, runs[c.name]) for c in cells])
    executed = [runs[c.name] for c in cells]
    if masses_kg and (search is None or search):
        # The tuning search is one call of the tuner's evaluation (sim.experiments.tune):
        # every tuning of the grid on the nominal and the perturbed rig at Table I's friction.
        found, search_runs = _tune.evaluate_cells(
            _tune.tunings_of(SEARCH if search is None else search), n, out,
            frictions_n=(SEARCH_FRICTION_N,), masses_kg=(perturbed,), seed=5,
            part="search", plant_options=plant_options, design=single, log=log, **common,
            **run_options)
        summaries += found
        executed += search_runs
    wall = time.monotonic() - t0
    cell_dir = out / "robustness" / "cells"
    cell_dir.mkdir(parents=True, exist_ok=True)
    for s in summaries:
        (cell_dir / f"{s['name']}.json").write_text(json.dumps(s, indent=1))
    compact = [{k: v for k, v in s.items() if k != "maneuvers"} for s in summaries]
    parts = {p: [s for s in compact if s["part"] == p] for p in ("map", "search", "manipulator")}
    return {
        "n": n, "controller": controller, "chunk_size": chunk_size,
        "frictions_n": list(frictions_n),
        "masses_kg": sorted(set(masses_kg) | {NOMINAL_MASS_KG}) if masses_kg else [],
        "nominal_mass_kg": NOMINAL_MASS_KG, "perturbed_mass_kg": perturbed,
        "claim_ratio": CLAIM_RATIO,
        "map": parts["map"], "claim": claim_by_friction(parts["map"], perturbed),
        "search_friction_n": SEARCH_FRICTION_N,
        "search": search_table(parts["search"], perturbed) if parts["search"] else [],
        "manipulator": parts["manipulator"],
        "wall_s": wall, "executor": executed[0]["executor"] if executed else None,
        "chunks_ran": sum(len(r["ran"]) for r in executed),
        "chunks_reused": sum(len(r["reused"]) for r in executed),
        "trial_ticks": sum(r["info"]["ticks"] for x in executed for r in x["chunks"]),
    }
