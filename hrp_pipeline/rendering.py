"""Headless OpenGL for MuJoCo: the project picks the backend so that users never have to.

MuJoCo chooses its OpenGL backend from ``MUJOCO_GL`` when it is imported. On a machine without a
display we want Mesa's EGL (software llvmpipe on a CPU-only box, the GPU driver elsewhere), or
OSMesa when only that is installed. A value the user set explicitly always wins.
"""

from __future__ import annotations

import atexit
import ctypes.util
import os
import weakref

#: Debian packages that provide each backend (docs/reference.md section 8); scripts/ensure-system-deps.sh
#: installs the EGL set.
MESA_PACKAGES = {
    "egl": ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0"),
    "osmesa": ("libosmesa6",),
}


def available_backend() -> str | None:
    """The first headless backend whose shared library can be found, or None."""
    if ctypes.util.find_library("EGL"):
        return "egl"
    if ctypes.util.find_library("OSMesa"):
        return "osmesa"
    return None


def configure_mujoco_gl() -> str | None:
    """Set ``MUJOCO_GL`` (and PyOpenGL's platform to match) unless the user already chose one.

    Returns the backend in force. Call before the first ``import mujoco``.
    """
    if "MUJOCO_GL" not in os.environ:
        backend = available_backend()
        if backend is None:
            return None
        os.environ["MUJOCO_GL"] = backend
    backend = os.environ["MUJOCO_GL"]
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def single_threaded_rasteriser() -> None:
    """One rasteriser thread for Mesa (llvmpipe) in this process, unless the user set one.

    Mesa's software rasteriser starts a thread per core by default; worker pools already use
    every core. Call before the process creates its first renderer.
    """
    os.environ.setdefault("LP_NUM_THREADS", "1")


_OPEN_RENDERERS: weakref.WeakSet = weakref.WeakSet()
_CLOSE_AT_EXIT_REGISTERED = False


def _close_open_renderers() -> None:
    for renderer in list(_OPEN_RENDERERS):
        renderer.close()


def close_at_exit(renderer) -> None:
    """Close ``renderer`` (a :class:`mujoco.Renderer`) at interpreter exit if it is still open.

    MuJoCo's EGL module terminates its display at exit; a renderer freed after that (a cached
    one, garbage-collected at shutdown) prints "Exception ignored in Renderer.__del__ ...
    EGLError". ``atexit`` runs the last-registered first, and this registers after the first
    context exists, so these renderers are closed while the display is still there. Closing
    twice is harmless, and a renderer closed or collected earlier is simply skipped.
    """
    global _CLOSE_AT_EXIT_REGISTERED
    _OPEN_RENDERERS.add(renderer)
    if not _CLOSE_AT_EXIT_REGISTERED:
        atexit.register(_close_open_renderers)
        _CLOSE_AT_EXIT_REGISTERED = True


def missing_backend_message() -> str:
    """What to tell a user whose machine has no headless OpenGL library."""
    egl = " ".join(MESA_PACKAGES["egl"])
    return (
        "No headless OpenGL library found (needed to render MuJoCo/MetaWorld). Install Mesa:\n"
        f"    sudo apt-get install -y --no-install-recommends {egl}\n"
        "or run `make setup` as root, which installs it for you."
    )
