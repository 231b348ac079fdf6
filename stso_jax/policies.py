"""Policy networks ``u = phi(X [, t]; Theta)``: one output per actuator.

A policy takes one state of shape ``(n_channels, *grid.shape)`` and the normalised time
``t / T`` in [0, 1] (ignored unless ``use_time``) and returns ``(n_outputs,)`` values; the
actuation gain turns them into physical controls. Weights use Xavier (Glorot uniform)
initialisation, biases zero, as in the paper; parameters take JAX's default float type (float32,
or float64 under ``jax.enable_x64``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from stso_jax.convolution import check_strides, conv_pool_stack

xavier = nn.initializers.xavier_uniform()


def _float() -> jnp.dtype:
    return jnp.result_type(float)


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
        h = jnp.ravel(x)
        if self.use_time:
            h = jnp.concatenate([h, jnp.reshape(jnp.asarray(t, h.dtype), (1,))])
        for width in self.hidden:
            h = nn.relu(nn.Dense(width, kernel_init=xavier, param_dtype=_float())(h))
        out_init = nn.initializers.zeros if self.zero_init_output else xavier
        return nn.Dense(self.n_outputs, kernel_init=out_init, param_dtype=_float())(h)


class _ConvParams(nn.Module):
    """The ``kernel`` and ``bias`` of one convolution, under the names ``nn.Conv`` uses."""

    shape: tuple[int, ...]  # (3,) * d + (c_in, c_out)

    @nn.compact
    def __call__(self):
        kernel = self.param("kernel", xavier, self.shape, _float())
        bias = self.param("bias", nn.initializers.zeros, self.shape[-1:], _float())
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
            :func:`stso_jax.convolution.conv_pool_stack` (sums of shifted slices,
            rollouts-minor under ``vmap``): same values and parameters, faster on a CPU for
            few channels on a large grid (heat2d), slower for many on a tiny one. Its
            per-example parameter gradients under ``vmap(grad(...))`` come out summed over
            the batch (see :func:`~stso_jax.convolution.conv_pool_stack`).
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
                    param_dtype=_float(),
                )
                h = nn.relu(conv(h))
                h = nn.max_pool(h, (2,) * ndim, strides=(2,) * ndim, padding="SAME")
        h = jnp.ravel(h)
        if self.use_time:
            h = jnp.concatenate([h, jnp.reshape(jnp.asarray(t, h.dtype), (1,))])
        for width in self.hidden:
            h = nn.relu(nn.Dense(width, kernel_init=xavier, param_dtype=_float())(h))
        out_init = nn.initializers.zeros if self.zero_init_output else xavier
        return nn.Dense(self.n_outputs, kernel_init=out_init, param_dtype=_float())(h)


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
        feedback = self.param("feedback", zeros, (self.n_steps, self.n_outputs, h.size), _float())
        offset = self.param("offset", zeros, (self.n_steps, self.n_outputs), _float())
        step = jnp.clip(jnp.round(jnp.asarray(t) * self.n_steps), 0, self.n_steps - 1)
        step = step.astype(jnp.int32)
        return feedback[step] @ h + offset[step]
