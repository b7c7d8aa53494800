"""MuJoCo plant: the 3P-S-S/S orientation manipulator (or a single voice coil) plus its sensors.

The plant is what the FPGA controller sees through its pins: per control tick it takes one
voltage per coil (held constant over the tick, as the PWM H-bridge averages it) and returns one
integer sensor reading per actuator. The mechanics and the coil live in the MJCF models of
``sim/models`` (see their README.md); this module adds the parts MuJoCo does not model:

- the H-bridge supply clamp (``supply_volts``, applied through the actuator ``ctrlrange``),
- the optical position sensor of the paper's Fig. 2(b): a first-order lag ``K_S / (1 + tau s)``
  on the true slider position, gain 5.46 counts/um, stroke centre = 32768 counts, plus uniform
  (and optional impulse) noise, rounded to an integer and clamped to the 16-bit range.

Kinematics of the manipulator (inverse/forward kinematics, the Jacobian and its condition number)
are in :class:`ManipulatorGeometry`, which reads the geometry from the compiled model so that the
MJCF file stays the single source of truth.

The studies of this plant (workspace, substep convergence, step time) are in
:mod:`sim.plant.studies`, run by ``python -m sim.plant`` (:mod:`sim.plant.cli`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
from collections.abc import Sequence

import mujoco
import numpy as np

from gen.checks import check_int, check_one_of, check_real
from gen.config import AdrcConfig

__all__ = [
    "MODELS_DIR",
    "MODEL_PATHS",
    "MANIPULATOR_MODELS",
    "OWN_INTEGRATORS",
    "PLANT_CLASSES",
    "MjcfModel",
    "SHIPPED_MODELS",
    "model_parts",
    "check_mjcf",
    "CENTRE_COUNTS",
    "COUNTS_MAX",
    "STROKE_HALF_M",
    "SHARED_WITH_CONTROLLER",
    "PlantConfig",
    "Plant",
    "ManipulatorGeometry",
    "NOISE_BLOCK_TICKS",
    "load_model",
    "slider_joints",
    "sensor_lag_coefficients",
    "noise_block",
    "initial_qpos",
    "input_delay_substeps",
    "coil_time_constant_s",
    "rotation_from_vector",
    "PAYLOAD_TABLE2_KG",
]

MODELS_DIR = pathlib.Path(__file__).resolve().parent / "models"
#: MJCF file of each ``PlantConfig.model`` value.
MODEL_PATHS = {
    "manipulator": MODELS_DIR / "manipulator" / "manipulator.xml",
    # The reduced model (sim.plant.reduced) takes every parameter from the full model's MJCF
    # and steps its own three-coordinate dynamics: see models/manipulator_reduced.md.
    "manipulator_reduced": MODELS_DIR / "manipulator" / "manipulator.xml",
    "single": MODELS_DIR / "voice_coil" / "voice_coil.xml",
}
#: The models of the three-legged manipulator: the full MuJoCo one (the reference of every
#: published result) and the reduced one, checked against it (``make reduced-plant``).
MANIPULATOR_MODELS = ("manipulator", "manipulator_reduced")
#: Models stepped by their own integrator instead of MuJoCo's (their MJCF gives the
#: parameters); each registers its Plant subclass in PLANT_CLASSES on import.
OWN_INTEGRATORS = ("manipulator_reduced",)
#: model -> Plant subclass that steps it (filled in by sim.plant.reduced).
PLANT_CLASSES = {}


@dataclasses.dataclass(frozen=True)
class MjcfModel:
    """An MJCF plant model: the file, its actuators and its sensed slide joints, one of each
    per controller channel in channel order. The shipped models and a user's are loaded and
    checked the same way (:func:`load_model`, :func:`check_mjcf`)."""
    path: pathlib.Path
    actuators: tuple
    joints: tuple


#: The shipped models by ``PlantConfig.model`` name.
SHIPPED_MODELS = {
    "manipulator": MjcfModel(MODEL_PATHS["manipulator"], ("coil_a", "coil_b", "coil_c"),
                             ("slider_a", "slider_b", "slider_c")),
    # the reduced model reads its parameters from the full model's MJCF (same names)
    "manipulator_reduced": MjcfModel(MODEL_PATHS["manipulator_reduced"],
                                     ("coil_a", "coil_b", "coil_c"),
                                     ("slider_a", "slider_b", "slider_c")),
    "single": MjcfModel(MODEL_PATHS["single"], ("coil",), ("slider",)),
}
#: ``PlantConfig.model`` of a user's MJCF file.
CUSTOM_MODEL = "custom"

#: Sensor reading with the slider at the stroke centre (0 mm).
CENTRE_COUNTS = 32768
#: Largest sensor reading (16-bit ADC word).
COUNTS_MAX = 65535
#: Table II: the platform's 58.46 g include a 50 g payload.
PAYLOAD_TABLE2_KG = 50e-3
PLATFORM_BARE_KG = 58.46e-3 - PAYLOAD_TABLE2_KG
#: Half stroke of each actuator: the end stops are at +-6 mm (12 mm stroke).
STROKE_HALF_M = 6e-3

_LEGS = ("a", "b", "c")
#: Noise is drawn in blocks of this many ticks: one Generator call per block instead of per tick.
NOISE_BLOCK_TICKS = 4096


#: The physical quantities the plant shares with the controller: PlantConfig field -> AdrcConfig
#: field. Their home is the controller's configuration (gen.config): build the plant with
#: :meth:`PlantConfig.for_controller`; the closed loop refuses a pair that disagrees
#: (:meth:`PlantConfig.check_controller`).
SHARED_WITH_CONTROLLER = {
    "tick_s": "period_s",
    "supply_volts": "supply_volts",
    "sensor_gain_counts_per_um": "sensor_gain_counts_per_um",
}
# The controller's defaults: a default PlantConfig agrees with a default AdrcConfig.
_CONTROLLER_DEFAULTS = AdrcConfig()


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    """Parameters of a :class:`Plant`; validated on construction.

    Parameters
    ----------
    model : str
        ``"manipulator"`` (three legs), ``"manipulator_reduced"`` (the same manipulator, its
        parameters from the same MJCF, stepped as three coordinates by :mod:`sim.plant.reduced`:
        faster, checked against the full model) or ``"single"`` (one voice coil, the Table V
        rig).
    tick_s : float
        Control period: voltages are held for one tick (zero-order hold). The controller's
        ``period_s`` (default: ``AdrcConfig().period_s``, the paper's 48 us).
    substeps : int
        MuJoCo steps per tick (timestep = ``tick_s / substeps``). Default 5 from the
        convergence study (``python -m sim.plant --convergence``, its figures in
        docs/measurements.md): the manipulator's largest slider error against 96 substeps over
        48 ms of 12 V sines (stick-slip reversals) is under 5 um from 5 substeps on, a sixth of
        the paper's +-30 um settling band and close to the +-1.5 um sensor noise.
    supply_volts : float
        H-bridge supply: commanded voltages are clamped to +-``supply_volts``. The
        controller's ``supply_volts`` (default: ``AdrcConfig().supply_volts``).
    sensor_lag_s : float
        Time constant tau of the sensor's first-order lag (Table I: 300 us); 0 = no lag.
    sensor_gain_counts_per_um : float
        Sensor gain K_S; the controller's ``sensor_gain_counts_per_um`` (default:
        ``AdrcConfig().sensor_gain_counts_per_um``, Table I's simulation value 5.46 counts/um).
    noise_counts : float
        Half-width of the uniform sensor noise (paper: +-8 counts); 0 = off.
    impulse_noise_prob : float
        Probability per sample and channel of an impulse of +-``impulse_noise_counts``; 0 = off.
    impulse_noise_counts : float
        Size of an impulse, counts (random sign).
    seed : int
        Seed of the noise generator; :meth:`Plant.reset` restarts the same sequence.
    moving_mass_kg : float or None
        Slider (actuator moving) mass. ``None`` keeps the model's value: 24.55 g for
        ``"single"`` (Table V nominal; 52.45 g is the perturbed rig), 31.96 g for the
        manipulator (Table II).
    coulomb_n, viscous_n_s_per_m : float or None
        Coulomb friction force (N, the joint's ``frictionloss``) and viscous friction
        (N s/m, its ``damping``) of every slider. ``None`` keeps the model's values (eq. (1),
        Table I: 0.5 N and 0.16 N s/m, the values the controller's profile table assumes).
    initial_counts : float or sequence of float
        Initial true slider position(s) in sensor counts (one value for all channels, or one per
        channel); must lie within the stroke. The manipulator starts at rest in the platform
        orientation these slider positions define (forward kinematics), the sensor lag settled.
    gravity_m_s2 : float
        Gravity along -z, the actuator axes' direction (0 = horizontal rig / weightless).
    input_delay_s : float
        Time from the start of each tick until that tick's voltages reach the coils: the
        controller's tick-to-outputs latency (:func:`sim.loop.controller_latency_s`, which
        :func:`sim.loop.loop_plant_config` sets by default). Over ``[kT, kT + delay)`` the
        coils keep the previous tick's voltages. 0 = the voltages apply from ``kT`` (the
        loop ignores the controller's computation time). See :func:`input_delay_substeps`.
    payload_mass_kg : float or None
        Manipulator only: the payload on the platform. ``None`` keeps Table II's platform
        (58.46 g with a 50 g payload). The payload is taken as distributed like Table II's
        platform: its mass and principal moments scale together (a point mass at the central
        joint, which the joint carries, would change nothing).
    mjcf : str or None
        A user's MJCF file instead of a shipped model (``model`` is then ``"custom"``), with
        ``actuators`` (``dcmotor`` or ``motor``) and the sensed slide ``joints``, one of each
        per channel; checked on construction (:func:`check_mjcf`). ``moving_mass_kg``,
        ``coulomb_n`` and ``viscous_n_s_per_m`` apply to the sensed joints and their bodies.
    actuators, joints : tuple of str
    sensor_offset_counts : float
        The sensor's reading with the slider at the stroke centre (default
        :data:`CENTRE_COUNTS`, which the controller's targets assume): the plant's truth, so
        a sensor of another offset is a plant the controller does not know about.
        ``initial_counts`` are readings of this sensor.
    """

    model: str = "manipulator"
    tick_s: float = _CONTROLLER_DEFAULTS.period_s
    substeps: int = 5
    supply_volts: float = _CONTROLLER_DEFAULTS.supply_volts
    sensor_lag_s: float = 300e-6
    sensor_gain_counts_per_um: float = _CONTROLLER_DEFAULTS.sensor_gain_counts_per_um
    noise_counts: float = 8.0
    impulse_noise_prob: float = 0.0
    impulse_noise_counts: float = 0.0
    seed: int = 0
    moving_mass_kg: float | None = None
    coulomb_n: float | None = None
    viscous_n_s_per_m: float | None = None
    initial_counts: float | tuple[float, ...] = float(CENTRE_COUNTS)
    gravity_m_s2: float = 9.81
    payload_mass_kg: float | None = None
    input_delay_s: float = 0.0
    mjcf: str | None = None
    actuators: tuple = ()
    joints: tuple = ()
    sensor_offset_counts: float = float(CENTRE_COUNTS)

    def __post_init__(self):
        if self.mjcf is not None:
            object.__setattr__(self, "model", CUSTOM_MODEL)
            object.__setattr__(self, "mjcf", str(self.mjcf))
            object.__setattr__(self, "actuators", tuple(self.actuators))
            object.__setattr__(self, "joints", tuple(self.joints))
            check_mjcf(model_parts(self))
        else:
            check_one_of("model", self.model, MODEL_PATHS)
            if self.actuators or self.joints:
                raise ValueError(f"actuators and joints name the parts of a user's mjcf; "
                                 f"model {self.model!r} knows its own")
        check_real("tick_s", self.tick_s, 0.0, 1e-2, low_open=True)
        check_int("substeps", self.substeps, 1, 1000)
        check_real("supply_volts", self.supply_volts, 0.0, 1000.0, low_open=True)
        check_real("sensor_lag_s", self.sensor_lag_s, 0.0, 1.0)
        check_real("sensor_gain_counts_per_um", self.sensor_gain_counts_per_um, 0.0, 100.0,
                   low_open=True)
        check_real("noise_counts", self.noise_counts, 0.0, float(CENTRE_COUNTS))
        check_real("sensor_offset_counts", self.sensor_offset_counts, 0.0, float(COUNTS_MAX))
        check_real("impulse_noise_prob", self.impulse_noise_prob, 0.0, 1.0)
        check_real("impulse_noise_counts", self.impulse_noise_counts, 0.0, float(COUNTS_MAX))
        check_int("seed", self.seed, 0, 2**63 - 1)
        if self.moving_mass_kg is not None:
            check_real("moving_mass_kg", self.moving_mass_kg, 0.0, 10.0, low_open=True)
        if self.coulomb_n is not None:
            check_real("coulomb_n", self.coulomb_n, 0.0, 100.0)
        if self.viscous_n_s_per_m is not None:
            check_real("viscous_n_s_per_m", self.viscous_n_s_per_m, 0.0, 1000.0)
        check_real("gravity_m_s2", self.gravity_m_s2, 0.0, 100.0)
        check_real("input_delay_s", self.input_delay_s, 0.0, self.tick_s, high_open=True,
                   note="within one tick")
        if self.payload_mass_kg is not None:
            if self.model not in MANIPULATOR_MODELS:
                raise ValueError(f"payload_mass_kg = {self.payload_mass_kg!r} applies to the "
                                 f"models {MANIPULATOR_MODELS} only, not {self.model!r}")
            check_real("payload_mass_kg", self.payload_mass_kg, 0.0, 10.0)
        n = self.n_channels
        initial = self.initial_counts
        if (isinstance(initial, (int, float, np.integer, np.floating))
                and not isinstance(initial, bool)):
            initial = (float(initial),) * n
        else:
            initial = tuple(initial)
            if len(initial) != n:
                raise ValueError(
                    f"initial_counts = {self.initial_counts!r} must have {n} values for "
                    f"model {self.model!r}, not {len(initial)}")
        span = (STROKE_HALF_M * 1e6 * self.sensor_gain_counts_per_um
                if self.model != CUSTOM_MODEL else float(CENTRE_COUNTS))
        for value in initial:
            centre = self.sensor_offset_counts
            check_real("initial_counts", value, centre - span, centre + span)
        object.__setattr__(self, "initial_counts", tuple(float(v) for v in initial))

    @classmethod
    def for_controller(cls, cfg: AdrcConfig, **fields) -> PlantConfig:
        """The plant of the controller ``cfg``: the shared quantities come from ``cfg``.

        ``tick_s``, ``supply_volts`` and ``sensor_gain_counts_per_um`` are copied from
        ``cfg.period_s``, ``cfg.supply_volts`` and ``cfg.sensor_gain_counts_per_um`` (see
        :data:`SHARED_WITH_CONTROLLER`); ``fields`` set the plant's own parameters.
        """
        for plant_name, cfg_name in SHARED_WITH_CONTROLLER.items():
            if plant_name in fields:
                raise TypeError(f"{plant_name} comes from the controller (cfg.{cfg_name} = "
                                f"{getattr(cfg, cfg_name)}): do not pass it to for_controller")
        shared = {p: getattr(cfg, c) for p, c in SHARED_WITH_CONTROLLER.items()}
        return cls(**shared, **fields)

    @classmethod
    def for_design(cls, design, **fields) -> PlantConfig:
        """The plant a design file's ``[plant]`` section describes
        (:class:`gen.design_file.PlantSection`), for its controller: a key the section leaves
        out takes the controller's assumption (friction, sensor gain) or the plant's default;
        ``fields`` override both (e.g. ``input_delay_s``, ``seed``).

        A user's MJCF is checked here (:func:`check_mjcf`): a missing file or name, the wrong
        number of actuators or an actuator that is not a ``dcmotor``/``motor`` is one
        ``ValueError`` naming the file.
        """
        cfg, section = design.controller, design.plant
        if (section.sensor_gain_counts_per_um is not None
                and section.sensor_gain_counts_per_um != cfg.sensor_gain_counts_per_um):
            raise ValueError(
                f"[plant] sensor_gain_counts_per_um = {section.sensor_gain_counts_per_um} "
                f"differs from [controller] sensor_gain_counts_per_um = "
                f"{cfg.sensor_gain_counts_per_um}: the loop needs them equal (a sensor of "
                f"another gain is a controller with another b)")
        own = {"coulomb_n": cfg.coulomb_n, "viscous_n_s_per_m": cfg.viscous_n_s_per_m}
        for name in ("moving_mass_kg", "payload_mass_kg", "coulomb_n", "viscous_n_s_per_m",
                     "noise_counts", "sensor_lag_s", "gravity_m_s2", "seed",
                     "sensor_offset_counts"):
            value = getattr(section, name)
            if value is not None:
                own[name] = value
        if section.mjcf:
            own.update(mjcf=section.mjcf, actuators=section.actuators, joints=section.joints)
        else:
            own["model"] = section.model_for(cfg.channels)
        own.update(fields)
        return cls.for_controller(cfg, **own)

    def check_controller(self, cfg: AdrcConfig) -> None:
        """Raise ``ValueError`` unless this plant and the controller ``cfg`` agree.

        They must have the same control period, supply and sensor gain
        (:data:`SHARED_WITH_CONTROLLER`); the message names every pair that differs.
        """
        differ = [f"plant {p} = {getattr(self, p)} but controller {c} = {getattr(cfg, c)}"
                  for p, c in SHARED_WITH_CONTROLLER.items() if getattr(self, p) != getattr(cfg, c)]
        if differ:
            raise ValueError("the plant and the controller disagree: " + "; ".join(differ)
                             + " (build the plant with PlantConfig.for_controller(cfg))")

    @property
    def n_channels(self) -> int:
        """Actuators (and sensor channels): 3 for the manipulator, 1 for the single coil, one
        per sensed joint of a user's MJCF."""
        return len(model_parts(self).joints)

    @property
    def counts_per_m(self) -> float:
        return self.sensor_gain_counts_per_um * 1e6


class ManipulatorGeometry:
    """Kinematics of the 3P-S-S/S manipulator, read from its compiled MuJoCo model.

    Leg *i* joins the platform point ``p_i`` (platform frame, centre of the upper spherical
    joint) to the lower spherical joint ``s_i + q_i e_z`` on the slider (``s_i``: its world
    position at the stroke centre, ``q_i``: the slider position) with a rigid link of length
    ``L``. With the platform rotated by ``R`` about the central joint (at the origin):
    ``|R p_i - s_i - q_i e_z| = L``.

    Members
    -------
    platform_points_m : ndarray (3, 3)
        ``p_i``, rows per leg.
    slider_points_m : ndarray (3, 3)
        ``s_i``, rows per leg.
    link_length_m : float
        ``L``.
    """

    def __init__(self, model: mujoco.MjModel):
        self.platform_points_m = np.array([model.site(f"platform_{leg}").pos for leg in _LEGS])
        self.slider_points_m = np.array([model.body(f"slider_{leg}").pos for leg in _LEGS])
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        tips = np.array([data.site(f"link_{leg}_tip").xpos for leg in _LEGS])
        lengths = np.linalg.norm(tips - self.slider_points_m, axis=1)
        self.link_length_m = float(lengths.mean())
        self._link_frames = [data.body(f"link_{leg}").xmat.reshape(3, 3).copy() for leg in _LEGS]

    def inverse_kinematics(self, rotation: np.ndarray) -> np.ndarray:
        """Slider positions (m, from the stroke centre) that hold the platform at ``rotation``."""
        rp = self.platform_points_m @ rotation.T
        horizontal = rp[:, :2] - self.slider_points_m[:, :2]
        # Sliders below the platform: the lower root of the leg's sphere equation.
        drop = np.sqrt(self.link_length_m ** 2 - (horizontal ** 2).sum(axis=1))
        return rp[:, 2] - drop - self.slider_points_m[:, 2]

    def jacobian(self, rotation: np.ndarray) -> np.ndarray:
        """``J`` with ``dq/dt = J omega`` (omega: platform angular velocity, world frame), m/rad."""
        q = self.inverse_kinematics(rotation)
        rp = self.platform_points_m @ rotation.T
        link = rp - self.slider_points_m - np.outer(q, [0.0, 0.0, 1.0])
        # d/dt |R p - s - q e_z|^2 = 0  =>  q_dot = ((R p) x u) . omega / u_z
        return np.cross(rp, link) / link[:, 2:3]

    def forward_kinematics(self, slider_m: Sequence[float], *, tol_m: float = 1e-13,
                           max_iter: int = 50) -> np.ndarray:
        """Platform rotation matrix for slider positions ``slider_m`` (Newton on the IK)."""
        target = np.asarray(slider_m, dtype=float)
        rotation = np.eye(3)
        for _ in range(max_iter):
            error = self.inverse_kinematics(rotation) - target
            if np.abs(error).max() < tol_m:
                return rotation
            omega = np.linalg.solve(self.jacobian(rotation), -error)
            rotation = rotation_from_vector(omega) @ rotation
        raise ValueError(f"forward kinematics did not converge for slider_m = {target.tolist()}")

    def joint_positions(self, rotation: np.ndarray) -> dict[str, np.ndarray]:
        """qpos values of every joint for the platform at ``rotation`` (a consistent closed
        loop)."""
        q = self.inverse_kinematics(rotation)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, rotation.reshape(-1))
        result = {"platform_ball": quat}
        rp = self.platform_points_m @ rotation.T
        for i, leg in enumerate(_LEGS):
            result[f"slider_{leg}"] = np.array([q[i]])
            link = rp[i] - self.slider_points_m[i] - np.array([0.0, 0.0, q[i]])
            # Link axis in the link's reference frame; the universal joint is Rx(a) Ry(b), whose
            # image of e_z is (sin b, -sin a cos b, cos a cos b).
            v = self._link_frames[i].T @ (link / np.linalg.norm(link))
            result[f"link_{leg}_x"] = np.array([math.atan2(-v[1], v[2])])
            result[f"link_{leg}_y"] = np.array([math.asin(max(-1.0, min(1.0, v[0])))])
        return result


