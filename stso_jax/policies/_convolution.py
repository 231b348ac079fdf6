"""The CNN's convolution and pooling stack as sums of shifted slices, rollouts-minor under vmap.

XLA's CPU convolution is slow for the policies' shapes (one to a few channels on a 25 x 25
field, a batch of rollouts from ``vmap``): measured on heat2d, the flax ``nn.Conv`` CNN with
``(2, 4)`` features made an update 2.3x slower than the same network written as sums of
shifted slices, before the rollouts-minor batching below. With many channels on a tiny grid
the op count (``9 c_in c_out`` terms per layer) dominates instead and XLA's convolution is
faster.

Shapes: a field is ``(channels, *spatial, *batch)``: no batch axes for one state, trailing ones
for a batch; a kernel is ``(3,) * d + (c_in, c_out)`` as in ``flax.linen.Conv`` (so parameters
are interchangeable with it), ``d`` the number of spatial axes. A convolution may have a
stride (the same on every spatial axis, "SAME" padding as ``flax.linen.Conv`` with
``strides``): its windows are sampled every ``stride`` points.

:func:`conv_pool_stack` is the per-state function a policy calls. Under ``jax.vmap`` over the
states (the rollouts) it does not let vmap put the batch axis first: it moves the batch axis
last and runs the same arithmetic on ``(channels, *spatial, rollouts)``, forward and backward,
so every shift and pool acts on major axes and every op is vectorised over the rollouts.
Measured on heat2d (``benchmarks/bench_cnn_layout.py --update``), that made the update
1.4x faster than the default layout with stride-1 convolutions, 1.7x with heat2d's strided
first convolution.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

from stso_jax import _checks

Layers = tuple[tuple[jax.Array, jax.Array], ...]  # ((kernel, bias), ...) per convolution


def _same_padding(n: int, stride: int) -> tuple[int, int, int]:
    """``(output size, low pad, high pad)`` of a 3-wide "SAME" window over ``n`` points with
    ``stride``, as ``flax.linen.Conv`` (the odd pad goes to the high side)."""
    out = -(-n // stride)
    total = max((out - 1) * stride + 3 - n, 0)
    return out, total // 2, total - total // 2


def _shifts(padded: jax.Array, out: tuple[int, ...], stride: int):
    """``(offset, window)`` for the ``3^d`` shifts over the spatial axes ``1..d`` of an
    already padded field, each sampled every ``stride`` points to the spatial shape ``out``:
    ``window[o][i, m] = padded[i, stride m + o]``."""
    for offset in itertools.product(range(3), repeat=len(out)):
        index = (slice(None),) + tuple(
            slice(o, o + stride * (m - 1) + 1, stride) for o, m in zip(offset, out)
        )
        yield offset, padded[index]


def _windows(x: jax.Array, n_spatial: int, stride: int):
    """:func:`_shifts` of ``x`` (spatial axes ``1..d``) "SAME" zero-padded: the windows of
    the strided correlation, of the output's spatial shape."""
    pads = [_same_padding(n, stride) for n in x.shape[1 : 1 + n_spatial]]
    rest = x.ndim - 1 - n_spatial
    padded = jnp.pad(x, [(0, 0)] + [(lo, hi) for _, lo, hi in pads] + [(0, 0)] * rest)
    return _shifts(padded, tuple(out for out, _, _ in pads), stride)


def _sum_windows(windows, kernel: jax.Array) -> jax.Array:
    """``out[o] = sum_{s, i} kernel[s][i, o] window[s][i]``: ``(c_out, *window shape[1:])``."""
    out = [0.0] * kernel.shape[-1]
    for offset, window in windows:
        for i in range(kernel.shape[-2]):
            for o in range(kernel.shape[-1]):
                # one scalar weight times one channel: a broadcast over the output
                # channels instead measured 3x slower in the heat2d update
                out[o] = out[o] + kernel[offset + (i, o)] * window[i]
    return jnp.stack(out)


def _correlate(x: jax.Array, kernel: jax.Array, stride: int) -> jax.Array:
    return _sum_windows(_windows(x, kernel.ndim - 2, stride), kernel)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def correlate(x: jax.Array, kernel: jax.Array, stride: int = 1) -> jax.Array:
    """ "SAME" cross-correlation with a 3^d kernel (zero padding) and a stride, as
    ``flax.linen.Conv``: ``out[o, m] = sum_{s, i} kernel[s][i, o] x_pad[i, stride m + s]``.

    Args:
        x: ``(c_in, *spatial, *batch)``.
        kernel: ``(3,) * d + (c_in, c_out)``.
        stride: the same on every spatial axis (static, >= 1).
    Returns:
        ``(c_out, *ceil(spatial / stride), *batch)``.
    """
    return _correlate(x, kernel, stride)


