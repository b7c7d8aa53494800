"""The reduced manipulator: the full model's parameters, three coordinates, a native step.

``PlantConfig(model="manipulator_reduced")`` is the 3P-S-S/S manipulator of
``models/manipulator/manipulator.xml`` with the platform's rotation as its only coordinates:
the sliders follow from it by the legs' fixed lengths (closed-form inverse kinematics), each
link is a rigid segment between its two ball joints (its mass and transverse inertia as three
point masses: one at each ball joint, one at its centre, which carry the link's mass, centre
and inertia exactly). The integrator (``models/manipulator_reduced/manipulator_reduced.c``)
takes the per-substep arithmetic of MuJoCo's ``implicitfast`` step on the full model: the
coil current advanced exactly over each substep (``<dcmotor>``, back-EMF), Coulomb friction
and the end stops as the same soft constraints, the viscous friction and the back-EMF
derivative implicit, gravity on every mass. Every parameter is read from the compiled full
MJCF of the same :class:`~sim.plant.PlantConfig` (masses, payload, friction, gravity, coil,
geometry, solver softness, timestep), so the two models cannot drift apart; the bounds it is
checked to are in ``models/manipulator_reduced/README.md`` (``make reduced-plant``).

:class:`ReducedPlant` is a :class:`~sim.plant.Plant` (``Plant(config)`` builds it for this
model): the same sensor model, input delay and interface; :class:`BatchReducedPlant` is the
batch stepper's counterpart. The full MuJoCo model stays the reference of every published
result.
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import math
import pathlib
import subprocess

import mujoco
import numpy as np

from sim.plant.batch import BATCH_PLANT_CLASSES, BatchPlant, one_plant
from sim.plant.plant import (
    MODELS_DIR,
    PLANT_CLASSES,
    ManipulatorGeometry,
    Plant,
    PlantConfig,
    load_model,
)

__all__ = ["SOURCE", "NSTATE", "ReducedParams", "reduced_params", "library", "ReducedPlant",
           "BatchReducedPlant", "initial_state"]

SOURCE = MODELS_DIR / "manipulator_reduced" / "manipulator_reduced.c"
#: One simulation's state: platform quaternion, angular velocity (world), coil currents.
NSTATE = 10
_REPO = pathlib.Path(__file__).resolve().parents[2]
# No contraction into fused multiply-adds and no fast-math: the same IEEE operations wherever
# it is built, so the loop's trace hashes do not depend on the compiler's choices.
_CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99")
_LEGS = ("a", "b", "c")
#: Constraint solve: most Newton iterations (each ends on an exact line search; a few suffice).
_SOLVER_ITERATIONS = 50


class ReducedParams(ctypes.Structure):
    """``rp_params`` of the C source (field for field)."""

    _fields_ = [
        ("dt_s", ctypes.c_double),
        ("p_m", (ctypes.c_double * 3) * 3),
        ("s_m", (ctypes.c_double * 3) * 3),
        ("link_sq_m2", ctypes.c_double),
        ("inertia_kg_m2", ctypes.c_double * 3),
        ("mass_a_kg", ctypes.c_double),
        ("mass_b_kg", ctypes.c_double),
        ("mass_c_kg", ctypes.c_double),
        ("gravity_m_s2", ctypes.c_double),
        ("damping_n_s_per_m", ctypes.c_double),
        ("frictionloss_n", ctypes.c_double),
        ("range_m", ctypes.c_double * 2),
        ("motorconst", ctypes.c_double),
        ("resistance_ohm", ctypes.c_double),
        ("decay", ctypes.c_double),
        ("supply_volts", ctypes.c_double),
        ("friction_b", ctypes.c_double),
        ("friction_r", ctypes.c_double),
        ("limit_b", ctypes.c_double),
        ("limit_k", ctypes.c_double),
        ("limit_imp", ctypes.c_double),
        ("limit_r", ctypes.c_double),
        ("iterations", ctypes.c_int),
    ]


def _one(values, what: str) -> float:
    """The one value all legs share (the C step assumes identical legs)."""
    distinct = sorted(set(float(v) for v in np.ravel(values)))
    if len(distinct) != 1:
        raise ValueError(f"{what} differ between the legs ({distinct}): the reduced model "
                         f"assumes three identical legs")
    return distinct[0]


def _softness(solref, solimp, dt_s: float, what: str) -> tuple[float, float, float]:
    """MuJoCo's ``(b, k, imp)`` of a constraint row: ``aref = -b v - k imp dist``, its time
    constant clamped to twice the timestep; one impedance (``solimp[0] == solimp[1]``)."""
    timeconst, dampratio = _one(solref[:, 0], what), _one(solref[:, 1], what)
    d0, dwidth = _one(solimp[:, 0], what), _one(solimp[:, 1], what)
    if d0 != dwidth:
        raise ValueError(f"{what} solimp {d0}..{dwidth}: the reduced model takes a constant "
                         f"impedance (solimp[0] == solimp[1])")
    tc = max(timeconst, 2.0 * dt_s)
    return 2.0 / (dwidth * tc), 1.0 / (dwidth * dwidth * tc * tc * dampratio * dampratio), d0


def reduced_params(config: PlantConfig, model: mujoco.MjModel | None = None) -> ReducedParams:
    """The C step's parameters for ``config``, read from its compiled full model."""
    if config.model != "manipulator_reduced":
        raise ValueError(f"model = {config.model!r}: reduced_params is for "
                         f"'manipulator_reduced'")
    model = load_model(config) if model is None else model
    geometry = ManipulatorGeometry(model)
    sliders = [model.joint(f"slider_{leg}") for leg in _LEGS]
    dofs = [int(j.dofadr[0]) for j in sliders]
    links = [model.body(f"link_{leg}") for leg in _LEGS]
    platform = model.body("platform")
    if not np.allclose(platform.iquat, [1, 0, 0, 0], atol=0, rtol=0) or \
            np.any(platform.ipos != 0.0):
        raise ValueError("the platform's inertia must be principal in its frame and centred "
                         "on the central joint")
    length = geometry.link_length_m
    link_mass = _one([b.mass[0] for b in links], "link masses")
    transverse = _one([b.inertia[:2] for b in links], "link transverse moments")
    for b in links:
        if not np.allclose(b.ipos, [0.0, 0.0, 0.5 * length], rtol=1e-9, atol=0.0):
            raise ValueError(f"link {b.name}'s centre of mass {b.ipos} is not its midpoint")
    # A rigid segment's mass, centre and transverse inertia as point masses: m_e at each end
    # (2 m_e (L/2)^2 = I), the rest at the centre. Its axial moment (the spin of an S-S link
    # about its own axis, 1.09e-8 kg m^2, an idle motion) is left out.
    end_kg = 2.0 * transverse / (length * length)
    if not end_kg * 2.0 < link_mass:
        raise ValueError(f"link inertia {transverse} kg m^2 is above a thin rod's: no "
                         f"point-mass equivalent with a positive centre mass")
    slider_kg = _one([model.body(f"slider_{leg}").mass[0] for leg in _LEGS], "slider masses")
    dt_s = float(model.opt.timestep)
    fr_b, _, fr_imp = _softness(model.dof_solref[dofs], model.dof_solimp[dofs], dt_s,
                                "slider friction rows'")
    lim_b, lim_k, lim_imp = _softness(model.jnt_solref[[j.id for j in sliders]],
                                      model.jnt_solimp[[j.id for j in sliders]], dt_s,
                                      "end stops'")
    # The legs' invweight0 differ only by the rounding of the geometry in the MJCF; the
    # regulariser only sets how nearly hard the rows are, so one mean value serves.
    invweight = float(np.mean(model.dof_invweight0[dofs]))
    tau_s = _one(model.actuator_dynprm[:, 0], "coil time constants")
    p = ReducedParams()
    p.dt_s = dt_s
    for i in range(3):
        for k in range(3):
            p.p_m[i][k] = float(geometry.platform_points_m[i, k])
            p.s_m[i][k] = float(geometry.slider_points_m[i, k])
    p.link_sq_m2 = length * length
    for k in range(3):
        p.inertia_kg_m2[k] = float(platform.inertia[k])
    p.mass_a_kg = slider_kg + end_kg
    p.mass_b_kg = end_kg
    p.mass_c_kg = link_mass - 2.0 * end_kg
    p.gravity_m_s2 = -float(model.opt.gravity[2])
    p.damping_n_s_per_m = _one(model.dof_damping[dofs], "slider damping")
    p.frictionloss_n = _one(model.dof_frictionloss[dofs], "slider frictionloss")
    p.range_m[0] = _one(model.jnt_range[[j.id for j in sliders], 0], "lower end stops")
    p.range_m[1] = _one(model.jnt_range[[j.id for j in sliders], 1], "upper end stops")
    p.motorconst = _one(model.actuator_gainprm[:, 1], "coil motor constants")
    p.resistance_ohm = _one(model.actuator_gainprm[:, 0], "coil resistances")
    p.decay = math.exp(-dt_s / tau_s)
    p.supply_volts = config.supply_volts
    # MuJoCo's regulariser R = (1 - imp) / imp * diagApprox, diagApprox = the dof's invweight0.
    p.friction_b = fr_b
    p.friction_r = (1.0 - fr_imp) / fr_imp * invweight
    p.limit_b, p.limit_k, p.limit_imp = lim_b, lim_k, lim_imp
    p.limit_r = (1.0 - lim_imp) / lim_imp * invweight
    p.iterations = _SOLVER_ITERATIONS
    return p


