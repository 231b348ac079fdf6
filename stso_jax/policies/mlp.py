"""The fully connected feedback policy."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax

from stso_jax.policies._common import dense_head


class MLP(nn.Module):
    """Fully connected ReLU network on the flattened state.

    Attributes:
        n_outputs: number of actuators N.
        hidden: hidden layer widths (the paper uses two layers).
        zero_init_output: start with a zero output layer (zero control at iteration 0).
        use_time: append ``t / T`` to the input for a time-varying policy.
    """

    n_outputs: int
    hidden: Sequence[int] = (64, 64)
    zero_init_output: bool = False
    use_time: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, t: jax.Array | float = 0.0) -> jax.Array:
        return dense_head(x, t, self.hidden, self.n_outputs, self.zero_init_output, self.use_time)
