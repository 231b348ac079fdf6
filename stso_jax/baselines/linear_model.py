"""A linear-quadratic problem's chain as matrices: what the exact baselines compute with.

For a problem whose SPDE step is affine in (state, impulse), whose cost is a
:class:`~stso_jax.cost.TrackingCost` and whose actuation is a
:class:`~stso_jax.actuation.FootprintActuation` (``Phi = m^T u`` on one noise channel), the
chain that :func:`stso_jax.rollouts.rollout` simulates is, with ``x = vec(X)`` (``n`` values)
and the impulse ``w = vec(dt Phi + rho^{-1/2} dW)`` (``m`` values),

    x_{n+1} = A x_n + B w_n + c = A x_n + G u_n + c + B xi_n,
    G = dt B F,   xi_n ~ Normal(0, sigma^2 I_m),   sigma^2 = dt / (rho dV),

under white noise (Q-Wiener noise below), where ``F`` (``m x N``) puts the footprints ``m_i``
on the control channel, and its objective is

    E[J + P/2] = E[ sum_{n=1}^{K} (x_n - x*)^T D (x_n - x*) dt + (x_K - x*)^T D_T (x_K - x*)
                    + sum_{n=0}^{K-1} u_n^T M u_n dt / 2 ],

``D = diag(w dV)``, ``D_T = diag(w_T dV)`` from the cost's weights and ``M = F^T F dV`` the
footprints' Gram matrix (:func:`~stso_jax.actuation.gram_matrix`), so ``P / 2`` is the energy
term of the rollouts. ``x_0`` has the exact mean and covariance of ``spde.initial_state``.

Under Q-Wiener noise (``spde.noise_covariance``) the impulse's noise is ``rho^{-1/2} Q^{1/2}
dW``, so the step noise is ``B Q^{1/2} xi_n`` (covariance ``sigma^2 B Q B^T``), and ``P`` is the
control's Cameron–Martin norm, ``M = F^T Q^{-1} F dV``
(:func:`~stso_jax.actuation.energy_gram`), as the rollouts count it.

``A``, ``B``, ``c`` are read off the problem's own step, in float64: ``c = step(0, 0, 0)``, and
the rows of ``A`` and ``B`` are the vector-Jacobian products of the step with the unit
vectors (reverse mode, the only mode the separable solver supports). Two random probes, at a
random step time and at two scales, then check that the step *is* this affine map; a problem
that is not linear-quadratic gets a ``ValueError`` saying which part is not.

Where ``A`` is symmetric (the heat equation's semi-implicit step) the model is stored in the
orthonormal eigenbasis ``A = Q diag(lambda) Q^T``, coordinates ``z = Q^T x``: a step of the
Riccati recursion then costs ``O(n^2 N)`` instead of ``O(n^3)`` (heat2d: ``n = 625``). White
noise stays white and quadratic forms keep their values in any orthonormal basis, so the
objective is the same.
"""

from __future__ import annotations

import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from stso_jax.actuation import FootprintActuation, Params, energy_gram
from stso_jax.cost import TrackingCost
from stso_jax.problem import Problem
from stso_jax.spde.base import AbstractSPDE

# relative size of ||step(x, t, w) - (A x + B w + c)|| the probe accepts: float64 rounding of
# a step is ~1e-15 relative, a nonlinear term at probe scale 1 or 100 is orders above this
AFFINE_TOLERANCE = 1e-9
#: the most state values an LQ model is built for: its matrices are dense ``(n, n)`` float64,
#: the Riccati recursion keeps one per step, and the co-design search evaluates it and its
#: gradient hundreds of times (docs/baselines.md gives its time at 1000 values)
LQ_MAX_STATES = 2048
PROBE_SCALES = (1.0, 100.0)