def rotation_from_vector(omega: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_axisAngle2Quat(quat, omega / max(np.linalg.norm(omega), 1e-300),
                              float(np.linalg.norm(omega)))
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def model_parts(config: PlantConfig) -> MjcfModel:
    """The MJCF file, actuators and sensed joints of ``config`` (shipped or a user's)."""
    if config.model == CUSTOM_MODEL:
        return MjcfModel(pathlib.Path(config.mjcf), config.actuators, config.joints)
    return SHIPPED_MODELS[config.model]


#: Actuator kinds a plant may use: effort actuators (voltage or force in).
ACTUATOR_KINDS = ("dcmotor", "motor")


def _actuator_kind(model: mujoco.MjModel, i: int) -> str | None:
    dyn = int(model.actuator_dyntype[i])
    if dyn == int(mujoco.mjtDyn.mjDYN_DCMOTOR):
        return "dcmotor"
    if (dyn == int(mujoco.mjtDyn.mjDYN_NONE) and int(model.actuator_gaintype[i]) == 0
            and int(model.actuator_biastype[i]) == 0):
        return "motor"
    return None


def _compile_spec(parts: MjcfModel) -> tuple[mujoco.MjSpec, mujoco.MjModel]:
    """The spec and compiled model of ``parts``, its names checked (``ValueError``: one line
    naming the file and what is wrong)."""
    where = parts.path
    if not parts.path.is_file():
        raise ValueError(f"mjcf = '{where}': no such file")
    try:
        spec = mujoco.MjSpec.from_file(str(parts.path))
        model = spec.compile()
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "compile error"
        raise ValueError(f"mjcf = '{where}': MuJoCo cannot load it: {first}") from None
    if len(parts.actuators) != len(parts.joints):
        raise ValueError(f"mjcf = '{where}': {len(parts.actuators)} actuators "
                         f"{list(parts.actuators)} for {len(parts.joints)} sensed joints "
                         f"{list(parts.joints)}: allowed one actuator per joint")
    names = [model.actuator(i).name for i in range(model.nu)]
    if model.nu != len(parts.actuators):
        raise ValueError(f"mjcf = '{where}' has {model.nu} actuators {names}; the design "
                         f"names {len(parts.actuators)}: allowed exactly one per channel")
    if list(parts.actuators) != names and sorted(parts.actuators) == sorted(names):
        raise ValueError(f"mjcf = '{where}': actuators {list(parts.actuators)} must be listed "
                         f"in the file's order {names} (channel i drives actuator i)")
    for name in parts.actuators:
        if name not in names:
            raise ValueError(f"mjcf = '{where}' has no actuator {name!r}: allowed "
                             f"{', '.join(map(repr, names))}")
        kind = _actuator_kind(model, model.actuator(name).id)
        if kind is None:
            raise ValueError(f"mjcf = '{where}': actuator {name!r} is not a dcmotor or motor "
                             f"(allowed: effort actuators, voltage or force in)")
    joints = [model.joint(i).name for i in range(model.njnt)]
    for name in parts.joints:
        if name not in joints:
            raise ValueError(f"mjcf = '{where}' has no joint {name!r}: allowed "
                             f"{', '.join(map(repr, joints))}")
        if int(model.joint(name).type[0]) != int(mujoco.mjtJoint.mjJNT_SLIDE):
            raise ValueError(f"mjcf = '{where}': joint {name!r} is not a slide joint (the "
                             f"sensor reads a position along it)")
    return spec, model


def check_mjcf(parts: MjcfModel) -> None:
    """Raise ``ValueError`` (one line) unless ``parts`` names a loadable MJCF file with exactly
    these actuators (each a ``dcmotor`` or ``motor``) and slide joints."""
    _checked(parts.path.resolve(), parts.path.stat().st_mtime_ns if parts.path.is_file()
             else None, parts.actuators, parts.joints)


@functools.lru_cache(maxsize=32)
def _checked(path, mtime_ns, actuators, joints):
    # one compile per file version and names: PlantConfig copies (dataclasses.replace) of a
    # user's model are checked again without reparsing it
    _compile_spec(MjcfModel(path, actuators, joints))


def load_model(config: PlantConfig) -> mujoco.MjModel:
    """The compiled MJCF model of ``config`` (mass, timestep, gravity and supply applied).

    One path for every model, shipped or a user's: the file is parsed, its actuator and
    joint names are checked (:func:`check_mjcf`), the sensed joints' bodies get
    ``moving_mass_kg`` and the joints the friction, then it is compiled again."""
    parts = model_parts(config)
    spec, _ = _compile_spec(parts)
    # Through the spec, so the compiler redoes every derived quantity (subtree masses,
    # constraint weights) that a runtime edit of body_mass would leave stale.
    sensed = {spec.joint(name).parent.name for name in parts.joints}
    for body in spec.bodies:
        if body.name in sensed and config.moving_mass_kg is not None:
            body.mass = config.moving_mass_kg
        if (config.model in MANIPULATOR_MODELS and body.name == "platform"
                and config.payload_mass_kg is not None):
            scale = (PLATFORM_BARE_KG + config.payload_mass_kg) / body.mass
            body.mass = body.mass * scale
            body.inertia = [x * scale for x in body.inertia]
    for name in parts.joints:
        joint = spec.joint(name)
        if config.coulomb_n is not None:
            joint.frictionloss = config.coulomb_n
        if config.viscous_n_s_per_m is not None:
            joint.damping[0] = config.viscous_n_s_per_m
    model = spec.compile()
    model.opt.timestep = config.tick_s / config.substeps
    model.opt.gravity[:] = (0.0, 0.0, -config.gravity_m_s2)
    model.actuator_ctrlrange[:] = (-config.supply_volts, config.supply_volts)
    model.actuator_ctrllimited[:] = 1
    # One kinematic tree per model (the manipulator's loops join everything; the coil is one
    # body), so island discovery only costs (docs/measurements.md), and the trajectories,
    # the cosim trace digest and the Table IV/V chunk hashes stay bit-identical without it.
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ISLAND
    return model


def slider_joints(model: mujoco.MjModel, config: PlantConfig) -> tuple[list[int], list[int]]:
    """qpos and dof indices of the sensed (slider) joints, in channel order."""
    joints = [model.joint(name) for name in model_parts(config).joints]
    return [int(j.qposadr[0]) for j in joints], [int(j.dofadr[0]) for j in joints]


class Plant:
    """The simulated plant, stepped once per control tick.

    Parameters
    ----------
    config : PlantConfig

    Members
    -------
    config : PlantConfig
    model : mujoco.MjModel
    data : mujoco.MjData
    geometry : ManipulatorGeometry or None
        Kinematics (manipulator model only).
    """

    def __init__(self, config: PlantConfig | None = None):
        self.config = config = PlantConfig() if config is None else config
        if config.model in OWN_INTEGRATORS:
            raise ValueError(f"model {config.model!r} has its own integrator, not registered "
                             f"in PLANT_CLASSES (import sim.plant)")
        self.model = load_model(config)
        self.data = mujoco.MjData(self.model)
        self.geometry = ManipulatorGeometry(self.model) if config.n_channels == 3 else None
        qpos_idx, dof_idx = slider_joints(self.model, config)
        # mjData's qpos/qvel/act/site_xpos are fixed buffers, so views into them stay valid and
        # cost nothing per tick (the efc_* arrays live in the arena and may move: not cached).
        self._qpos = _view(self.data.qpos, qpos_idx)
        self._qvel = _view(self.data.qvel, dof_idx)
        # a motor actuator (force in) has no coil current: NaN for it
        actadr = [int(a) for a in self.model.actuator_actadr]
        self._act = (_view(self.data.act, actadr) if min(actadr) >= 0
                     else np.full(len(actadr), np.nan))
        self._ctrl = self.data.ctrl
        # Loop-closure error: the link tip sites against the platform sites (site_xpos rows).
        if self.geometry is not None:
            self._tip_rows = [self.model.site(f"link_{leg}_tip").id for leg in _LEGS]
            self._platform_rows = [self.model.site(f"platform_{leg}").id for leg in _LEGS]
            self._loop_offsets = [(3 * t, 3 * p)
                                  for t, p in zip(self._tip_rows, self._platform_rows)]
        else:
            self._tip_rows = self._platform_rows = self._loop_offsets = []
        self._site_xyz = self.data.site_xpos.reshape(-1)
        self._setup_sensor(config)
        self.reset()

    def __new__(cls, config: PlantConfig | None = None):
        # A model with its own integrator is a Plant subclass (PLANT_CLASSES): Plant(config)
        # builds it, so every caller (loops, bridge, experiments) takes each model the same way.
        sub = PLANT_CLASSES.get(getattr(config, "model", None)) if cls is Plant else None
        return super().__new__(sub or cls)

    def _setup_sensor(self, config: PlantConfig) -> None:
        """The sensor lag's coefficients and state, the input delay's substep groups."""
        a, c0, c1 = sensor_lag_coefficients(config)
        self._counts_per_m = config.counts_per_m
        self._lag_a = a
        self._lag_c1 = c1
        self._lag_y_per_m = c1 * self._counts_per_m
        self._lag_r_per_m = (a * c1 + c0) * self._counts_per_m
        # Per-tick work is on Python floats: for 1-3 channels each numpy call costs more than
        # the arithmetic it does (docs/measurements.md).
        self._lag_r = [0.0] * config.n_channels
        self._lagged = [0.0] * config.n_channels  # counts from the centre, before noise
        self._delay_groups = input_delay_substeps(config, coil_time_constant_s(self.model))
        self._supply_volts = config.supply_volts

    # --- state -----------------------------------------------------------------------------------

    @property
    def n_channels(self) -> int:
        return self.config.n_channels

    @property
    def time_s(self) -> float:
        return self.data.time

    @property
    def true_counts(self) -> np.ndarray:
        """True slider positions in counts (float; no lag, no noise, no rounding or clamping)."""
        # On Python floats: the same two IEEE operations per channel as on the array, without
        # the two temporary arrays (read once per tick; docs/measurements.md).
        cpm = self._counts_per_m
        centre = self.config.sensor_offset_counts
        return np.array([centre + cpm * q for q in self._qpos.tolist()])

    @property
    def slider_position_m(self) -> np.ndarray:
        return self._qpos.copy()

    @property
    def slider_velocity_m_s(self) -> np.ndarray:
        return self._qvel.copy()

    @property
    def coil_current_a(self) -> np.ndarray:
        return self._act.copy()

    @property
    def lagged_counts(self) -> np.ndarray:
        """Sensor output before noise, rounding and clamping (counts, float)."""
        return self.config.sensor_offset_counts + np.array(self._lagged)

    @property
    def loop_violation_m(self) -> float:
        """Largest loop-closure error seen so far (m): distance between a link tip and its
        platform point, worst loop.

        Sampled once per tick, from the kinematics of the tick's last substep (mj_step computes
        site positions before it integrates). 0 for the single-actuator model.
        """
        return math.sqrt(self._worst_violation_sq)

    def platform_rotation(self) -> np.ndarray:
        """Platform rotation matrix (manipulator only), from qpos.

        Not ``xmat``: after mj_step that holds the kinematics of the last substep's start, one
        substep (~10 um of slider travel at 1 m/s) behind qpos.
        """
        joint = self.model.joint("platform_ball")
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, self.data.qpos[joint.qposadr[0]:joint.qposadr[0] + 4])
        return mat.reshape(3, 3)

    # --- stepping --------------------------------------------------------------------------------

    def reset(self) -> np.ndarray:
        """Restart at ``config.initial_counts`` at rest, the noise sequence from ``config.seed``.

        Returns the sensor reading at time 0 (with noise).
        """
        config = self.config
        mujoco.mj_resetData(self.model, self.data)
        # The coils' voltages before the first tick (what they hold over the first tick's
        # input delay): none.
        self._held = [0.0] * config.n_channels
        initial_qpos(config, self.model, self.geometry, self.data.qpos)
        mujoco.mj_forward(self.model, self.data)
        self._worst_violation_sq = self._violation_sq()
        return self._start_sensor()

    def _start_sensor(self) -> np.ndarray:
        """The sensor at time 0 (after the slider is placed): its noise from the seed, its lag
        settled (it has been looking at the resting slider for ever); the first reading."""
        self._rng = np.random.default_rng(self.config.seed)
        self._noise_row = NOISE_BLOCK_TICKS
        x = [self._counts_per_m * q for q in self._qpos.tolist()]
        self._lagged = x
        self._lag_r = [(1.0 - self._lag_c1) * xi for xi in x]
        return self._read_sensor()

    def step(self, volts) -> np.ndarray:
        """Hold ``volts`` (one per coil, clamped to the supply) for one tick.

        Returns the integer sensor readings at the end of the tick, i.e. what the controller
        samples at the next tick.
        """
        ctrl = self._ctrl
        ctrl[:] = volts
        values = ctrl.tolist()
        # MuJoCo would only warn (mjWARN_BADCTRL) and zero the controls: refuse instead. A sum of
        # magnitudes catches NaN and infinity in one pass over Python floats.
        if not sum(map(abs, values)) < 1e10:
            ctrl[:] = 0.0
            raise ValueError(f"volts = {values} must be finite (magnitudes below 1e10)")
        if self._delay_groups is None:
            mujoco.mj_step(self.model, self.data, self.config.substeps)
        else:
            for nstep, group_volts in self._delayed(values):
                ctrl[:] = group_volts
                mujoco.mj_step(self.model, self.data, nstep)
        if self._tip_rows:
            violation_sq = self._violation_sq()
            if violation_sq > self._worst_violation_sq:
                self._worst_violation_sq = violation_sq
        return self._sense()

    def _delayed(self, values: list[float]):
        """``(substeps, volts)`` of each group of this tick's substeps under the input delay
        (see :func:`input_delay_substeps`); then the new voltages are the held ones."""
        # The previous tick's voltages over the input delay, clamped to the supply first, as
        # MuJoCo clamps ctrl.
        lim = self._supply_volts
        new = [-lim if v < -lim else lim if v > lim else v for v in values]
        held = self._held
        for nstep, w in self._delay_groups:
            # The substeps wholly after (w = 0) or inside (w = 1) the delay take the new
            # or the held voltages as they are, without the mix: w h + (1 - w) v is then
            # v + (+-0) (or h + (+-0)), exactly v unless v is a zero, whose sign the sum
            # can flip (-0 + +0 = +0): with a zero among them, mix as the other substeps.
            if w == 0.0 and 0.0 not in new:
                yield nstep, new
            elif w == 1.0 and 0.0 not in held:
                yield nstep, held
            else:
                yield nstep, [w * h + (1.0 - w) * v for h, v in zip(held, new)]
        self._held = new

    def _violation_sq(self) -> float:
        """Squared distance of the worst loop (m^2), from the last substep's kinematics."""
        if not self._tip_rows:
            return 0.0
        x = self._site_xyz.tolist()
        (t0, p0), (t1, p1), (t2, p2) = self._loop_offsets
        # The three loops written out (a generator costs more: docs/measurements.md).
        return max(
            (x[t0] - x[p0]) ** 2 + (x[t0 + 1] - x[p0 + 1]) ** 2 + (x[t0 + 2] - x[p0 + 2]) ** 2,
            (x[t1] - x[p1]) ** 2 + (x[t1 + 1] - x[p1 + 1]) ** 2 + (x[t1 + 2] - x[p1 + 2]) ** 2,
            (x[t2] - x[p2]) ** 2 + (x[t2 + 1] - x[p2 + 1]) ** 2 + (x[t2 + 2] - x[p2 + 2]) ** 2)

    def _sense(self) -> np.ndarray:
        """Advance the sensor lag to the new slider positions and read it (noise, round, clamp)."""
        if self._noise_row == NOISE_BLOCK_TICKS:
            self._draw_noise_block()
        noise = self._noise[self._noise_row]
        self._noise_row += 1
        a, to_y, to_r = self._lag_a, self._lag_y_per_m, self._lag_r_per_m
        q, r = self._qpos.tolist(), self._lag_r
        self._lagged = lagged = [ri + to_y * qi for qi, ri in zip(q, r)]
        self._lag_r = [a * ri + to_r * qi for qi, ri in zip(q, r)]
        return _quantise([y + n for y, n in zip(lagged, noise)])

    def _read_sensor(self) -> np.ndarray:
        """Read the sensor without advancing its lag (at reset)."""
        if self._noise_row == NOISE_BLOCK_TICKS:
            self._draw_noise_block()
        noise = self._noise[self._noise_row]
        self._noise_row += 1
        return _quantise([y + n for y, n in zip(self._lagged, noise)])

    def _draw_noise_block(self):
        self._noise = noise_block(self._rng, self.config).tolist()
        self._noise_row = 0


