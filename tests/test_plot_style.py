"""Figure helpers: actuators snapped onto one node are drawn once and counted; actuator paths
break at a periodic seam."""

import types

import jax
import numpy as np
import pytest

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


def test_a_desired_region_through_a_periodic_seam_is_drawn_to_its_ends_at_0_and_L():
    def regions(grid, weight):
        cost = stso.TrackingCost(grid, np.zeros((1, *grid.shape)), np.asarray(weight, float)[None])
        problem = types.SimpleNamespace(
            cost=cost, grid=grid, spde=types.SimpleNamespace(state_shape=(1, *grid.shape))
        )
        return [tuple(round(v, 9) for v in r) for r in style.desired_regions(problem, 0)]

    ring = stso.Grid1D(10, 2.0, "periodic")  # nodes 0, 0.2, ..., 1.8; node 0 is also x = 2
    through = [1, 1, 1, 0, 0, 0, 0, 0, 1, 1]
    assert regions(ring, through) == [(0.0, 0.5, 0.0), (1.5, 2.0, 0.0)]
    assert regions(ring, [1] + [0] * 9) == [(0.0, 0.1, 0.0), (1.9, 2.0, 0.0)]
    assert regions(ring, [1] * 10) == [(0.0, 2.0, 0.0)]
    assert regions(ring, [0] * 5 + [1] * 5) == [(0.9, 1.9, 0.0)]  # ends short of the seam
    wall = stso.Grid1D(9, 2.0, "dirichlet")  # nodes 0.2 ... 1.8: cells end short of the walls
    assert regions(wall, [1] + [0] * 8) == [(0.1, 0.3, 0.0)]


def test_a_region_is_outlined_by_its_cells_closed_at_walls_and_open_across_a_seam():
    def outline(grid, mask):
        segments = style.cell_outline(grid, np.asarray(mask, bool))
        return sorted(tuple(tuple(round(v, 9) for v in point) for point in s) for s in segments)

    # cell-centred Neumann nodes 0.125 ... 0.875: the box of nodes x 0-1, y 1-2 is the
    # rectangle [0, 0.5] x [0.25, 0.75], closed on the wall x = 0 (a contour stopped at 0.125)
    walls = stso.Grid2D(4, 4, 1.0, 1.0, ("neumann", "neumann"))
    box = np.zeros((4, 4))
    box[0:2, 1:3] = 1
    lines = {(0.0, 0.25, 0.0, 0.5), (0.0, 0.5, 0.0, 0.75), (0.5, 0.25, 0.5, 0.5)}
    lines |= {(0.5, 0.5, 0.5, 0.75), (0.0, 0.25, 0.25, 0.25), (0.25, 0.25, 0.5, 0.25)}
    lines |= {(0.0, 0.75, 0.25, 0.75), (0.25, 0.75, 0.5, 0.75)}
    assert {a + b for a, b in outline(walls, box)} == lines
    # periodic x (nodes 0, 0.25, 0.5, 0.75): nodes 3 and 0 are one region through the seam,
    # no line between them (at 0.875); node 0's cell is drawn at both ends of [0, 1]
    ring = stso.Grid2D(4, 3, 1.0, 1.0, ("periodic", "neumann"))
    seam = np.zeros((4, 3))
    seam[[0, 3], 1] = 1
    got = {a + b for a, b in outline(ring, seam)}
    vertical = {(x, 1 / 3, x, 2 / 3) for x in (0.125, 0.625)}
    bottom_top = {
        (x0, y, x1, y) for y in (1 / 3, 2 / 3) for x0, x1 in ((-0.125, 0.125), (0.875, 1.125))
    }
    bottom_top |= {(0.625, y, 0.875, y) for y in (1 / 3, 2 / 3)}
    assert got == {tuple(round(v, 9) for v in line) for line in vertical | bottom_top}


