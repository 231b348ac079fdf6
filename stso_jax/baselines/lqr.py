"""The exact optimum of a linear-quadratic problem at fixed actuators: a finite-horizon LQR.

For the chain and objective of :mod:`stso_jax.baselines.linear_model`,

    x_{n+1} = A x_n + G u_n + c + B xi_n,   xi_n ~ Normal(0, sigma^2 Q)  (Q = I: white noise),
    E[J + P/2] = E[ sum_{n=1}^{K} (x_n - x*)^T Q_n (x_n - x*) + sum_{n=0}^{K-1} u_n^T R u_n ],

with ``Q_n = D dt`` (``n < K``), ``Q_K = D dt + D_T``, ``R = M dt / 2``, the optimal expected
cost-to-go from step ``n`` is the quadratic ``V_n(x) = x^T S_n x + 2 v_n^T x + r_n``, and the
optimal control is the time-varying affine feedback ``u_n = K_n x_n + k_n``. Backwards from
``S_K = Q_K``, ``v_K = -Q_K x*``, ``r_K = x*^T Q_K x*``, with ``q_n = Q_n`` for ``n >= 1`` and
``q_0 = 0`` (``J`` does not score ``x_0``), ``w = S_{n+1} c + v_{n+1}``,
``H = R + G^T S_{n+1} G`` and ``b = G^T w``:

    K_n = -H^{-1} G^T S_{n+1} A,                k_n = -H^{-1} b,
    S_n = q_n + A^T S_{n+1} A + (G^T S_{n+1} A)^T K_n,
    v_n = -q_n x* + A^T w + K_n^T b,
    r_n = r_{n+1} + sigma^2 tr(S_{n+1} B Q B^T) + x*^T q_n x* + c^T S_{n+1} c + 2 v_{n+1}^T c
          + k_n^T b,

and the exact expected objective of the optimal policy is, with ``x_0 ~ (mu_0, Sigma_0)``,
``E[V_0(x_0)] = tr(S_0 Sigma_0) + mu_0^T S_0 mu_0 + 2 v_0^T mu_0 + r_0``. This is the
minimum over *all* non-anticipating policies (the noise is Gaussian and the state observed),
so no learned policy at the same actuators can do better in expectation.

The recursion runs in float64 (:func:`lqr` and :func:`lq_value` switch x64 on), in the model's
eigenbasis where ``A`` is symmetric (``O(n^2 N)`` a step). :func:`lq_value` is differentiable
in the actuator positions and widths through a closed-form VJP (:func:`optimal_value`), which
:mod:`stso_jax.baselines.codesign` minimises.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stso_jax.actuation import Params, gram_matrix
from stso_jax.baselines.linear_model import LQModel, lq_model
from stso_jax.policies import TimeVaryingAffine
from stso_jax.problem import Design, Problem


class RiccatiSolution(NamedTuple):
    """What :func:`riccati` returns (jnp arrays, model coordinates).

    Attributes:
        value: the exact ``E[J + P/2]`` of the optimal policy, scalar.
        feedback: ``K_n``, ``(K, N, n)``, acting on ``z_n`` (the model's coordinates).
        offset: ``k_n``, ``(K, N)``.
    """

    value: jax.Array
    feedback: jax.Array
    offset: jax.Array


class _Matrices:
    """The model's constants as jnp arrays of one dtype, and ``A``'s products (diagonal or
    dense); built inside a trace."""

    def __init__(self, model: LQModel, dtype):
        def const(a):
            return jnp.asarray(a, dtype)

        self.diagonal = model.diagonal
        self.transition = const(model.transition)
        self.running, self.final = const(model.running), const(model.final)
        self.target = const(model.target)
        # the heat equation's B is A itself, so in A's eigenbasis B Q B^T is diagonal (Q is
        # white, or diagonal in the same transform basis): tr(S W)
        # is then a sum over diag(S); a zero offset c drops its terms
        self.noise_diagonal = model.noise_diagonal
        self.noise = model.noise_variance * const(model.noise_gram)
        self.offset = const(model.offset) if model.has_offset else None
        self.mean, self.covariance = const(model.initial_mean), const(model.initial_covariance)

    def left(self, matrix):
        """``A^T matrix`` (a matrix or a vector)."""
        if self.diagonal:
            a = self.transition
            return a[:, None] * matrix if matrix.ndim == 2 else a * matrix
        return self.transition.T @ matrix

    def right(self, matrix):
        """``matrix A``."""
        return matrix * self.transition[None, :] if self.diagonal else matrix @ self.transition

    def trace_noise(self, s):
        """``tr(S W)``, ``W = sigma^2 B Q B^T``."""
        return jnp.diagonal(s) @ self.noise if self.noise_diagonal else jnp.sum(s * self.noise)

    def add_offset(self, x):
        return x if self.offset is None else x + self.offset


def _backward(model, control, control_weight, *, coincident=False, adjoint=None):
    """The Riccati recursion for ``G = control`` ``(n, N)`` and ``R = control_weight``.

    Returns ``(value, (K (K, N, n), k (K, N)))``. With ``adjoint = (Y, E[u])``, ``Y_n``
    ``(K, n, N)`` and ``E[u_n]`` ``(K, N)``, it also returns
    ``sum_n 2 (S_{n+1} Y_n + v_{n+1} E[u_n]^T)`` ``(n, N)`` (:func:`optimal_value`'s VJP)."""
    mats = _Matrices(model, control.dtype)
    running_target = mats.running @ mats.target
    running_constant = mats.target @ running_target

    def step(carry, inputs):
        s, v, r, d_control = carry  # S_{n+1}, v_{n+1}, r_{n+1}
        stage, y, u_mean = inputs
        sg = s @ control
        w = v if mats.offset is None else s @ mats.offset + v
        b = control.T @ w
        gsa = mats.right(sg.T)  # G^T S A, (N, n)
        h = control_weight + control.T @ sg
        # H^{-1} (N x N) formed once: XLA:CPU's triangular solve with the n + 1 right-hand
        # sides took 15 of a step's 27 ms on heat2d, the N x N inverse and a matmul < 1 ms
        inverse = _pseudo_inverse(h) if coincident else jnp.linalg.inv(h)
        gain, bias = -inverse @ gsa, -inverse @ b
        # the last two terms are symmetric (the second is -A^T S G H^{-1} G^T S A) up to
        # rounding
        s_new = stage * mats.running + mats.left(mats.right(s)) + gsa.T @ gain
        v_new = -stage * running_target + mats.left(w) + gain.T @ b
        r_new = r + mats.trace_noise(s) + stage * running_constant + bias @ b
        if mats.offset is not None:
            r_new = r_new + mats.offset @ (s @ mats.offset) + 2.0 * v @ mats.offset
        if adjoint is not None:
            d_control = d_control + 2.0 * (s @ y + jnp.outer(v, u_mean))
        return (s_new, v_new, r_new, d_control), (gain, bias)

    n_steps = model.problem.n_steps
    stages = (jnp.arange(n_steps) >= 1).astype(control.dtype)
    y, u_mean = adjoint if adjoint is not None else (None, None)
    final = mats.final
    zero = jnp.zeros_like(control) if adjoint is not None else None
    carry = (final, -final @ mats.target, mats.target @ final @ mats.target, zero)
    body = step if adjoint is not None else jax.checkpoint(step)
    (s0, v0, r0, d_control), gains = jax.lax.scan(body, carry, (stages, y, u_mean), reverse=True)
    mean = mats.mean
    value = jnp.sum(s0 * mats.covariance) + mean @ s0 @ mean + 2.0 * v0 @ mean + r0
    if adjoint is not None:
        return value, gains, d_control
    return value, gains


def _closed_loop_moments(model, control, feedback, bias):
    """Forward pass of the closed loop ``u_n = K_n x_n + k_n`` from ``x_0 ~ (mu_0, Sigma_0)``:
    ``Y_n = E[x_{n+1} u_n^T]`` ``(K, n, N)``, ``E[u_n]`` ``(K, N)`` and
    ``sum_n E[u_n u_n^T]`` ``(N, N)``."""
    mats = _Matrices(model, control.dtype)
    noise = jnp.diag(mats.noise) if mats.noise_diagonal else mats.noise

    def apply(x):  # A x
        if mats.diagonal:
            return mats.transition[:, None] * x if x.ndim == 2 else mats.transition * x
        return mats.transition @ x

    def step(carry, inputs):
        mean, cov, d_weight = carry
        gain, k = inputs
        u_mean = gain @ mean + k
        t = gain @ cov  # K Sigma, (N, n)
        xu = t.T + jnp.outer(mean, u_mean)  # E[x u^T]
        uu = gain @ xu + jnp.outer(k, u_mean)  # E[u u^T]
        y = apply(xu) + control @ uu
        if mats.offset is not None:
            y = y + jnp.outer(mats.offset, u_mean)
        # closed loop C = A + G K: mu' = A mu + G E[u] + c, Sigma' = C Sigma C^T + W
        mean_next = mats.add_offset(apply(mean) + control @ u_mean)
        if mats.diagonal:
            a_cov = mats.left(mats.right(cov))  # A Sigma A, elementwise
        else:
            a_cov = mats.transition @ cov @ mats.transition.T
        cross = apply(t.T) @ control.T  # A Sigma K^T G^T
        cov_next = a_cov + cross + cross.T + control @ (t @ gain.T) @ control.T + noise
        return (mean_next, cov_next, d_weight + uu), (y, u_mean)

    zero_weight = jnp.zeros((control.shape[1],) * 2, control.dtype)
    carry = (mats.mean, mats.covariance, zero_weight)
    (_, _, d_weight), (y, u_mean) = jax.lax.scan(step, carry, (feedback, bias))
    return y, u_mean, d_weight


def riccati(model: LQModel, actuators: Params, *, coincident: bool = False) -> RiccatiSolution:
    """The backward Riccati recursion (module docstring) at ``actuators`` (traced).

    A pure function, differentiable by plain autodiff (each step rematerialised);
    :func:`lq_value` has a faster gradient. Its precision is that of the actuator arrays'
    dtype (use float64, under ``jax.enable_x64(True)``: :func:`lqr` and :func:`lq_value` do).

    ``coincident``: solve with ``H``'s pseudo-inverse, for actuators whose footprints are
    linearly dependent (two at one node with one width): ``H`` is then singular, the optimum
    is unchanged and the minimum-norm controls split the work between them. Without it such
    actuators give NaN; with it the gradient is not reliable (an eigendecomposition of ``H``).
    """
    control, gram = model.control_map(actuators)  # G (n, N), M (N, N)
    value, (feedback, offset) = _backward(
        model, control, 0.5 * model.problem.dt * gram, coincident=coincident
    )
    return RiccatiSolution(value, feedback, offset)


@jax.custom_vjp
def optimal_value(model: LQModel, control: jax.Array, control_weight: jax.Array) -> jax.Array:
    """The LQ optimum ``E[J + P/2]`` as a function of ``G`` ``(n, N)`` and ``R`` ``(N, N)``.

    Its VJP is the envelope theorem: the optimal gains are stationary, so the derivative of
    the optimum is that of the expected cost with the gains held fixed,

        dV/dR = sum_n E[u_n u_n^T],
        dV/dG = 2 sum_n ( S_{n+1} E[x_{n+1} u_n^T] + v_{n+1} E[u_n]^T ),
        E[x_{n+1} u_n^T] = A E[x_n u_n^T] + G E[u_n u_n^T] + c E[u_n]^T

    (``V_{n+1}`` is the cost-to-go of the fixed gains, with gradient
    ``2 S_{n+1} x + 2 v_{n+1}``): a forward pass of the closed loop's mean and covariance,
    then the Riccati recursion again, contracting each ``S_{n+1}`` as it is formed; memory the
    gains only. The model is held fixed: its cotangent is zero (differentiate
    :func:`riccati` for derivatives in the model's own arrays).
    """
    return _backward(model, control, control_weight)[0]


def _optimal_value_fwd(model, control, control_weight):
    value, (feedback, bias) = _backward(model, control, control_weight)
    return value, (model, control, control_weight, feedback, bias)


def _optimal_value_bwd(residuals, cotangent):
    model, control, control_weight, feedback, bias = residuals
    y, u_mean, d_weight = _closed_loop_moments(model, control, feedback, bias)
    _, _, d_control = _backward(model, control, control_weight, adjoint=(y, u_mean))
    # the model's own arrays (dynamics, costs, noise) are held fixed: no cotangent
    d_model = jax.tree.map(jnp.zeros_like, model)
    return d_model, cotangent * d_control, cotangent * d_weight


optimal_value.defvjp(_optimal_value_fwd, _optimal_value_bwd)


_riccati_jit = jax.jit(riccati, static_argnames="coincident")


def _pseudo_inverse(matrix):
    """The pseudo-inverse of a symmetric positive semi-definite ``matrix``."""
    eigenvalues, vectors = jnp.linalg.eigh(matrix)
    keep = eigenvalues > 1e-12 * jnp.max(eigenvalues)
    inverse = jnp.where(keep, 1.0 / jnp.where(keep, eigenvalues, 1.0), 0.0)
    return (vectors * inverse) @ vectors.T


def footprints_coincide(problem: Problem, actuators: Params) -> bool:
    """Whether the footprints at concrete ``actuators`` are numerically linearly dependent
    (their Gram matrix has condition number above 1e10)."""
    with jax.enable_x64(True):
        actuators = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), actuators)
        gram = gram_matrix(problem.actuation.footprints(actuators), problem.grid.dV)
        eigenvalues = np.linalg.eigvalsh(np.asarray(gram))
    return bool(eigenvalues[0] <= 1e-10 * eigenvalues[-1])


