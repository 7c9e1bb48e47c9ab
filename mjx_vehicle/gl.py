"""Choosing the offscreen OpenGL backend before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported, so this module imports nothing that
imports MuJoCo: the command line calls :func:`select_gl` first, then builds plants.
"""

from __future__ import annotations

import os

from mjx_vehicle.errors import UsageError

GL_BACKENDS = ("egl", "osmesa")
GL_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6"}


def select_gl(gl: str | None) -> str:
    """Choose the offscreen GL backend. Takes effect only before ``mujoco`` is imported (it reads
    ``MUJOCO_GL`` once), which the CLI guarantees. ``None`` keeps ``MUJOCO_GL`` if set, else ``egl``."""
    chosen = gl or os.environ.get("MUJOCO_GL") or "egl"
    if chosen not in (*GL_BACKENDS, "glfw"):
        raise UsageError(f"MUJOCO_GL must be egl or osmesa (or glfw with a display), got {chosen!r}")
    os.environ["MUJOCO_GL"] = chosen
    if chosen in GL_BACKENDS:
        os.environ["PYOPENGL_PLATFORM"] = chosen  # PyOpenGL must agree with MuJoCo's context
    return chosen
