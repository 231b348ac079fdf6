"""Actuation: footprints (and their wrap on periodic axes), the Gram / projection identities
behind N and P, validation."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax.actuation import footprint_offsets
from stso_jax.grid import Grid3D


def test_gaussian_footprint_peaks_at_the_actuator_with_its_width():
    grid = stso.Grid1D(63, 1.0)
    act = stso.GaussianActuation(grid, 2, width=0.1)
    params = {"position": jnp.array([[0.5], [0.75]]), "width": jnp.array([0.1, 0.05])}
    m = np.asarray(act.footprints(params))
    assert m.shape == (2, 63)
    np.testing.assert_allclose(m.max(axis=1), 1.0, atol=1e-6)
    assert grid.x[m[0].argmax()] == pytest.approx(0.5)
    # the integral of exp(-x^2 / 2 s^2) is s sqrt(2 pi) (both are 5 widths from the walls)
    np.testing.assert_allclose(
        m.sum(axis=1) * grid.dV, np.array([0.1, 0.05]) * np.sqrt(2 * np.pi), rtol=1e-3
    )


def test_gaussian_footprint_in_2d_is_isotropic():
    grid = stso.Grid2D(21, 21)
    act = stso.GaussianActuation(grid, 1, width=0.1)
    m = act.footprints({"position": jnp.array([[0.5, 0.5]]), "width": jnp.array([0.1])})[0]
    np.testing.assert_allclose(m, m.T, atol=1e-6)


def test_indicator_footprint_is_a_box():
    grid = stso.Grid1D(9, 1.0)
    act = stso.IndicatorActuation(grid, 1, width=0.15)
    m = act.footprints({"position": jnp.array([[0.5]]), "width": jnp.array([0.15])})[0]
    np.testing.assert_array_equal(np.asarray(m), (np.abs(grid.x - 0.5) <= 0.15).astype(float))


def test_noise_and_energy_terms_equal_their_gram_and_projection_forms():
    with jax.enable_x64(True):
        grid = stso.Grid2D(8, 6, 1.0, 0.5)
        act = stso.GaussianActuation(grid, 3, width=0.1)
        params = act.init_params(jax.random.key(0))
        m = act.footprints(params)
        u = jnp.array([1.5, -0.7, 2.0])
        phi = act.force(m, u, None)[0]
        dw = jnp.asarray(np.random.default_rng(0).normal(size=grid.shape))
        dt = 0.01
        direct_n = jnp.sum(phi * dw) * grid.dV
        direct_p = jnp.sum(phi**2) * grid.dV * dt
        np.testing.assert_allclose(direct_n, u @ stso.project(m, dw, grid.dV), rtol=1e-12)
        gram = stso.gram_matrix(m, grid.dV)
        np.testing.assert_allclose(direct_p, u @ gram @ u * dt, rtol=1e-12)
        np.testing.assert_allclose(gram, gram.T, rtol=1e-12)
        assert np.all(np.linalg.eigvalsh(np.asarray(gram)) > 0)


def test_force_enters_the_selected_channel():
    grid = stso.Grid1D(8)
    act = stso.GaussianActuation(grid, 1, n_noise_channels=2, channel=1, width=0.2)
    m = act.footprints({"position": jnp.array([[0.5]]), "width": jnp.array([0.2])})
    phi = act.force(m, jnp.array([2.0]), None)
    assert phi.shape == (2, 8)
    np.testing.assert_array_equal(np.asarray(phi[0]), 0.0)
    np.testing.assert_allclose(phi[1], 2 * m[0])


def test_initial_positions_are_uniform_in_the_box():
    grid = stso.Grid1D(64, 2.0)
    act = stso.GaussianActuation(grid, 500, init_low=0.4, init_high=0.6)
    x = np.asarray(act.init_params(jax.random.key(0))["position"])[:, 0]
    assert x.min() >= 0.8 and x.max() <= 1.2
    assert x.mean() == pytest.approx(1.0, abs=4 * 0.4 / np.sqrt(12 * 500))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(n_actuators=0), "n_actuators"),
        (dict(n_actuators=2, width=0.0), "width"),
        (dict(n_actuators=2, width=-1.0), "width"),
        (dict(n_actuators=2, gain=0.0), "gain"),
        (dict(n_actuators=2, init_low=-0.1), "init_low"),
        (dict(n_actuators=2, init_low=0.7, init_high=0.6), "init_low"),
        (dict(n_actuators=2, channel=1), "channel"),
    ],
)
def test_bad_actuation_parameters_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        stso.GaussianActuation(stso.Grid1D(8), **kwargs)


def test_check_params_rejects_positions_outside_and_nonpositive_widths():
    grid = stso.Grid1D(9, 1.0)
    act = stso.GaussianActuation(grid, 2)
    good = {"position": jnp.array([[0.1], [0.9]]), "width": jnp.array([0.1, 0.1])}
    act.check_params(good)
    # names the allowed range and which actuator is outside it
    outside = r"axis 0 in \[0\.1, 0\.9\]; outside: actuator 1: \(1\.2\)"
    with pytest.raises(ValueError, match=outside):
        act.check_params({**good, "position": jnp.array([[0.1], [1.2]])})
    mixed = stso.Grid2D(8, 8, 2.0, 1.0, ("periodic", "neumann"))
    periodic = stso.GaussianActuation(mixed, 1, width=0.2)
    ranges = r"axis 0 in \[0, 2\] \(periodic\), axis 1 in \[0\.0625, 0\.9375\]"
    with pytest.raises(ValueError, match=ranges):
        periodic.check_params({"position": jnp.array([[1.0, 0.95]]), "width": jnp.array([0.1])})
    with pytest.raises(ValueError, match="position must have shape"):
        act.check_params({**good, "position": jnp.array([0.1, 0.9])})
    with pytest.raises(ValueError, match="width"):
        act.check_params({**good, "width": jnp.array([0.1, 0.0])})


def test_initial_parameters_are_strongly_typed():
    """A weakly typed leaf would make a jitted update compile a second time after one step."""
    act = stso.GaussianActuation(stso.Grid2D(6, 6), 3)
    params = act.init_params(jax.random.key(0))
    assert not any(jax.typeof(leaf).weak_type for leaf in jax.tree.leaves(params))


@pytest.mark.parametrize("kind", [stso.GaussianActuation, stso.IndicatorActuation])
def test_footprints_wrap_round_a_periodic_axis(kind):
    """An actuator at x = 0 weighs x = dx and x = L - dx alike (minimum-image distance)."""
    grid = stso.Grid1D(20, 2.0, "periodic")
    act = kind(grid, 1, width=0.25)
    m = np.asarray(act.footprints({"position": jnp.array([[0.0]]), "width": jnp.array([0.25])}))[0]
    assert m[1] > 0.5 and m[1] == pytest.approx(m[-1], abs=1e-6)
    np.testing.assert_allclose(m[1:], m[1:][::-1], atol=1e-6)  # symmetric about x = 0
    if kind is stso.GaussianActuation:
        # the weight at distance d (round the circle) is exp(-d^2 / 2 s^2)
        d = np.minimum(grid.x, 2.0 - grid.x)
        np.testing.assert_allclose(m, np.exp(-(d**2) / (2 * 0.25**2)), rtol=1e-5)
    # on a wall the same actuator has no weight across the domain
    wall = kind(stso.Grid1D(19, 2.0, "neumann"), 1, width=0.25)
    near_wall = wall.footprints({"position": jnp.array([[0.05]]), "width": jnp.array([0.25])})
    assert float(near_wall[0, -1]) < 1e-6


@pytest.mark.parametrize("kind", [stso.GaussianActuation, stso.IndicatorActuation])
def test_footprints_wrap_in_2d_and_3d_on_the_periodic_axes_only(kind):
    grid = Grid3D(8, 8, 6, 1.0, 1.0, 1.0, ("periodic", "periodic", "dirichlet"))
    act = kind(grid, 1, width=0.2)
    corner = {"position": jnp.array([[0.0, 0.0, 0.5]]), "width": jnp.array([0.2])}
    m = np.asarray(act.footprints(corner))[0]
    k = 3  # the z node nearest 0.5 (z = 3 / 7)
    assert m[1, 1, k] > 0
    for i, j in ((-1, 1), (1, -1), (-1, -1)):
        assert m[i, j, k] == pytest.approx(m[1, 1, k], abs=1e-6)
    grid2 = stso.Grid2D(10, 10, 1.0, 1.0, "periodic")
    m2 = np.asarray(
        kind(grid2, 1, width=0.15).footprints(
            {"position": jnp.array([[0.0, 0.5]]), "width": jnp.array([0.15])}
        )
    )[0]
    np.testing.assert_allclose(m2[1], m2[-1], atol=1e-6)


def test_both_footprint_kinds_share_one_offset_helper():
    """The offsets are those of footprint_offsets, whose periodic components are in [-L/2, L/2]
    and whose wall components are plain differences."""
    grid = stso.Grid2D(6, 5, 1.2, 1.0, ("periodic", "neumann"))
    position = jnp.array([[1.1, 0.3], [0.1, 0.9]])
    offset = np.asarray(footprint_offsets(grid, position))
    assert offset.shape == (2, 6, 5, 2)
    assert np.all(np.abs(offset[..., 0]) <= 0.6 + 1e-6)
    np.testing.assert_allclose(
        offset[..., 1], grid.points[None, ..., 1] - [[[0.3]], [[0.9]]], atol=1e-6
    )
    width = jnp.array([0.2, 0.3])
    gauss = stso.GaussianActuation(grid, 2).footprints({"position": position, "width": width})
    box = stso.IndicatorActuation(grid, 2).footprints({"position": position, "width": width})
    s = np.asarray(width)[:, None, None]
    np.testing.assert_allclose(gauss, np.exp(-np.sum(offset**2, -1) / (2 * s**2)), rtol=1e-5)
    np.testing.assert_array_equal(box, np.max(np.abs(offset), -1) <= s * (1 + 1e-6))


def test_periodic_positions_initialise_and_check_round_the_domain():
    grid = stso.Grid1D(16, 1.0, "periodic")
    act = stso.GaussianActuation(grid, 200, init_low=0.0, init_high=1.0)
    x = np.asarray(act.init_params(jax.random.key(0))["position"])
    assert x.min() >= 0.0 and x.max() < 1.0
    act.check_params({"position": jnp.full((200, 1), 0.99), "width": jnp.full((200,), 0.1)})


def test_a_footprint_narrower_than_the_grid_warns_and_has_no_position_gradient():
    """A width meant as a fraction of the domain but read in length units (0.008 for 0.08 on a
    domain of length 10) makes every footprint one node: the warning names width and the
    spacing, and the reason holds: for the cost sum_j m(xi_j) xi_j the position gradient is
    sum_j xi_j (xi_j - x) / s^2 m(xi_j), 32 e^-8 (two neighbours, weight e^-8 each) at s = dx/4
    and s sqrt(2 pi) / dx = 2 sqrt(2 pi) at s = 2 dx (a Riemann sum of a Gaussian's second
    moment), a ratio of 2e-3."""
    grid = stso.Grid1D(40, 10.0, "dirichlet")
    with pytest.warns(UserWarning, match=r"width=0\.008 is under a quarter of the node spacing"):
        stso.GaussianActuation(grid, 1, width=0.008)

    def pull(position, width):  # a cost that the actuator's position moves smoothly
        m = stso.GaussianActuation(grid, 1, width=2 * grid.dx).footprints(
            {"position": position, "width": width}
        )
        return jnp.sum(m * jnp.asarray(grid.x))

    x = jnp.array([[float(grid.x[20])]])
    sane = float(jax.grad(pull)(x, jnp.array([2 * grid.dx]))[0, 0])
    narrow = float(jax.grad(pull)(x, jnp.array([grid.dx / 4]))[0, 0])
    assert sane == pytest.approx(2 * np.sqrt(2 * np.pi), rel=1e-3)
    assert narrow == pytest.approx(32 * np.exp(-8), rel=1e-3)


def test_a_footprint_wider_than_an_eighth_of_a_ring_warns_and_sane_widths_do_not():
    with pytest.warns(UserWarning, match=r"over L/8 = 0\.25 on periodic axis 0"):
        stso.GaussianActuation(stso.Grid1D(32, 2.0, "periodic"), 1, width=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        stso.GaussianActuation(stso.Grid1D(32, 2.0, "periodic"), 1, width=0.25)  # = L / 8
        stso.GaussianActuation(stso.Grid1D(32, 2.0, "dirichlet"), 1, width=0.6)  # walls
        stso.GaussianActuation(stso.Grid2D(8, 8, 1.0, 1.0), 2)  # the default, 2 dx


def test_a_footprint_as_wide_as_the_domain_warns_and_is_nearly_flat():
    """A width of the longest side or more: from a corner the footprint keeps at least e^-1/2
    of its peak along either axis (the far wall is at most that side away), so all actuators
    push the field nearly alike; the warning names the width and the side."""
    grid = stso.Grid2D(8, 8, 1.0, 2.0, "dirichlet")
    with pytest.warns(UserWarning, match=r"width=2 is not below the domain's longest side 2"):
        act = stso.GaussianActuation(grid, 1, width=2.0)
    corner = jnp.asarray(grid.lower)[None]
    m = np.asarray(act.footprints({"position": corner, "width": jnp.array([2.0])}))
    assert m[0, -1, 0] >= np.exp(-0.5) and m[0, 0, -1] >= np.exp(-0.5)  # along either axis
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        stso.GaussianActuation(grid, 1, width=1.9)  # wider than the short side: apart along y


def test_target_boxes_wrap_round_a_periodic_axis_as_footprints_do():
    """A box across the seam holds the nodes on both sides of it (a node is inside if one of
    its images x + k L is); on a wall axis the same bounds end at the wall."""
    ring = stso.Grid1D(10, 2.0, "periodic")  # nodes 0, 0.2, ..., 1.8
    np.testing.assert_array_equal(np.flatnonzero(stso.region_mask(ring, (1.8, 2.2))), [0, 1, 9])
    np.testing.assert_array_equal(np.flatnonzero(stso.region_mask(ring, (1.6, 2.0))), [0, 8, 9])
    np.testing.assert_array_equal(np.flatnonzero(stso.region_mask(ring, (-0.2, 0.0))), [0, 9])
    np.testing.assert_array_equal(np.flatnonzero(stso.region_mask(ring, (0.4, 0.8))), [2, 3, 4])
    assert stso.region_mask(ring, (0.1, 2.5)).all()  # a box longer than the ring
    wall = stso.Grid1D(9, 2.0, "dirichlet")  # nodes 0.2 ... 1.8
    np.testing.assert_array_equal(np.flatnonzero(stso.region_mask(wall, (1.8, 2.2))), [8])
    plate = stso.Grid2D(10, 9, 2.0, 2.0, ("periodic", "dirichlet"))
    mask = stso.region_mask(plate, ((1.8, 2.2), (1.8, 2.2)))
    assert set(zip(*np.nonzero(mask))) == {(0, 8), (1, 8), (9, 8)}


def test_an_initial_box_given_as_0_d_arrays_is_taken_as_numbers():
    grid = stso.Grid1D(16, 1.0, "dirichlet")
    actuation = stso.GaussianActuation(grid, 2, init_low=np.array(0.2), init_high=jnp.asarray(0.8))
    assert actuation.init_low == 0.2
    with pytest.raises(ValueError, match=r"init_high must be in \[0, 1\].*got 1.5"):
        stso.GaussianActuation(grid, 2, init_high=np.array(1.5))