def _quantise(counts: list[float]) -> np.ndarray:
    """Sensor readings: ``counts`` rounded half to even (Python's round(), as np.rint) and
    clamped to the 16-bit ADC range."""
    c = [round(x) for x in counts]
    if min(c) < 0 or max(c) > COUNTS_MAX:
        c = [0 if x < 0 else COUNTS_MAX if x > COUNTS_MAX else x for x in c]
    return np.array(c, dtype=np.int64)


def input_delay_substeps(config: PlantConfig, coil_tau_s: float):
    """How a tick's substeps see the input delay: ``[(substeps, w), ...]`` in order, or
    ``None`` without a delay.

    Over a substep the coil voltage is ``w * previous + (1 - w) * new``: ``w = 1`` for the
    substeps wholly inside ``input_delay_s``, 0 after it. For the one substep of length
    ``dt`` that the delay ends in, ``d`` into it, ``w`` makes the coil current at the end of
    the substep that of the exact switch at ``d``: the coil (``<dcmotor>``, integrated
    exactly over a step with its voltage held) is a first-order lag of time constant
    ``coil_tau_s`` = L/R, whose response to ``previous`` over ``[0, d)`` then ``new`` over
    ``[d, dt)`` ends where a constant ``w * previous + (1 - w) * new`` ends for
    ``1 - w = (1 - exp(-(dt - d) / tau)) / (1 - exp(-dt / tau))`` (for the back-EMF, as the
    dcmotor takes it, constant over the substep). The timestep stays MuJoCo's: a split
    substep (one of ``d``) would cost a sixth MuJoCo step per tick, and it would stiffen
    every constraint for that step (MuJoCo clamps their time constants to twice the
    timestep).
    """
    delay = config.input_delay_s
    if delay == 0.0:
        return None
    dt = config.tick_s / config.substeps
    groups = []
    for j in range(config.substeps):
        into = delay - j * dt
        if into >= dt:
            w = 1.0
        elif into <= 0.0:
            w = 0.0
        elif coil_tau_s == 0.0:
            # no coil (motor actuators: force follows the input at once): the mean
            w = into / dt
        else:
            w = 1.0 - math.expm1(-(dt - into) / coil_tau_s) / math.expm1(-dt / coil_tau_s)
        if groups and groups[-1][1] == w:
            groups[-1][0] += 1
        else:
            groups.append([1, w])
    return [tuple(g) for g in groups]


