"""The convolutional feedback policy for fields with channels (paper §8.2)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from stso_jax.policies._common import dense_head, param_dtype, xavier
from stso_jax.policies._convolution import check_strides, conv_pool_stack


class _ConvParams(nn.Module):
    """The ``kernel`` and ``bias`` of one convolution, under the names ``nn.Conv`` uses."""

    shape: tuple[int, ...]  # (3,) * d + (c_in, c_out)

    @nn.compact
    def __call__(self):
        kernel = self.param("kernel", xavier, self.shape, param_dtype())
        bias = self.param("bias", nn.initializers.zeros, self.shape[-1:], param_dtype())
        return kernel, bias


class CNN(nn.Module):
    """Convolutional ReLU network for fields with channels (paper §8.2).

    ``conv -> relu -> max-pool -> conv -> relu -> max-pool -> [dense -> relu]* -> dense``,
    with 3-wide kernels and 2-wide pools ("SAME" padding, so small grids such as a 3 x 9
    particle lattice still pool twice); a convolution may be strided. Works on 1D and 2D
    grids; the channels of the state become the input feature maps.

    Attributes:
        n_outputs: number of actuators N.
        features: channels of the two convolutions.
        strides: stride of each convolution, on every spatial axis (None: all 1); a
            stride ``s`` divides the field's size by ``s`` before the pool halves it.
        hidden: widths of dense layers between the last pool and the output (default none).
        zero_init_output: start with a zero output layer (the soft limb does).
        use_time: append ``t / T`` to the flattened features before the dense layers.
        input_scale: one factor per channel of the state, applied before the first
            convolution (None: the state as it is), e.g. to bring velocities to the scale of
            displacements.
        stencil: evaluate the convolutions and pools with
            :func:`stso_jax.policies._convolution.conv_pool_stack` (sums of shifted slices,
            rollouts-minor under ``vmap``): same values and parameters, faster on a CPU for
            few channels on a large grid (heat2d), slower for many on a tiny one. Its
            per-example parameter gradients under ``vmap(grad(...))`` come out summed over
            the batch (see :func:`~stso_jax.policies._convolution.conv_pool_stack`).
    """

    n_outputs: int
    features: Sequence[int] = (8, 16)
    strides: Sequence[int] | None = None
    hidden: Sequence[int] = ()
    zero_init_output: bool = False
    use_time: bool = False
    input_scale: Sequence[float] | None = None
    stencil: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, t: jax.Array | float = 0.0) -> jax.Array:
        ndim = x.ndim - 1
        strides = check_strides(self.strides, len(self.features))
        if self.input_scale is not None:
            scale = self.input_scale
            if (
                not isinstance(scale, (tuple, list))
                or len(scale) != x.shape[0]
                or not all(isinstance(f, (int, float)) and math.isfinite(f) for f in scale)
            ):
                raise ValueError(
                    f"input_scale must have one finite factor per channel ({x.shape[0]}), "
                    f"got {scale!r}"
                )
            scale = jnp.asarray(scale, x.dtype)
            x = x * scale.reshape((-1,) + (1,) * ndim)
        if self.stencil:
            layers, c_in = [], x.shape[0]
            for k, width in enumerate(self.features):
                layers.append(_ConvParams((3,) * ndim + (c_in, width), name=f"Conv_{k}")())
                c_in = width
            pooled = conv_pool_stack(x, tuple(layers), strides)
            h = jnp.moveaxis(pooled, 0, -1)  # (*pooled, channels)
        else:
            h = jnp.moveaxis(x, 0, -1)[None]  # (1, *grid, channels)
            for width, stride in zip(self.features, strides):
                conv = nn.Conv(
                    width,
                    (3,) * ndim,
                    strides=stride,
                    padding="SAME",
                    kernel_init=xavier,
                    param_dtype=param_dtype(),
                )
                h = nn.relu(conv(h))
                h = nn.max_pool(h, (2,) * ndim, strides=(2,) * ndim, padding="SAME")
        return dense_head(h, t, self.hidden, self.n_outputs, self.zero_init_output, self.use_time)