def lq_value(model: LQModel, actuators: Params) -> jax.Array:
    """The LQ optimum ``E[J + P/2]`` at ``actuators`` as a float64 scalar, differentiable in
    positions and widths; switches x64 on for the computation.

    Its gradient: in an eigenbasis model, :func:`optimal_value`'s closed-form VJP; with a
    dense ``A``, plain autodiff of the (rematerialised) recursion, which is faster there.
    Medians of 5 interleaved calls (``python benchmarks/bench_lq.py``, the 2-core x86_64 CPU
    under load from other processes): value / value-and-gradient by the VJP / by autodiff,
    heat1d 0.0013 / 0.0039 / 0.0060 s, heat2d 0.15 / 0.47 / 0.68 s, eb1d (dense) 0.040 /
    0.14 / 0.11 s.
    """
    with jax.enable_x64(True):
        actuators = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), actuators)
        control, gram = model.control_map(actuators)
        weight = 0.5 * model.problem.dt * gram
        if model.diagonal:
            return optimal_value(model, control, weight)
        return _backward(model, control, weight)[0]


@dataclasses.dataclass(frozen=True)
class LQRSolution:
    """The optimal policy of a linear-quadratic problem at fixed actuators.

    Attributes:
        value: the exact ``E[J + P/2]`` of the policy (float).
        feedback: ``K_n`` on the state, ``(K, N, *state_shape)``: ``u_n = <K_n, X_n> + k_n``.
        offset: ``k_n``, ``(K, N)``.
        problem: the problem with the policy :class:`~stso_jax.policies.TimeVaryingAffine`,
            so :func:`~stso_jax.rollouts.rollout`, :func:`~stso_jax.evaluation.evaluate` and
            the plots take ``(problem, design)`` as for a trained run.
        design: ``{"policy", "actuators"}`` for ``problem``: the gains divided by the actuator
            gain (the problem multiplies policy outputs by it), in JAX's default float type.
    """

    value: float
    feedback: np.ndarray
    offset: np.ndarray
    problem: Problem
    design: Design


