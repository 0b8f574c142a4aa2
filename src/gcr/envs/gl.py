"""Pick an OpenGL backend for MuJoCo before anything imports it.

MuJoCo reads ``MUJOCO_GL`` once, at import; on a headless machine the wrong value fails late and
cryptically. We probe the candidates in a subprocess (a failed EGL init can poison the process)
and export the first that renders, so child processes inherit the choice.
"""

from __future__ import annotations

import os
import subprocess
import sys

from gcr.errors import GcrError

_PROBE = (
    "import mujoco\n"
    'm = mujoco.MjModel.from_xml_string(\'<mujoco><worldbody><geom type="sphere" size=".1"/></worldbody></mujoco>\')\n'
    "r = mujoco.Renderer(m, 8, 8)\n"
    "r.update_scene(mujoco.MjData(m)); r.render()\n"
)

INSTALL_HINT = (
    "install a software renderer: `sudo apt-get install -y libosmesa6 libegl-mesa0 libgl1-mesa-dri` "
    "(then MUJOCO_GL=osmesa works), or set MUJOCO_GL=egl on a machine with a GPU driver"
)


def _probe(backend: str, timeout: float = 60.0) -> bool:
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=timeout)
    except (subprocess.TimeoutExpired, OSError):
        return False
    return res.returncode == 0


_imported_too_early = False


def _mujoco_imported() -> bool:
    return "mujoco" in sys.modules


def setup_gl(required: bool = False) -> str | None:
    """Set MUJOCO_GL (and PYOPENGL_PLATFORM) to a backend that works here; return it.

    A value the user exported is respected. With ``required`` a machine with no working renderer
    raises GcrError naming the packages to install; otherwise physics-only use still works.
    """
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        if chosen in ("egl", "osmesa"):
            os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
        return chosen
    if _mujoco_imported():  # too late to choose: MuJoCo picked its default (GLFW) at import
        global _imported_too_early
        _imported_too_early = not os.environ.get("DISPLAY")
        return None
    candidates = ["glfw"] if os.environ.get("DISPLAY") else []
    candidates += ["egl", "osmesa"]
    for backend in candidates:
        if _probe(backend):
            os.environ["MUJOCO_GL"] = backend
            if backend != "glfw":
                os.environ["PYOPENGL_PLATFORM"] = backend
            return backend
    if required:
        raise GcrError(f"no OpenGL backend renders on this machine (tried {', '.join(candidates)}): {INSTALL_HINT}")
    os.environ["MUJOCO_GL"] = "disable"
    return None


def gl_problem() -> str | None:
    """Why cameras cannot render here, or None when they can."""
    if _imported_too_early:
        return (
            "mujoco was imported before gcr.envs with MUJOCO_GL unset, so it chose a windowed backend "
            "that needs a display; import gcr.envs before mujoco/robosuite, or export MUJOCO_GL=egl "
            "(or osmesa) before starting Python"
        )
    if os.environ.get("MUJOCO_GL", "").lower() in ("disable", "disabled", "off", "false", "0"):
        return f"no OpenGL backend works here: {INSTALL_HINT}"
    return None
