"""The stencil convolution (stso_jax.policies._convolution): the CNN's convolutions and pools
as sums of shifted slices equal flax's ``nn.Conv`` network, values and gradients, one state
and under ``vmap`` (where it runs rollouts-minor), for strided and unstrided layers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso

# heat2d's strides on an odd and an even grid (the "SAME" padding of a strided convolution
# differs: one zero on each side, or one on the high side only), and on a 1D field a stride
# that skips inputs
STENCIL_CASES = [
    ((2, 11, 7), (1, 1)),
    ((2, 11, 7), (2, 1)),
    ((1, 10, 12), (2, 2)),
    ((2, 15), (3, 1)),
]


@pytest.mark.slow
@pytest.mark.parametrize("shape, strides", STENCIL_CASES)
def test_stencil_cnn_equals_the_flax_cnn(shape, strides):
    """heat2d's CNN evaluates its convolutions as shifted-slice sums (``stencil=True``); with
    the same parameters it must give the flax network's outputs and gradients."""
    with jax.enable_x64(True):
        flax_cnn = stso.CNN(3, features=(2, 3), strides=strides)
        stencil_cnn = stso.CNN(3, features=(2, 3), strides=strides, stencil=True)
        x = jax.random.normal(jax.random.key(0), shape)
        params = flax_cnn.init(jax.random.key(1), x, 0.0)
        assert jax.tree.structure(params) == jax.tree.structure(
            stencil_cnn.init(jax.random.key(1), x, 0.0)
        )

        def loss(model):
            return lambda p, x: jnp.sum(jnp.sin(model.apply(p, x, 0.0)))

        np.testing.assert_allclose(
            jax.jit(stencil_cnn.apply)(params, x, 0.0), flax_cnn.apply(params, x, 0.0), rtol=1e-12
        )
        # same arithmetic up to summation order: float64 round-off, ~1e-15
        want = jax.jit(jax.grad(loss(flax_cnn), argnums=(0, 1)))(params, x)
        got = jax.jit(jax.grad(loss(stencil_cnn), argnums=(0, 1)))(params, x)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("shape, strides", STENCIL_CASES)
def test_stencil_cnn_under_vmap_equals_the_flax_cnn(shape, strides):
    """Under vmap the stencil CNN runs rollouts-minor (its own batching rule, forward and
    backward); over a batch of states, and over a batch of parameter sets (the default
    batching), values and gradients must be the flax network's."""
    with jax.enable_x64(True):
        flax_cnn = stso.CNN(3, features=(2, 3), strides=strides)
        stencil_cnn = stso.CNN(3, features=(2, 3), strides=strides, stencil=True)
        states = jax.random.normal(jax.random.key(0), (4, *shape))
        params = flax_cnn.init(jax.random.key(1), states[0], 0.0)
        stacked = jax.vmap(lambda k: flax_cnn.init(k, states[0], 0.0))(
            jax.random.split(jax.random.key(2), 4)
        )
        weights = jax.random.normal(jax.random.key(3), (4, 3))

        def loss(model, params_axis):
            def batch(p, xs):
                out = jax.vmap(lambda p, x: model.apply(p, x, 0.0), in_axes=(params_axis, 0))(p, xs)
                return jnp.sum(jnp.sin(out) * weights)

            return batch

        for p, axis in ((params, None), (stacked, 0)):
            want = jax.jit(jax.value_and_grad(loss(flax_cnn, axis), argnums=(0, 1)))(p, states)
            got = jax.jit(jax.value_and_grad(loss(stencil_cnn, axis), argnums=(0, 1)))(p, states)
            # same arithmetic up to summation order: float64 round-off
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
                np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)
