"""The zoo (ks1d, allen_cahn1d, fisher_kpp1d, cahn_hilliard1d, cdr1d, heat3d): each problem
builds and rolls out at a reduced size, its equation against closed forms (fixed points, the
exact step of a linear equation, conserved quantities), and the even actuator placement that
the zoo's baselines use.

Whether a default run meets its stated ratio is a training run, measured by studies/zoo.py and
reported in docs/results_zoo.md, not here.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import problems, rollouts
from stso_jax.placement import even_nodes, even_positions
from stso_jax.plotting import fields_3d, style

# small versions of each default config: a few nodes, a few steps
SMALL = {
    "ks1d": {"n_points": 16, "horizon": 0.5, "n_initial": 3, "burn_in": 5.0},
    "allen_cahn1d": {"n_points": 16, "horizon": 0.1},
    "fisher_kpp1d": {"n_points": 16, "horizon": 0.25},
    "cahn_hilliard1d": {"n_points": 16, "horizon": 0.05},
    "cdr1d": {"n_points": 16, "horizon": 0.05},
    "heat3d": {"n": 6, "horizon": 0.06, "n_actuators": 8, "hidden": (4,)},
}


def _small(name, **extra):
    entry = problems.get(name)
    return entry.build(entry.config_type(**{**SMALL[name], **extra}))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SMALL))
def test_every_zoo_problem_is_registered_and_rolls_out_finite(name):
    """Registered with a description and training defaults; at a reduced size one controlled
    rollout has finite costs and a positive state cost, and its controls are exactly zero where
    the problem starts its policy from a zero output layer (ks1d, cahn_hilliard1d), nonzero on
    every actuator otherwise."""
    entry = problems.get(name)
    assert entry.description and entry.train_defaults["iterations"] > 0
    problem = _small(name)
    design = problem.init_design(jax.random.key(0))
    traj = stso.rollout(problem, design, jax.random.key(1))
    assert np.isfinite(float(traj.state_cost)) and float(traj.state_cost) > 0
    assert np.isfinite(float(traj.energy_term))
    assert traj.controls.shape == (problem.n_steps, problem.actuation.n_actuators)
    largest = np.abs(np.asarray(traj.controls)).max(axis=0)
    if problems.get(name).config_type().zero_init_output:
        np.testing.assert_array_equal(largest, 0.0)
    else:
        assert np.all(largest > 0)


def test_zoo_configs_refuse_bad_values_naming_the_field():
    with pytest.raises(ValueError, match="n_points must be"):
        problems.get("ks1d").config_type(n_points=8)
    with pytest.raises(ValueError, match="scheme must be one of"):
        problems.get("ks1d").config_type(scheme="rk4")
    with pytest.raises(ValueError, match="placement must be one of"):
        problems.get("cdr1d").config_type(placement="grid")
    with pytest.raises(ValueError, match="n_actuators must be a cube number"):
        _small("heat3d", n_actuators=6, placement="even")
    # by the config itself, before a problem is built (it took 9-12 s to say so)
    for name, count, kind in (("heat2d", 5, "square"), ("heat3d", 6, "cube")):
        with pytest.raises(ValueError, match=f"n_actuators must be a {kind} number"):
            problems.get(name).config_type(n_actuators=count, placement="even")
    problems.get("heat2d").config_type(n_actuators=9, placement="even")
    problems.get("ks1d").config_type(n_actuators=3, placement="even")  # 1D: any count


def test_kuramoto_sivashinsky_attractor_states_are_chaotic_and_mean_free():
    """States of L = 22 after 100 time units from random starts: the mean of u is conserved by
    every term (zero from the start, to float64 round-off over 1000 steps), the rms amplitude
    is O(1) (neither the unstable zero state nor a blow-up), and two states stay apart by a tenth
    of their size even after the best translation of one onto the other: independent samples,
    not copies of one equilibrium or travelling wave (snapshots of one trajectory from the
    symmetric start cos(x)(1 + sin(x)) were such copies, 1e-4 of their size apart)."""
    grid = stso.Grid1D(64, 22.0, "periodic")
    bank = stso.spde.attractor_states(grid, 0.1, count=4, burn_in=100.0)
    assert bank.shape == (4, 64)
    np.testing.assert_allclose(bank.mean(axis=1), 0.0, atol=1e-10)
    rms = np.sqrt((bank**2).mean(axis=1))
    assert np.all((rms > 0.5) & (rms < 3.0))
    for i in range(3):
        shifts = [np.roll(bank[i + 1], s) for s in range(64)]
        gap = min(np.sqrt(((bank[i] - shifted) ** 2).mean()) for shifted in shifts)
        assert gap > 0.1 * rms[i]
    again = stso.spde.attractor_states(grid, 0.1, count=4, burn_in=100.0)
    np.testing.assert_array_equal(again, bank)  # deterministic
    other = stso.spde.attractor_states(grid, 0.1, count=4, burn_in=100.0, seed=1)
    assert not np.allclose(other, bank)
    # a burn-in of hours of steps (or one that overflows the step count) is refused at once
    for burn_in in (1e9, 1e30):
        with pytest.raises(ValueError, match=r"burn_in must be at most 100000 \(1000000 steps"):
            stso.spde.attractor_states(grid, 0.1, count=4, burn_in=burn_in)


def test_bistable_and_logistic_fixed_points_are_kept_by_the_step():
    """Noise-free: Allen–Cahn keeps the uniform phases u = +-1 and Fisher–KPP the carrying
    capacity u = 1 and extinction u = 0 exactly (their reactions vanish and the Laplacian of a
    constant is 0 on a ring); a small perturbation of Allen–Cahn's u = 0 grows (an unstable
    state, at rate ~1 for a uniform perturbation: e^{dt} per step to first order)."""
    grid = stso.Grid1D(16, 1.0, "periodic")
    ac = stso.spde.AllenCahnEquation(grid, 0.02)
    fk = stso.spde.FisherKPPEquation(grid, 0.05)
    with jax.enable_x64(True):
        for spde, state in ((ac, 1.0), (ac, -1.0), (fk, 1.0), (fk, 0.0)):
            x = jnp.full((1, 16), state, dtype=jnp.float64)
            end = stso.integrate(spde, x, 50, save_every=50)[-1]
            np.testing.assert_allclose(np.asarray(end), state, atol=1e-12)
        small = jnp.full((1, 16), 1e-6, dtype=jnp.float64)
        grown = stso.integrate(ac, small, 10, save_every=10)[-1]
        np.testing.assert_allclose(np.asarray(grown), 1e-6 * (1 + 0.02) ** 10, rtol=1e-3)
    assert np.all(np.asarray(fk.reaction(jnp.array([-0.5, -0.1]))) == pytest.approx([-0.5, -0.1]))


@pytest.mark.slow
def test_convection_diffusion_reaction_step_is_the_exact_exponential_of_its_symbol():
    """The whole equation is linear and periodic, so the noise-free ETD1 step multiplies a
    Fourier mode e^{ikx} by exp(dt (-D (4/dx^2) sin^2(k dx/2) - i c sin(k dx)/dx + r)), the
    closed-form symbols of the central second and first differences. One step of a cosine mode
    against that, to float64 round-off."""
    n, L, dt = 32, 1.0, 0.01
    D, c, r = 0.01, 0.5, 1.0
    grid = stso.Grid1D(n, L, "periodic")
    spde = stso.spde.ConvectionDiffusionReaction(grid, dt, diffusivity=D, velocity=c, reaction=r)
    dx = L / n
    x = np.arange(n) * dx
    with jax.enable_x64(True):
        for mode in (0, 1, 3, 7):
            k = 2 * np.pi * mode / L
            symbol = -D * 4 / dx**2 * np.sin(k * dx / 2) ** 2 - 1j * c * np.sin(k * dx) / dx + r
            expected = np.real(np.exp(dt * symbol) * np.exp(1j * k * x))
            start = jnp.asarray(np.cos(k * x))[None]
            end = stso.integrate(spde, start, 1, save_every=1)[-1, 0]
            np.testing.assert_allclose(np.asarray(end), expected, atol=1e-12)


def test_even_placement_is_the_centres_of_equal_segments():
    """x_i = (i + 1/2) L / m per axis; on a 3D grid the m^3 tensor lattice; the actuation's
    initial positions ignore the key; a count that is not a power of the dimension is refused."""
    line = stso.Grid1D(16, 22.0, "periodic")
    np.testing.assert_allclose(even_positions(line, 4)[:, 0], [2.75, 8.25, 13.75, 19.25])
    cube = stso.Grid3D(4, 4, 4, 1.0, 2.0, 1.0, "dirichlet")
    lattice = even_positions(cube, 8)
    assert lattice.shape == (8, 3)
    assert sorted(set(lattice[:, 1])) == [0.5, 1.5]
    assert len({tuple(p) for p in lattice}) == 8
    with pytest.raises(ValueError, match="n_actuators must be a square number"):
        even_positions(stso.Grid2D(4, 4), 3)
    actuation = stso.GaussianActuation(line, 4, width=1.0, placement="even")
    a = actuation.init_params(jax.random.key(0))["position"]
    b = actuation.init_params(jax.random.key(1))["position"]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.asarray(a)[:, 0], [2.75, 8.25, 13.75, 19.25], rtol=1e-6)


def test_even_nodes_keep_the_centres_symmetry_where_a_centre_is_half_way_between_nodes():
    """Centres half-way between nodes: on 8 cell-centred Neumann nodes L/4 and 3L/4 (rounded
    half to even: 0.3125 and 0.8125, not mirror images), on a ring of 10 nodes 0.5 and 1.5
    (0.4 and 1.6: gaps 1.2 and 0.8). Elsewhere the nodes are the grid's nearest."""
    wall = stso.Grid1D(8, 1.0, "neumann")
    x = even_nodes(wall, 2)[:, 0]
    np.testing.assert_allclose(x, [0.3125, 0.6875])
    np.testing.assert_allclose(x + x[::-1], 1.0)  # mirror images
    ring = stso.Grid1D(10, 2.0, "periodic")
    x = even_nodes(ring, 2)[:, 0]
    np.testing.assert_allclose(np.diff(np.append(x, x[0] + 2.0)), [1.0, 1.0])
    square = stso.Grid2D(8, 10, 1.0, 2.0, ("neumann", "periodic"))
    lattice = even_nodes(square, 4)
    np.testing.assert_allclose(sorted(set(lattice[:, 0])), [0.3125, 0.6875])
    np.testing.assert_allclose(sorted(set(lattice[:, 1])), [0.6, 1.6])
    for grid, n in ((stso.Grid1D(64, 1.0, "dirichlet"), 4), (stso.Grid3D(16, 16, 16), 8)):
        snapped = np.asarray(grid.snap(jnp.asarray(even_positions(grid, n))))
        np.testing.assert_allclose(even_nodes(grid, n), snapped, atol=1e-12)
    actuation = stso.GaussianActuation(wall, 2, width=0.2, placement="even")
    positions = np.asarray(actuation.init_params(jax.random.key(0))["position"])[:, 0]
    np.testing.assert_allclose(positions, [0.3125, 0.6875], rtol=1e-6)


