"""The STSO (free-energy / Girsanov) loss and its four gradient estimators.

Per rollout ``r``: ``Jt_r = J_r + N_r / sqrt(rho) + P_r / 2`` and log-weight ``-rho Jt_r``.
The paper's loss (eq. loss_function), with self-normalised weights ``w = softmax(-rho Jt)``:

    L = sum_r w_r (-sqrt(rho) N_r - rho/2 P_r).

Estimators (all but ``direct`` have this value; they differ in what is differentiated):

Each is a small object (:class:`Direct`, :class:`Pathwise`, :class:`LikelihoodRatio`,
:class:`Naive`, on :class:`AbstractEstimator`); the command line and config files name them by
:attr:`AbstractEstimator.name`.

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
* ``direct`` — baseline: ``mean_r (J_r + P_r / 2)`` by backpropagation through time, an
  unbiased gradient of ``E[J + P/2]``; no importance weights. The weighted estimators follow
  the cross-entropy gradient instead, which has the same minimiser only where the policy and
  actuators can represent the optimal control (``docs/concepts.md`` §6); their self-normalised
  weights also bias each batch's gradient by ``O(1 / ESS)``.

The library's default is ``direct`` (:data:`stso_jax.config.DEFAULT_ESTIMATOR`), chosen by
measurement (``studies/estimators.py``, ``docs/results.md``): on heat1d, burgers1d, nagumo1d and
eb1d it reached the lowest held-out state cost in 7 of 8 runs (15–24 % below the next best;
within 2 % of the best in the eighth) at the same cost per update. At the paper's temperatures
the Gibbs weights collapse (effective sample size 1–3 of 100–200 rollouts), so ``pathwise`` and
``likelihood_ratio`` follow the gradient of one or two lucky rollouts. ``likelihood_ratio`` is
the estimator for simulators without gradients or for measured data; every run logs the paper's
loss value (``stso_loss``) and the ESS whatever the estimator.
"""

from __future__ import annotations

import abc
import dataclasses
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


@dataclasses.dataclass(frozen=True)
class Weights:
    """The self-normalised Gibbs weights of a batch, as an estimator sees them.

    Attributes:
        log_w: ``-rho (Jt - Jt_b)`` per rollout, ``(R,)`` (:func:`relative_log_weights`).
        log_norm: ``logsumexp(log_w)``.
        weights: ``softmax(-rho Jt)``, ``(R,)``.
        integrand: ``-sqrt(rho) N - rho/2 P`` per rollout, ``(R,)``.
    """

    log_w: jax.Array
    log_norm: jax.Array
    weights: jax.Array
    integrand: jax.Array


class AbstractEstimator(abc.ABC):
    """A gradient estimator: the scalar whose ``jax.grad`` is the estimator's gradient, and
    what it needs from the rollouts (:attr:`score_function`: the likelihood-ratio rollout,
    where states and noise are data and a surrogate is accumulated; :attr:`noise_term_gradient`:
    whether its value may differentiate the noise term ``N``). Set ``noise_term_gradient =
    False`` only for a value that never differentiates ``trajectories.noise_term``: the
    rollouts then hold the control constant in ``N``, so ``N``'s part of the gradient is
    silently zero (docs/extending.md §7)."""

    name: str
    score_function: bool = False
    noise_term_gradient: bool = True

    @abc.abstractmethod
    def value(self, trajectories: Trajectory, weights: Weights) -> jax.Array:
        """The scalar to differentiate."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other) -> bool:
        return type(self) is type(other)

    def __hash__(self) -> int:
        return hash(type(self))


class Direct(AbstractEstimator):
    """``mean_r (J_r + P_r / 2)`` by backpropagation through time: an unbiased gradient of
    ``E[J + P/2]``, no importance weights. The default.

    Its value does not use ``N``, so it sets ``noise_term_gradient = False``; a subclass whose
    value does must set it back to True."""

    name = "direct"
    noise_term_gradient = False

    def value(self, trajectories, weights):
        return jnp.mean(trajectories.state_cost + 0.5 * trajectories.energy_term)


class Pathwise(AbstractEstimator):
    """Reparameterisation gradient through the dynamics, ``N``, ``P`` and the unnormalised
    weights, the normaliser held constant (consistent: ``E_ctrl[exp(-rho Jt)]`` does not
    depend on the design)."""

    name = "pathwise"

    def value(self, trajectories, weights):
        held = jnp.exp(weights.log_w - jax.lax.stop_gradient(weights.log_norm))
        return jnp.sum(held * weights.integrand)


class LikelihoodRatio(AbstractEstimator):
    """Semi-model-free (cross-entropy / PICE form): states, noise and weights are data; the
    gradient is ``-sqrt(rho) sum_r w_r sum_n <dPhi/dTheta, dW_n> dV``, so the simulator needs
    no derivative."""

    name = "likelihood_ratio"
    score_function = True

    def value(self, trajectories, weights):
        if trajectories.surrogate is None:
            raise ValueError(
                "the likelihood_ratio estimator needs rollouts made with "
                "RolloutOptions(score_function=True) (their surrogate; these have none)"
            )
        return jnp.sum(jax.lax.stop_gradient(weights.weights) * trajectories.surrogate)


class Naive(AbstractEstimator):
    """``jax.grad`` of the paper's loss as written, through the self-normalised weights.
    Diverges (the sample estimate is unbounded below); kept only to show that."""

    name = "naive"

    def value(self, trajectories, weights):
        return jnp.sum(weights.weights * weights.integrand)


_BY_NAME = {cls.name: cls for cls in (Direct, Pathwise, LikelihoodRatio, Naive)}


def get_estimator(estimator: str | AbstractEstimator) -> AbstractEstimator:
    """The estimator object for a name of :data:`~stso_jax.config.ESTIMATORS` (or itself)."""
    if isinstance(estimator, AbstractEstimator):
        return estimator
    if estimator not in _BY_NAME:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    return _BY_NAME[estimator]()


def objective(
    trajectories: Trajectory, rho: float, estimator: str | AbstractEstimator
) -> tuple[jax.Array, dict]:
    """The scalar whose gradient is ``estimator``'s, and the batch statistics.

    Args:
        trajectories: a batch (leading axis R) from :func:`~stso_jax.rollouts.batch_rollout`,
            made with ``score_function=True`` for an estimator that needs it.
        rho: inverse temperature.
        estimator: an :class:`AbstractEstimator` or its name.
    Returns:
        ``(value, stats)``; ``stats`` has ``stso_loss`` (the paper's loss value), ``ess``,
        ``max_weight`` and the state-cost and control-effort moments.
    """
    estimator = get_estimator(estimator)
    log_w = relative_log_weights(trajectories, rho)
    log_norm = logsumexp(log_w)
    weights = jnp.exp(log_w - log_norm)
    integrand = girsanov_integrand(trajectories, rho)
    value = estimator.value(trajectories, Weights(log_w, log_norm, weights, integrand))
    sg = jax.lax.stop_gradient
    stats = {
        "stso_loss": jnp.sum(sg(weights * integrand)),
        "ess": sg(effective_sample_size(log_w)),
        "max_weight": sg(jnp.max(weights)),
        "state_cost_mean": sg(jnp.mean(trajectories.state_cost)),
        "state_cost_std": sg(jnp.std(trajectories.state_cost)),
        "control_effort": sg(jnp.mean(trajectories.energy_term)),
    }
    return value, stats
