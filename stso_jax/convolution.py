"""3^d "SAME" convolutions and 2^d max-pools on one channels-first field, for CPU speed.

XLA's CPU convolution is slow for the policies' shapes (one to a few channels on a 25 x 25
field, a batch of rollouts from ``vmap``): measured on heat2d, the flax ``nn.Conv`` CNN with
``(2, 4)`` features made an update 2.3x slower than the same network written here as sums of
shifted slices with a hand-written VJP (docs/results_2d.md). With many channels on a tiny grid
the op count (``9 c_in`` terms per layer) dominates instead and XLA's convolution is faster.

Shapes: a field is ``(channels, *spatial)`` (no batch axis; ``jax.vmap`` over rollouts), a
kernel ``(3,) * d + (c_in, c_out)`` as in ``flax.linen.Conv``, so parameters are
interchangeable with it.
"""

from __future__ import annotations

import itertools

import flax.linen as nn
import jax
import jax.numpy as jnp


def _windows(x: jax.Array):
    """``(offset, window)`` for the ``3^d`` shifts of ``x`` padded by one zero on each side."""
    spatial = x.shape[1:]
    padded = jnp.pad(x, [(0, 0)] + [(1, 1)] * len(spatial))
    for offset in itertools.product(range(3), repeat=len(spatial)):
        index = (slice(None),) + tuple(slice(o, o + n) for o, n in zip(offset, spatial))
        yield offset, padded[index]


def _correlate(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """``out[o] = sum_{s, i} kernel[s][i, o] x_pad[i, . + s]``: ``(c_in, *sp) -> (c_out, *sp)``."""
    expand = (slice(None),) + (None,) * (x.ndim - 1)
    out = 0.0
    for offset, window in _windows(x):
        for i in range(x.shape[0]):
            out = out + kernel[offset][i][expand] * window[i][None]
    return out


@jax.custom_vjp
def conv3(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """ "SAME" cross-correlation with a 3^d kernel (zero padding), as ``flax.linen.Conv``.

    Args:
        x: ``(c_in, *spatial)``.
        kernel: ``(3,) * d + (c_in, c_out)``.
    Returns:
        ``(c_out, *spatial)``.
    """
    return _correlate(x, kernel)


def _conv3_fwd(x, kernel):
    return _correlate(x, kernel), (x, kernel)


def _conv3_bwd(residuals, g):
    x, kernel = residuals
    ndim = x.ndim - 1
    # d/dx: correlation of g with the flipped kernel, input and output channels swapped
    flipped = jnp.swapaxes(jnp.flip(kernel, tuple(range(ndim))), -1, -2)
    grad_x = _correlate(g, flipped)
    axes = tuple(range(1, ndim + 1))
    grad_kernel = jnp.stack(
        [
            jnp.stack([jnp.sum(window[i][None] * g, axis=axes) for i in range(x.shape[0])])
            for _, window in _windows(x)
        ]
    )
    return grad_x, grad_kernel.reshape(kernel.shape)


conv3.defvjp(_conv3_fwd, _conv3_bwd)


def max_pool2(x: jax.Array, axes: tuple[int, ...] | None = None) -> jax.Array:
    """2^d max-pool with stride 2 and "SAME" padding (odd sizes round up), ``(c, *spatial)``.

    Pairwise maxima of strided slices, axis by axis: the same values as ``nn.max_pool`` with
    window and stride 2, and a VJP of selects instead of a scatter. ``axes``: the pooled axes
    (default all but the first, the channels).
    """
    for axis in range(1, x.ndim) if axes is None else axes:
        if x.shape[axis] % 2:
            pad = [(0, 0)] * x.ndim
            pad[axis] = (0, 1)
            x = jnp.pad(x, pad, constant_values=-jnp.inf)
        even = jax.lax.slice_in_dim(x, 0, None, 2, axis)
        odd = jax.lax.slice_in_dim(x, 1, None, 2, axis)
        x = jnp.maximum(even, odd)
    return x


class StencilConv(nn.Module):
    """A 3^d "SAME" convolution layer on a channels-first field, parameters as ``nn.Conv``.

    Attributes:
        features: output channels.
        kernel_init: initializer of the ``(3,) * d + (c_in, c_out)`` kernel.
        param_dtype: parameter dtype.
    """

    features: int
    kernel_init: nn.initializers.Initializer = nn.initializers.lecun_normal()
    param_dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        ndim = x.ndim - 1
        kernel = self.param(
            "kernel", self.kernel_init, (3,) * ndim + (x.shape[0], self.features), self.param_dtype
        )
        bias = self.param("bias", nn.initializers.zeros, (self.features,), self.param_dtype)
        return (
            conv3(x, kernel.astype(x.dtype)) + bias.astype(x.dtype)[(slice(None),) + (None,) * ndim]
        )