@pytest.mark.slow
def test_even_placement_with_frozen_positions_is_a_fixed_actuator_baseline():
    """placement="even" with position_lr = 0 trains the policy and leaves every actuator at its
    even position (snapped to the nearest node: within dx / 2)."""
    result = stso.train(
        "fisher_kpp1d",
        iterations=2,
        rollouts=4,
        progress=False,
        devices=1,
        placement="even",
        position_lr=0.0,
        **SMALL["fisher_kpp1d"],
    )
    grid = stso.Grid1D(16, 20.0, "periodic")
    positions = np.asarray(result.design["actuators"]["position"])[:, 0]
    assert np.all(np.abs(positions - even_positions(grid, 4)[:, 0]) <= grid.dx / 2 + 1e-6)


def test_heat3d_steps_in_spectral_modal_coordinates_under_its_coloured_noise():
    """heat3d's default uses the sine-transform solve and Q-Wiener noise (alpha = 2): its
    rollouts take the modal path, where the covariance is a pointwise product."""
    problem = _small("heat3d")
    assert problem.spde.noise_covariance is not None
    assert rollouts.state_coordinates(problem).modal


@pytest.mark.slow
def test_a_3d_run_draws_its_final_field_on_three_planes(tmp_path, monkeypatch):
    """draw_run_figures gives a 3D problem final_slices.png (a PNG) and none of the 1D
    figures (no history given: no convergence figures either)."""
    from stso_jax.plotting import draw_run_figures

    problem = _small("heat3d")
    design = problem.init_design(jax.random.key(0))
    evaluation = stso.evaluate(problem, design, rollouts=4, seed=0)
    written = draw_run_figures(problem, evaluation, {}, {}, tmp_path)
    assert [p.name for p in written] == ["final_slices.png"]
    assert written[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the planes pass through a node the cost weights, whose boxes are outlined on each
    drawn = []
    monkeypatch.setattr(style, "save", lambda figure, path, **_: drawn.append(figure) or path)
    fields_3d.final_slices(problem, evaluation, tmp_path / "again.png")
    panels = drawn[0].axes[:6]
    assert all(len(ax.collections) == 2 for ax in panels)  # the field and the boxes' outline
    inside = problem.cost.weight[0] > 0
    planes = [float(ax.get_title().rsplit("= ", 1)[1]) for ax in panels[:3]]  # z, y, x
    index = [int(np.argmin(np.abs(axis - v))) for axis, v in zip(problem.grid.axes, planes[::-1])]
    assert inside[tuple(index)]