_LIBRARY = None


def library() -> ctypes.CDLL:
    """The compiled C step (built once per source and flags under ``build/plant/``)."""
    global _LIBRARY
    if _LIBRARY is not None:
        return _LIBRARY
    source = SOURCE.read_bytes()
    key = hashlib.sha256(source + " ".join(_CFLAGS).encode()).hexdigest()[:16]
    folder = _REPO / "build" / "plant" / f"reduced-{key}"
    folder.mkdir(parents=True, exist_ok=True)
    so = folder / "manipulator_reduced.so"
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not so.exists():
            tmp = folder / "manipulator_reduced.so.tmp"
            result = subprocess.run(["cc", *_CFLAGS, "-o", str(tmp), str(SOURCE), "-lm"],
                                    capture_output=True, text=True)
            if result.returncode != 0:
                raise RuntimeError(f"building the reduced plant failed:\n{result.stderr}")
            tmp.replace(so)
    lib = ctypes.CDLL(str(so))
    ptr = ctypes.c_void_p
    lib.rp_tick.argtypes = [ptr, ctypes.c_int, ptr, ctypes.c_int, ptr, ptr, ptr, ptr]
    lib.rp_tick.restype = None
    lib.rp_sliders.argtypes = [ptr, ctypes.c_int, ptr, ptr, ptr]
    lib.rp_sliders.restype = None
    _LIBRARY = lib
    return lib


