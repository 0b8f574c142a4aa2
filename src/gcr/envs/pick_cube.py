"""SERL's Pick cube through gym-hil's Panda scene: lift a cube 10 cm off the table.

gym-hil samples the cube with the global NumPy RNG; we place it from the env's own RNG so that
seeds make episodes repeatable. Success is gym-hil's own ``succeed`` flag from its ``step``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from gcr.envs.base import EnvConfig, GcrEnv, TaskSpec
from gcr.envs.render import apply_fast_model_settings, apply_fast_scene_flags, lean_render_model, set_geom_groups

#: gym-hil's cube sampling bounds (x, y) in metres.
CUBE_BOUNDS = np.array([[0.3, -0.15], [0.5, 0.15]])
#: Metres of end-effector motion per unit action per step.
ACTION_SCALE = 0.03
_CAMERAS = {"front": "front", "wrist": "handcam_rgb"}

SPEC = TaskSpec(
    name="pick_cube",
    description="Panda picks a cube off a table and lifts it 10 cm (SERL Pick cube, gym-hil scene)",
    simulator="gym-hil",
    episode_length=100,
    control_hz=10.0,
    action_names=("dx", "dy", "dz", "gripper"),
    rotation="fixed",
)


class PickCubeEnv(GcrEnv):
    def __init__(self, config: EnvConfig | None = None):
        super().__init__(SPEC, config or EnvConfig())

    def _build_sim(self) -> None:
        from gym_hil.envs.panda_pick_gym_env import PandaPickCubeGymEnv
        from gym_hil.mujoco_gym_env import GymRenderingSpec

        s = self.config.render_px
        self.base = PandaPickCubeGymEnv(
            control_dt=1.0 / self.control_hz,
            render_spec=GymRenderingSpec(height=s, width=s),
            image_obs=False,
            reward_type="sparse",
            random_block_position=False,
        )
        # gym-hil opens a renderer with stock settings in its constructor; ours replaces it.
        self.base.close()
        self.model: mujoco.MjModel = self.base.model
        self.data: mujoco.MjData = self.base.data
        self._renderer: mujoco.Renderer | None = None
        self._option = mujoco.MjvOption()
        if self.config.geometry == "collision":
            set_geom_groups(self._option, {2: False, 3: True})
        self._cam_ids = {
            name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, mj) for name, mj in _CAMERAS.items()
        }
        self._block_z = float(self.model.geom("block").size[2])
        self._last_succeed = False

    def _renderer_for(self) -> mujoco.Renderer:
        if self._renderer is None:
            s = self.config.render_px
            # "lean": a copy with simplified meshes draws this model's data (the physics is untouched)
            model = lean_render_model(self.model) if self.config.geometry == "lean" else self.model
            if self.config.fast_render:
                apply_fast_model_settings(model, s, s)
            self._renderer = mujoco.Renderer(model, height=s, width=s)
            if self.config.fast_render:
                apply_fast_scene_flags(self._renderer.scene)
        return self._renderer

    def _sim_state_dims(self) -> tuple[int, int]:
        return 18, 10

    def _sim_reset(self, rng: np.random.Generator) -> None:
        self.base.reset()
        xy = rng.uniform(CUBE_BOUNDS[0], CUBE_BOUNDS[1])
        self.data.jnt("block").qpos[:3] = (xy[0], xy[1], self._block_z)
        self.data.jnt("block").qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        mujoco.mj_forward(self.model, self.data)
        self.base._z_init = float(self.data.sensor("block_pos").data[2])
        self.base._z_success = self.base._z_init + 0.1
        self._last_succeed = False

    def _sim_step(self, action: np.ndarray) -> None:
        gripper_now = self.data.ctrl[self.base._gripper_ctrl_id] / 255.0
        gripper_target = (action[3] + 1.0) / 2.0
        full = np.zeros(7)
        full[:3] = action[:3] * ACTION_SCALE
        full[6] = gripper_target - gripper_now
        # gym-hil's step applies the action with its operational-space controller and reports
        # its own success; its `terminated` is ignored (episodes have a fixed length).
        _, _, _, _, info = self.base.step(full)
        self._last_succeed = bool(info["succeed"])

    def _sim_render(self, camera: str) -> np.ndarray:
        r = self._renderer_for()
        r.update_scene(self.data, camera=self._cam_ids[camera], scene_option=self._option)
        return r.render()

    def _tcp(self) -> np.ndarray:
        return self.data.sensor("2f85/pinch_pos").data.copy()

    def _sim_proprio(self) -> np.ndarray:
        ids = self.base._panda_dof_ids
        grip = self.data.ctrl[self.base._gripper_ctrl_id] / 255.0
        return np.concatenate([self._tcp(), [grip], self.data.qpos[ids], self.data.qvel[ids]])

    def _sim_privileged(self) -> np.ndarray:
        pos = self.data.sensor("block_pos").data
        quat = self.data.jnt("block").qpos[3:7]
        return np.concatenate([pos, quat, pos - self._tcp()])

    def sim_success(self) -> bool:
        return self._last_succeed

    def expert_state(self) -> dict[str, np.ndarray]:
        return {
            "eef_pos": self._tcp(),
            "gripper": np.array([self.data.ctrl[self.base._gripper_ctrl_id] / 255.0]),
            "cube_pos": self.data.sensor("block_pos").data.copy(),
            "cube_z_init": np.array([self.base._z_init]),
        }

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
