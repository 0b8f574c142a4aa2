"""Offscreen rendering settings that make MuJoCo usable on a CPU.

Stock settings draw a 4096² shadow map and 4× multisampled buffers for every frame; on a
software renderer (OSMesa/llvmpipe) that costs tens of milliseconds a camera whatever the image
size. Fast mode turns them, reflections and the skybox off and sizes the buffer to the image.
"""

from __future__ import annotations

import mujoco


def apply_fast_model_settings(model: mujoco.MjModel, width: int, height: int) -> None:
    """Must run before the GL context is created: MjrContext bakes these in."""
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0
    model.vis.global_.offwidth = width
    model.vis.global_.offheight = height


def apply_fast_scene_flags(scene: mujoco.MjvScene) -> None:
    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0


def set_geom_groups(option: mujoco.MjvOption, visible: dict[int, bool]) -> None:
    for group, on in visible.items():
        option.geomgroup[group] = 1 if on else 0
