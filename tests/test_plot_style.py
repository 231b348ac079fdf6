"""Figure helpers: actuators snapped onto one node are drawn once and counted."""

import numpy as np

from stso_jax.plotting import style


def test_actuators_on_one_node_are_one_marker_with_their_count():
    positions = np.array([0.328125, 0.5, 0.328125, 0.328125 + 1e-12])
    stacks = style.stacked(positions)
    assert stacks == [(0.328125, 3), (0.5, 1)]
    ax = style.new_figure().subplots()
    style.label_stacks(ax, stacks, 0.0)
    assert [t.get_text() for t in ax.texts] == ["×3"]
    assert ax.texts[0].xy == (0.328125, 0.0)
