"""The 2D problems' ``stso plot`` and summary hooks on small held-out evaluations.

With as many kept samples as rollouts, the evaluation's mean field is the mean of the samples,
so each summary measure is recomputed here from the sample trajectories.
"""

import jax
import numpy as np
import pytest
from PIL import Image

import stso_jax as stso
from stso_jax import problems
from stso_jax.evaluation import evaluate
from stso_jax.plotting import fields, style
from stso_jax.problems.allen_cahn1d import AllenCahn1DConfig
from stso_jax.problems.heat2d import Heat2DConfig
from stso_jax.problems.softlimb2d import SoftLimb2DConfig

N_ROLLOUTS = 4


def _evaluation(name, config):
    problem = problems.build(name, config)
    design = problem.init_design(jax.random.key(0))
    evaluation = evaluate(
        problem, design, key=jax.random.key(1), rollouts=N_ROLLOUTS, n_samples=N_ROLLOUTS, devices=1
    )
    return problem, evaluation


@pytest.mark.slow
def test_heat2d_region_means_and_contour_figure(tmp_path):
    problem, evaluation = _evaluation("heat2d", Heat2DConfig(n=12, horizon=0.1))
    metrics = problems.get("heat2d").metrics(problem, evaluation)
    inside = problem.cost.weight[0] > 0
    target = problem.cost.target[0]
    assert sorted(metrics) == [
        f"final_mean_{system}_target_{value:g}"
        for system in ("controlled", "uncontrolled")
        for value in (0.5, 1.0)
    ]
    for system in ("controlled", "uncontrolled"):
        final = getattr(evaluation, system).samples[:, -1, 0]  # (R, n, n)
        for value in (0.5, 1.0):
            nodes = inside & (target == value)
            expected = final[:, nodes].mean()
            assert np.isclose(metrics[f"final_mean_{system}_target_{value:g}"], expected, atol=1e-6)

    paths = problems.get("heat2d").plot(problem, evaluation, tmp_path)
    assert [p.name for p in paths] == ["heat2d_contours.png"]
    with Image.open(paths[0]) as image:
        assert image.format == "PNG" and min(image.size) > 200


@pytest.mark.slow
def test_softlimb_tip_measures_shapes_and_animation(tmp_path):
    problem, evaluation = _evaluation("softlimb2d", SoftLimb2DConfig(horizon=0.015))
    metrics = problems.get("softlimb2d").metrics(problem, evaluation)
    assert metrics["tip_target_y"] == 1.0
    for system in ("controlled", "uncontrolled"):
        tip = getattr(evaluation, system).samples[:, -1, 0:2, -1, :]  # (R, 2, rows)
        mean = tip.mean(axis=(0, 2))
        std = tip.std(axis=0).mean(axis=-1)
        assert np.allclose(
            [metrics[f"tip_{system}_x"], metrics[f"tip_{system}_y"]], mean, atol=1e-6
        )
        assert np.allclose(
            [metrics[f"tip_{system}_x_std"], metrics[f"tip_{system}_y_std"]], std, rtol=1e-3
        )
    # the initial design's zero output layer leaves the limb uncontrolled: it sags under gravity
    assert metrics["tip_uncontrolled_y"] < 0
    error = np.hypot(metrics["tip_controlled_x"], metrics["tip_controlled_y"] - 1.0)
    assert np.isclose(metrics["tip_relative_error"], error)

    paths = problems.get("softlimb2d").plot(problem, evaluation, tmp_path)
    assert [p.name for p in paths] == ["softlimb_shapes.png", "softlimb_rollout.gif"]
    with Image.open(paths[1]) as gif:
        assert gif.format == "GIF" and gif.n_frames >= 2


def test_a_periodic_field_is_drawn_over_the_whole_domain():
    """On a periodic axis the last node is at L - dx: the field is closed with its first slice
    at x = L (the same point), so a contour plot covers [0, L] and is continuous across."""
    grid = stso.Grid((4, 3), (2.0, 1.0), ("periodic", "dirichlet"))
    field = np.arange(12.0).reshape(4, 3)
    x, y = style.closed_axes(grid)
    np.testing.assert_allclose(x, [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(y, grid.axes[1])  # a bounded axis keeps its nodes
    closed = style.closed(grid, field)
    assert closed.shape == (5, 3)
    np.testing.assert_array_equal(closed[4], field[0])
    np.testing.assert_array_equal(closed[:4], field)


@pytest.mark.slow
def test_a_periodic_1d_field_is_drawn_up_to_x_equals_l(tmp_path, monkeypatch):
    """The 1D figures close a ring as the 2D ones do: the last point is x = L, the node at 0."""
    problem, evaluation = _evaluation("allen_cahn1d", AllenCahn1DConfig(n_points=16, horizon=0.1))
    drawn = []
    monkeypatch.setattr(style, "save", lambda figure, path, **_: drawn.append(figure) or path)
    fields.final_snapshot(problem, evaluation, tmp_path / "final.png")
    mean = evaluation.controlled.state_mean[-1, 0]
    (line,) = [ln for ln in drawn[0].axes[0].lines if ln.get_label() == "controlled mean ± 2σ"]
    np.testing.assert_allclose(line.get_xdata(), np.append(problem.grid.x, 1.0))
    np.testing.assert_allclose(line.get_ydata(), np.append(mean, mean[0]))
    fields.space_time(problem, evaluation, tmp_path / "spacetime.png")
    mesh = drawn[1].axes[1].collections[0]  # the controlled rollout's pcolormesh
    assert mesh.get_array().shape == (len(evaluation.times), 17)
