"""Coffee (MimicGen Coffee D0's task) on robosuite 1.5.2, built from gcr's own MJCF.

Put the pod into the machine's holder and close the lid. MimicGen's environment needs
robosuite 1.4.1 and its assets are under a non-commercial licence, so neither is used: the
machine is ``assets/coffee_machine.xml`` (a cup of wall boxes, a hinged lid) and the pod a
robosuite cylinder. D0: the machine is fixed, the pod starts in a small box with random yaw,
the lid starts open, resting past vertical so it does not close by itself.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import CylinderObject, MujocoXMLObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import array_to_string
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.placement_samplers import UniformRandomSampler
from robosuite.utils.transform_utils import convert_quat

ASSET = Path(__file__).parent / "assets" / "coffee_machine.xml"
#: Holder centre on the table (metres from the table centre) and the pod's start box (D0).
MACHINE_XY = (0.0, 0.06)
POD_CENTRE = (-0.04, -0.14)
POD_HALF_RANGE = 0.03
POD_RADIUS, POD_HALF_HEIGHT = 0.02, 0.022
#: Lid angle the episode starts with (rad; the joint's upper limit is 1.92) and success bounds.
LID_OPEN = 1.9
LID_CLOSED_BELOW = 0.1
#: The pod counts as in the holder when its centre is this close to the cup's axis (5 mm
#: clearance upright) and below the rim by this much (it sits 2.6 cm below when seated).
POD_XY_TOL = 0.01
POD_BELOW_RIM = 0.01


class CoffeeMachine(MujocoXMLObject):
    def __init__(self, name: str):
        super().__init__(str(ASSET), name=name, joints=None, obj_type="all", duplicate_collision_geoms=True)


class GcrCoffee(ManipulationEnv):
    """Single-arm coffee task; keyword arguments as robosuite's Stack (the ones gcr passes)."""

    def __init__(
        self,
        robots,
        table_full_size=(0.8, 0.8, 0.05),
        table_friction=(1.0, 5e-3, 1e-4),
        use_object_obs=True,
        reward_scale=1.0,
        reward_shaping=False,
        **kwargs,
    ):
        self.table_full_size = table_full_size
        self.table_friction = table_friction
        self.table_offset = np.array((0, 0, 0.8))
        self.reward_scale = reward_scale
        self.reward_shaping = reward_shaping
        self.use_object_obs = use_object_obs
        self.placement_initializer = None
        super().__init__(robots=robots, **kwargs)

    # --- model --------------------------------------------------------------------------------
    def _load_model(self) -> None:
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](self.table_full_size[0]))
        arena = TableArena(
            table_full_size=self.table_full_size, table_friction=self.table_friction, table_offset=self.table_offset
        )
        arena.set_origin([0, 0, 0])
        self.machine = CoffeeMachine("machine")
        base = self.table_offset + np.array([*MACHINE_XY, 0.0])
        self.machine.get_obj().set("pos", array_to_string(base))
        self.pod = CylinderObject(
            name="pod",
            size=[POD_RADIUS, POD_HALF_HEIGHT],
            rgba=[0.55, 0.27, 0.12, 1],
            density=400,
            friction=[1.0, 0.01, 0.001],
            solref=[0.01, 1.0],
        )
        self.placement_initializer = UniformRandomSampler(
            name="PodSampler",
            mujoco_objects=self.pod,
            x_range=[-POD_HALF_RANGE, POD_HALF_RANGE],
            y_range=[-POD_HALF_RANGE, POD_HALF_RANGE],
            rotation=None,
            ensure_object_boundary_in_range=False,
            ensure_valid_placement=False,
            reference_pos=self.table_offset + np.array([*POD_CENTRE, 0.0]),
            z_offset=0.001,
            rng=self.rng,
        )
        self.model = ManipulationTask(
            mujoco_arena=arena, mujoco_robots=[robot], mujoco_objects=[self.machine, self.pod]
        )

    def _setup_references(self) -> None:
        super()._setup_references()
        m = self.sim.model
        self.pod_body_id = m.body_name2id(self.pod.root_body)
        self.hinge_qpos = m.get_joint_qpos_addr(self.machine.naming_prefix + "hinge")
        self.hinge_site = m.site_name2id(self.machine.naming_prefix + "hinge_site")
        self.floor_site = m.site_name2id(self.machine.naming_prefix + "holder_floor")
        self.rim_site = m.site_name2id(self.machine.naming_prefix + "holder_rim")

    def _reset_internal(self) -> None:
        super()._reset_internal()
        if not self.deterministic_reset:
            for pos, quat, obj in self.placement_initializer.sample().values():
                self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([np.array(pos), np.array(quat)]))
        self.sim.data.qpos[self.hinge_qpos] = LID_OPEN
        self.sim.data.qvel[self.sim.model.get_joint_qvel_addr(self.machine.naming_prefix + "hinge")] = 0.0
        self.sim.forward()

    # --- state --------------------------------------------------------------------------------
    def set_scene(self, pod_pos, lid_angle: float) -> None:
        """Put the pod (upright, at rest) at ``pod_pos`` and the lid at ``lid_angle``: for tests
        of the success check and pictures of goal states."""
        d, m = self.sim.data, self.sim.model
        d.set_joint_qpos(self.pod.joints[0], np.concatenate([np.asarray(pod_pos, dtype=float), [1.0, 0, 0, 0]]))
        d.set_joint_qvel(self.pod.joints[0], np.zeros(6))
        d.qpos[self.hinge_qpos] = lid_angle
        d.qvel[m.get_joint_qvel_addr(self.machine.naming_prefix + "hinge")] = 0.0
        self.sim.forward()

    def seated_pod_pos(self) -> np.ndarray:
        """Where the pod's centre is when it stands on the holder's floor."""
        return self.holder_floor + np.array([0.0, 0.0, POD_HALF_HEIGHT])

    @property
    def lid_angle(self) -> float:
        return float(self.sim.data.qpos[self.hinge_qpos])

    @property
    def holder_floor(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.floor_site])

    @property
    def holder_rim(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.rim_site])

    def pod_in_holder(self) -> bool:
        pod, rim = self.sim.data.body_xpos[self.pod_body_id], self.holder_rim
        return bool(np.linalg.norm(pod[:2] - rim[:2]) < POD_XY_TOL and pod[2] < rim[2] - POD_BELOW_RIM)

    def _check_success(self) -> bool:
        return self.pod_in_holder() and self.lid_angle < LID_CLOSED_BELOW

    def reward(self, action=None) -> float:
        return (self.reward_scale or 1.0) * float(self._check_success())

    def _setup_observables(self) -> OrderedDict:
        observables = super()._setup_observables()
        if not self.use_object_obs:
            return observables
        modality = "object"

        @sensor(modality=modality)
        def pod_pos(obs_cache):
            return np.array(self.sim.data.body_xpos[self.pod_body_id])

        @sensor(modality=modality)
        def pod_quat(obs_cache):
            return convert_quat(np.array(self.sim.data.body_xquat[self.pod_body_id]), to="xyzw")

        @sensor(modality=modality)
        def holder_pos(obs_cache):
            return self.holder_floor

        @sensor(modality=modality)
        def lid_angle(obs_cache):
            return np.array([self.lid_angle])

        pf = self._get_arm_prefixes(self.robots[0], include_robot_name=False)[0]
        full = self._get_arm_prefixes(self.robots[0])[0]
        sensors = [
            pod_pos,
            pod_quat,
            holder_pos,
            lid_angle,
            self._get_obj_eef_sensor(full, "pod_pos", f"{pf}gripper_to_pod", modality),
        ]
        for s in sensors:
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables
