"""The simulated system, episode logs, replay and the command line of fpilco.

``harness`` sets ``MUJOCO_GL`` (egl, else osmesa) before MuJoCo is imported, so rendering works
headless. The core (``algorithms``) never imports ``harness``.
"""

from harness._gl import configure_gl

configure_gl()

from harness.env import CartpolePhysics, NoisyCartpoleTask, make_env  # noqa: E402
from harness.episode import Episode  # noqa: E402

__all__ = ["CartpolePhysics", "Episode", "NoisyCartpoleTask", "make_env"]
