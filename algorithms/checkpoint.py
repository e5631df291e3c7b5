"""Checkpoints: the dynamics model and policy an episode executed, in a plain, documented file.

One ``.npz`` file (numpy's zip of arrays, readable without fpilco) per learning episode,
written atomically. Arrays, all float64, named by ``/``-paths:

* ``policy/centers (P, p)``, ``policy/targets (F, P)``, ``policy/log_lengthscales (F, p)``: the
  trainable parameters; ``policy/weights (F, P)``, ``policy/lengthscales (F, p)``,
  ``policy/umax (F,)``: the RBF network they define (``algorithms.core.RBFPolicy``);
* ``dynamics/model/<field>`` for every field of the GP (``inputs (M, d)``, ``beta (E, M)``,
  ``variance_matrix (E, M, M)``, ``lengthscales (E, d)``, ``signal_var (E,)``, ``noise_var (E,)``,
  ``phi (E, d)``, ``b (E,)``), ``dynamics/obs_noise_cov (D, D)``,
  ``dynamics/process_noise_cov (D, D)``;
* ``direct/<field>`` (Direct-method fits only): the Direct parameters, for warm starts;
* ``meta``: a JSON string: format and version, episode, method, controller kind (``"filter"``
  or ``"observation"``), the control problem, the policy's input and angle indices and its
  pseudo-noise.

``load_controller(run_dir, episode)`` rebuilds the controller that episode executed.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from algorithms.controllers import CONTROLLER_KINDS, Controller, ControllerParams
from algorithms.core.direct_params import DirectParams
from algorithms.core.gp import GPModel
from algorithms.core.policy import RBFPolicy
from algorithms.dynamics import Dynamics
from algorithms.policy import PolicyParams, rbf_policy
from algorithms.problem import ControlProblem
from algorithms.storage import write_bytes_atomically

FORMAT = "fpilco.checkpoint"
VERSION = 1
CHECKPOINT_FOLDER = "checkpoints"


def checkpoint_name(episode: int) -> str:
    """``episode_0003.npz`` for episode 3."""
    return f"episode_{episode:04d}.npz"


@dataclass(frozen=True)
class Checkpoint:
    """What one checkpoint holds (see the module docstring)."""

    episode: int
    method: str
    controller: str
    problem: ControlProblem
    policy_params: PolicyParams
    policy: RBFPolicy
    dynamics: Dynamics
    direct_params: DirectParams | None
    pseudo_noise_std: float
    meta: dict

    def controller_object(self) -> Controller:
        """The :class:`~algorithms.controllers.Controller` of this checkpoint."""
        kind = CONTROLLER_KINDS.get(self.controller)
        if kind is None:
            raise ValueError(f"unknown controller kind {self.controller!r} in checkpoint")
        return Controller(kind, ControllerParams(self.policy, self.dynamics,
                                                 jnp.asarray(self.problem.mu0),
                                                 jnp.asarray(self.problem.V0)))


@dataclass(frozen=True)
class CheckpointContent:
    """What :func:`write_checkpoint` stores: the episode, method and controller kind, and the
    problem, policy parameters and dynamics the controller is rebuilt from.

    ``direct_params``: the Direct fit's parameters (None for other fits), kept for warm
    starts; ``pseudo_noise_std``: the policy's pseudo-noise (``algorithms.policy.rbf_policy``).
    """

    episode: int
    method: str
    controller: str
    problem: ControlProblem
    policy_params: PolicyParams
    dynamics: Dynamics
    direct_params: DirectParams | None = None
    pseudo_noise_std: float = 0.01


def write_checkpoint(path: Path | str, content: CheckpointContent,
                     extra: dict | None = None) -> Path:
    """Write ``content`` to ``path`` atomically (a temporary file renamed into place), with
    ``extra`` added to its ``meta``; returns the path."""
    policy = rbf_policy(content.policy_params, content.problem, content.pseudo_noise_std)
    arrays = {name: np.asarray(value, dtype=np.float64)
              for name, value in _checkpoint_arrays(content, policy).items()}
    arrays["meta"] = np.asarray(json.dumps(_checkpoint_meta(content, policy, extra),
                                           sort_keys=True))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return write_bytes_atomically(Path(path), buffer.getvalue())


def _checkpoint_arrays(content: CheckpointContent, policy: RBFPolicy) -> dict[str, object]:
    """The arrays of a checkpoint by name (module docstring), before conversion to float64."""
    params, dynamics = content.policy_params, content.dynamics
    arrays: dict[str, object] = {
        "policy/centers": params.centers,
        "policy/targets": params.targets,
        "policy/log_lengthscales": params.log_lengthscales,
        "policy/weights": policy.weights,
        "policy/lengthscales": policy.lengthscales,
        "policy/umax": np.asarray(policy.umax),
        "dynamics/obs_noise_cov": dynamics.obs_noise_cov,
        "dynamics/process_noise_cov": dynamics.process_noise_cov,
    }
    for field in _array_fields(GPModel):
        arrays[f"dynamics/model/{field.name}"] = getattr(dynamics.model, field.name)
    if content.direct_params is not None:
        for field in fields(DirectParams):
            arrays[f"direct/{field.name}"] = getattr(content.direct_params, field.name)
    return arrays


def _checkpoint_meta(content: CheckpointContent, policy: RBFPolicy, extra: dict | None) -> dict:
    """The checkpoint's ``meta`` record (module docstring), with ``extra`` added."""
    return {
        "format": FORMAT, "version": VERSION, "episode": int(content.episode),
        "method": content.method, "controller": content.controller,
        "problem": content.problem.to_record(),
        "policy_input_idx": list(policy.input_idx), "policy_angle_idx": list(policy.angle_idx),
        "pseudo_noise_std": float(content.pseudo_noise_std),
        "dynamics_angle_inputs": list(content.dynamics.model.angle_inputs), **(extra or {}),
    }


