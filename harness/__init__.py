"""The simulated system, episode records, viewing, runs and the command line of fpilco.

``import harness`` chooses MuJoCo's OpenGL backend (``MUJOCO_GL``: egl, else osmesa; yours is
kept) before MuJoCo can be imported, so rendering works headless; nothing else. The names
below are loaded on first use. The core (``algorithms``) never imports ``harness``.

Layout: ``simulation`` (the cartpole, episode runners), ``records`` (episode logs, run
folders), ``viewing`` (rerun replay, rendering), ``runs`` (``fpilco simulate``/``run``/
``experiment``), ``report`` (``fpilco report``), ``bench`` (``fpilco bench``).
"""

from harness.simulation.gl import configure_gl

configure_gl()

__all__ = ["CartpolePhysics", "Episode", "NoisyCartpoleTask", "TaskConfig", "make_env"]

_LAZY = {
    "CartpolePhysics": "harness.simulation.env",
    "NoisyCartpoleTask": "harness.simulation.env",
    "TaskConfig": "harness.simulation.env",
    "make_env": "harness.simulation.env",
    "Episode": "harness.records.episode",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'harness' has no attribute {name!r}")