def _correlate_bwd(stride, residuals, cotangent):
    x, kernel = residuals
    n_spatial = kernel.ndim - 2
    # d/dx: the cotangent spread back to the input's points (stride - 1 zeros between its
    # values, placed by the forward's padding), correlated with the flipped kernel, channels
    # swapped; for stride 1 this is the "SAME" correlation of the cotangent itself
    flipped = jnp.swapaxes(jnp.flip(kernel, tuple(range(n_spatial))), -1, -2)
    config = [(0, 0, 0)]
    for n, m in zip(x.shape[1 : 1 + n_spatial], cotangent.shape[1 : 1 + n_spatial]):
        _, lo, _ = _same_padding(n, stride)
        config.append((2 - lo, n + lo - 1 - stride * (m - 1), stride - 1))
    config += [(0, 0, 0)] * (x.ndim - 1 - n_spatial)
    spread = jax.lax.pad(cotangent, jnp.zeros((), cotangent.dtype), config)
    grad_x = _sum_windows(_shifts(spread, x.shape[1 : 1 + n_spatial], 1), flipped)
    # d/dkernel: one matmul of the shifted windows with the cotangent. Autodiff of the sum
    # above gives one reduction per weight instead (90 for heat2d's CNN), and on a CPU the
    # update is then dominated by launching those small ops.
    patches = jnp.stack(
        [window[i] for _, window in _windows(x, n_spatial, stride) for i in range(x.shape[0])]
    )
    flat = patches.reshape(patches.shape[0], -1)
    grad_kernel = flat @ cotangent.reshape(cotangent.shape[0], -1).T
    return grad_x, grad_kernel.reshape(kernel.shape).astype(kernel.dtype)


correlate.defvjp(
    lambda x, kernel, stride: (correlate(x, kernel, stride), (x, kernel)), _correlate_bwd
)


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


def features(x: jax.Array, layers: Layers, strides: tuple[int, ...] | None = None) -> jax.Array:
    """``conv -> ReLU -> max-pool`` per layer: ``(c, *spatial, *batch)`` ->
    ``(c_out, *pooled, *batch)``; a layer divides the spatial sizes by its stride and then by
    the pool's 2 (each rounded up).

    Computed as ``conv -> max-pool -> + bias -> ReLU``, the same function (the bias is
    constant over a window and ReLU is monotone, so both commute with the maximum), with the
    bias and ReLU on the pooled, 2^d times smaller field. ``strides``: one per layer (default
    all 1).
    """
    strides = check_strides(strides, len(layers))
    for (kernel, bias), stride in zip(layers, strides):
        n_spatial = kernel.ndim - 2
        h = correlate(x, kernel.astype(x.dtype), stride)
        h = max_pool2(h, axes=tuple(range(1, 1 + n_spatial)))
        x = jax.nn.relu(h + bias.astype(x.dtype)[(slice(None),) + (None,) * (x.ndim - 1)])
    return x


def _broadcast(tree, batched, size: int):
    """Give every unbatched leaf of ``tree`` a leading batch axis of ``size``; ``batched``:
    one flag per leaf, in any container (custom_vmap hands lists for tuples)."""
    leaves, treedef = jax.tree.flatten(tree)
    flags = jax.tree.leaves(batched)
    return treedef.unflatten(
        [
            leaf if b else jnp.broadcast_to(leaf, (size, *leaf.shape))
            for leaf, b in zip(leaves, flags)
        ]
    )


def check_strides(strides, n_layers: int) -> tuple[int, ...]:
    """``strides`` as a tuple of ``n_layers`` ints >= 1 (None: all 1), else ``ValueError``."""
    if strides is None:
        return (1,) * n_layers
    if not isinstance(strides, (tuple, list)) or len(strides) != n_layers:
        raise ValueError(f"strides must be one int >= 1 per layer ({n_layers}), got {strides!r}")
    return tuple(_checks.positive_int("strides", stride) for stride in strides)