def coil_time_constant_s(model: mujoco.MjModel) -> float:
    """L/R of the coils (``<dcmotor>`` keeps it as ``dynprm[0]``); one value for all; 0 for
    ``motor`` actuators (no coil)."""
    taus = {float(model.actuator_dynprm[i, 0]) if _actuator_kind(model, i) == "dcmotor"
            else 0.0 for i in range(model.nu)}
    if len(taus) != 1:
        raise ValueError(f"coil time constants {sorted(taus)} differ: the input delay "
                         f"assumes one coil type")
    return taus.pop()


def sensor_lag_coefficients(config: PlantConfig) -> tuple[float, float, float]:
    """``(a, c0, c1)`` of the sensor lag over one tick: ``y1 = a y0 + c0 x0 + c1 x1``.

    Exact discretisation of y' = (x - y) / tau over one tick with x linear between the two
    tick samples (first-order hold). The true position is only sampled once per tick, and
    first-order hold is exact to O(T^2) for a smooth x. The plants carry it as
    r = a y + c0 x (all known after a tick), so that per tick
    y1 = r0 + c1 x1 and r1 = a r0 + (a c1 + c0) x1, with x = K q (counts from the centre).
    """
    tick, tau = config.tick_s, config.sensor_lag_s
    if tau > 0.0:
        a = math.exp(-tick / tau)
        c1 = 1.0 - tau * (1.0 - a) / tick
        c0 = (1.0 - a) - c1
        return a, c0, c1
    return 0.0, 0.0, 1.0


