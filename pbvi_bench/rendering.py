"""Headless rendering defaults: the `MUJOCO_GL` value an offscreen render mode needs on Linux.

Gymnasium's MuJoCo renderer picks its OpenGL backend from `MUJOCO_GL` when the first frame is
rendered, and dm_control when its renderer is first imported; unset, both try GLFW first, which
fails without a display. `default_mujoco_gl` says what to set instead (`egl` when libEGL loads,
else `osmesa` when libOSMesa does). Both env factories use it: `pbvi_bench.envs.make_env` (which
re-exports these names) and `pbvi_bench.dmc.make_dmc_env`. This module imports nothing of the
package besides `errors`, so either can import it.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Mapping
from functools import cache

from pbvi_bench.errors import PbviError

OFFSCREEN_RENDER_MODES = ("rgb_array", "depth_array", "rgbd_tuple")
# Headless OpenGL backends in order of preference, with the shared libraries each one loads.
HEADLESS_GL_LIBRARIES = {"egl": ("libEGL.so.1", "libEGL.so"), "osmesa": ("libOSMesa.so.8", "libOSMesa.so")}


@cache
def _loadable(library: str) -> bool:
    try:
        ctypes.CDLL(library)
    except OSError:
        return False
    return True


def gl_backend_available(backend: str) -> bool:
    """Whether the shared library of a headless OpenGL backend (`egl` or `osmesa`) loads here.

    Only the library is probed: a libEGL without a working driver still counts (set `MUJOCO_GL`
    yourself then).

    Raises:
        PbviError: `backend` is not one of `egl`, `osmesa`.
    """
    if backend not in HEADLESS_GL_LIBRARIES:
        raise PbviError(
            f"unknown headless OpenGL backend {backend!r}; allowed: {', '.join(HEADLESS_GL_LIBRARIES)}"
        )
    return any(_loadable(library) for library in HEADLESS_GL_LIBRARIES[backend])


def headless_gl_backend() -> str | None:
    """The first of `egl`, `osmesa` whose shared library loads on this machine, else None."""
    return next((backend for backend in HEADLESS_GL_LIBRARIES if gl_backend_available(backend)), None)


def default_mujoco_gl(
    render_mode: str | None, environ: Mapping[str, str] | None = None, system: str | None = None
) -> str | None:
    """The `MUJOCO_GL` value `make_env` sets for `render_mode`, or None to leave it alone.

    Args:
        render_mode: the requested render mode.
        environ: the environment variables (default `os.environ`).
        system: the platform, as `sys.platform` (default `sys.platform`).

    Returns:
        None unless an offscreen mode is requested on Linux with `MUJOCO_GL`, `DISPLAY` and
        `WAYLAND_DISPLAY` unset or empty; then `PYOPENGL_PLATFORM` when it is `egl` or `osmesa`
        (None when it names another platform), else `headless_gl_backend()`.
    """
    environ = os.environ if environ is None else environ
    system = sys.platform if system is None else system
    if render_mode not in OFFSCREEN_RENDER_MODES or not system.startswith("linux"):
        return None
    if any(environ.get(name) for name in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")):
        return None
    platform = environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if platform:
        return platform if platform in HEADLESS_GL_LIBRARIES else None
    return headless_gl_backend()
