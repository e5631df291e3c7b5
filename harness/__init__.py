"""The simulated system, episode logs, replay and the command line of fpilco.

``harness`` sets ``MUJOCO_GL`` (egl, else osmesa) before MuJoCo is imported, so rendering works
headless, and ``OPENBLAS_NUM_THREADS=1`` unless it is set (or ``FPILCO_CPU_AFFINITY=all``),
before numpy is imported. The core (``algorithms``) never imports ``harness``.
"""

import os

if os.environ.get("FPILCO_CPU_AFFINITY", "").lower() != "all":
    # Before numpy is imported: one OpenBLAS thread, as `algorithms` asks for (its processes
    # run on one core each, where OpenBLAS's idle threads would spin against the computation).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from harness._gl import configure_gl

configure_gl()

from harness.env import CartpolePhysics, NoisyCartpoleTask, make_env  # noqa: E402
from harness.episode import Episode  # noqa: E402

__all__ = ["CartpolePhysics", "Episode", "NoisyCartpoleTask", "make_env"]