@pytest.mark.slow
def test_a_figure_of_another_dimension_channel_or_rollout_says_which_it_draws(tmp_path):
    from conftest import small_heat_problem

    from stso_jax.plotting import field_snapshots, final_snapshot, space_time

    problem = small_heat_problem()
    evaluation = stso.evaluate(problem, problem.init_design(jax.random.key(0)), rollouts=4)
    kept = evaluation.controlled.samples.shape[0]
    with pytest.raises(ValueError, match=r"field_snapshots draws 2D problems; .* is 1D"):
        field_snapshots(problem, evaluation, tmp_path / "f.png")
    with pytest.raises(ValueError, match=rf"sample must be an integer in \[0, {kept - 1}\]"):
        space_time(problem, evaluation, tmp_path / "s.png", sample=kept)
    with pytest.raises(ValueError, match=r"channel must be an integer in \[0, 0\], got 3"):
        final_snapshot(problem, evaluation, tmp_path / "m.png", channel=3)
    assert space_time(problem, evaluation, tmp_path / "s.png", sample=kept - 1).is_file()


def test_the_2d_actuator_paths_are_drawn_over_the_cost_region_of_its_channel(tmp_path, monkeypatch):
    """actuators.png of a two-field problem whose cost weights the second field: the box of
    nodes that cost weights is outlined (its cells' edges), that of the first field's zero
    weights is not, and a path along the frame at x = 0 is not clipped by it."""
    from matplotlib.collections import LineCollection

    from stso_jax.plotting.history import actuator_positions

    grid = stso.Grid2D(6, 6, 1.0, 1.0, "periodic")
    weight = np.zeros((2, 6, 6))
    weight[1, 1:3, 2:4] = 1.0
    problem = types.SimpleNamespace(
        name="two fields",
        grid=grid,
        cost=stso.TrackingCost(grid, np.zeros((2, 6, 6)), weight),
        spde=types.SimpleNamespace(state_shape=(2, 6, 6)),
        actuation=types.SimpleNamespace(n_actuators=1),
    )
    history = {
        "iteration": np.arange(3),
        "position_0_x": np.zeros(3),
        "position_0_y": np.array([0.2, 0.4, 0.6]),
    }
    drawn = {}

    def keep(figure, path):
        drawn["axes"] = figure.axes[0]
        return path

    monkeypatch.setattr(style, "save", keep)
    actuator_positions(problem, history, tmp_path / "a.png", channel=1)
    ax = drawn["axes"]
    lines = [c for c in ax.collections if isinstance(c, LineCollection)]
    segments = [s for c in lines for s in c.get_segments()]
    expected = style.cell_outline(grid, weight[1] > 0)
    assert len(expected) == 8 and len(segments) == 2 * len(expected)  # halo and green line
    path = next(line for line in ax.lines if line.get_label() == "actuator 0")
    assert not path.get_clip_on()
    actuator_positions(problem, history, tmp_path / "b.png", channel=0)
    assert not any(isinstance(c, LineCollection) for c in drawn["axes"].collections)


def test_figures_label_channels_by_the_names_an_spde_gives():
    grid = stso.Grid1D(8, 1.0, "neumann")

    def spde(**names):
        return stso.SemilinearSPDE(
            grid,
            0.01,
            linear=lambda x: -x,
            initial_state=lambda key: np.zeros((2, 8)),
            n_channels=2,
            noise_channels=(0,),
            **names,
        )

    assert style.state_label(spde(channel_names=("u", "v")), 1) == "v"
    assert style.state_label(spde(), 1) == "state channel 1"
    with pytest.raises(ValueError, match="channel_names must name each of the 2 channel"):
        spde(channel_names=("u",))
    for bad in ("uv", 5, ("u", "")):
        with pytest.raises(ValueError, match="channel_names must be a tuple of non-empty str"):
            spde(channel_names=bad)

    class Named(stso.SemilinearSPDE):  # names as a class attribute, not passed on
        channel_names = ("a", "b")

    named = Named(
        grid, 0.01, linear=lambda x: -x, initial_state=lambda key: np.zeros((2, 8)), n_channels=2
    )
    assert style.state_label(named, 0) == "a"
    beam = stso.problems.build("eb1d")
    assert style.state_label(beam.spde, 0) == "deflection y"


