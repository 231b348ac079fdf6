import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax.grid import Grid3D


def test_dirichlet_nodes_are_interior_vertices():
    grid = stso.Grid1D(4, 1.0, "dirichlet")
    np.testing.assert_allclose(grid.x, [0.2, 0.4, 0.6, 0.8])
    assert grid.dV == pytest.approx(0.2)


def test_neumann_nodes_are_cell_centres_and_periodic_nodes_cover_the_circle():
    neumann = stso.Grid1D(4, 2.0, "neumann")
    np.testing.assert_allclose(neumann.x, [0.25, 0.75, 1.25, 1.75])
    periodic = stso.Grid1D(4, 2.0, "periodic")
    np.testing.assert_allclose(periodic.x, [0.0, 0.5, 1.0, 1.5])
    assert neumann.dV == periodic.dV == pytest.approx(0.5)


def test_2d_grid_shapes_points_and_cell_volume():
    grid = stso.Grid2D(3, 5, 1.0, 2.0)
    assert grid.shape == (3, 5) and grid.size == 15 and grid.ndim == 2
    assert grid.points.shape == (3, 5, 2)
    assert grid.dV == pytest.approx((1.0 / 4) * (2.0 / 6))
    np.testing.assert_allclose(grid.points[1, 2], [0.5, 1.0])


def test_snap_goes_to_nearest_node_and_clamps_to_the_node_range():
    grid = stso.Grid1D(9, 1.0)  # nodes 0.1 .. 0.9
    got = grid.snap(jnp.array([[0.0], [0.14], [0.16], [0.5], [1.0]]))
    np.testing.assert_allclose(np.asarray(got)[:, 0], [0.1, 0.1, 0.2, 0.5, 0.9], atol=1e-7)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(shape=(1,), lengths=(1.0,)), "grid size"),
        (dict(shape=(0,), lengths=(1.0,)), "grid size"),
        (dict(shape=(8,), lengths=(0.0,)), "grid length"),
        (dict(shape=(8,), lengths=(1.0,), boundary="robin"), "boundary"),
        (dict(shape=(8, 8), lengths=(1.0,)), "lengths"),
    ],
)
def test_bad_grids_name_the_parameter(kwargs, field):
    with pytest.raises(ValueError, match=field):
        stso.Grid(**kwargs)


def test_3d_grid_and_per_axis_boundaries():
    grid = Grid3D(4, 3, 5, 2.0, 1.0, 1.0, ("periodic", "dirichlet", "neumann"))
    assert grid.shape == (4, 3, 5) and grid.ndim == 3 and grid.size == 60
    assert grid.boundaries == ("periodic", "dirichlet", "neumann")
    assert grid.periodic == (True, False, False)
    np.testing.assert_allclose(grid.spacing, [0.5, 0.25, 0.2])
    assert grid.dV == pytest.approx(0.5 * 0.25 * 0.2)
    np.testing.assert_allclose(grid.axes[0], [0.0, 0.5, 1.0, 1.5])
    np.testing.assert_allclose(grid.axes[1], [0.25, 0.5, 0.75])
    np.testing.assert_allclose(grid.axes[2], [0.1, 0.3, 0.5, 0.7, 0.9])
    assert grid.points.shape == (4, 3, 5, 3)
    # a tuple of equal entries is the one string (so grids compare and hash alike)
    same = stso.Grid((4, 4), (1.0, 1.0), ("neumann", "neumann"))
    assert same.boundary == "neumann" and same == stso.Grid2D(4, 4, boundary="neumann")


def test_periodic_positions_wrap_snap_round_the_circle_and_take_minimum_images():
    grid = stso.Grid2D(8, 9, 2.0, 1.0, ("periodic", "dirichlet"))  # x: 0, 0.25, ..., 1.75
    position = jnp.array([[2.1, 0.5], [-0.1, 0.5], [1.95, 0.05], [0.5, 1.2]])
    np.testing.assert_allclose(grid.wrap(position)[:, 0], [0.1, 1.9, 1.95, 0.5], atol=1e-6)
    snapped = np.asarray(grid.snap(position))
    np.testing.assert_allclose(snapped[:, 0], [0.0, 0.0, 0.0, 0.5], atol=1e-6)  # 1.9 is 0.1 from 0
    np.testing.assert_allclose(snapped[:, 1], [0.5, 0.5, 0.1, 0.9], atol=1e-6)  # y clamps
    clipped = np.asarray(grid.clip(position))
    np.testing.assert_allclose(clipped[:, 1], [0.5, 0.5, 0.1, 0.9], atol=1e-6)
    offset = grid.minimum_image(jnp.array([[1.9, 0.8], [-1.2, -0.8]]))
    np.testing.assert_allclose(offset, [[-0.1, 0.8], [0.8, -0.8]], atol=1e-6)
    inside = grid.contains(np.array([[1.99, 0.5], [2.0, 0.5], [2.1, 0.5], [1.0, 0.95]]))
    np.testing.assert_array_equal(inside, [True, True, False, False])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(shape=(2, 2, 2, 2), lengths=(1.0,) * 4), "1, 2 or 3 axes"),
        (dict(shape=(8, 8), lengths=(1.0, 1.0), boundary=("periodic",)), "one per axis"),
        (dict(shape=(8, 8), lengths=(1.0, 1.0), boundary=("periodic", "robin")), "boundary"),
    ],
)
def test_bad_3d_and_per_axis_grids_name_the_parameter(kwargs, field):
    with pytest.raises(ValueError, match=field):
        stso.Grid(**kwargs)
