"""RoboMimic Lift / Can / Square, MimicGen-style Stack and Coffee (``gcr.envs.coffee``) on robosuite 1.5.2, at ~5 Hz.

The arm runs robosuite's OSC_POSE controller in delta mode. Tasks whose end-effector rotation
is fixed (Can) or yaw-only (Square, Stack) keep a target orientation here and send the rotation
delta that steers the hand back to it, so roll/pitch never drift however long the episode.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import os

import numpy as np

from gcr.envs.base import EnvConfig, GcrEnv, TaskSpec
from gcr.envs.render import apply_fast_model_settings, apply_fast_scene_flags
from gcr.errors import GcrError

_CAMERAS = {"front": "agentview", "wrist": "robot0_eye_in_hand"}
_ROBOTS = {"panda": "Panda", "iiwa": "IIWA"}
#: OSC_POSE's default output limit for rotation deltas (rad per unit action).
_ROT_SCALE = 0.5

_POS = ("dx", "dy", "dz")
_LIFT = TaskSpec(
    name="lift",
    description="Lift a cube off the table (RoboMimic Lift); free end-effector rotation",
    simulator="robosuite",
    episode_length=400,
    control_hz=5.0,
    action_names=_POS + ("droll", "dpitch", "dyaw", "gripper"),
    rotation="free",
    embodiments=("panda", "iiwa"),
    extra={"env_name": "Lift", "object_key": "cube"},
)

SPECS = {
    "lift": _LIFT,
    # Not one of the paper's tasks: Lift with the rotation held, as the paper simplifies Can, so that a
    # CPU-scale agent explores 4 action dimensions instead of 7 (the paper's Lift turns the hand freely).
    "lift_fixed": dataclasses.replace(
        _LIFT,
        name="lift_fixed",
        description="Lift with the end-effector rotation fixed (a CPU-scale variant of lift, not the paper's)",
        action_names=_POS + ("gripper",),
        rotation="fixed",
    ),
    "can": TaskSpec(
        name="can",
        description="Pick a can and place it in its bin (RoboMimic Can / PickPlaceCan); rotation fixed",
        simulator="robosuite",
        episode_length=400,
        control_hz=5.0,
        action_names=_POS + ("gripper",),
        rotation="fixed",
        embodiments=("panda", "iiwa"),
        extra={"env_name": "PickPlaceCan", "object_key": "Can"},
    ),
    "square": TaskSpec(
        name="square",
        description="Put the square nut on its peg (RoboMimic Square / NutAssemblySquare); yaw-only rotation",
        simulator="robosuite",
        episode_length=400,
        control_hz=5.0,
        action_names=_POS + ("dyaw", "gripper"),
        rotation="yaw",
        embodiments=("panda", "iiwa"),
        extra={"env_name": "NutAssemblySquare", "object_key": "SquareNut"},
    ),
    "stack": TaskSpec(
        name="stack",
        description="Stack the red cube on the green one (MimicGen Stack D0 start distribution); yaw-only",
        simulator="robosuite",
        episode_length=800,
        control_hz=5.0,
        action_names=_POS + ("dyaw", "gripper"),
        rotation="yaw",
        extra={"env_name": "Stack", "object_key": "cubeA"},
    ),
    "coffee": TaskSpec(
        name="coffee",
        description="Put the pod in the coffee machine's holder and close the lid (MimicGen Coffee D0 start "
        "distribution; gcr's own MJCF); yaw-only",
        simulator="robosuite",
        episode_length=800,
        control_hz=5.0,
        action_names=_POS + ("dyaw", "gripper"),
        rotation="yaw",
        # Registers the environment class with robosuite when imported.
        extra={"env_name": "GcrCoffee", "object_key": "pod", "module": "gcr.envs.coffee"},
    ),
}


def _quiet_robosuite() -> None:
    os.environ.setdefault("ROBOSUITE_LOG_LEVEL", "ERROR")
    for name in ("robosuite", "robosuite_logs"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (robust near 0 and pi)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_rotvec()


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class RobosuiteEnv(GcrEnv):
    def __init__(self, task: str, config: EnvConfig | None = None):
        super().__init__(SPECS[task], config or EnvConfig())

    def _build_sim(self) -> None:
        _quiet_robosuite()
        import robosuite as suite
        from robosuite.controllers import load_composite_controller_config

        _quiet_robosuite()
        if "module" in self.task.extra:
            importlib.import_module(self.task.extra["module"])
        robot = _ROBOTS[self.config.embodiment]
        cams = [_CAMERAS[c] for c in self.config.cameras]
        s = self.config.render_px
        self.env = suite.make(
            self.task.extra["env_name"],
            robots=robot,
            controller_configs=load_composite_controller_config(controller="BASIC", robot=robot),
            has_renderer=False,
            has_offscreen_renderer=bool(cams),
            use_camera_obs=bool(cams),
            use_object_obs=True,
            camera_names=cams or "agentview",
            camera_heights=s,
            camera_widths=s,
            control_freq=int(round(self.control_hz)),
            horizon=self.episode_length,
            ignore_done=True,
            hard_reset=not self.config.soft_reset,
            reward_shaping=False,
            render_collision_mesh=self.config.geometry == "collision",
            render_visual_mesh=self.config.geometry == "visual",
        )
        self._cams = dict(zip(self.config.cameras, cams))
        self._tuned_ctx = None
        self._raw: dict = {}
        #: robosuite's own sparse reward for the last step (1.0 exactly when its success check holds)
        self.sim_reward = 0.0
        self._target_ori: np.ndarray | None = None
        self._reset_raw(np.random.default_rng(0))

    # robosuite draws placements and joint noise from one Generator its samplers share (and a
    # few paths from global NumPy): re-seed that very object in place from the env's generator.
    def _reset_raw(self, rng: np.random.Generator) -> None:
        self._make_current()
        seed = int(rng.integers(2**31 - 1))
        self.env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        state = np.random.get_state()
        np.random.seed(seed)
        try:
            self._raw = self.env.reset()
        finally:
            np.random.set_state(state)
        self._tune_renderer()
        # Observe again: robosuite's reset() returns some object observables before they are
        # updated (PickPlaceCan and NutAssembly report a zero object-state), and its frames may
        # come from a context the line above just re-created.
        self._raw = self.env._get_observations(force_update=True)
        self._target_ori = self._eef_ori_base()

    def _make_current(self) -> None:
        """robosuite binds its GL context once, at creation. Another env's context (or one being
        freed when a closed env is collected) can be current by now, and robosuite would then
        draw into it and return black or garbage frames; so bind ours before every render."""
        ctx = getattr(self.env.sim, "_render_context_offscreen", None)
        if ctx is not None:
            ctx.gl_ctx.make_current()

    def _tune_renderer(self) -> None:
        """Apply the fast settings to a new robosuite context (again after a hard reset).

        (Collision geometry needs nothing here: robosuite sets those geom groups from
        ``render_collision_mesh`` at every reset.)"""
        ctx = getattr(self.env.sim, "_render_context_offscreen", None)
        if ctx is None or ctx is self._tuned_ctx or not self.config.fast_render:
            return
        s = self.config.render_px
        apply_fast_model_settings(self.env.sim.model._model, s, s)
        ctx.con.free()
        ctx._set_mujoco_context_and_buffers()
        apply_fast_scene_flags(ctx.scn)
        self._tuned_ctx = ctx

    @property
    def _ctrl(self):
        return self.env.robots[0].composite_controller.part_controllers["right"]

    def _eef_ori_base(self) -> np.ndarray:
        c = self._ctrl
        site = self.env.sim.model.site_name2id(c.ref_name)
        r_world = np.array(self.env.sim.data.site_xmat[site]).reshape(3, 3)
        return c.origin_ori.T @ r_world

    def _sim_state_dims(self) -> tuple[int, int]:
        return self._sim_proprio().shape[0], self._sim_privileged().shape[0]

    def _sim_reset(self, rng: np.random.Generator) -> None:
        self._reset_raw(rng)

    def _sim_step(self, action: np.ndarray) -> None:
        full = np.zeros(7)
        full[:3] = action[:3]
        full[6] = action[-1]
        rotation = self.task.rotation
        if rotation == "free":
            full[3:6] = action[3:6]
        else:
            if rotation == "yaw":
                self._target_ori = _rot_z(float(action[3]) * _ROT_SCALE) @ self._target_ori
            err = _rotvec(self._target_ori @ self._eef_ori_base().T)
            full[3:6] = np.clip(err / _ROT_SCALE, -1.0, 1.0)
        self._make_current()
        self._raw, self.sim_reward, _, _ = self.env.step(full)

    def observe(self) -> dict:
        """The observation of the current simulator state, read again: after the state was set
        directly (``env.env.sim``), the last step's observation is stale."""
        self._make_current()
        self._raw = self.env._get_observations(force_update=True)
        return self._observation()

    def _sim_render(self, camera: str) -> np.ndarray:
        if camera not in self._cams:
            raise GcrError(
                f"camera {camera!r} is not rendered by this env; create it with cameras including {camera!r}"
            )
        # robosuite renders in OpenGL convention (bottom row first): flip to upright.
        return np.ascontiguousarray(self._raw[self._cams[camera] + "_image"][::-1])

    def _sim_proprio(self) -> np.ndarray:
        r = self._raw
        keys = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos", "robot0_joint_vel")
        return np.concatenate([np.asarray(r[k], dtype=np.float32) for k in keys])

    def _sim_privileged(self) -> np.ndarray:
        return np.asarray(self._raw["object-state"], dtype=np.float32)

    def sim_success(self) -> bool:
        return bool(self.env._check_success())

    def expert_state(self) -> dict[str, np.ndarray]:
        r = self._raw
        out = {
            "eef_pos": np.array(r["robot0_eef_pos"]),
            "eef_yaw": np.array([_yaw_of(self._eef_ori_base())]),
            "gripper_qpos": np.array(r["robot0_gripper_qpos"]),
            "joint_pos": np.array(r["robot0_joint_pos"]),
        }
        for key, val in r.items():
            if key.endswith("_pos") or key.endswith("_quat"):
                if not key.startswith("robot0"):
                    out[key] = np.array(val)
        e, data = self.env, self.env.sim.data
        name = self.task.name
        if name == "can":
            out["place_pos"] = np.array(e.target_bin_placements[e.object_to_id["can"]])
        elif name == "square":
            nut = e.nuts[e.nut_to_id["square"]]
            out["handle_pos"] = np.array(data.site_xpos[e.sim.model.site_name2id(nut.important_sites["handle"])])
            out["place_pos"] = np.array(data.body_xpos[e.peg1_body_id])
        elif name == "stack":
            out["place_pos"] = np.array(r["cubeB_pos"])
        elif name == "coffee":
            out["place_pos"] = e.seated_pod_pos()
            out["rim_pos"] = e.holder_rim
            out["hinge_pos"] = np.array(data.site_xpos[e.hinge_site])
            out["lid_angle"] = np.array([e.lid_angle])
            out["pod_in_holder"] = np.array([float(e.pod_in_holder())])
        return out

    def close(self) -> None:
        # Free the MuJoCo render context with its own GL context bound. Left to the garbage
        # collector, it is freed later in whatever context is current then, deleting another
        # live env's framebuffers (their GL object ids coincide): that env then renders garbage.
        ctx = getattr(self.env.sim, "_render_context_offscreen", None)
        if ctx is not None:
            ctx.gl_ctx.make_current()
            ctx.con.free()
        self.env.close()


def _yaw_of(r: np.ndarray) -> float:
    return float(np.arctan2(r[1, 0], r[0, 0]))