def conv_pool_stack(
    x: jax.Array, layers: Layers, strides: tuple[int, ...] | None = None
) -> jax.Array:
    """:func:`features` of one state ``x`` ``(c, *spatial)``; rollouts-minor under ``vmap``.

    Differentiable in reverse mode (its VJP is :func:`features`' VJP, rollouts-minor under
    ``vmap`` too), not in forward mode. ``strides``: one int >= 1 per layer (default all 1).

    Under ``vmap`` over states with shared layers, the VJP returns the layers' cotangent
    summed over the batch, as the gradient of a batched loss needs (``grad(vmap(...))``, how
    the library differentiates rollouts). Per-example parameter gradients
    (``vmap(grad(...), in_axes=(None, 0))``) therefore come out as that sum for every
    example: take those with the flax network (``CNN(stencil=False)``). Returning them per
    example instead made the heat2d update's kernel gradients 1.6-4x slower.
    """
    return _stack(check_strides(strides, len(layers)))(x, layers)


@functools.cache
def _stack(strides: tuple[int, ...]):
    """:func:`conv_pool_stack` for static ``strides``: a ``custom_vjp`` of a ``custom_vmap``,
    whose backward is a ``custom_vmap`` too (vmap batches a custom_vjp's backward like any
    other function, and without its own rule that would run rollouts-first again)."""
    layer_features = functools.partial(features, strides=strides)

    def features_vjp(x, layers, cotangent):
        """The cotangents of ``(x, layers)`` for an output cotangent."""
        return jax.vjp(layer_features, x, layers)[1](cotangent)

    @jax.custom_vjp
    @custom_vmap
    def stack(x, layers):
        return layer_features(x, layers)

    @stack.def_vmap
    def stack_batched(axis_size, in_batched, x, layers):
        x_batched, layers_batched = in_batched
        if any(jax.tree.leaves(layers_batched)):  # e.g. vmap over designs: the default batching
            x, layers = _broadcast((x, layers), in_batched, axis_size)
            return jax.vmap(layer_features)(x, layers), True
        if not x_batched:
            return layer_features(x, layers), False
        # the pooled output is 4^d times smaller than x: its plain moveaxis costs little
        out = layer_features(_moveaxis_unfused(x, 0, -1), layers)
        return jnp.moveaxis(out, -1, 0), True

    stack_vjp = custom_vmap(features_vjp)

    @stack_vjp.def_vmap
    def stack_vjp_batched(axis_size, in_batched, x, layers, cotangent):
        x_batched, layers_batched, _ = in_batched
        if any(jax.tree.leaves(layers_batched)):
            args = _broadcast((x, layers, cotangent), in_batched, axis_size)
            grads = jax.vmap(features_vjp)(*args)
            return grads, jax.tree.map(lambda _: True, grads)
        x, cotangent = _broadcast((x, cotangent), (x_batched, in_batched[2]), axis_size)
        grad_x, grad_layers = features_vjp(  # the cotangent is the small pooled output's
            _moveaxis_unfused(x, 0, -1), layers, jnp.moveaxis(cotangent, 0, -1)
        )
        # the layers' cotangent comes out summed over the rollouts: one, unbatched
        grads = (_moveaxis_unfused(grad_x, -1, 0), grad_layers)
        return grads, (True, jax.tree.map(lambda _: False, grad_layers))

    stack.defvjp(
        lambda x, layers: (stack(x, layers), (x, layers)),
        lambda residuals, cotangent: stack_vjp(*residuals, cotangent),
    )
    return stack


def _moveaxis_unfused(x: jax.Array, source: int, destination: int) -> jax.Array:
    """``jnp.moveaxis`` as an op of its own, in a conditional whose two branches are the same.

    XLA:CPU otherwise fuses the change of layout into the shifted-slice sums next to it, which
    then read (or write) the field rollout by rollout with a stride: measured on the heat2d
    update, the backward's first-layer ``grad_x`` fused with its transpose took 24-37 ms per
    device, against ~4 + 4 ms for the two apart (``benchmarks/profile_update.py``).
    ``optimization_barrier`` does not keep them apart on XLA:CPU; a conditional does. The
    predicate is data (a comparison XLA cannot fold), so the conditional stays; under a
    further ``vmap`` that batches it, it becomes a select of the two equal branches.
    """
    first = jnp.ravel(x)[0]
    move = lambda a: jnp.moveaxis(a, source, destination)  # noqa: E731
    return jax.lax.cond(first == first, move, move, x)
