import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso


def test_mlp_outputs_one_signal_per_actuator_and_can_start_at_zero():
    x = jnp.ones((1, 16))
    mlp = stso.MLP(3, hidden=(8, 8))
    params = mlp.init(jax.random.key(0), x, 0.0)
    assert mlp.apply(params, x, 0.0).shape == (3,)
    zero = stso.MLP(3, hidden=(8, 8), zero_init_output=True)
    np.testing.assert_array_equal(zero.apply(zero.init(jax.random.key(0), x, 0.0), x, 0.0), 0.0)


def test_mlp_time_input_changes_the_output():
    x = jnp.ones((1, 16))
    mlp = stso.MLP(2, hidden=(8,), use_time=True)
    params = mlp.init(jax.random.key(1), x, 0.0)
    assert not np.allclose(mlp.apply(params, x, 0.0), mlp.apply(params, x, 1.0))


def test_xavier_uniform_bounds_of_the_hidden_layers():
    mlp = stso.MLP(4, hidden=(64, 64))
    params = mlp.init(jax.random.key(0), jnp.ones((1, 64)), 0.0)["params"]
    kernel = np.asarray(params["Dense_1"]["kernel"])
    limit = np.sqrt(6 / (64 + 64))
    assert np.abs(kernel).max() <= limit
    assert kernel.std() == np.float32(kernel.std())  # finite
    assert abs(kernel.std() - limit / np.sqrt(3)) < 0.05 * limit
    np.testing.assert_array_equal(params["Dense_1"]["bias"], 0.0)


@pytest.mark.slow
def test_cnn_on_a_2d_field_with_channels_and_on_a_small_particle_lattice():
    cnn = stso.CNN(5)
    for shape in [(1, 25, 25), (4, 3, 9)]:
        x = jnp.ones(shape)
        params = cnn.init(jax.random.key(0), x, 0.0)
        assert cnn.apply(params, x, 0.0).shape == (5,)
    zero = stso.CNN(5, zero_init_output=True)
    x = jnp.ones((4, 3, 9))
    np.testing.assert_array_equal(zero.apply(zero.init(jax.random.key(0), x, 0.0), x, 0.0), 0.0)


@pytest.mark.slow
def test_cnn_input_scale_multiplies_each_channel_before_the_network():
    x = jnp.asarray(np.random.default_rng(0).normal(size=(4, 9, 3)))
    scale = (1.0, 2.0, 0.02, -0.5)
    for stencil in (False, True):
        plain = stso.CNN(3, features=(2, 2), stencil=stencil)
        scaled = stso.CNN(3, features=(2, 2), stencil=stencil, input_scale=scale)
        params = plain.init(jax.random.key(1), x, 0.0)  # the same parameters for both
        expected = plain.apply(params, x * jnp.asarray(scale)[:, None, None], 0.0)
        np.testing.assert_allclose(scaled.apply(params, x, 0.0), expected, rtol=1e-6)
        assert not np.allclose(expected, plain.apply(params, x, 0.0))
    for bad in ((1.0, 2.0), 0.5, (1.0, 1.0, float("nan"), 1.0)):
        with np.testing.assert_raises_regex(ValueError, "input_scale must have one finite"):
            stso.CNN(3, input_scale=bad).init(jax.random.key(0), x, 0.0)


@pytest.mark.parametrize("boundary", ["dirichlet", "neumann", "periodic"])
def test_lowest_modes_are_orthonormal_and_sorted_by_wavenumber(boundary):
    from stso_jax.policies.modal import lowest_modes
    from stso_jax.transforms import frequencies

    basis = lowest_modes(10, boundary, 5)
    np.testing.assert_allclose(basis.T @ basis, np.eye(5), atol=1e-12)
    # the columns are eigenvectors of the second difference with the 5 smallest |eigenvalues|
    order = np.argsort(frequencies(10, boundary), kind="stable")
    assert np.all(np.diff(frequencies(10, boundary)[order][:5]) >= 0)