def initial_state(config: PlantConfig, geometry: ManipulatorGeometry, out: np.ndarray) -> None:
    """Write the resting state of ``config.initial_counts`` into ``out`` (one simulation's)."""
    initial_m = ((np.array(config.initial_counts) - config.sensor_offset_counts)
                 / config.counts_per_m)
    mujoco.mju_mat2Quat(out[0:4], geometry.forward_kinematics(initial_m).reshape(-1))
    out[4:] = 0.0


class ReducedPlant(Plant):
    """:class:`~sim.plant.Plant` of ``model="manipulator_reduced"`` (built by ``Plant``).

    Members
    -------
    config : PlantConfig
    model : mujoco.MjModel
        The full model the parameters come from (not stepped).
    geometry : ManipulatorGeometry
    params : ReducedParams
    """

    def __init__(self, config: PlantConfig | None = None):
        self.config = config = PlantConfig(model="manipulator_reduced") if config is None \
            else config
        self.model = load_model(config)
        self.data = None
        self.geometry = ManipulatorGeometry(self.model)
        self.params = reduced_params(config, self.model)
        self._lib = library()
        self._state = np.zeros(NSTATE)
        self._qpos = np.zeros(3)
        self._qvel = np.zeros(3)
        self._act = self._state[7:10]
        self._tick_s = config.tick_s
        self._setup_sensor(config)
        groups = self._delay_groups or [(config.substeps, 0.0)]
        self._nsteps = np.array([n for n, _ in groups], dtype=np.intc)
        self._ctrl_groups = np.zeros((len(groups), 3))
        p = ctypes.addressof(self.params)
        self._tick_args = (p, 1, self._state.ctypes.data, len(groups), self._nsteps.ctypes.data,
                           self._ctrl_groups.ctypes.data, self._qpos.ctypes.data,
                           self._qvel.ctypes.data)
        self.reset()

    @property
    def time_s(self) -> float:
        return self._time_s

    @property
    def loop_violation_m(self) -> float:
        """0: the legs' lengths are the coordinates' definition, not a constraint."""
        return 0.0

    def platform_rotation(self) -> np.ndarray:
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, self._state[0:4])
        return mat.reshape(3, 3)

    def reset(self) -> np.ndarray:
        config = self.config
        initial_state(config, self.geometry, self._state)
        self._lib.rp_sliders(ctypes.addressof(self.params), 1, self._state.ctypes.data,
                             self._qpos.ctypes.data, self._qvel.ctypes.data)
        self._time_s = 0.0
        self._ticks = 0
        self._held = [0.0] * 3
        self._worst_violation_sq = 0.0
        return self._start_sensor()

    def step(self, volts) -> np.ndarray:
        """Hold ``volts`` (one per coil, clamped to the supply) for one tick; the sensor
        readings at its end (see :meth:`sim.plant.Plant.step`)."""
        ctrl = self._ctrl_groups
        ctrl[0] = volts
        values = ctrl[0].tolist()
        if not sum(map(abs, values)) < 1e10:
            raise ValueError(f"volts = {values} must be finite (magnitudes below 1e10)")
        if self._delay_groups is not None:
            # The full plant's input delay, the same float operations (Plant._delayed).
            for g, (_, group_volts) in enumerate(self._delayed(values)):
                ctrl[g] = group_volts
        self._lib.rp_tick(*self._tick_args)
        self._ticks += 1
        self._time_s = self._ticks * self._tick_s
        return self._sense()


