"""Cells of the single-rig grids: a plant (moving mass, Coulomb friction) and a tuning, the
spec that runs them, and their scored summaries. The robustness map (:mod:`robustness`) and
the tuner (:mod:`tune`) both build and score their cells here.
"""

from __future__ import annotations

import dataclasses
import json

from sim.experiments.analysis import score_records, table_summary
from sim.experiments.paper import NOMINAL_MASS_KG
from sim.experiments.runner import ExperimentSpec
from sim.experiments.specs import table5_specs
from sim.plant import apply_plant_options, options_tag

__all__ = ["CLAIM_RATIO", "Cell", "single_template", "single_cell", "tuning_tag",
           "summarise_cell", "with_ratios", "claim_holds", "grams_tag", "with_plant_options",
           "with_design_tag"]

#: The paper's robustness claim: perturbed / nominal mean settling time at most this.
CLAIM_RATIO = 1.1


@dataclasses.dataclass(frozen=True)
class Cell:
    """One cell of the map: a plant (and tuning) and the spec that runs it.

    Members
    -------
    part : str
        ``"map"`` (single rig), ``"search"`` (single rig, other tuning) or ``"manipulator"``.
    friction_n : float
        Coulomb friction of every slider.
    mass_kg : float
        Moving mass (single rig) or payload (manipulator).
    nominal_mass_kg : float
        The mass of the reference cell its ratio is taken to.
    tuning : dict
        Changes to the preset (empty: the paper's tuning).
    spec : ExperimentSpec
    """

    part: str
    friction_n: float
    mass_kg: float
    nominal_mass_kg: float
    tuning: dict
    spec: ExperimentSpec

    @property
    def name(self) -> str:
        return self.spec.name


def grams_tag(kg):
    return f"{kg * 1e3:.2f}g"


def tuning_tag(tuning):
    return "_".join(f"{k}{int(v) if isinstance(v, bool) else f'{v:g}'}"
                    for k, v in sorted(tuning.items())) or "paper"


def single_cell(part, template, friction_n, mass_kg, tuning):
    plant = dataclasses.replace(template.plant, moving_mass_kg=mass_kg,
                                coulomb_n=friction_n)
    cfg = template.cfg.replace(**tuning) if tuning else template.cfg
    name = (f"robust_{part}_{tuning_tag(tuning)}_fc{friction_n:g}_m{grams_tag(mass_kg)}_"
            f"{template.controller}")
    spec = dataclasses.replace(template, name=name, cfg=cfg, plant=plant)
    return Cell(part, friction_n, mass_kg, NOMINAL_MASS_KG, dict(tuning), spec)


def single_template(n, seed, chunk_size, controller, design=None):
    """The nominal Table V spec every single-rig cell starts from (``design``: a design's
    controller and plant, :func:`sim.experiments.specs.table5_specs`)."""
    return table5_specs(n, seed=seed, chunk_size=chunk_size, controllers=(controller,),
                        design=design)[("nominal", controller)]


def summarise_cell(cell: Cell, run) -> dict:
    """The cell's Table IV/V statistics (measured signal) and its maneuvers."""
    scored = score_records(run["chunks"], cell.spec.cfg, "meas")
    summary = table_summary(scored)
    return {"name": cell.name, "part": cell.part, "friction_n": cell.friction_n,
            "mass_kg": cell.mass_kg, "nominal_mass_kg": cell.nominal_mass_kg,
            "tuning": cell.tuning, "controller": cell.spec.controller, **summary,
            "mean_ess_um": (None if summary["ess_um"][0]["mean"] is None else
                            sum(e["mean"] for e in summary["ess_um"]) / len(summary["ess_um"])),
            "loop_wall_s_sum": sum(r["info"]["wall_s"] for r in run["chunks"]),
            "maneuvers": [{"index": m["index"], "settled": m["settled"],
                           "settling_ms": m["settling_ms"], "ess_um": m["ess_um"]}
                          for m in scored]}


def with_ratios(summaries):
    """Add ``ratio`` (mean settling over the nominal cell's of the same part, friction and
    tuning) to every summary."""
    ref = {}
    for s in summaries:
        if s["mass_kg"] == s["nominal_mass_kg"]:
            ref[(s["part"], s["friction_n"], json.dumps(s["tuning"], sort_keys=True))] = s
    for s in summaries:
        r = ref.get((s["part"], s["friction_n"], json.dumps(s["tuning"], sort_keys=True)))
        a = s["settling_ms"]["mean"]
        b = None if r is None else r["settling_ms"]["mean"]
        s["ratio"] = None if a is None or b is None else a / b
    return summaries


def claim_holds(nominal, perturbed):
    """The paper's claim on one pair of cells: both settle every trial, ratio <= 1.1."""
    return bool(nominal["settled_fraction"] == 1.0 and perturbed["settled_fraction"] == 1.0
                and perturbed["ratio"] is not None and perturbed["ratio"] <= CLAIM_RATIO)


def with_plant_options(cells, plant_options):
    """``cells`` with ``plant_options`` (:func:`sim.plant.options.plant_options`: noise,
    gravity, viscous friction) applied to their plants and tagged in their names."""
    if not plant_options:
        return list(cells)
    tag = options_tag(plant_options)
    return [dataclasses.replace(c, spec=dataclasses.replace(
        c.spec, name=c.spec.name + tag,
        plant=apply_plant_options(c.spec.plant, plant_options))) for c in cells]


def with_design_tag(cells, design):
    """``cells`` with ``_design-<hash>`` in their names when a design (a
    :class:`gen.design_file.DesignFile`) made them, so that its chunks and cell files sit
    beside the presets' instead of over them."""
    if design is None:
        return list(cells)
    tag = f"_design-{design.hash}"
    return [dataclasses.replace(c, spec=dataclasses.replace(c.spec, name=c.spec.name + tag))
            for c in cells]
