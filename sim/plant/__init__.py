"""The plant room: MuJoCo models (``models/``), the :class:`Plant` with its sensor model
(:mod:`sim.plant.plant`), the reduced manipulator with its own integrator
(:mod:`sim.plant.reduced`, registered here so that ``Plant(config)`` builds it) and the socket
bridge to a plant in another process (:mod:`sim.plant.bridge`). The package re-exports the
plant's public names."""

from sim.plant.plant import (
                             CENTRE_COUNTS,
                             COUNTS_MAX,
                             MODEL_PATHS,
                             MODELS_DIR,
                             SHIPPED_MODELS,
                             STROKE_HALF_M,
                             ManipulatorGeometry,
                             MjcfModel,
                             Plant,
                             PlantConfig,
                             check_mjcf,
)
from sim.plant.reduced import BatchReducedPlant, ReducedPlant

__all__ = ["MODELS_DIR", "MODEL_PATHS", "CENTRE_COUNTS", "COUNTS_MAX", "STROKE_HALF_M",
           "PlantConfig", "Plant", "ManipulatorGeometry", "ReducedPlant", "BatchReducedPlant",
           "MjcfModel", "SHIPPED_MODELS", "check_mjcf"]