@pytest.mark.parametrize(
    "iterations, labels",
    [(10, ["per iteration"]), (200, ["per iteration", "moving average over 4 iterations"])],
)
def test_a_short_run_s_loss_is_drawn_per_iteration_without_an_average_of_one(
    tmp_path, monkeypatch, iterations, labels
):
    from stso_jax.plotting import history

    figures = []
    save = style.save

    def keep(figure, path):
        figures.append(figure)
        return save(figure, path)

    monkeypatch.setattr(style, "save", keep)
    it = np.arange(iterations)
    flat = np.ones(iterations)
    record = {
        "iteration": it,
        "loss": np.cos(it),
        "state_cost_mean": 1.0 + it,
        "state_cost_std": 0.1 * flat,
        "ess": 2.0 * flat,
    }
    history.convergence(types.SimpleNamespace(name="p"), record, tmp_path / "c.png")
    assert [line.get_label() for line in figures[0].axes[0].get_lines()] == labels


def test_actuator_paths_end_at_the_trained_design_not_at_the_last_update_s_start(tmp_path):
    """metrics.csv row i has the design update i started from; the path ends at the design
    after the last update, the one evaluated (its iteration one past the history's)."""
    from stso_jax.plotting import history

    grid = stso.Grid1D(10, 1.0, "dirichlet")
    cost = stso.TrackingCost(grid, np.zeros((1, 10)), np.ones((1, 10)))
    problem = types.SimpleNamespace(
        name="p",
        grid=grid,
        cost=cost,
        actuation=types.SimpleNamespace(n_actuators=1),
        spde=types.SimpleNamespace(state_shape=(1, 10)),
    )
    record = {"iteration": np.arange(3), "position_0": np.array([0.2, 0.3, 0.4])}
    figures = []
    save = style.save

    def keep(figure, path):
        figures.append(figure)
        return save(figure, path)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(style, "save", keep)
        for final in ((3, [[0.45]]), (7, [[0.9]]), None):  # (7: not the design after row 2)
            history.actuator_positions(problem, record, tmp_path / "a.png", final=final)
    ends = [fig.axes[0].get_lines()[0].get_xydata()[-1].tolist() for fig in figures]
    assert ends == [[3.0, 0.45], [2.0, 0.4], [2.0, 0.4]]


def test_a_contour_reaches_neumann_walls_and_periodic_seams_but_not_dirichlet_walls():
    """Cell-centred Neumann nodes stop dx/2 short of the walls: the wall gets the next node's
    value (zero flux, to first order) so the contours fill the frame; a periodic axis repeats
    its first node at L; a Dirichlet axis keeps its nodes (the wall value is the SPDE's)."""
    grid = stso.Grid2D(4, 3, 2.0, 1.5, ("periodic", "neumann"))
    field = np.arange(12.0).reshape(4, 3)
    (x, y), filled = style.to_walls(grid, field)
    np.testing.assert_allclose(x, [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(y, [0.0, 0.25, 0.75, 1.25, 1.5])
    assert filled.shape == (5, 5)
    np.testing.assert_array_equal(filled[:4, 1:4], field)
    np.testing.assert_array_equal(filled[:4, 0], field[:, 0])  # the wall at y = 0
    np.testing.assert_array_equal(filled[:4, 4], field[:, 2])  # and at y = L
    np.testing.assert_array_equal(filled[4], filled[0])  # x = L is x = 0
    walls = stso.Grid2D(4, 3, 2.0, 1.5, "dirichlet")
    (x, y), filled = style.to_walls(walls, field)
    np.testing.assert_allclose(x, walls.axes[0])
    np.testing.assert_array_equal(filled, field)


def test_no_actuator_is_drawn_in_the_cost_region_s_green_or_the_uncontrolled_gray():
    from matplotlib.colors import to_rgba

    reserved = {to_rgba(style.TARGET), to_rgba(style.UNCONTROLLED)}
    assert not {to_rgba(c) for c in style.ACTUATOR_COLORS} & reserved
    assert len(set(style.ACTUATOR_COLORS)) == len(style.ACTUATOR_COLORS)