def noise_block(rng: np.random.Generator, config: PlantConfig) -> np.ndarray:
    """The next ``NOISE_BLOCK_TICKS`` x channels sensor noise samples, plus the sensor's offset
    (``config.sensor_offset_counts``).

    The offset rides with the noise: one addition per tick instead of two.
    """
    shape = (NOISE_BLOCK_TICKS, config.n_channels)
    noise = rng.uniform(-config.noise_counts, config.noise_counts, size=shape)
    if config.impulse_noise_prob > 0.0:
        hit = rng.random(shape) < config.impulse_noise_prob
        sign = np.where(rng.random(shape) < 0.5, -1.0, 1.0)
        noise += hit * sign * config.impulse_noise_counts
    return noise + config.sensor_offset_counts


def initial_qpos(config: PlantConfig, model: mujoco.MjModel, geometry, qpos: np.ndarray):
    """Write the resting pose of ``config.initial_counts`` into ``qpos`` (one simulation's)."""
    initial_m = ((np.array(config.initial_counts) - config.sensor_offset_counts)
                 / config.counts_per_m)
    if geometry is not None:
        rotation = geometry.forward_kinematics(initial_m)
        for name, value in geometry.joint_positions(rotation).items():
            joint = model.joint(name)
            qpos[joint.qposadr[0]:joint.qposadr[0] + len(value)] = value
    else:
        for name, value in zip(model_parts(config).joints, initial_m):
            qpos[int(model.joint(name).qposadr[0])] = value


def _view(array: np.ndarray, indices: list[int]) -> np.ndarray:
    """``array[indices]`` as a view when the indices are evenly spaced (else a copy: refused)."""
    if len(indices) == 1:
        return array[indices[0]:indices[0] + 1]
    stride = indices[1] - indices[0]
    if stride <= 0 or any(b - a != stride for a, b in zip(indices, indices[1:])):
        raise ValueError(f"indices {indices} are not evenly spaced: the model layout changed")
    return array[indices[0]:indices[-1] + 1:stride]
