"""Choice of MuJoCo's OpenGL backend, made before ``mujoco`` is imported."""

import ctypes.util
import os

_CANDIDATES = (("egl", "EGL"), ("osmesa", "OSMesa"))


def configure_gl() -> str:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) unless the user already chose one.

    Picks ``egl`` when libEGL is found, else ``osmesa`` when libOSMesa is found, else ``egl``
    (rendering then fails with a clear error in ``harness.viewing.render``; simulation never
    needs GL).
    Returns the backend in force.
    """
    chosen = os.environ.get("MUJOCO_GL")
    if not chosen:
        chosen = next(
            (name for name, lib in _CANDIDATES if ctypes.util.find_library(lib)), "egl"
        )
        os.environ["MUJOCO_GL"] = chosen
    if chosen in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
    return chosen
