"""Training the Direct method (McHutchon 2014 §3.5; SPEC §8): a parametric pseudo-data GP
dynamics model and the observation / process noise, learnt from noisy observations alone.

The objective is :func:`algorithms.core.direct.direct_nll_batch` (one moment-matched forward
filter per trajectory) plus the soft signal-to-noise barrier of SPEC §8; it is minimised with
scipy's L-BFGS-B on a jitted JAX value-and-gradient of the flattened free parameters.

Parameterisation (SPEC §8): ``theta = {beta (E, Nbar), log ell (E, d), log s (E),
log sigma_bar (E), phi (E, d), b (E), log sigma_eps (D), log sigma_w (D)}`` with the pseudo-inputs
``Xbar (Nbar, d)`` fixed by default (as the authors' ``trainDirect.m``). ``beta`` is a parameter
itself; the variance matrix is ``G_a = (Kbar_a + sigma_bar_a^2 I)^{-1}`` through a Cholesky
factor, so the learnt model is an ordinary :class:`GPModel` usable by every prediction mode.

Optimiser coordinates: L-BFGS-B does not move ``beta`` itself but the pseudo-residuals
``r_a = (Kbar_a + sigma_bar_a^2 I) beta_a = ybar_a - Xbar phi_a - b_a`` (the pseudo-targets less
the linear mean; :func:`pseudo_residuals`), with ``beta`` recovered by a Cholesky solve. For
fixed hyperparameters this is an invertible linear change of variables, so the objective and
its minimisers are those of SPEC §8; but with ``beta`` free, every change of a length-scale or
of ``s`` also moves the function through the large, cancelling entries of
``beta = (Kbar + sigma_bar^2 I)^{-1} r`` (``sigma_bar = s / 300``). Measured on 11 x 60 noisy
cartpole transitions (random forces, k = 3), loss after 250 iterations: -429 in ``beta``
coordinates with scipy's default memory of 10 corrections; in ``r`` coordinates -682 with a
memory of 50 and -743 with a memory of 200 (the default, ``DirectConfig.history_size``), the
learnt camera-noise stds then within 4% of the truth. On a second data set (the harness's
``random_policy_trajectories(11, seed=0)``) a memory of 50 reached -637 with the cart-velocity
noise 36% low, a memory of 200 -686 with every camera-noise std within 14%. The optimum lies
where the process noise of this deterministic simulator goes to zero, and the loss still falls
slowly after 250 iterations (memory 50: -836 after 1000 iterations, camera noise within 5%).

Units of the coordinates (:func:`coordinate_scales`): L-BFGS-B starts from a multiple of the
identity as its Hessian, and the curvature of the objective spanned five orders of magnitude
(the gradient in ``phi``, which multiplies inputs of size up to pi, was 1200 rms against 0.4-140
elsewhere). So ``r_a`` and ``b_a`` are measured in units of the initial noise std ``sigma_a`` and
``phi_aj`` in ``sigma_a / rms(x_j)``; again an invertible linear map, the objective unchanged.
Measured on ``random_policy_trajectories(11, seed=0)`` with the default prior: loss -495 after
100 iterations and -650 after 250 unscaled, -658 and -702 scaled. With the task's prior on
``x_1`` on three data sets (seeds s = 0, 2, 3), scaled: loss after 100 iterations -684, -749,
-728; after 150 iterations -729, -774, -772 with every camera-noise std within 17% of the truth
(within 14% after 250 iterations, where the loss is about 65 lower still). Hence the default of
150 iterations.

Initialisation (SPEC §8, authors' code): an autoregressive FITC GP ``(z_t, u_t) -> z_{t+1}``
trained by :func:`algorithms.core.train.train_gp` on the absolute next observation with the fixed
difference-form linear mean ``phi = [I_D, 0]``, ``b = 0`` (SPEC §1.5: the same model as PILCO's
difference targets). Its inducing inputs become ``Xbar``, its predictive means at ``Xbar`` the
pseudo-targets (giving ``beta``), its noise variance is split equally between observation and
process noise and ``log sigma_bar = log s - log 300``. "Its noise variance" is FITC's effective
noise, the mean of ``diag(K_ff - Q_ff) + sigma_a^2`` over the data (see
:func:`fitc_effective_noise_var`): on noisy cartpole data the FITC ``sigma_a^2`` alone came out
40-100x below the camera noise on ``x_c`` and ``xdot_c``.

The prior on ``x_1`` is the caller's ``N(m0, S0)`` (e.g. the task's known initial-state
distribution); by default ``N(mean_r z_1, I)``, with a warning. Pass the task's prior where it
is known. Measured on ``random_policy_trajectories(11, seed=s)`` (k = 3, true camera-noise stds
[0.03, 0.03, 0.9, 0.9]), 150 iterations, 2 workers: with the task's prior ``N([0, pi, 0, 0],
0.2^2 I)`` every camera-noise std came out within 17% of the truth on s = 0, 2, 3 (cart velocity
0.890, 0.862, 0.947; the largest errors on the cart position, 0.0271 on s = 0 and 0.0251 on s =
2). With the default prior the cart-velocity std came out 0.052 on s = 0 and 0.021 on s = 2 (the
filter then follows the noisy velocity observations and the dynamics model has to carry their
noise), and right only on s = 3 (0.913). A prior with the empirical variance of ``z_1`` did the
same (0.053, 0.021; 0.918). This is a poor local optimum, not the objective's choice: on s = 0
the task-prior solution scores -680.3 under the default prior itself, lower than the -672.2 the
optimiser reached after 150 iterations. An informative prior on ``x_1`` makes the first
observations pin the camera noise (their spread about ``m0`` is mostly noise), which steers the
optimiser clear of it.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass, field, fields, replace

import jax
import jax.numpy as jnp
import numpy as np

from algorithms.core.direct import direct_nll_batch
from algorithms.core.direct_workers import DirectWorkerPool, padded_shard, shard_bounds
from algorithms.core.gp import GPModel, fitc_terms, gp_predict, se_kernel
from algorithms.core.linalg import cho_solve, safe_cholesky, symmetrize
from algorithms.core.optimize import LBFGSConfig, minimize
from algorithms.core.train import GPTrainConfig, train_gp

_LINEAR_MEAN_FIELDS = ("phi", "b")


@dataclass(frozen=True)
class DirectConfig:
    """Configuration of :func:`train_direct` (defaults: SPEC §8 and the paper's sizes).

    Attributes:
        max_iterations: L-BFGS-B iterations on the Direct objective (150: the noise estimates
            are as good as after 250, see the module docstring; the loss keeps falling slowly).
        snr_limit: the barrier's signal-to-noise constant (SPEC §8: 2000).
        snr_power: the barrier's power (SPEC §8: 30).
        pseudo_noise_ratio: initial ``s_a / sigma_bar_a`` (SPEC §8 step 4: 300).
        learn_pseudo_inputs: also optimise ``Xbar`` (default False, as ``trainDirect.m``).
        learn_linear_mean: optimise ``phi`` and ``b`` (default True); otherwise they stay at their
            initial values (the difference form ``phi = [I, 0]``, ``b = 0`` from the AR GP).
        ar_config: configuration of the autoregressive FITC GP of the initialisation; its
            ``num_inducing`` is the number of pseudo-inputs ``Nbar`` (paper: M = 50).
        tolerance: L-BFGS-B ``ftol`` (relative change of the loss that stops the optimiser).
        history_size: L-BFGS-B memory (``maxcor``, correction pairs kept). scipy's default of 10
            was measured to converge far more slowly on this ill-conditioned objective.
        workers: processes that evaluate the objective, each on a shard of the trajectories
            and pinned to its own core: this process and ``workers - 1`` worker processes
            (:mod:`algorithms.core.direct_workers`). The default 1 evaluates in this process
            alone, which suits running independent jobs side by side; set it to the number of
            free cores to train one model faster.
    """

    max_iterations: int = 150
    snr_limit: float = 2000.0
    snr_power: float = 30.0
    pseudo_noise_ratio: float = 300.0
    learn_pseudo_inputs: bool = False
    learn_linear_mean: bool = True
    ar_config: GPTrainConfig = field(
        default_factory=lambda: GPTrainConfig(kind="fitc", num_inducing=50, restarts=1)
    )
    tolerance: float = 1e-10
    history_size: int = 200
    workers: int = 1

    def __post_init__(self) -> None:
        if self.max_iterations < 0:
            raise ValueError(f"max_iterations must be >= 0, got {self.max_iterations}")
        for name in ("history_size", "workers"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)}")
        for name in ("snr_limit", "snr_power", "pseudo_noise_ratio", "tolerance"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {value}")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class DirectParams:
    """The Direct method's parameters ``theta`` (SPEC §8); logs are of standard deviations.

    Attributes:
        beta: ``(E, Nbar)`` posterior-mean weights on the pseudo-inputs.
        log_lengthscales: ``(E, d)`` ``log ell``.
        log_signal_std: ``(E,)`` ``log s``.
        log_pseudo_noise_std: ``(E,)`` ``log sigma_bar`` (noise of the pseudo-targets).
        phi: ``(E, d)`` linear-mean slopes. b: ``(E,)`` linear-mean offsets.
        log_obs_noise_std: ``(D,)`` ``log sigma_eps`` (diagonal observation noise).
        log_process_noise_std: ``(D,)`` ``log sigma_w`` (diagonal process noise).
    """

    beta: jax.Array
    log_lengthscales: jax.Array
    log_signal_std: jax.Array
    log_pseudo_noise_std: jax.Array
    phi: jax.Array
    b: jax.Array
    log_obs_noise_std: jax.Array
    log_process_noise_std: jax.Array


@dataclass(frozen=True)
class DirectResult:
    """Outcome of :func:`train_direct`.

    Attributes:
        model: the learnt dynamics :class:`GPModel` (inputs = pseudo-inputs ``(Nbar, d)``;
            ``noise_var`` holds the process-noise variances ``sigma_w^2``).
        params: the learnt :class:`DirectParams`. pseudo_inputs: ``(Nbar, d)``.
        Seps: ``(D, D)`` diagonal observation-noise covariance. Sw: ``(D, D)`` process noise.
        obs_noise_std: ``(D,)`` ``sigma_eps``. process_noise_std: ``(D,)`` ``sigma_w``.
        m0, S0: the prior ``N(m0, S0)`` on ``x_1`` that was used.
        ar_model: the autoregressive FITC GP of the initialisation (None with ``init_model``).
        initial_params: the :class:`DirectParams` the optimiser started from.
        loss_history: ``(iterations + 1,)`` loss at the start and after each L-BFGS iteration.
        iterations: L-BFGS-B iterations run. evaluations: objective evaluations (value and
            gradient) of the optimiser. message: the optimiser's termination message.
        init_time_s: seconds spent in the initialisation (AR GP fit included).
        first_evaluation_s: seconds of the first objective evaluation, which includes compiling
            the objective (or waiting for the workers to finish compiling it).
        wall_time_s: seconds of the whole call (compilation, initialisation and optimisation).
    """

    model: GPModel
    params: DirectParams
    pseudo_inputs: np.ndarray
    Seps: np.ndarray
    Sw: np.ndarray
    obs_noise_std: np.ndarray
    process_noise_std: np.ndarray
    m0: np.ndarray
    S0: np.ndarray
    ar_model: GPModel | None
    initial_params: DirectParams
    loss_history: np.ndarray
    iterations: int
    evaluations: int
    message: str
    init_time_s: float
    first_evaluation_s: float
    wall_time_s: float

    @property
    def final_loss(self) -> float:
        return float(self.loss_history[-1])


def _pseudo_data_covariances(params: DirectParams, pseudo_inputs: jax.Array) -> jax.Array:
    """``Kbar_a + sigma_bar_a^2 I`` ``(E, Nbar, Nbar)`` of ``params`` on ``pseudo_inputs``."""
    eye = jnp.eye(pseudo_inputs.shape[0])

    def one_output(log_ell, log_s, log_pseudo):
        K = se_kernel(pseudo_inputs, pseudo_inputs, jnp.exp(log_ell), jnp.exp(2.0 * log_s))
        return K + jnp.exp(2.0 * log_pseudo) * eye

    return jax.vmap(one_output)(
        params.log_lengthscales, params.log_signal_std, params.log_pseudo_noise_std
    )


def direct_model(params: DirectParams, pseudo_inputs: jax.Array) -> GPModel:
    """The pseudo-data GP of ``params`` on ``pseudo_inputs (Nbar, d)`` (SPEC §8).

    ``G_a = (Kbar_a + sigma_bar_a^2 I)^{-1}`` by Cholesky; ``noise_var`` is ``sigma_w^2``.
    """
    eye = jnp.eye(pseudo_inputs.shape[0])
    G = jax.vmap(lambda K: symmetrize(cho_solve(safe_cholesky(K), eye)))(
        _pseudo_data_covariances(params, pseudo_inputs)
    )
    return GPModel(
        inputs=pseudo_inputs,
        beta=params.beta,
        variance_matrix=G,
        lengthscales=jnp.exp(params.log_lengthscales),
        signal_var=jnp.exp(2.0 * params.log_signal_std),
        noise_var=jnp.exp(2.0 * params.log_process_noise_std),
        phi=params.phi,
        b=params.b,
    )


def pseudo_residuals(params: DirectParams, pseudo_inputs: jax.Array) -> jax.Array:
    """``r_a = (Kbar_a + sigma_bar_a^2 I) beta_a = ybar_a - Xbar phi_a - b_a`` ``(E, Nbar)``: the
    pseudo-targets less the linear mean, the coordinates :func:`train_direct` optimises."""
    return jnp.einsum("enm,em->en", _pseudo_data_covariances(params, pseudo_inputs), params.beta)


def with_pseudo_residuals(
    params: DirectParams, residuals: jax.Array, pseudo_inputs: jax.Array
) -> DirectParams:
    """``params`` with ``beta_a = (Kbar_a + sigma_bar_a^2 I)^{-1} r_a`` (inverse of
    :func:`pseudo_residuals`; ``params.beta`` is ignored)."""
    covariances = _pseudo_data_covariances(params, pseudo_inputs)
    beta = jax.vmap(lambda K, r: cho_solve(safe_cholesky(K), r))(covariances, residuals)
    return replace(params, beta=beta)


def noise_covariances(params: DirectParams) -> tuple[jax.Array, jax.Array]:
    """Diagonal ``Seps (D, D)`` and ``Sw (D, D)`` of ``params``."""
    return (
        jnp.diag(jnp.exp(2.0 * params.log_obs_noise_std)),
        jnp.diag(jnp.exp(2.0 * params.log_process_noise_std)),
    )


def snr_barrier(params: DirectParams, snr_limit: float = 2000.0, snr_power: float = 30.0):
    """``sum_a sum_sig (s_a / sig / snr_limit)^snr_power`` over ``sig`` in
    ``{sigma_bar_a, sigma_eps_a, sigma_w_a}`` (SPEC §8), evaluated in log space."""
    log_s = params.log_signal_std
    log_noises = jnp.stack(
        [params.log_pseudo_noise_std, params.log_obs_noise_std, params.log_process_noise_std]
    )
    return jnp.sum(jnp.exp(snr_power * (log_s[None, :] - log_noises - jnp.log(snr_limit))))


def direct_loss(
    params: DirectParams,
    pseudo_inputs: jax.Array,
    Z: jax.Array,
    U: jax.Array,
    m0: jax.Array,
    S0: jax.Array,
    snr_limit: float = 2000.0,
    snr_power: float = 30.0,
    barrier_weight: float = 1.0,
    trajectory_weights: jax.Array | None = None,
) -> jax.Array:
    """The Direct objective: summed forward-filter NLL plus the SNR barrier (SPEC §8).

    Args: pseudo_inputs ``(Nbar, d)``, Z ``(R, T, D)``, U ``(R, T-1, F)``, m0 ``(D,)``,
        S0 ``(D, D)`` prior on ``x_1``; ``barrier_weight`` scales the barrier and
        ``trajectory_weights (R,)`` the trajectories' NLLs (workers: the barrier on one shard
        only, 0 for padding trajectories). Returns a scalar.
    """
    Seps, Sw = noise_covariances(params)
    nll = direct_nll_batch(direct_model(params, pseudo_inputs), Z, U, m0, S0, Sw, Seps,
                           trajectory_weights)
    return nll + barrier_weight * snr_barrier(params, snr_limit, snr_power)


@jax.jit
def params_from_model(
    model: GPModel, obs_noise_var, process_noise_var, pseudo_noise_ratio: float = 300.0
) -> DirectParams:
    """Initial :class:`DirectParams` from a GP on ``(x_t, u_t) -> x_{t+1}`` (SPEC §8 steps 2-4).

    The pseudo-targets are the model's predictive means at its own inputs, ``beta`` is
    re-solved with the pseudo-noise ``sigma_bar_a = s_a / pseudo_noise_ratio``.
    Args: obs_noise_var, process_noise_var ``(D,)``. Compiled as one program (op by op, its
    compilations took about 2 s of a cold initialisation).
    """
    X = jnp.asarray(model.inputs)
    y_bar, _ = gp_predict(model, X)  # (Nbar, E)
    log_signal_std = 0.5 * jnp.log(model.signal_var)
    params = DirectParams(
        beta=jnp.zeros_like(model.beta),
        log_lengthscales=jnp.log(model.lengthscales),
        log_signal_std=log_signal_std,
        log_pseudo_noise_std=log_signal_std - jnp.log(pseudo_noise_ratio),
        phi=jnp.asarray(model.phi),
        b=jnp.asarray(model.b),
        log_obs_noise_std=0.5 * jnp.log(jnp.asarray(obs_noise_var, dtype=jnp.float64)),
        log_process_noise_std=0.5 * jnp.log(jnp.asarray(process_noise_var, dtype=jnp.float64)),
    )
    return with_pseudo_residuals(params, (y_bar - X @ model.phi.T - model.b).T, X)


def autoregressive_data(Z: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``([z_t, u_t], z_{t+1})`` of all trajectories.

    Returns: ``X (R(T-1), D+F)``, ``Y (R(T-1), D)``.
    """
    R, T, D = Z.shape
    X = np.concatenate([Z[:, :-1], U], axis=2).reshape(R * (T - 1), -1)
    return X, Z[:, 1:].reshape(R * (T - 1), D)


