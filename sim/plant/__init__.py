"""The plant room: MuJoCo models (``models/``), the :class:`Plant` with its sensor model
(:mod:`~sim.plant.plant`), many plants of one model stepped together (:mod:`~sim.plant.batch`),
the reduced manipulator with its own integrator (:mod:`~sim.plant.reduced`, registered on
import, which this door does, so that ``Plant(config)`` builds it), the plant's command-line
options (:mod:`~sim.plant.options`), its studies (:mod:`~sim.plant.studies`, ``python -m
sim.plant``) and the socket bridge to a plant in another process (:mod:`~sim.plant.bridge`).
"""

from gen import door
from sim.plant.batch import BatchPlant
from sim.plant.options import (
    add_plant_arguments,
    apply_plant_options,
    grams_to_kg,
    options_tag,
    plant_options,
)
from sim.plant.plant import (
    CENTRE_COUNTS,
    COUNTS_MAX,
    MODEL_PATHS,
    MODELS_DIR,
    NOISE_BLOCK_TICKS,
    PAYLOAD_TABLE2_KG,
    SHIPPED_MODELS,
    STROKE_HALF_M,
    ManipulatorGeometry,
    MjcfModel,
    Plant,
    PlantConfig,
    check_mjcf,
    load_model,
    noise_block,
    sensor_lag_coefficients,
    slider_joints,
)
from sim.plant.reduced import BatchReducedPlant, ReducedPlant
from sim.plant.studies import convergence_study, convergence_voltages, workspace_report

# The bridge is also a program (python -m sim.plant.bridge --serve, which spawn_plant_server
# starts): its names are imported on first use, so that runpy does not find its module imported
# by this package already (gen.door.attach).
__getattr__, __dir__, _bridge = door.attach(__name__, attrs={
    "bridge": ["PlantBridgeError", "PlantServer", "RemotePlant", "spawn_plant_server"],
})

__all__ = ["MODELS_DIR", "MODEL_PATHS", "CENTRE_COUNTS", "COUNTS_MAX", "STROKE_HALF_M",
           "PAYLOAD_TABLE2_KG", "PlantConfig", "Plant", "ManipulatorGeometry", "ReducedPlant",
           "BatchPlant", "BatchReducedPlant", "MjcfModel", "SHIPPED_MODELS", "check_mjcf",
           "load_model", "sensor_lag_coefficients", "noise_block", "NOISE_BLOCK_TICKS",
           "slider_joints", "add_plant_arguments",
           "apply_plant_options", "grams_to_kg", "options_tag", "plant_options",
           "convergence_study", "convergence_voltages", "workspace_report", *_bridge]
