"""The experiments' run specifications: variants, targets, Table IV and Table V specs."""

from gen.config import preset
from gen.stimulus import draw_targets
from sim.experiments.paper import NOMINAL_MASS_KG, PERTURBED_MASS_KG, TABLE5_LOG_TICKS
from sim.experiments.runner import ExperimentSpec
from sim.loop import controller_latency_s, loop_plant_config
from sim.plant import CENTRE_COUNTS, PlantConfig

__all__ = ["VARIANTS", "IMPULSE", "table4_specs", "table5_specs", "perturbed_mass_kg"]

#: Controller variants: changes to the paper preset (``baseline`` is the preset itself).
VARIANTS = {
    "baseline": {},
    "printed": {"observer_form": "printed"},
    "feedforward": {"feedforward": True},
}

#: Impulse noise of ``table5 --impulse``. The paper shows impulses in Fig. 10(a)/11(a) but gives
#: no rate or size; these are our choice (one sample in 500 per channel, +-150 counts ~ 27 um).
IMPULSE = {"impulse_noise_prob": 0.002, "impulse_noise_counts": 150.0}


def _design_loop(design, variant, default, **plant_fields):
    """The controller (``variant`` applied) and the loop plant of ``design`` (a
    :class:`gen.design_file.DesignFile`; ``None``: the ``default`` preset's, as the paper's
    tables are run); the core's outputs reach the coils after its latency."""
    if design is None:
        cfg = preset(default, **({"channels": 1} if default == "experiment" else {}),
                     **VARIANTS[variant])
        model = "single" if cfg.channels == 1 else "manipulator"
        return cfg, loop_plant_config(cfg, model=model, **plant_fields)
    if design.core.changes():
        raise ValueError(f"--design {design.source}: [core] {design.core.changes()}: the "
                         f"experiments build the default core")
    cfg = design.controller.replace(**VARIANTS[variant])
    return cfg, PlantConfig.for_design(design.replace(controller=cfg),
                                       input_delay_s=controller_latency_s(cfg), **plant_fields)


def perturbed_mass_kg(design=None):
    """Table V's perturbed load: the design's ``[plant] perturbed_moving_mass_kg``, default
    (and without a design) the paper's 52.45 g."""
    if design is None or design.plant.perturbed_moving_mass_kg is None:
        return PERTURBED_MASS_KG
    return design.plant.perturbed_moving_mass_kg


def table4_specs(n=200, *, variant="baseline", seed=4, segment_ms=70.0, target_half_mm=5.5,
                 chunk_size=10, controllers=("rtl", "float"), check=False, design=None):
    """The Table IV runs: one :class:`ExperimentSpec` per controller (``design``: the
    protocol on a design's controller and plant, default the simulation preset's)."""
    cfg, plant = _design_loop(design, variant, "simulation", noise_counts=8.0)
    targets = draw_targets(n, cfg.channels, seed, target_half_mm, cfg.sensor_gain_counts_per_um,
                           CENTRE_COUNTS)
    seg = int(round(segment_ms * 1e-3 / cfg.period_s))
    return {c: ExperimentSpec(name=f"table4_{variant}_{c}", cfg=cfg, plant=plant,
                              targets_counts=targets, segment_ticks=seg, chunk_size=chunk_size,
                              seed=seed, controller=c, check=check and c == "rtl")
            for c in controllers}


def table5_specs(n=200, *, variant="baseline", seed=5, impulse=False, target_half_mm=5.5,
                 chunk_size=10, controllers=("rtl", "float"), check=False, design=None):
    """The Table V runs: ``{(plant, controller): spec}`` for the nominal and perturbed rig
    (``design``: the protocol on a design's controller and plant, default the experiment
    preset's; the nominal rig's moving mass is Table V's 24.55 g, the perturbed rig's
    :func:`perturbed_mass_kg`: the design's, default the paper's 52.45 g)."""
    cfg, _ = _design_loop(design, variant, "experiment")
    targets = draw_targets(n, cfg.channels, seed, target_half_mm, cfg.sensor_gain_counts_per_um,
                           CENTRE_COUNTS)
    out = {}
    for which, mass in (("nominal", NOMINAL_MASS_KG), ("perturbed", perturbed_mass_kg(design))):
        _, plant = _design_loop(design, variant, "experiment", noise_counts=8.0,
                                moving_mass_kg=mass, **(IMPULSE if impulse else {}))
        tag = f"{variant}{'_impulse' if impulse else ''}"
        for c in controllers:
            # The same seed for both plants: the same targets and the same noise sequence, so
            # the two masses are compared on identical trials.
            out[(which, c)] = ExperimentSpec(
                name=f"table5_{tag}_{which}_{c}", cfg=cfg, plant=plant, targets_counts=targets,
                segment_ticks=TABLE5_LOG_TICKS, chunk_size=chunk_size, seed=seed, controller=c,
                check=check and c == "rtl")
    return out