def _array_fields(cls):
    """The array fields of a pytree dataclass (its static fields go into ``meta``)."""
    return [field for field in fields(cls) if not field.metadata.get("static", False)]


def load_checkpoint(path: Path | str) -> Checkpoint:
    """Read a checkpoint; a clear ``ValueError`` for a file that is not one."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: np.asarray(data[name]) for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise ValueError(f"{path} is not a readable fpilco checkpoint: {error}") from error
    try:
        meta = json.loads(str(arrays.pop("meta")))
        if meta.get("format") != FORMAT or meta.get("version") != VERSION:
            raise ValueError(f"format {meta.get('format')!r} version {meta.get('version')!r}")
        problem = ControlProblem.from_record(meta["problem"])
        policy_params = PolicyParams(*(jnp.asarray(arrays[f"policy/{name}"])
                                       for name in ("centers", "targets", "log_lengthscales")))
        model = GPModel(**{field.name: jnp.asarray(arrays[f"dynamics/model/{field.name}"])
                           for field in _array_fields(GPModel)},
                        angle_inputs=tuple(int(i) for i in meta.get("dynamics_angle_inputs", ())))
        dynamics = Dynamics(model, jnp.asarray(arrays["dynamics/obs_noise_cov"]),
                            jnp.asarray(arrays["dynamics/process_noise_cov"]))
        direct = None
        if "direct/beta" in arrays:
            direct = DirectParams(**{field.name: jnp.asarray(arrays[f"direct/{field.name}"])
                                     for field in fields(DirectParams)})
        policy = RBFPolicy(
            centers=jnp.asarray(arrays["policy/centers"]),
            weights=jnp.asarray(arrays["policy/weights"]),
            lengthscales=jnp.asarray(arrays["policy/lengthscales"]),
            umax=tuple(arrays["policy/umax"].tolist()),
            angle_idx=tuple(meta["policy_angle_idx"]),
            input_idx=tuple(meta["policy_input_idx"]),
        )
        return Checkpoint(
            episode=int(meta["episode"]), method=str(meta["method"]),
            controller=str(meta["controller"]), problem=problem, policy_params=policy_params,
            policy=policy, dynamics=dynamics, direct_params=direct,
            pseudo_noise_std=float(meta["pseudo_noise_std"]), meta=meta,
        )
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{path} is not a valid fpilco checkpoint: {error!r}") from error


def load_controller(run_dir: Path | str, episode: int) -> Controller:
    """The controller episode ``episode`` of the ``fpilco run`` in ``run_dir`` executed.

    ``state = c.init()``, then per control step ``state, u = c.step(state, z)`` with ``z`` the
    noisy observation, shape ``(4,)``; ``u`` has shape ``(1,)`` and lies within the force limit.
    """
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT_FOLDER / checkpoint_name(int(episode))
    if not path.exists():
        available = sorted(p.name for p in (run_dir / CHECKPOINT_FOLDER).glob("episode_*.npz")) \
            if (run_dir / CHECKPOINT_FOLDER).is_dir() else []
        raise FileNotFoundError(f"{path}: no checkpoint of episode {episode} in {run_dir} "
                                f"(available: {', '.join(available) or 'none'})")
    return load_checkpoint(path).controller_object()
