"""The experiments' run specifications: variants, targets, Table IV and Table V specs."""

from gen.config import preset
from gen.stimulus import draw_targets
from sim.experiments.paper import NOMINAL_MASS_KG, PERTURBED_MASS_KG, TABLE5_LOG_TICKS
from sim.experiments.runner import ExperimentSpec
from sim.loop import loop_plant_config
from sim.plant import CENTRE_COUNTS

__all__ = ["VARIANTS", "IMPULSE", "table4_specs", "table5_specs"]

#: Controller variants: changes to the paper preset (``baseline`` is the preset itself).
VARIANTS = {
    "baseline": {},
    "printed": {"observer_form": "printed"},
    "feedforward": {"feedforward": True},
}

#: Impulse noise of ``table5 --impulse``. The paper shows impulses in Fig. 10(a)/11(a) but gives
#: no rate or size; these are our choice (one sample in 500 per channel, +-150 counts ~ 27 um).
IMPULSE = {"impulse_noise_prob": 0.002, "impulse_noise_counts": 150.0}


def table4_specs(n=200, *, variant="baseline", seed=4, segment_ms=70.0, target_half_mm=5.5,
                 chunk_size=10, controllers=("rtl", "float"), check=False):
    """The Table IV runs: one :class:`ExperimentSpec` per controller."""
    cfg = preset("simulation", **VARIANTS[variant])
    # The loop's plant: the core's outputs reach the coils after its latency.
    plant = loop_plant_config(cfg, model="manipulator", noise_counts=8.0)
    targets = draw_targets(n, 3, seed, target_half_mm, cfg.sensor_gain_counts_per_um,
                           CENTRE_COUNTS)
    seg = int(round(segment_ms * 1e-3 / cfg.period_s))
    return {c: ExperimentSpec(name=f"table4_{variant}_{c}", cfg=cfg, plant=plant,
                              targets_counts=targets, segment_ticks=seg, chunk_size=chunk_size,
                              seed=seed, controller=c, check=check and c == "rtl")
            for c in controllers}


def table5_specs(n=200, *, variant="baseline", seed=5, impulse=False, target_half_mm=5.5,
                 chunk_size=10, controllers=("rtl", "float"), check=False):
    """The Table V runs: ``{(plant, controller): spec}`` for the nominal and perturbed rig."""
    cfg = preset("experiment", channels=1, **VARIANTS[variant])
    targets = draw_targets(n, 1, seed, target_half_mm, cfg.sensor_gain_counts_per_um,
                           CENTRE_COUNTS)
    out = {}
    for which, mass in (("nominal", NOMINAL_MASS_KG), ("perturbed", PERTURBED_MASS_KG)):
        plant = loop_plant_config(cfg, model="single", noise_counts=8.0,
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

