"""Offscreen rendering settings that make MuJoCo usable on a CPU.

Stock settings draw a 4096² shadow map and 4× multisampled buffers for every frame; on a
software renderer (OSMesa/llvmpipe) that costs tens of milliseconds a camera whatever the image
size. Fast mode turns them, reflections and the skybox off and sizes the buffer to the image.
"""

from __future__ import annotations

import copy
import functools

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


#: ``geometry="lean"``: visual meshes above this many faces are simplified to this fraction of them.
LEAN_KEEP, LEAN_MIN_FACES = 0.1, 400


def lean_render_model(
    model: mujoco.MjModel, keep: float = LEAN_KEEP, min_faces: int = LEAN_MIN_FACES
) -> mujoco.MjModel:
    """A copy of ``model`` for drawing only, its large meshes simplified to about ``keep`` of their faces.

    On a software renderer a frame's cost follows the triangles drawn, not the pixels: pick_cube's
    Franka meshes have 198k faces, and drawing them is 84% of an env step at 48 px. The copy has the
    same bodies, joints and geoms, so ``mjv_updateScene(copy, data)`` draws the physics model's own
    ``data``; the physics model is never touched, so the dynamics stay what they are. Each mesh keeps
    its slot in the copy's arrays and uses its first vertices and faces (quadric decimation,
    ``fast_simplification``), with area-weighted vertex normals.
    """
    import numpy as np

    lean = copy.copy(model)  # MjModel's copy is a deep one (mj_copyModel)
    for i in range(lean.nmesh):
        nf, nv = int(lean.mesh_facenum[i]), int(lean.mesh_vertnum[i])
        if nf <= min_faces or lean.mesh_texcoordnum[i] > 0:  # small, or textured (texture coordinates would be lost)
            continue
        fa, va, na = int(lean.mesh_faceadr[i]), int(lean.mesh_vertadr[i]), int(lean.mesh_normaladr[i])
        verts = np.ascontiguousarray(lean.mesh_vert[va : va + nv], dtype=np.float32)
        faces = np.ascontiguousarray(lean.mesh_face[fa : fa + nf], dtype=np.int64)
        out = _simplified(verts.tobytes(), faces.tobytes(), keep)
        if out is None or len(out[0]) > min(nv, int(lean.mesh_normalnum[i])) or len(out[1]) > nf:
            continue
        v2, f2, normals = out
        lean.mesh_vert[va : va + len(v2)] = v2
        lean.mesh_normal[na : na + len(v2)] = normals
        lean.mesh_face[fa : fa + len(f2)] = f2
        lean.mesh_facenormal[fa : fa + len(f2)] = f2
        lean.mesh_vertnum[i], lean.mesh_normalnum[i], lean.mesh_facenum[i] = len(v2), len(v2), len(f2)
    return lean


@functools.lru_cache(maxsize=256)
def _simplified(verts: bytes, faces: bytes, keep: float):
    """(vertices, faces, vertex normals) of one mesh decimated to ``keep`` of its faces, or None.

    Cached by the mesh's bytes: every env of a task has the same meshes, and decimating pick_cube's takes
    0.3-1 s, which tools that open many envs (collection, evaluation, tests) would pay each time.
    """
    import fast_simplification
    import numpy as np

    verts_a = np.frombuffer(verts, dtype=np.float32).reshape(-1, 3)
    faces_a = np.frombuffer(faces, dtype=np.int64).reshape(-1, 3)
    # Meshes are often triangle soups (three vertices per face, for flat shading): welded first, or the
    # decimation would open cracks along every edge.
    welded, weld = np.unique(verts_a.round(6), axis=0, return_inverse=True)
    f = weld.reshape(-1)[faces_a]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    v2, f2 = fast_simplification.simplify(welded, f, target_reduction=1.0 - keep)
    if len(f2) == 0:
        return None
    tri = v2[f2]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length: twice the face's area
    normals = np.zeros_like(v2)
    for k in range(3):
        np.add.at(normals, f2[:, k], face_n)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    for a in (v2, f2, normals):
        a.flags.writeable = False  # shared by every later caller
    return v2, f2, normals
