"""The delivered-frame flags of a camera that loses frames (``dropout:P``), as the Direct fit,
its initialisation and the kinematic noise estimate take them: ``valid (R, T)`` bool, one flag
per frame of the observations ``Z (R, T, D)``."""

from __future__ import annotations

import numpy as np


def checked_frame_flags(valid, shape: tuple[int, int], consecutive: int = 1,
                        need: str = "") -> np.ndarray | None:
    """``valid`` as a bool array of ``shape (R, T)``, or None (every frame delivered).

    Raises ``ValueError`` when it is not such an array, or when no trajectory has
    ``consecutive`` delivered frames in a row (``need`` says what they are needed for).
    """
    if valid is None:
        return None
    valid = np.asarray(valid)
    if valid.dtype != bool or valid.shape != tuple(shape):
        raise ValueError(f"valid must be a {tuple(shape)} bool array (a flag per frame of Z), "
                         f"got {valid.dtype} {valid.shape}")
    runs = valid[:, : valid.shape[1] - consecutive + 1].copy()
    for offset in range(1, consecutive):
        runs &= valid[:, offset: valid.shape[1] - consecutive + 1 + offset]
    if not np.any(runs):
        raise ValueError(f"valid leaves no {consecutive} consecutive delivered frames{need}")
    return valid
