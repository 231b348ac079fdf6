"""What the policies share: initialisation, the parameter dtype, and the dense head."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

xavier = nn.initializers.xavier_uniform()


def param_dtype() -> jnp.dtype:
    """JAX's default float type (float32, or float64 under ``jax.enable_x64``)."""
    return jnp.result_type(float)


def dense_head(
    h: jax.Array,
    t: jax.Array | float,
    hidden: Sequence[int],
    n_outputs: int,
    zero_init_output: bool,
    use_time: bool,
) -> jax.Array:
    """``[dense -> relu]* -> dense`` on the flattened features ``h`` (with ``t / T`` appended
    if ``use_time``); call it inside a policy's ``nn.compact`` method (its layers are that
    module's ``Dense_0``, ``Dense_1``, ...). The output layer starts at zero if
    ``zero_init_output``; every other kernel is Xavier, biases zero."""
    h = jnp.ravel(h)
    if use_time:
        h = jnp.concatenate([h, jnp.reshape(jnp.asarray(t, h.dtype), (1,))])
    for width in hidden:
        h = nn.relu(nn.Dense(width, kernel_init=xavier, param_dtype=param_dtype())(h))
    out_init = nn.initializers.zeros if zero_init_output else xavier
    return nn.Dense(n_outputs, kernel_init=out_init, param_dtype=param_dtype())(h)
