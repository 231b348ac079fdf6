"""Figure helpers: actuators snapped onto one node are drawn once and counted; actuator paths
break at a periodic seam."""

import numpy as np

import stso_jax as stso
from stso_jax.plotting import style
from stso_jax.plotting.history import _seamless


def test_actuators_on_one_node_are_one_marker_with_their_count():
    positions = np.array([0.328125, 0.5, 0.328125, 0.328125 + 1e-12])
    stacks = style.stacked(positions)
    assert stacks == [(0.328125, 3), (0.5, 1)]
    ax = style.new_figure().subplots()
    style.label_stacks(ax, stacks, 0.0)
    assert [t.get_text() for t in ax.texts] == ["×3"]
    assert ax.texts[0].xy == (0.328125, 0.0)


def test_an_actuator_path_across_a_periodic_seam_is_broken_not_drawn_across():
    ring = stso.Grid1D(10, 2.0, "periodic")
    iters, xs = _seamless(ring, [0], np.arange(4), np.array([1.6, 1.8, 0.0, 0.2]))
    np.testing.assert_array_equal(iters, [0, 1, np.nan, 2, 3])
    np.testing.assert_array_equal(xs, [1.6, 1.8, np.nan, 0.0, 0.2])
    wall = stso.Grid1D(10, 2.0, "dirichlet")  # a jump on a wall axis is a jump
    assert not np.isnan(_seamless(wall, [0], np.arange(2), np.array([0.2, 1.8]))[1]).any()
    strip = stso.Grid2D(8, 8, 1.0, 1.0, ("dirichlet", "periodic"))
    xs, ys = _seamless(strip, [0, 1], np.array([0.5, 0.9, 0.2]), np.array([0.9, 0.05, 0.1]))
    np.testing.assert_array_equal(ys, [0.9, np.nan, 0.05, 0.1])