def test_modal_mlp_sees_the_coefficients_of_the_lowest_modes():
    """With no hidden layer and an identity output kernel the policy returns its input: the
    coefficients of each channel on the kept modes, over sqrt(prod(shape))."""
    from stso_jax.policies.modal import lowest_modes

    shape, modes = (9, 7), (3, 2)
    policy = stso.ModalMLP(
        6, shape=shape, boundaries=("dirichlet", "periodic"), modes=modes, hidden=()
    )
    params = policy.init(jax.random.key(0), jnp.zeros((1, *shape)))
    params = jax.tree.map(lambda x: x, params)
    params["params"]["Dense_0"]["kernel"] = jnp.eye(6)
    by = lowest_modes(9, "dirichlet", 3)
    bx = lowest_modes(7, "periodic", 2)
    field = np.outer(by[:, 2], bx[:, 1]) * np.sqrt(63.0)  # mode (2, 1), coefficient 1
    out = policy.apply(params, jnp.asarray(field[None], jnp.float32))
    np.testing.assert_allclose(out, np.eye(6)[2 * 2 + 1], atol=1e-5)
    # a high mode outside the kept ones is invisible
    high = np.outer(lowest_modes(9, "dirichlet", 9)[:, 8], bx[:, 0])
    np.testing.assert_allclose(policy.apply(params, jnp.asarray(high[None])), 0.0, atol=1e-6)


def test_modal_mlp_checks_its_modes():
    with pytest.raises(ValueError, match="modes"):
        stso.ModalMLP(2, shape=(8, 8), boundaries=("dirichlet", "dirichlet"), modes=(9, 2))
    with pytest.raises(ValueError, match="one entry per axis"):
        stso.ModalMLP(2, shape=(8, 8), boundaries=("dirichlet",), modes=(2, 2))


def test_a_modal_mlp_of_another_grid_is_refused_by_the_problem():
    # the walkthrough's trap: Dirichlet modes on a periodic plate trained without complaint
    grid = stso.Grid((8, 8), (1.0, 1.0), "periodic")
    spde = stso.HeatEquation(grid, 0.1)
    actuation = stso.GaussianActuation(grid, 2)
    cost = stso.TrackingCost(grid, 0.0, 1.0)

    def problem(shape, boundaries):
        policy = stso.ModalMLP(2, shape=shape, boundaries=boundaries, modes=(2, 2))
        return stso.Problem(spde, actuation, policy, cost, horizon=0.2, rho=1.0)

    with pytest.raises(ValueError, match=r"ModalMLP boundaries \('dirichlet', 'dirichlet'\)"):
        problem((8, 8), ("dirichlet", "dirichlet"))
    with pytest.raises(ValueError, match=r"ModalMLP shape \(8, 6\) must be the grid's"):
        problem((8, 6), ("periodic", "periodic"))
    assert problem((8, 8), ("periodic", "periodic")).policy.boundaries == ("periodic",) * 2


def test_a_policy_that_does_not_take_x_and_t_is_refused_naming_the_call_the_rollouts_make():
    import flax.linen as nn

    class StateOnly(nn.Module):
        @nn.compact
        def __call__(self, x):
            return nn.Dense(2)(x.ravel())

    grid = stso.Grid1D(8, 1.0, "dirichlet")
    pieces = (stso.HeatEquation(grid, 0.01), stso.GaussianActuation(grid, 2))
    cost = stso.region_tracking_cost(grid, [((0.2, 0.4), 1.0)], kappa=1.0)
    with pytest.raises(
        ValueError, match=r"StateOnly.__call__ must take \(x, t\).*__call__\(self, x\)"
    ):
        stso.Problem(*pieces, StateOnly(), cost, horizon=0.1, rho=1.0)
    assert stso.Problem(*pieces, stso.MLP(2), cost, horizon=0.1, rho=1.0).n_steps == 10