def fitc_effective_noise_var(model: GPModel, X) -> np.ndarray:
    """``(E,)`` mean FITC noise ``mean_i diag(K_ff - Q_ff)_i + sigma_a^2`` at inputs ``X (n, d)``.

    FITC's likelihood treats ``Lambda_F = diag(K_ff - Q_ff) + sigma^2 I`` as the noise (SPEC §2).
    On noisy cartpole data the trained ``sigma_a^2`` alone is often far below the observation
    noise (the heteroscedastic ``diag(K_ff - Q_ff)`` absorbs it), so the Direct initialisation
    splits this effective noise variance, not ``sigma_a^2``.
    """
    return np.asarray(_fitc_effective_noise_var(model, jnp.asarray(X, dtype=jnp.float64)),
                      dtype=np.float64)


@jax.jit
def _fitc_effective_noise_var(model: GPModel, X: jax.Array) -> jax.Array:
    # One compiled program (op by op, its compilations cost seconds of a cold initialisation).
    def one_output(ell, sf2, sn2):
        zero = jnp.zeros(X.shape[0])
        return jnp.mean(fitc_terms(X, model.inputs, ell, sf2, sn2, zero).lam)

    return jax.vmap(one_output)(model.lengthscales, model.signal_var, model.noise_var)


def default_prior(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Default prior on ``x_1``: ``N(mean_r z_1, I)`` (SPEC §8's ``N(0, I)``, centred on data)."""
    return Z[:, 0].mean(axis=0), np.eye(Z.shape[2])


def _validate_data(Z, U, m0, S0):
    Z = np.asarray(Z, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    if Z.ndim != 3 or U.ndim != 3:
        raise ValueError(f"Z must be (R, T, D) and U (R, T-1, F); got {Z.shape}, {U.shape}")
    R, T, D = Z.shape
    if T < 2 or U.shape[:2] != (R, T - 1):
        raise ValueError(
            f"U must be (R, T-1, F) = ({R}, {T - 1}, F) for Z {Z.shape}; got {U.shape}"
        )
    use_default_prior = m0 is None and S0 is None
    if use_default_prior:
        m0, S0 = default_prior(Z)
    elif m0 is None or S0 is None:
        raise ValueError("pass both m0 and S0 (the prior on x_1) or neither")
    m0 = np.asarray(m0, dtype=np.float64)
    S0 = np.asarray(S0, dtype=np.float64)
    if m0.shape != (D,) or S0.shape != (D, D):
        raise ValueError(f"m0 must be ({D},) and S0 ({D}, {D}); got {m0.shape}, {S0.shape}")
    for name, value in (("Z", Z), ("U", U), ("m0", m0), ("S0", S0)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} contains NaN or inf")
    if np.any(np.linalg.eigvalsh(0.5 * (S0 + S0.T)) <= 0):
        raise ValueError("S0 must be symmetric positive definite")
    if use_default_prior:
        warnings.warn(
            "train_direct without a prior on x_1 (m0, S0): using N(mean of z_1, I), with which "
            "the observation noise can end in a poor local optimum (see the docstring of "
            "algorithms.core.direct_train); pass the task's initial-state distribution",
            UserWarning, stacklevel=3,
        )
    return Z, U, m0, S0


def _initial_params(Z, U, config: DirectConfig, seed: int, init_model: GPModel | None,
                    warm_start: DirectWarmStart | None = None, capacity: int | None = None):
    """Initial parameters, pseudo-inputs and the AR GP: the authors' initialisation, or a warm
    start (see :class:`DirectWarmStart`)."""
    D = Z.shape[2]
    d = D + U.shape[2]
    ar_model = None
    need_ar = init_model is None and (warm_start is None or warm_start.refresh_pseudo_inputs)
    if need_ar:
        X, Y = autoregressive_data(Z, U)
        phi = np.hstack([np.eye(D), np.zeros((D, d - D))])
        pad_to = None if capacity is None else capacity * (Z.shape[1] - 1)
        ar_model, _ = train_gp(X, Y, config.ar_config, phi=phi, b=np.zeros(D), seed=seed,
                               pad_to=pad_to if config.ar_config.kind == "fitc" else None)
    if warm_start is not None:
        inputs = jnp.asarray(ar_model.inputs if ar_model is not None
                             else warm_start.model.inputs)
        params = _warm_started(warm_start, inputs, config)
        return params, inputs, ar_model
    model = ar_model if init_model is None else init_model
    if model.inputs.shape[1] != d or model.beta.shape[0] != D:
        raise ValueError(
            f"the initial model must map d = {d} inputs to E = D = {D} outputs; got inputs "
            f"{model.inputs.shape} and beta {model.beta.shape}"
        )
    if ar_model is None:
        noise_var = np.asarray(model.noise_var, dtype=np.float64)
    else:
        noise_var = fitc_effective_noise_var(ar_model, autoregressive_data(Z, U)[0])
    half_noise = 0.5 * noise_var  # sigma_AR^2 / 2 each (the authors' initialisation)
    params = params_from_model(model, half_noise, half_noise, config.pseudo_noise_ratio)
    return params, jnp.asarray(model.inputs), ar_model


@dataclass(frozen=True)
class DirectWarmStart:
    """A warm start of :func:`train_direct` from an earlier fit (e.g. the previous episode's).

    The earlier length-scales, signal, pseudo-noise, linear mean and both learnt noises are
    kept. The pseudo-targets are the earlier model's predictive means at the pseudo-inputs,
    which are the earlier ones, or with ``refresh_pseudo_inputs`` the inducing inputs of an
    autoregressive FITC GP on all the data (so that they cover the regions new data reached).

    Attributes: params (:class:`DirectParams`), model (its :class:`GPModel`),
        refresh_pseudo_inputs (bool, static).
    """

    params: DirectParams
    model: GPModel
    refresh_pseudo_inputs: bool = True


def _warm_started(warm: DirectWarmStart, inputs: jax.Array, config: DirectConfig
                  ) -> DirectParams:
    """``warm.params`` with the pseudo-targets ``warm.model``'s means at ``inputs``."""
    params = warm.params
    if inputs.shape != jnp.shape(warm.model.inputs) or inputs.shape[0] != params.beta.shape[1]:
        raise ValueError("the warm start has another number of pseudo-inputs than this "
                         f"training ({inputs.shape} against {jnp.shape(warm.model.inputs)})")
    targets, _ = gp_predict(warm.model, inputs)  # (Nbar, E)
    residuals = (targets - inputs @ jnp.asarray(params.phi).T - jnp.asarray(params.b)).T
    return with_pseudo_residuals(params, residuals, inputs)


def _check_finite_params(name: str, params: DirectParams) -> None:
    for f in fields(params):
        if not bool(jnp.all(jnp.isfinite(getattr(params, f.name)))):
            raise ValueError(f"{name}: parameter {f.name} is not finite")


def coordinate_scales(params: DirectParams, Z, U, config: DirectConfig) -> dict:
    """Units of the optimiser's coordinates (module docstring), numpy arrays keyed like them.

    ``sigma_a = sqrt(sigma_eps_a^2 + sigma_w_a^2)`` of ``params`` (at the initialisation: the
    AR GP's noise) is the unit of ``pseudo_residuals_a`` and ``b_a``, ``sigma_a / rms(x_j)`` that
    of ``phi_aj`` (``x = [z_t, u_t]``, root mean square over the data); 1 for the logarithms and
    the input standard deviation for learnt pseudo-inputs. In these units the curvature of the
    objective is of the same order in every coordinate (it was 1e5 times larger in ``phi``).
    """
    noise = np.sqrt(np.exp(2.0 * np.asarray(params.log_obs_noise_std))
                    + np.exp(2.0 * np.asarray(params.log_process_noise_std)))
    X, _ = autoregressive_data(np.asarray(Z), np.asarray(U))
    rms = np.sqrt(np.mean(X**2, axis=0))
    std = X.std(axis=0)
    rms = np.where(rms > 0, rms, 1.0)
    std = np.where(std > 0, std, 1.0)
    scales = {
        f.name: np.ones_like(np.asarray(getattr(params, f.name), dtype=np.float64))
        for f in fields(DirectParams) if f.name != "beta"
    }
    scales["pseudo_residuals"] = np.repeat(noise[:, None], params.beta.shape[1], axis=1)
    scales["b"] = noise
    scales["phi"] = noise[:, None] / rms[None, :]
    scales["pseudo_inputs"] = np.broadcast_to(std, (params.beta.shape[1], X.shape[1])).copy()
    if not config.learn_linear_mean:
        del scales["b"], scales["phi"]
    if not config.learn_pseudo_inputs:
        del scales["pseudo_inputs"]
    return scales


def _training_coordinates(
    params: DirectParams, pseudo_inputs: jax.Array, config: DirectConfig,
    scales: dict | None = None,
) -> tuple[dict, dict]:
    """The optimiser's coordinates ``free`` and the ``fixed`` values of ``params``.

    ``beta`` is replaced by the pseudo-residuals ``r_a`` (module docstring); ``phi, b`` are free
    with ``config.learn_linear_mean``, the pseudo-inputs with ``config.learn_pseudo_inputs``.
    Free values are divided by their ``scales`` (:func:`coordinate_scales`; None: units of 1),
    which ``fixed["coordinate_scales"]`` keeps.
    """
    free_names = [
        f.name
        for f in fields(DirectParams)
        if f.name != "beta" and (config.learn_linear_mean or f.name not in _LINEAR_MEAN_FIELDS)
    ]
    free = {name: getattr(params, name) for name in free_names}
    free["pseudo_residuals"] = pseudo_residuals(params, pseudo_inputs)
    fixed = {
        f.name: getattr(params, f.name)
        for f in fields(DirectParams)
        if f.name not in free_names and f.name != "beta"
    }
    (free if config.learn_pseudo_inputs else fixed)["pseudo_inputs"] = jnp.asarray(pseudo_inputs)
    if scales is None:
        scales = {name: np.ones(np.shape(value)) for name, value in free.items()}
    if set(scales) != set(free):
        raise ValueError(f"scales for {sorted(scales)}, coordinates {sorted(free)}")
    fixed["coordinate_scales"] = {name: jnp.asarray(scales[name]) for name in free}
    free = {name: value / fixed["coordinate_scales"][name] for name, value in free.items()}
    return free, fixed


def _split_coordinates(free: dict, fixed: dict) -> tuple[DirectParams, jax.Array]:
    """:class:`DirectParams` and pseudo-inputs from the optimiser's coordinates ``free`` (with
    ``pseudo_residuals`` in place of ``beta``, in units of ``fixed["coordinate_scales"]``) and
    the ``fixed`` values."""
    values = dict(fixed)
    scales = values.pop("coordinate_scales")
    values.update({name: value * scales[name] for name, value in free.items()})
    inputs = values.pop("pseudo_inputs")
    residuals = values.pop("pseudo_residuals")
    params = DirectParams(beta=jnp.zeros_like(residuals), **values)
    return with_pseudo_residuals(params, residuals, inputs), inputs


def _coordinate_loss(free, fixed, Z, U, m0, S0, weights, barrier_weight, snr_limit, snr_power):
    params, inputs = _split_coordinates(free, fixed)
    return direct_loss(params, inputs, Z, U, m0, S0, snr_limit, snr_power, barrier_weight,
                       weights)


# One module-level jitted function: calls with the same shapes and the same free/fixed split
# (restarts, repeated trainings on same-sized data) reuse one compilation.
_loss_and_gradient = jax.jit(
    jax.value_and_grad(_coordinate_loss), static_argnames=("snr_limit", "snr_power")
)


def _objective_data(Z, U, m0, S0, weights=None) -> tuple:
    """The data arguments of the compiled objective: ``Z, U, m0, S0`` and the trajectory
    weights ``(R,)`` (ones by default), as float64 arrays."""
    Z = jnp.asarray(Z, dtype=jnp.float64)
    weights = jnp.ones(Z.shape[0]) if weights is None else jnp.asarray(weights, dtype=jnp.float64)
    return (Z, *(jnp.asarray(a, dtype=jnp.float64) for a in (U, m0, S0)), weights)


def direct_loss_and_gradient(
    params: DirectParams,
    pseudo_inputs,
    Z,
    U,
    m0,
    S0,
    config: DirectConfig | None = None,
) -> tuple[jax.Array, dict]:
    """The Direct objective and its gradient in the coordinates :func:`train_direct` optimises.

    The same compiled function as the training (shared across calls with equal shapes).
    Args: as :func:`direct_loss`. Returns: the loss and the gradient as a dict of arrays keyed
    by coordinate (``pseudo_residuals`` in place of ``beta``), in the coordinates' own units
    (:func:`train_direct` also divides them by :func:`coordinate_scales`).
    """
    config = DirectConfig() if config is None else config
    free, fixed = _training_coordinates(params, pseudo_inputs, config)
    return _loss_and_gradient(free, fixed, *_objective_data(Z, U, m0, S0), 1.0,
                              snr_limit=config.snr_limit, snr_power=config.snr_power)


def train_direct(
    Z,
    U,
    config: DirectConfig | None = None,
    *,
    m0=None,
    S0=None,
    seed: int = 0,
    init_model: GPModel | None = None,
    warm_start: DirectWarmStart | None = None,
    pad_to: int | None = None,
) -> DirectResult:
    """Learn the dynamics GP and the noise of noisy trajectories by the Direct method.

    Args:
        Z: ``(R, T, D)`` observations ``z_1..z_T`` of ``R`` trajectories (equal lengths).
        U: ``(R, T-1, F)`` actions ``u_1..u_{T-1}``.
        config: :class:`DirectConfig` (defaults if None).
        m0, S0: ``(D,)``, ``(D, D)`` prior on ``x_1``; default :func:`default_prior`.
        seed: seed of the AR GP fit (inducing-input selection and restarts).
        init_model: a GP on ``(x_t, u_t) -> x_{t+1}`` to initialise from instead of fitting
            the AR FITC GP: its inputs become the pseudo-inputs, its predictive means there the
            pseudo-targets, and its ``noise_var`` is split equally between observation and
            process noise.
        warm_start: a :class:`DirectWarmStart` from an earlier fit (instead of the AR
            initialisation; ``init_model`` is then ignored).
        pad_to: pad the data to this many trajectories (weight 0), and the AR fit's data to
            as many transitions, so that trainings on growing data share compiled programs.
    Returns: a :class:`DirectResult`.
    Raises: ValueError for mismatched shapes, non-finite data, ``pad_to < R`` or a
        non-finite loss.
    """
    start = time.perf_counter()
    config = DirectConfig() if config is None else config
    Z, U, m0, S0 = _validate_data(Z, U, m0, S0)
    capacity = Z.shape[0] if pad_to is None else int(pad_to)
    if capacity < Z.shape[0]:
        raise ValueError(f"pad_to = {pad_to} is below the {Z.shape[0]} trajectories")
    bounds = shard_bounds(Z.shape[0], config.workers)
    shard_size = -(-capacity // len(bounds))  # every shard padded to the same size
    with contextlib.ExitStack() as stack:
        pool = template = None
        if len(bounds) > 1:  # started first: the workers compile during the initialisation
            # This process evaluates the first shard, with the barrier.
            template = _template_coordinates(
                Z, U, config, init_model if warm_start is None else warm_start.model)
            pool = stack.enter_context(DirectWorkerPool(
                Z, U, m0, S0, bounds[1:], config.snr_limit, config.snr_power, *template,
                with_barrier=False, shard_size=shard_size,
            ))
        own_shard = padded_shard(Z, U, *bounds[0], shard_size)
        return _train_direct(Z, U, m0, S0, config, seed, init_model, warm_start, capacity,
                             pool, own_shard, template, start)


def _template_coordinates(Z, U, config: DirectConfig, init_model: GPModel | None):
    """Placeholder optimiser coordinates (numpy dicts) of the shapes :func:`train_direct` will
    optimise, for compiling before the initialisation has run."""
    D, d = Z.shape[2], Z.shape[2] + U.shape[2]
    num_pseudo = config.ar_config.num_inducing if init_model is None else init_model.inputs.shape[0]
    params = DirectParams(
        beta=jnp.zeros((D, num_pseudo)), log_lengthscales=jnp.zeros((D, d)),
        log_signal_std=jnp.zeros(D), log_pseudo_noise_std=jnp.zeros(D), phi=jnp.zeros((D, d)),
        b=jnp.zeros(D), log_obs_noise_std=jnp.zeros(D), log_process_noise_std=jnp.zeros(D),
    )
    free, fixed = _training_coordinates(params, jnp.zeros((num_pseudo, d)), config)
    return _as_numpy(free), _as_numpy(fixed)


def _as_numpy(arrays: dict) -> dict:
    return jax.tree_util.tree_map(lambda value: np.asarray(value, dtype=np.float64), arrays)


def _train_direct(
    Z, U, m0, S0, config, seed, init_model, warm_start, capacity, pool, own_shard, template,
    start
) -> DirectResult:
    static = {"snr_limit": config.snr_limit, "snr_power": config.snr_power}
    own_data = _objective_data(*own_shard[:2], m0, S0, own_shard[2])
    if pool is not None:
        # This process's shard (the first, with the barrier), traced now while the workers
        # start; it is compiled (or loaded from the cache) once they have compiled theirs.
        own_program = _loss_and_gradient.lower(*template, *own_data, 1.0, **static)
    params0, pseudo_inputs0, ar_model = _initial_params(
        Z, U, config, seed, init_model, warm_start, capacity)
    _check_finite_params("initialisation", params0)
    init_time = time.perf_counter() - start

    scales = coordinate_scales(params0, Z, U, config)
    free0, fixed = _training_coordinates(params0, pseudo_inputs0, config, scales)
    first_start = time.perf_counter()  # the first evaluation includes the wait for the workers
    if pool is None:

        def evaluate(free):
            return _loss_and_gradient(free, fixed, *own_data, 1.0, **static)
    else:
        # The workers answer once they have compiled: with the persistent cache on, this
        # process then loads their program (the shards have equal shapes) instead of compiling.
        pool.set_fixed(_as_numpy(fixed))
        own_program.compile()

        def evaluate(free):
            pool.submit(_as_numpy(free))  # the workers' shards run while this one does
            value, grad = _loss_and_gradient(free, fixed, *own_data, 1.0, **static)
            value, grad = float(value), {name: np.asarray(g) for name, g in grad.items()}
            other_value, other_grad = pool.collect()
            return value + other_value, {name: g + other_grad[name] for name, g in grad.items()}

    timing = {}

    def timed_evaluate(free):
        result = evaluate(free)
        timing.setdefault("first_evaluation_s", time.perf_counter() - first_start)
        return result

    try:
        result = minimize(timed_evaluate, free0, LBFGSConfig(
            max_iterations=config.max_iterations, history_size=config.history_size,
            tolerance=config.tolerance, gradient_tolerance=1e-9, max_evaluations=15000))
    except ValueError as error:
        raise ValueError("the Direct loss is not finite at the initialisation") from error
    params, pseudo_inputs = _split_coordinates(result.params, fixed)
    _check_finite_params("train_direct", params)
    Seps, Sw = noise_covariances(params)
    return DirectResult(
        model=direct_model(params, pseudo_inputs),
        params=params,
        pseudo_inputs=np.asarray(pseudo_inputs),
        Seps=np.asarray(Seps),
        Sw=np.asarray(Sw),
        obs_noise_std=np.exp(np.asarray(params.log_obs_noise_std)),
        process_noise_std=np.exp(np.asarray(params.log_process_noise_std)),
        m0=m0,
        S0=S0,
        ar_model=ar_model,
        initial_params=params0,
        loss_history=result.history,
        iterations=result.iterations,
        evaluations=result.evaluations,
        message=result.message,
        init_time_s=init_time,
        first_evaluation_s=timing["first_evaluation_s"],
        wall_time_s=time.perf_counter() - start,
    )