@functools.lru_cache(maxsize=16)
def lqr_problem(problem: Problem) -> Problem:
    """``problem`` with a :class:`~stso_jax.policies.TimeVaryingAffine` policy (same SPDE,
    actuation, cost, horizon and ``rho``); one object per problem, so the compiled rollouts
    of one LQR serve the next. A problem whose policy is already that is its own view."""
    policy = TimeVaryingAffine(problem.actuation.n_actuators, problem.n_steps)
    if problem.policy == policy:
        return problem
    return Problem(
        problem.spde,
        problem.actuation,
        policy,
        problem.cost,
        horizon=problem.horizon,
        rho=problem.rho,
        name=f"{problem.name}-lqr",
    )


def lqr(problem: Problem, actuators: Params | Design, *, model: LQModel | None = None):
    """The LQR of ``problem`` at ``actuators`` (module docstring) as an :class:`LQRSolution`.

    Args:
        problem: a linear-quadratic problem (:func:`~stso_jax.baselines.lq_model` says why
            not, with a ``ValueError``).
        actuators: ``{"position", "width"}``, or a design holding them under ``"actuators"``.
        model: the problem's :func:`~stso_jax.baselines.lq_model`, if already built.
    """
    if isinstance(actuators, dict) and "actuators" in actuators:
        actuators = actuators["actuators"]
    actuators = jax.device_get(actuators)
    problem.actuation.check_params(actuators)
    model = model if model is not None else lq_model(problem)
    with jax.enable_x64(True):
        coincident = footprints_coincide(problem, actuators)
        solution = _riccati_jit(
            model,
            jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), actuators),
            coincident=coincident,
        )
        value = float(solution.value)
        feedback = model.to_state(np.asarray(solution.feedback))
        offset = np.asarray(solution.offset)
    view = lqr_problem(problem)
    gain = problem.actuation.gain
    default = jnp.result_type(float)
    design = {
        "policy": {
            "params": {
                "feedback": jnp.asarray(feedback / gain, default),
                "offset": jnp.asarray(offset / gain, default),
            }
        },
        "actuators": jax.tree.map(lambda a: jnp.asarray(a, default), actuators),
    }
    shape = (*feedback.shape[:2], *problem.spde.state_shape)
    return LQRSolution(value, feedback.reshape(shape), offset, view, design)
