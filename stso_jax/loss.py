"""The STSO (free-energy / Girsanov) loss and its four gradient estimators.

Per rollout ``r``: ``Jt_r = J_r + N_r / sqrt(rho) + P_r / 2`` and log-weight ``-rho Jt_r``.
The paper's loss (eq. loss_function), with self-normalised weights ``w = softmax(-rho Jt)``:

    L = sum_r w_r (-sqrt(rho) N_r - rho/2 P_r).

Estimators (all but ``direct`` have this value; they differ in what is differentiated):

* ``pathwise`` — reparameterisation gradient through the dynamics, ``N``, ``P`` and the
  *unnormalised* weights, with the normaliser held constant:
  ``w_r = exp(-rho Jt_r - sg(logsumexp(-rho Jt)))``. Consistent, because
  ``E_ctrl[exp(-rho Jt)] = E_unc[exp(-rho J)]`` does not depend on the design.
* ``likelihood_ratio`` — semi-model-free (cross-entropy / PICE form): states, noise and weights
  are data; minimises ``sum_r sg(w_r) S_r`` with the rollout's score-function surrogate ``S``.
  Its gradient is ``-sqrt(rho) sum_r w_r sum_n <dPhi/dTheta, dW_n> dV``.
* ``naive`` — ``jax.grad`` of the formula as written, through the self-normalised weights.
  **Diverges**: the sample estimate is unbounded below (the normaliser cancels the
  ``exp(-rho P / 2)`` penalty, so a larger ``P`` lowers the loss). On heat1d the state cost
  blows up within a few hundred iterations. Kept only to reproduce that failure.
* ``direct`` — baseline: ``mean_r (J_r + P_r / 2)`` by backpropagation through time. Same
  minimiser (the optimal control), no importance weights.

The library's default is ``direct`` (:data:`DEFAULT_ESTIMATOR`), chosen by measurement
(``studies/estimators.py``, ``docs/results.md``): on heat1d, burgers1d, nagumo1d and eb1d it
reached the lowest held-out state cost in 8 of 8 runs (12–21 % below the next best) at the same
cost per update. At the paper's temperatures the Gibbs weights collapse (effective sample size
1–3 of 100–200 rollouts), so ``pathwise`` and ``likelihood_ratio`` follow the gradient of one or
two lucky rollouts. ``likelihood_ratio`` is the estimator for simulators without gradients or
for measured data; every run logs the paper's loss value (``stso_loss``) and the ESS whatever
the estimator.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from stso_jax.config import ESTIMATORS
from stso_jax.rollouts import Trajectory


def log_weights(trajectories: Trajectory, rho: float) -> jax.Array:
    """``-rho Jt`` per rollout, ``(R,)``."""
    sqrt_rho = math.sqrt(rho)
    tilde_cost = (
        trajectories.state_cost
        + trajectories.noise_term / sqrt_rho
        + 0.5 * trajectories.energy_term
    )
    return -rho * tilde_cost


def relative_log_weights(trajectories: Trajectory, rho: float) -> jax.Array:
    """``-rho (Jt - Jt_b)`` per rollout, ``(R,)``: the log-weights less a constant (held fixed
    under differentiation), ``b`` the rollout of least ``Jt``, whose entry is exactly 0.

    The differences are taken term by term, ``(J - J_b) + (N - N_b) / sqrt(rho) + (P - P_b) / 2``,
    so the large common part cancels before ``rho`` multiplies it. Shifting ``-rho Jt`` by its
    max instead fails in float32 when ``rho Jt`` is large (``~1e10`` for the soft limb): XLA
    fuses the product into the subtraction as a multiply-add, the best rollout's shifted value
    comes out hundreds away from 0 and the weights overflow.
    """
    sg = jax.lax.stop_gradient
    best = jnp.argmax(sg(log_weights(trajectories, rho)))

    def relative(values):
        return values - sg(values[best])

    tilde_cost = (
        relative(trajectories.state_cost)
        + relative(trajectories.noise_term) / math.sqrt(rho)
        + 0.5 * relative(trajectories.energy_term)
    )
    return -rho * tilde_cost


def effective_sample_size(log_w: jax.Array) -> jax.Array:
    """``(sum w)^2 / sum w^2`` from log-weights ``(R,)``: between 1 and R."""
    return jnp.exp(2.0 * logsumexp(log_w) - logsumexp(2.0 * log_w))


def girsanov_integrand(trajectories: Trajectory, rho: float) -> jax.Array:
    """``-sqrt(rho) N - rho/2 P`` per rollout: the log density ratio uncontrolled/controlled."""
    return -math.sqrt(rho) * trajectories.noise_term - 0.5 * rho * trajectories.energy_term


def objective(trajectories: Trajectory, rho: float, estimator: str) -> tuple[jax.Array, dict]:
    """The scalar whose gradient is ``estimator``'s, and the batch statistics.

    Args:
        trajectories: a batch (leading axis R) from :func:`~stso_jax.rollouts.batch_rollout`,
            made with ``score_function=True`` for ``likelihood_ratio``.
        rho: inverse temperature.
        estimator: one of :data:`ESTIMATORS`.
    Returns:
        ``(value, stats)``; ``stats`` has ``stso_loss`` (the paper's loss value), ``ess``,
        ``max_weight`` and the state-cost and control-effort moments.
    """
    log_w = relative_log_weights(trajectories, rho)
    log_norm = logsumexp(log_w)
    weights = jnp.exp(log_w - log_norm)
    integrand = girsanov_integrand(trajectories, rho)
    stso_loss = jnp.sum(jax.lax.stop_gradient(weights * integrand))
    if estimator == "pathwise":
        held = jnp.exp(log_w - jax.lax.stop_gradient(log_norm))
        value = jnp.sum(held * integrand)
    elif estimator == "likelihood_ratio":
        value = jnp.sum(jax.lax.stop_gradient(weights) * trajectories.surrogate)
    elif estimator == "naive":
        value = jnp.sum(weights * integrand)
    elif estimator == "direct":
        value = jnp.mean(trajectories.state_cost + 0.5 * trajectories.energy_term)
    else:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    sg = jax.lax.stop_gradient
    stats = {
        "stso_loss": stso_loss,
        "ess": sg(effective_sample_size(log_w)),
        "max_weight": sg(jnp.max(weights)),
        "state_cost_mean": sg(jnp.mean(trajectories.state_cost)),
        "state_cost_std": sg(jnp.std(trajectories.state_cost)),
        "control_effort": sg(jnp.mean(trajectories.energy_term)),
    }
    return value, stats