class BatchReducedPlant(BatchPlant):
    """:class:`~sim.plant.batch.BatchPlant` of ``model="manipulator_reduced"`` (built by
    ``BatchPlant``): one C call steps every trial a tick; trial ``i`` reads exactly as
    ``ReducedPlant(configs[i])`` (the same operations per trial, the sensor model on arrays
    as BatchPlant's)."""

    def __init__(self, configs, *, nthread: int = 0):
        self.configs = one_plant(configs)
        config = self.configs[0]
        self.model = load_model(config)
        self.geometry = ManipulatorGeometry(self.model)
        self.params = reduced_params(config, self.model)
        self._lib = library()
        self.n_trials = len(self.configs)
        self.n_channels = 3
        self._state = np.zeros((self.n_trials, NSTATE))
        self._q = np.zeros((self.n_trials, 3))
        self._qdot = np.zeros((self.n_trials, 3))
        self._setup_sensor(config)
        groups = self._delay_groups or [(config.substeps, 0.0)]
        self._nsteps = np.array([n for n, _ in groups], dtype=np.intc)
        self._ctrl = np.zeros((len(groups), self.n_trials, 3))
        self.reset()

    def _slider(self) -> np.ndarray:
        return self._q

    def _violation_sq(self) -> np.ndarray:
        # The legs' lengths are the coordinates' definition, not a constraint.
        return np.zeros(self.n_trials)

    def reset(self) -> np.ndarray:
        for i, config in enumerate(self.configs):
            initial_state(config, self.geometry, self._state[i])
        self._lib.rp_sliders(ctypes.addressof(self.params), self.n_trials,
                             self._state.ctypes.data, self._q.ctypes.data,
                             self._qdot.ctypes.data)
        self._held = np.zeros((self.n_trials, 3))
        self._worst_violation_sq = self._violation_sq()
        return self._start_sensor()

    def _advance(self, volts: np.ndarray) -> None:
        if self._delay_groups is None:
            self._ctrl[0] = volts
        else:
            for g, (_, group_volts) in enumerate(self._delayed(volts)):
                self._ctrl[g] = group_volts
        self._lib.rp_tick(ctypes.addressof(self.params), self.n_trials,
                          self._state.ctypes.data, len(self._nsteps), self._nsteps.ctypes.data,
                          self._ctrl.ctypes.data, self._q.ctypes.data, self._qdot.ctypes.data)


PLANT_CLASSES["manipulator_reduced"] = ReducedPlant
BATCH_PLANT_CLASSES["manipulator_reduced"] = BatchReducedPlant
