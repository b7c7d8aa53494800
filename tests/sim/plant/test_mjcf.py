"""A user's own plant: an MJCF file named in a design file's ``[plant]`` section, checked on
load (``sim.plant.check_mjcf``) and run in closed loop with the RTL, through the same loading
path as the shipped models."""

import numpy as np
import pytest

from gen import design_file as df
from sim.experiments import RTL_BUILD_ROOT
from sim.loop import controller_latency_s, default_maneuvers
from sim.plant import CENTRE_COUNTS, Plant, PlantConfig
from sim.runs import run_harness

#: One slider on a spring, driven by a voice coil like the Table V rig's (Table I's coil,
#: 24.55 g), end stops at +-6 mm. The spring (200 N/m: 0.11 N at 0.55 mm) is a disturbance the
#: controller does not know about.
SPRING_RIG = """<mujoco model="spring_rig">
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicitfast" solver="Newton" iterations="50" tolerance="1e-10">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="carriage">
      <joint name="{joint}" type="slide" axis="0 0 1" range="-0.006 0.006" stiffness="200"
          damping="0.16" frictionloss="0.5" solreflimit="1e-9 1"
          solimplimit="0.9999 0.9999 0.001 0.5 2" solreffriction="1e-9 1"
          solimpfriction="0.9999 0.9999 0.001 0.5 2"/>
      <inertial pos="0 0 0" mass="24.55e-3" diaginertia="1e-6 1e-6 1e-6"/>
      <geom type="cylinder" size="0.006 0.005" contype="0" conaffinity="0" density="0"/>
    </body>
    <body name="other">
      <joint name="hinge" type="hinge"/>
      <geom size="0.01" mass="0.01" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""
COIL = '<dcmotor name="coil" joint="{joint}" motorconst="3.31 3.31" resistance="8.7" ' \
       'inductance="327e-6 0" ctrlrange="-24 24"/>'


def write_rig(path, *, joint="spring_slider", actuators=None):
    actuators = COIL.format(joint=joint) if actuators is None else actuators
    path.write_text(SPRING_RIG.format(joint=joint, actuators=actuators))
    return path


def design_text(mjcf, actuators='["coil"]', joints='["spring_slider"]'):
    return (f'preset = "experiment"\n[plant]\nmjcf = "{mjcf}"\nactuators = {actuators}\n'
            f'joints = {joints}\nseed = 4\n')


def test_a_user_mjcf_loads_through_the_design_file(tmp_path):
    write_rig(tmp_path / "rig.xml")
    path = tmp_path / "rig.toml"
    path.write_text(design_text("rig.xml"))
    design = df.load(path)
    assert design.hash == df.preset("experiment").hash      # [plant] is not the gateware
    plant_cfg = PlantConfig.for_design(design)
    assert plant_cfg.model == "custom" and plant_cfg.n_channels == 1
    # the controller's friction assumption where the section says nothing
    assert plant_cfg.coulomb_n == design.controller.coulomb_n
    plant = Plant(plant_cfg)
    # the spring pulls a displaced slider back: with 0 V it returns towards 0
    rest = plant.reset()
    assert abs(int(rest[0]) - CENTRE_COUNTS) <= 8
    pushed = [plant.step([6.0]) for _ in range(200)]
    assert pushed[-1][0] > CENTRE_COUNTS + 500


@pytest.mark.parametrize("change, message", [
    ({"mjcf": "missing.xml"}, r"mjcf = '\S*missing.xml': no such file"),
    ({"joints": ("slider",)}, r"has no joint 'slider': allowed 'spring_slider', 'hinge'"),
    ({"joints": ("hinge",)}, r"joint 'hinge' is not a slide joint"),
    ({"actuators": ("motor_a",)}, r"has no actuator 'motor_a': allowed 'coil'"),
    ({"actuators": ("coil", "coil2"), "joints": ("spring_slider",)},
     r"2 actuators \['coil', 'coil2'\] for 1 sensed joints"),
])
def test_bad_user_mjcf_is_one_clear_error(tmp_path, change, message):
    write_rig(tmp_path / "rig.xml")
    fields = {"mjcf": str(tmp_path / "rig.xml"), "actuators": ("coil",),
              "joints": ("spring_slider",)}
    fields.update({k: str(tmp_path / v) if k == "mjcf" else v for k, v in change.items()})
    with pytest.raises(ValueError, match=message) as info:
        PlantConfig(**fields)
    assert "\n" not in str(info.value)


def test_wrong_actuator_count_and_kind_are_refused(tmp_path):
    two = COIL.format(joint="spring_slider") + COIL.format(joint="spring_slider").replace(
        'name="coil"', 'name="coil2"')
    write_rig(tmp_path / "two.xml", actuators=two)
    with pytest.raises(ValueError, match=r"has 2 actuators \['coil', 'coil2'\]; the design "
                                         r"names 1: allowed exactly one per channel"):
        PlantConfig(mjcf=str(tmp_path / "two.xml"), actuators=("coil",),
                    joints=("spring_slider",))
    write_rig(tmp_path / "pos.xml",
              actuators='<position name="servo" joint="spring_slider" kp="100"/>')
    with pytest.raises(ValueError, match=r"actuator 'servo' is not a dcmotor or motor"):
        PlantConfig(mjcf=str(tmp_path / "pos.xml"), actuators=("servo",),
                    joints=("spring_slider",))
    write_rig(tmp_path / "force.xml",
              actuators='<motor name="force" joint="spring_slider" gear="0.4"/>')
    plant = Plant(PlantConfig(mjcf=str(tmp_path / "force.xml"), actuators=("force",),
                              joints=("spring_slider",), input_delay_s=10e-6))
    assert np.isnan(plant.coil_current_a).all()       # a motor has no coil
    pushed = [plant.step([5.0]) for _ in range(100)]     # 2 N up against 0.24 N of gravity
    assert pushed[-1][0] > CENTRE_COUNTS + 1000


def test_a_design_file_with_a_missing_name_fails_before_anything_is_built(tmp_path):
    write_rig(tmp_path / "rig.xml")
    path = tmp_path / "rig.toml"
    path.write_text(design_text("rig.xml", joints='["carriage"]'))
    design = df.load(path)        # gen checks types and counts, sim.plant the MJCF itself
    with pytest.raises(ValueError, match=r"rig.xml' has no joint 'carriage'"):
        PlantConfig.for_design(design)


@pytest.mark.slow
def test_user_mjcf_in_closed_loop_with_the_rtl_equals_the_intmodel(tmp_path):
    """The spring rig with the experiment controller and the RTL (native Verilator harness)
    in the loop: the RTL equals the IntModel on every tick, and the slider goes to the
    target and back."""
    write_rig(tmp_path / "rig.xml")
    path = tmp_path / "rig.toml"
    path.write_text(design_text("rig.xml"))
    design = df.load(path)
    cfg = design.controller
    plant_cfg = PlantConfig.for_design(design, input_delay_s=controller_latency_s(cfg))
    # the default set of a one-channel design: 1 mm up, back, 1 mm down, 25 ms apart
    maneuvers = default_maneuvers(cfg, ticks_per_maneuver=520, lead_ticks=20)
    assert [m.targets_counts for m in maneuvers] == [(CENTRE_COUNTS + 5460,), (CENTRE_COUNTS,),
                                                     (CENTRE_COUNTS - 5460,)]
    # the experiments' build root: their one-channel harness is this one (one build, shared)
    res = run_harness(cfg, Plant(plant_cfg), maneuvers, 1580, RTL_BUILD_ROOT,
                      check=True, log=lambda *a: None)
    assert res["mismatches"] == 0
    true_um = (np.asarray(res["true"])[:, 0] - CENTRE_COUNTS) / cfg.sensor_gain_counts_per_um
    # at the end of each 25 ms segment, within the paper's +-30 um band of the target
    for end, target_um in ((539, 1000.0), (1059, 0.0), (1579, -1000.0)):
        assert abs(true_um[end] - target_um) < 30, (end, true_um[end])