@flax.struct.dataclass
class LQModel:
    """The matrices of a linear-quadratic problem (module docstring), float64 arrays.

    A pytree: the arrays are its leaves, so jitted functions take a model as an argument and
    compile once per problem and shape (a model with, e.g., another ``noise_variance`` reuses
    the compilation). Every vector and matrix is in the model's coordinates ``z = Q^T x``
    where ``diagonal``, in the state's own (``x``, flattened C-order) otherwise.

    Attributes:
        problem: the problem the model was read from (static).
        diagonal: whether ``A`` is symmetric and the model in its eigenbasis (static).
        noise_diagonal: whether ``B Q B^T`` is diagonal there (the heat equation's ``B`` is
            ``A``), stored as its diagonal (static).
        has_offset: whether ``c != 0`` (static).
        basis: ``Q``, ``(n, n)`` orthogonal, or None.
        transition: ``A``: its eigenvalues ``(n,)`` where ``diagonal``, else ``(n, n)``.
        input_map: ``B``, ``(n, m)``: the impulse's effect on the next state.
        offset: ``c``, ``(n,)`` (e.g. constant boundary forcing).
        noise_variance: ``sigma^2 = dt / (rho dV)``, the variance of each impulse component.
        noise_gram: ``B Q B^T`` (``B B^T`` under white noise), ``(n, n)``, or its diagonal
            ``(n,)`` where ``noise_diagonal``;
            the step noise covariance is ``noise_variance * noise_gram``.
        running: ``D dt``, ``(n, n)``: the state cost of ``x_n``, ``1 <= n < K``.
        final: ``D dt + D_T``, ``(n, n)``: the state cost of ``x_K``.
        target: ``x*``, ``(n,)``.
        initial_mean: ``E[x_0]``, ``(n,)``.
        initial_covariance: ``Cov[x_0]``, ``(n, n)``.
    """

    problem: Problem = flax.struct.field(pytree_node=False)
    diagonal: bool = flax.struct.field(pytree_node=False)
    noise_diagonal: bool = flax.struct.field(pytree_node=False)
    has_offset: bool = flax.struct.field(pytree_node=False)
    basis: np.ndarray | None
    transition: np.ndarray
    input_map: np.ndarray
    offset: np.ndarray
    noise_variance: float
    noise_gram: np.ndarray
    running: np.ndarray
    final: np.ndarray
    target: np.ndarray
    initial_mean: np.ndarray
    initial_covariance: np.ndarray

    @property
    def n_states(self) -> int:
        return self.offset.shape[0]

    def to_state(self, z):
        """``x = Q z`` along the last axis (identity without a basis); NumPy or jnp."""
        if not self.diagonal:
            return z
        return z @ self.basis.T

    def control_map(self, actuators: Params) -> tuple[jax.Array, jax.Array]:
        """``G = dt B F`` ``(n, N)`` and the Gram matrix ``M`` ``(N, N)`` of ``actuators``
        (traced; differentiable in positions and widths)."""
        problem = self.problem
        actuation = problem.actuation
        footprints = actuation.footprints(actuators)  # (N, *grid)
        n_act = footprints.shape[0]
        force = jnp.zeros((n_act, *problem.spde.noise_shape), footprints.dtype)
        force = force.at[:, actuation.channel].set(footprints).reshape(n_act, -1)  # F^T
        input_map = jnp.asarray(self.input_map, footprints.dtype)
        covariance = problem.spde.noise_covariance
        gram = energy_gram(footprints, problem.grid.dV, covariance)
        return problem.dt * input_map @ force.T, gram


def lq_model(problem: Problem) -> LQModel:
    """Read the linear-quadratic model off ``problem`` (module docstring).

    Raises:
        ValueError: if the cost is not a :class:`~stso_jax.cost.TrackingCost`, the actuation
            not a footprint, the step not affine in (state, impulse) or time-dependent, or the
            initial state random without known moments (:func:`initial_moments`).
    """
    check_structure(problem)
    spde = problem.spde
    with jax.enable_x64(True):
        transition, input_map, offset = affine_step(spde, problem.n_steps)
        mean, covariance = initial_moments(spde)
    n = offset.size
    cost = problem.cost
    dV, dt = problem.grid.dV, problem.dt
    shape = spde.state_shape
    running = np.broadcast_to(cost.weight, shape).reshape(n) * dV * dt
    final = running.copy()
    if cost.terminal_weight is not None:
        final = final + np.broadcast_to(cost.terminal_weight, shape).reshape(n) * dV
    target = np.broadcast_to(cost.target, shape).reshape(n).astype(np.float64)

    scale = max(np.abs(transition).max(), 1e-300)
    diagonal = bool(np.abs(transition - transition.T).max() <= 1e-12 * scale)
    if diagonal:
        eigenvalues, basis = np.linalg.eigh(0.5 * (transition + transition.T))
        transition = eigenvalues
        input_map, offset, target, mean = (
            basis.T @ input_map,
            basis.T @ offset,
            basis.T @ target,
            basis.T @ mean,
        )
        covariance = basis.T @ covariance @ basis
        running_matrix = (basis.T * running) @ basis
        final_matrix = (basis.T * final) @ basis
    else:
        basis = None
        running_matrix, final_matrix = np.diag(running), np.diag(final)
    noise_map = input_map @ _noise_sqrt(spde)  # B Q^{1/2}: the white coefficients' effect
    noise_gram = noise_map @ noise_map.T
    off_diagonal = noise_gram - np.diag(np.diag(noise_gram))
    noise_diagonal = bool(np.abs(off_diagonal).max() <= 1e-14 * np.abs(noise_gram).max())
    if noise_diagonal:
        noise_gram = np.diag(noise_gram).copy()
    return LQModel(
        problem=problem,
        diagonal=diagonal,
        noise_diagonal=noise_diagonal,
        has_offset=bool(np.any(offset)),
        basis=basis,
        transition=transition,
        input_map=input_map,
        offset=offset,
        noise_variance=dt / (problem.rho * dV),
        noise_gram=noise_gram,
        running=running_matrix,
        final=final_matrix,
        target=target,
        initial_mean=mean,
        initial_covariance=0.5 * (covariance + covariance.T),
    )


