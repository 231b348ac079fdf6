"""Cylindrical Wiener increments on a grid, from a counter-based generator.

With the one-hot basis ``e_j = 1_{cell j} / sqrt(dV)`` of L², the projection of a cylindrical
Wiener increment on cell ``j`` over a step ``dt`` is ``dW_n(j) ~ Normal(0, dt / dV)``,
independent over nodes, channels and steps (docs/concepts.md §2). Refining the grid therefore raises
the pointwise noise variance, as it must for space-time white noise.

The increments of one rollout are a pure function of ``(key, step, node)``: of ``M`` nodes
(flattened), nodes ``i`` and ``ceil(M / 2) + i`` of step ``n`` get the two output words of
Threefry-2x32 (20 rounds; Salmon et al., SC'11 — the generator behind ``jax.random``) of the
counter ``(i, n)`` under the rollout's key, each mapped to a standard normal by a sign bit and
``sqrt(2) erfinv(m)`` of a 23-bit uniform ``m`` (:func:`words_to_normal`). Hashing a counter
needs no key splitting per step, and the unrolled hash runs as one kernel (:func:`_one_kernel`):
a step draws its noise for about a fifth of what ``jax.random.normal`` costs on a CPU, where
noise generation would otherwise be the largest single cost of an update.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = 0x1BD11BDA


def threefry2x32(key: jax.Array, x0: jax.Array, x1: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Threefry-2x32 with 20 rounds of the counter words ``(x0, x1)`` under ``key``.

    Args:
        key: ``(2,)`` uint32 key words.
        x0, x1: uint32 arrays of the same shape (the two counter words).
    Returns:
        the two uint32 output words, each shaped like ``x0``.
    """
    k0, k1 = key[0], key[1]
    schedule = (k0, k1, k0 ^ k1 ^ jnp.uint32(_PARITY))
    x0 = x0 + schedule[0]
    x1 = x1 + schedule[1]
    for group in range(5):
        for r in _ROTATIONS[group % 2]:
            x0 = x0 + x1
            x1 = (x1 << jnp.uint32(r)) | (x1 >> jnp.uint32(32 - r))
            x1 = x1 ^ x0
        x0 = x0 + schedule[(group + 1) % 3]
        x1 = x1 + schedule[(group + 2) % 3] + jnp.uint32(group + 1)
    return x0, x1


def key_words(key: jax.Array) -> jax.Array:
    """The two uint32 words of a key: a typed ``jax.random.key`` or a raw ``uint32[2]`` key."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    words = jnp.asarray(key, jnp.uint32).reshape(-1)
    if words.shape[0] % 2:
        raise ValueError(f"key must have an even number of uint32 words, got {words.shape[0]}")
    return jnp.bitwise_xor.reduce(words.reshape(-1, 2), axis=0)


def standard_normal(key: jax.Array, step, shape: tuple[int, ...], dtype=None) -> jax.Array:
    """I.i.d. standard normals of ``shape`` for time step ``step`` (int) of the stream ``key``."""
    dtype = dtype or jnp.zeros(()).dtype
    size = math.prod(shape)
    half = (size + 1) // 2
    counter = jax.lax.iota(jnp.uint32, half)
    step_word = jnp.full((half,), step, jnp.uint32)
    a, b = _one_kernel(*threefry2x32(key_words(key), counter, step_word))
    words = jnp.concatenate([a, b])[:size]
    return words_to_normal(words, dtype).reshape(shape)


def _one_kernel(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(a, b)`` unchanged, as the two outputs of one reduction (of ``(word, 0)`` pairs).

    XLA:CPU fuses each output word of the hash into its own kernel, each then computing all
    20 rounds; a two-output reduction is one kernel that computes both. Measured on the heat2d
    update: 3-6 % faster, the same bits.
    """
    zero = jnp.zeros_like(a)
    return jax.lax.reduce(
        (jnp.stack([a, zero], -1), jnp.stack([b, zero], -1)),
        (jnp.uint32(0), jnp.uint32(0)),
        lambda x, y: (x[0] + y[0], x[1] + y[1]),
        (a.ndim,),
    )


def words_to_normal(words: jax.Array, dtype=None) -> jax.Array:
    """Standard normals from uint32 words: the top bit is the sign, the next 23 bits a uniform
    ``m = (k + 1/2) 2^-23`` in (0, 1), and ``|z| = sqrt(2) erfinv(m)`` (a half-normal).

    Every ``m`` is exactly representable in float32 and at most ``1 - 2^-24``, so ``|z|`` is
    finite (at most 5.4); the distribution is exactly symmetric.
    """
    dtype = dtype or jnp.zeros(()).dtype
    work = jnp.promote_types(jnp.float32, dtype)  # float32, or float64 under x64
    magnitude = ((words >> jnp.uint32(8)) & jnp.uint32(0x7FFFFF)).astype(work)
    m = (magnitude + 0.5) * (2.0**-23)
    sign = jnp.where(words >> jnp.uint32(31) == 1, -1.0, 1.0).astype(work)
    z = sign * math.sqrt(2.0) * jax.scipy.special.erfinv(m)
    return z.astype(dtype)


def cylindrical_increment(
    key: jax.Array, step, shape: tuple[int, ...], dt: float, dV: float, dtype=None
) -> jax.Array:
    """The increment ``dW_n`` of step ``step``: i.i.d. ``Normal(0, dt / dV)`` of ``shape``.

    Args:
        key: the rollout's noise key (the only source of randomness).
        step: the step index ``n`` (int, traced or not).
        shape: ``(n_noise_channels, *grid.shape)``.
        dt: time step (> 0).
        dV: cell volume of the grid (> 0).
        dtype: float dtype; default the JAX default float.
    """
    dtype = dtype or jnp.zeros(()).dtype
    return jnp.asarray(math.sqrt(dt / dV), dtype) * standard_normal(key, step, shape, dtype)
