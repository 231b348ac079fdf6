import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso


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
