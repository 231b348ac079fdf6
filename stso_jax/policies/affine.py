"""A time-varying affine feedback, the form of the optimal feedback of a linear-quadratic
problem over a finite horizon."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from stso_jax.policies._common import param_dtype


class TimeVaryingAffine(nn.Module):
    """A time-varying affine feedback ``u = K_n vec(X) + k_n``, one gain per step of the horizon.

    The step is read off the normalised time the policies receive, ``n = round(t / T * K)``
    (clipped to ``[0, K - 1]``), so a rollout at ``t_n = n dt`` uses ``(K_n, k_n)``. It is the
    form of the optimal feedback of a finite-horizon linear-quadratic problem
    (:func:`stso_jax.baselines.lqr` fills it with the Riccati gains); initialised at zero.

    Attributes:
        n_outputs: number of actuators N.
        n_steps: steps K of the horizon.
    """

    n_outputs: int
    n_steps: int

    @nn.compact
    def __call__(self, x: jax.Array, t: jax.Array | float = 0.0) -> jax.Array:
        h = jnp.ravel(x)
        zeros = nn.initializers.zeros
        feedback = self.param(
            "feedback", zeros, (self.n_steps, self.n_outputs, h.size), param_dtype()
        )
        offset = self.param("offset", zeros, (self.n_steps, self.n_outputs), param_dtype())
        step = jnp.clip(jnp.round(jnp.asarray(t) * self.n_steps), 0, self.n_steps - 1)
        step = step.astype(jnp.int32)
        return feedback[step] @ h + offset[step]