def _noise_sqrt(spde: AbstractSPDE) -> np.ndarray:
    """``Q^{1/2}`` on the impulse's values (``I`` under white noise; under Q-Wiener noise the
    same ``Q^{1/2}`` on each noise channel), float64 ``(m, m)``."""
    size = int(np.prod(spde.noise_shape))
    covariance = spde.noise_covariance
    if covariance is None:
        return np.eye(size)
    return np.kron(np.eye(size // spde.grid.size), covariance.matrix(0.5))


class TooLarge(ValueError):
    """A problem with a tracking cost and linear footprints but more than
    :data:`LQ_MAX_STATES` state values (its step is not checked for being affine then)."""


def check_structure(problem: Problem) -> None:
    """``ValueError`` unless the cost is a quadratic tracking cost, the actuation a footprint
    with the linear force ``m^T u`` (what :func:`lq_model` can write as matrices) and the
    state has at most :data:`LQ_MAX_STATES` values."""
    cost, actuation = problem.cost, problem.actuation
    if not (
        isinstance(cost, TrackingCost)
        and type(cost).running is TrackingCost.running
        and type(cost).terminal is TrackingCost.terminal
    ):
        raise ValueError(
            f"problem {problem.name!r} is not linear-quadratic: its cost must be a "
            f"stso_jax.TrackingCost (quadratic tracking), got {type(cost).__name__}"
        )
    if not (isinstance(actuation, FootprintActuation) and actuation.linear_force):
        raise ValueError(
            f"problem {problem.name!r} is not linear-quadratic: its actuation must be a "
            f"FootprintActuation with the linear force m^T u, got {type(actuation).__name__}"
        )
    n = math.prod(problem.spde.state_shape)
    if n > LQ_MAX_STATES:
        raise TooLarge(
            f"problem {problem.name!r} has {n} state values, over the {LQ_MAX_STATES} the exact "
            "LQ baselines are built for (its step is checked for being affine only below that "
            "size): their matrices are dense (n, n) and the co-design "
            "search evaluates a Riccati recursion over them hundreds of times (hours at this "
            "size); compare on a coarser grid of the same problem: train a run with a "
            "smaller grid in its config (stso train heat3d --set n=12, whose search takes "
            "about half an hour) and evaluate that run"
        )


def affine_step(spde: AbstractSPDE, n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A`` ``(n, n)``, ``B`` ``(n, m)``, ``c`` ``(n,)`` with ``step(x, t, w) = A x + B w + c``
    for every step time ``t`` of a horizon of ``n_steps`` steps (float64; call under x64).

    Raises:
        ValueError: if a random probe at any step time (a fresh state and impulse per step, at
            scales 1 and 100) differs from the affine map by more than ``AFFINE_TOLERANCE``
            relative: the step is not affine (the same probe at ``t = 0`` differs too) or
            varies in time.
    """
    state_shape, noise_shape = spde.state_shape, spde.noise_shape
    n, m = math.prod(state_shape), math.prod(noise_shape)
    x0 = jnp.zeros(state_shape, jnp.float64)
    w0 = jnp.zeros(noise_shape, jnp.float64)
    t0 = jnp.zeros((), jnp.float64)
    offset, vjp = jax.vjp(lambda x, w: spde.step(x, t0, w), x0, w0)
    rows_a, rows_b = jax.jit(jax.vmap(vjp))(jnp.eye(n).reshape(n, *state_shape))
    transition = np.asarray(rows_a).reshape(n, n)
    input_map = np.asarray(rows_b).reshape(n, m)
    offset = np.asarray(offset).reshape(n)

    step = jax.jit(jax.vmap(spde.step))  # one probe per step time

    def errors(x, t, w):
        exact = np.asarray(
            step(
                jnp.asarray(x.reshape(-1, *state_shape)),
                jnp.asarray(t),
                jnp.asarray(w.reshape(-1, *noise_shape)),
            )
        ).reshape(len(t), n)
        model = x @ transition.T + w @ input_map.T + offset
        return np.linalg.norm(exact - model, axis=1) / np.maximum(
            np.linalg.norm(exact, axis=1), 1e-300
        )

    rng = np.random.default_rng(0)
    times = np.arange(n_steps) * spde.dt
    for scale in PROBE_SCALES:
        x = scale * rng.standard_normal((n_steps, n))
        w = scale * rng.standard_normal((n_steps, m))
        error = errors(x, times, w)
        worst = int(np.argmax(np.where(np.isfinite(error), error, np.inf)))
        if error[worst] <= AFFINE_TOLERANCE:
            continue
        at_zero = errors(x[worst : worst + 1], times[:1], w[worst : worst + 1])[0]
        if not at_zero <= AFFINE_TOLERANCE:
            why = (
                f"is not affine in (state, impulse): a probe of scale {scale:g} differs from "
                f"its affine part by {at_zero:.2e} relative at t = 0 (a nonlinear term: the "
                "SPDE's nonlinear part, or a step of its own)"
            )
        else:
            why = (
                f"varies in time: at step {worst} (t = {times[worst]:g}) a probe of scale "
                f"{scale:g} differs from the affine step of t = 0 by {error[worst]:.2e} "
                "relative (a term of the drift that depends on t, e.g. a forcing switched on "
                "later)"
            )
        raise ValueError(
            f"the step of {type(spde).__name__} {why}, so the problem is not linear-quadratic "
            f"(allowed {AFFINE_TOLERANCE:g} relative)"
        )
    return transition, input_map, offset


def initial_moments(spde: AbstractSPDE) -> tuple[np.ndarray, np.ndarray]:
    """Exact mean ``(n,)`` and covariance ``(n, n)`` of ``vec(spde.initial_state(key))``.

    A random initial condition ``spde.initial`` may state its law with a ``moments()`` method
    returning ``(mean, covariance)`` of its output (e.g.
    :class:`~stso_jax.spde.RandomSineField`); otherwise the initial state must be
    deterministic (the same for two keys), and its covariance is zero.

    Raises:
        ValueError: for a random initial state without ``moments()``.
    """
    n = math.prod(spde.state_shape)
    initial = getattr(spde, "initial", None)
    if callable(initial) and callable(getattr(initial, "moments", None)):
        with jax.ensure_compile_time_eval():  # concrete also when called under a trace
            key = jax.random.key(0)
            drawn = np.asarray(spde.initial_state(key), np.float64).reshape(n)
            direct = np.asarray(initial(key), np.float64).reshape(n)
        if not np.array_equal(drawn, direct):
            raise ValueError(
                f"{type(spde).__name__}.initial_state is not its initial callable, whose "
                "moments() therefore do not describe X_0: state the law of initial_state itself"
            )
        mean, covariance = initial.moments()
        mean = np.asarray(mean, np.float64).reshape(n)
        covariance = np.asarray(covariance, np.float64)
        if covariance.shape != (n, n):
            raise ValueError(
                f"initial.moments() must return a covariance of shape {(n, n)}, "
                f"got {covariance.shape}"
            )
        return mean, covariance
    first, second = (
        np.asarray(spde.initial_state(jax.random.key(seed)), np.float64).reshape(n)
        for seed in (0, 1)
    )
    if not np.array_equal(first, second):
        raise ValueError(
            f"the initial state of {type(spde).__name__} is random and its law unknown: give "
            "its initial callable (a SemilinearSPDE's initial_state, a library SPDE's initial) "
            "a moments() method returning (mean, covariance) (see stso_jax.spde.RandomSineField)"
        )
    return first, np.zeros((n, n))
