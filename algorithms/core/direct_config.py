"""Configuration of the Direct method's training (``algorithms.core.direct_train.train_direct``).

Its own module because the initialisation, the optimiser's coordinates and the training driver
all read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from algorithms.core.direct_params import DirectLossSettings
from algorithms.core.train import GPTrainConfig


@dataclass(frozen=True)
class DirectConfig:
    """Configuration of :func:`train_direct` (defaults: ``docs/direct-method.md`` and the paper's
    sizes). The pseudo-inputs ``Xbar`` are not learnt: they stay at the initialisation's (as the
    authors' ``trainDirect.m``).

    Attributes:
        max_iterations: L-BFGS-B iterations on the Direct objective (150: the camera-noise
            estimates are about as good as after 250, though the loss keeps falling slowly;
            ``docs/performance.md``).
        snr_limit: the barrier's signal-to-noise constant (2000, as the authors' code).
        snr_power: the barrier's power (30, as the authors' code).
        pseudo_noise_ratio: initial ``s_a / sigma_bar_a`` (300, as the authors' code).
        learn_linear_mean: optimise ``phi`` and ``b`` (default True); otherwise they stay at their
            initial values (the difference form ``phi = [I, 0]``, ``b = 0`` from the AR GP).
        ar_config: configuration of the autoregressive FITC GP of the initialisation; its
            ``num_inducing`` is the number of pseudo-inputs ``Nbar`` (paper: M = 50).
        tolerance: L-BFGS-B ``ftol`` (relative change of the loss that stops the optimiser).
        history_size: L-BFGS-B memory (``maxcor``, correction pairs kept). scipy's default of 10
            converges far more slowly on this ill-conditioned objective.
        workers: processes that evaluate the objective, each on a shard of the trajectories
            and pinned to its own core: this process and ``workers - 1`` worker processes
            (:mod:`algorithms.core.direct_workers`). The default 1 evaluates in this process
            alone, which suits running independent jobs side by side; set it to the number of
            free cores to train one model faster.
        angle_inputs: state indices whose sine and cosine the GP's kernel sees in place of the
            angle (:class:`~algorithms.core.gp.GPModel`); empty: the kernel sees ``[x; u]``.
        held_mean_columns: input indices whose column of the linear mean ``phi`` stays at its
            initial value while the rest is learnt. Holding an angle's column at the prior's
            (``x_{t+1}`` keeps the angle, nothing else depends on it linearly) together with
            ``angle_inputs`` makes the learnt dynamics periodic in that angle.
        shared_lengthscales: pairs ``(i, j)`` of kernel-input columns (an angle's sine and
            cosine, :func:`~algorithms.core.trig.kernel_input_index`) that share one
            length-scale, as the authors' ``gpa`` ties them: the kernel is then a function of
            the angular distance alone, ``exp(-2 sin^2((theta - theta') / 2) / ell^2)`` (the
            periodic kernel), so an upright pole is as far from a hanging one as the
            length-scale says. Separate ones let a cosine seen only near -1 (a hanging pole)
            take a long length-scale and carry what was learnt at the bottom to the top. The
            fit starts both at the mean of their logarithms.
        obs_noise_std: ``(D,)`` the camera noise ``sigma_eps`` when it is known (a calibrated
            sensor): held at these values, not learnt; a fresh fit then starts the process
            noise at half the AR GP's noise variance, as the authors' split. None (default):
            learnt, as the paper.
    """

    max_iterations: int = 150
    snr_limit: float = 2000.0
    snr_power: float = 30.0
    pseudo_noise_ratio: float = 300.0
    learn_linear_mean: bool = True
    ar_config: GPTrainConfig = field(
        default_factory=lambda: GPTrainConfig(kind="fitc", num_inducing=50, restarts=1)
    )
    tolerance: float = 1e-10
    history_size: int = 200
    workers: int = 1
    angle_inputs: tuple[int, ...] = ()
    held_mean_columns: tuple[int, ...] = ()
    shared_lengthscales: tuple[tuple[int, int], ...] = ()
    obs_noise_std: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.obs_noise_std is not None:
            std = tuple(float(v) for v in np.atleast_1d(np.asarray(self.obs_noise_std, float)))
            if not std or not all(np.isfinite(v) and v > 0 for v in std):
                raise ValueError(f"obs_noise_std must be positive finite numbers, got "
                                 f"{self.obs_noise_std!r}")
            object.__setattr__(self, "obs_noise_std", std)
        object.__setattr__(self, "angle_inputs", tuple(int(i) for i in self.angle_inputs))
        object.__setattr__(self, "held_mean_columns",
                           tuple(sorted({int(i) for i in self.held_mean_columns})))
        pairs = tuple((int(i), int(j)) for i, j in self.shared_lengthscales)
        if any(i < 0 or j < 0 or i == j for i, j in pairs) or \
                len({k for pair in pairs for k in pair}) != 2 * len(pairs):
            raise ValueError(f"shared_lengthscales must be pairs of distinct kernel-input "
                             f"columns >= 0, each column in one pair, got "
                             f"{self.shared_lengthscales!r}")
        object.__setattr__(self, "shared_lengthscales", pairs)
        if any(i < 0 for i in self.held_mean_columns):
            raise ValueError(f"held_mean_columns must be input indices >= 0, got "
                             f"{self.held_mean_columns}")
        if self.max_iterations < 0:
            raise ValueError(f"max_iterations must be >= 0, got {self.max_iterations}")
        for name in ("history_size", "workers"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)}")
        for name in ("snr_limit", "snr_power", "pseudo_noise_ratio", "tolerance"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {value}")

    @property
    def loss_settings(self) -> DirectLossSettings:
        """The objective's static settings: the barrier's constants and the angle inputs."""
        return DirectLossSettings(self.snr_limit, self.snr_power, self.angle_inputs)
