"""Grid snap with a virtual variable vs the rounding rule; the partitioned optimiser."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import small_heat_problem

import stso_jax as stso
from stso_jax.optim import (
    GridSnapState,
    clip_to_running_norm,
    drop_subcell_progress,
    recorded_median,
)
from stso_jax.training.core import make_train


def _run(transform, position, step, n):
    state = transform.init(position)
    history = [position]
    for _ in range(n):
        update, state = transform.update(jnp.full_like(position, step), state, position)
        position = optax.apply_updates(position, update)
        history.append(position)
    return np.asarray(jnp.stack(history))[:, :, 0]


def test_rounding_never_moves_on_sub_half_cell_steps_while_the_virtual_variable_does():
    grid = stso.Grid1D(19, 1.0)  # dx = 0.05
    start = jnp.array([[0.5], [0.25]])
    step = 0.32 * grid.dx  # no step lands on a tie between two nodes
    rounded = _run(stso.grid_snap(grid, "round"), start, step, 20)
    np.testing.assert_allclose(rounded, np.broadcast_to(start[:, 0], rounded.shape), atol=1e-7)
    virtual = _run(stso.grid_snap(grid, "virtual"), start, step, 20)
    # the applied position is the node nearest to start + k * step: the first move to the
    # next node comes after ceil(0.5 / 0.32) = 2 steps, then one node every 1 / 0.32 steps
    continuous = start[:, 0][None, :, None] + step * np.arange(21)[:, None, None]
    expected = np.asarray(grid.snap(continuous))
    np.testing.assert_allclose(virtual, expected[..., 0], atol=1e-6)
    assert virtual[1, 0] == pytest.approx(0.5) and virtual[2, 0] == pytest.approx(0.55)
    assert virtual[-1, 0] == pytest.approx(0.8)  # 20 * 0.32 = 6.4 cells


def test_applied_positions_stay_on_the_grid_and_inside_the_domain():
    grid = stso.Grid1D(10, 2.0)
    position = grid.snap(jnp.array([[1.7], [0.3]]))
    for mode in ("virtual", "round", "none"):
        path = _run(stso.grid_snap(grid, mode), position, 0.13, 40)
        assert path.min() >= grid.lower[0] - 1e-6 and path.max() <= grid.upper[0] + 1e-6
        if mode != "none":
            offsets = (path - grid.lower[0]) / grid.dx
            np.testing.assert_allclose(offsets, np.round(offsets), atol=1e-4)
    back = _run(stso.grid_snap(grid, "virtual"), jnp.array([[grid.upper[0]]]), -0.13, 3)
    assert back[-1, 0] < grid.upper[0]  # clipped v does not keep drifting outside


@pytest.mark.slow
def test_design_optimizer_keeps_positions_on_grid_and_widths_above_the_floor():
    problem = small_heat_problem()
    grid = problem.grid
    design = problem.init_design(jax.random.key(0))
    config = stso.OptimizerConfig(policy_lr=1e-3, position_lr=0.02, width_lr=0.05, min_width=0.03)
    optimizer = stso.make_optimizer(grid, config)
    update = stso.make_update(problem, optimizer, n_rollouts=8)
    state = optimizer.init(design)
    for i in range(15):
        design, state, metrics = update(design, state, jax.random.key(i))
        position = np.asarray(design["actuators"]["position"])[:, 0]
        offsets = (position - grid.lower[0]) / grid.dx
        np.testing.assert_allclose(offsets, np.round(offsets), atol=1e-4)
        assert np.all(np.asarray(design["actuators"]["width"]) >= 0.03 - 1e-7)
        assert np.isfinite(float(metrics["loss"]))


@pytest.mark.slow
def test_zero_learning_rate_freezes_a_group():
    problem = small_heat_problem()
    design = problem.init_design(jax.random.key(0))
    optimizer = stso.make_optimizer(problem.grid, stso.OptimizerConfig(position_lr=0.0))
    update = stso.make_update(problem, optimizer, n_rollouts=4)
    new, _, _ = update(design, optimizer.init(design), jax.random.key(1))
    np.testing.assert_array_equal(new["actuators"]["position"], design["actuators"]["position"])
    assert not np.allclose(
        new["policy"]["params"]["Dense_0"]["kernel"],
        design["policy"]["params"]["Dense_0"]["kernel"],
    )


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(policy_lr=-1.0), "policy_lr"),
        (dict(position_lr=float("nan")), "position_lr"),
        (dict(snap="floor"), "snap"),
        (dict(min_width=0.0), "min_width"),
        (dict(b1=1.0), "b1"),
        (dict(grad_clip=0.5), "grad_clip"),
        (dict(grad_clip=float("inf")), "grad_clip"),
    ],
)
def test_bad_optimizer_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        stso.OptimizerConfig(**kwargs)


def test_on_a_periodic_axis_snapped_positions_travel_round_the_domain():
    """Past the last node a position wraps to the first (x = L is x = 0) instead of stopping;
    the wall axis of the same grid still clips."""
    grid = stso.Grid2D(10, 9, 1.0, 1.0, ("periodic", "dirichlet"))  # x nodes 0, 0.1, .., 0.9
    start = jnp.array([[0.8, 0.8]])
    state = stso.grid_snap(grid, "virtual").init(start)
    position, history = start, []
    for _ in range(6):  # +0.06 in x and y per step (no step lands on a tie)
        update, state = stso.grid_snap(grid, "virtual").update(
            jnp.full_like(position, 0.06), state, position
        )
        position = optax.apply_updates(position, update)
        history.append(np.asarray(position[0]))
    history = np.array(history)
    expected_x = np.round((0.8 + 0.06 * np.arange(1, 7)) / 0.1) % 10 * 0.1
    np.testing.assert_allclose(history[:, 0], expected_x, atol=1e-6)  # 0.9, 0.9, 0, 0, 0.1, 0.2
    np.testing.assert_allclose(history[-1, 1], grid.upper[1], atol=1e-6)  # y stops at 0.9


def _snap_state(opt_state):
    (state,) = [
        node
        for node in jax.tree.leaves(opt_state, is_leaf=lambda n: isinstance(n, GridSnapState))
        if isinstance(node, GridSnapState)
    ]
    return state


def test_dropping_the_subcell_progress_puts_every_virtual_position_on_its_node():
    grid = stso.Grid1D(19, 1.0)  # dx = 0.05
    design = {"policy": {"w": jnp.ones(3)}, "actuators": {"position": jnp.array([[0.5], [0.25]])}}
    opt = stso.make_optimizer(grid, stso.OptimizerConfig(position_lr=0.012))
    state = opt.init(design)
    grads = {"policy": {"w": jnp.ones(3)}, "actuators": {"position": -jnp.ones((2, 1))}}
    for _ in range(3):  # three Adam steps of 0.012: virtual +0.036, applied one node (0.05) on
        updates, state = opt.update(grads, state, design)
        design = optax.apply_updates(design, updates)
    applied = np.asarray(design["actuators"]["position"])
    np.testing.assert_allclose(applied[:, 0], [0.55, 0.30], atol=1e-6)
    virtual = np.asarray(_snap_state(state).virtual["actuators"]["position"])
    np.testing.assert_allclose(virtual[:, 0], [0.536, 0.286], atol=1e-5)
    dropped = drop_subcell_progress(state, grid)
    np.testing.assert_array_equal(_snap_state(dropped).virtual["actuators"]["position"], applied)
    adam = [x for x in jax.tree.leaves(state) if np.shape(x) == (3,)]
    assert len(adam) == 2  # the policy's first and second moments, untouched
    for a, b in zip(adam, [x for x in jax.tree.leaves(dropped) if np.shape(x) == (3,)]):
        np.testing.assert_array_equal(a, b)


def test_make_update_compiles_once_for_a_fresh_design_and_the_designs_it_returns(caplog):
    """A fresh design lies on one device, what make_update returns on its mesh: the update
    places its arguments as it returns them, so a plain loop compiles one program (it
    compiled a second at its second call)."""
    import logging

    problem = small_heat_problem()
    optimizer = stso.make_optimizer(problem.grid, actuation=problem.actuation)
    update = stso.make_update(problem, optimizer, n_rollouts=4)
    design = problem.init_design(stso.init_key(0))
    caplog.set_level(logging.WARNING)
    with jax.log_compiles(True):
        state = update(design, optimizer.init(design), stso.train_key(0, 0))
        update(state[0], state[1], stso.train_key(0, 1))
    compiled = [r for r in caplog.records if "compilation of jit(update)" in r.getMessage()]
    assert len([r for r in compiled if "Finished" in r.getMessage()]) == 1


def test_a_gradient_far_above_the_running_median_norm_is_scaled_to_the_bound():
    """Window 4, factor 2: the first two gradients pass (the warm-up, window // 2); then the
    bound is 2 x the median of the finite norms recorded (up to the last four), the direction
    is kept, and a non-finite gradient passes unchanged without entering the buffer."""
    clip = clip_to_running_norm(2.0, window=4)
    direction = {"a": jnp.array([3.0, 0.0]), "b": jnp.array([[4.0]])}  # norm 5
    state = clip.init(direction)

    def step(norm, state):
        grad = jax.tree.map(lambda x: x * (norm / 5.0), direction)
        out, state = clip.update(grad, state)
        return float(optax.tree.norm(out)), out, state

    seen = []
    for norm in (100.0, 1.0):  # 100 would be clipped by any finite bound below it
        got, _, state = step(norm, state)
        seen.append(got)
    got, _, state = step(3.0, state)  # recorded (100, 1): median 50.5, bound 101
    seen.append(got)
    np.testing.assert_allclose(seen, [100.0, 1.0, 3.0], rtol=1e-6)
    # recorded (100, 1, 3): median 3, bound 6 (the median of the whole buffer, its unfilled
    # slot +inf, would be 51.5)
    got, out, state = step(1000.0, state)
    assert got == pytest.approx(6.0, rel=1e-6)
    np.testing.assert_allclose(out["a"], [6.0 * 3.0 / 5.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(out["b"], [[6.0 * 4.0 / 5.0]], rtol=1e-6)
    # raw norms are recorded, not the clipped 6
    np.testing.assert_allclose(np.asarray(state.norms), [100.0, 1.0, 3.0, 1000.0], rtol=1e-6)
    got, _, state = step(200.0, state)  # median (3 + 100) / 2, bound 103
    assert got == pytest.approx(103.0, rel=1e-6)
    np.testing.assert_allclose(np.asarray(state.norms), [200.0, 1.0, 3.0, 1000.0], rtol=1e-6)
    before = np.asarray(state.norms)
    for bad in (jnp.nan, jnp.inf):  # passes unchanged (the guard skips it), not recorded
        out, state = clip.update(jax.tree.map(lambda x, b=bad: x * b, direction), state)
        expected = jax.tree.map(lambda x, b=bad: x * b, direction)  # what went in
        np.testing.assert_array_equal(np.asarray(out["a"]), np.asarray(expected["a"]))
        np.testing.assert_array_equal(np.asarray(state.norms), before)
    assert int(state.count) == 5


def test_the_running_median_is_that_of_the_last_window_finite_norms():
    """recorded_median after each of 40 norms (with non-finite ones among them, which are not
    recorded) equals NumPy's median of the last min(count, 16) finite norms."""
    clip = clip_to_running_norm(3.0)
    grad = {"a": jnp.ones(1)}
    state = clip.init(grad)
    norms = np.random.default_rng(0).lognormal(0.0, 2.0, 40).astype(np.float32)
    norms[[5, 17, 18]] = np.inf
    finite = []
    for norm in norms:
        _, state = clip.update({"a": jnp.full(1, norm)}, state)
        if np.isfinite(norm):
            finite.append(norm)
        expected = np.median(np.asarray(finite[-16:], np.float64))
        assert float(recorded_median(state)) == pytest.approx(expected, rel=1e-6)
    assert int(state.count) == len(finite) == 37


def test_a_zero_median_norm_clips_nothing():
    """A group whose gradient was exactly zero (e.g. before a zero-initialised output layer
    passes any signal back) has median 0: the next nonzero gradient is not zeroed."""
    clip = clip_to_running_norm(2.0, window=4)
    grad = {"a": jnp.zeros(3)}
    state = clip.init(grad)
    for _ in range(3):
        _, state = clip.update(grad, state)
    out, state = clip.update({"a": jnp.ones(3)}, state)
    np.testing.assert_array_equal(np.asarray(out["a"]), np.ones(3))


def test_heat3d_trains_with_grad_clip_and_other_problems_without():
    assert stso.RunConfig.default("heat3d").train.optimizer.grad_clip == 3.0
    assert stso.RunConfig.default("heat1d").train.optimizer.grad_clip is None


def test_grad_clip_clips_each_group_of_the_design_optimizer_on_its_own():
    """With grad_clip the policy and position groups each keep their own buffer of norms
    (Adam's first step is sign-like, so compare the gradients the transform passes on)."""
    problem = small_heat_problem()
    design = problem.init_design(jax.random.key(0))

    def buffers(state):
        leaves = jax.tree.leaves(state, is_leaf=lambda x: hasattr(x, "norms"))
        return [leaf for leaf in leaves if hasattr(leaf, "norms")]

    # width_lr = 0: the widths keep the clip's state (one layout whatever the rates, which
    # checkpoints rely on) but are never clipped, however large their gradient
    frozen = stso.make_optimizer(problem.grid, stso.OptimizerConfig(grad_clip=1.0))
    state = frozen.init(design)
    for scale in (1.0, 1.0, 1e6):
        grads = jax.tree.map(lambda x, s=scale: jnp.full_like(x, s), design)
        _, state = frozen.update(grads, state, design)
    width_buffer = state.inner_states["width"].inner_state[0]
    assert int(width_buffer.count) == 0 and float(width_buffer.scale) == 1.0
    assert len(buffers(state)) == 3
    config = stso.OptimizerConfig(grad_clip=3.0, width_lr=1e-3)
    optimizer = stso.make_optimizer(problem.grid, config)
    state = optimizer.init(design)
    assert len(buffers(state)) == 3  # policy, position, width
    grads = jax.tree.map(jnp.ones_like, design)
    _, state = optimizer.update(grads, state, design)
    norms = sorted(float(leaf.norms[0]) for leaf in buffers(state))
    sizes = sorted(
        float(np.sqrt(sum(x.size for x in jax.tree.leaves(part))))
        for part in (
            design["policy"],
            design["actuators"]["position"],
            design["actuators"]["width"],
        )
    )
    np.testing.assert_allclose(norms, sizes, rtol=1e-6)


@pytest.mark.slow
def test_a_run_with_grad_clip_reports_the_smallest_scale_of_its_groups():
    """make_train with grad_clip = 1 (clip anything above the median of the policy's or the
    positions' norms): the metric is 1 for the first window // 2 = 8 updates, at most 1 after,
    below 1 at least once in 14 (a gradient norm above the median of those before it), and
    the step compiles once."""
    problem = small_heat_problem(n_points=8, horizon=0.2)
    config = stso.TrainConfig(
        iterations=14, rollouts=4, optimizer=stso.OptimizerConfig(grad_clip=1.0), devices=1
    )
    init_fn, step_fn = make_train(problem, config)
    state, scales = init_fn(), []
    for _ in range(14):
        state, metrics = step_fn(state)
        scales.append(float(metrics["grad_clip_scale"]))
    assert scales[:8] == [1.0] * 8
    assert all(0.0 < s <= 1.0 for s in scales) and min(scales[8:]) < 1.0
    assert step_fn._cache_size() == 1
    unclipped = stso.TrainConfig(iterations=2, rollouts=4, devices=1)
    init, step = make_train(problem, unclipped)
    assert "grad_clip_scale" not in jax.eval_shape(step, jax.eval_shape(init))[1]


@pytest.mark.slow
def test_an_undone_update_keeps_the_gradient_norms_the_clip_measured():
    """A policy learning rate of 3 and max_cost_jump 1.05 make the guard undo updates; the
    clip's running norms are a record of the gradients, so each group's count still grows by
    one every iteration (an undo restoring the optimizer state would take it back)."""
    problem = small_heat_problem(n_points=8, horizon=0.2)
    optimizer = stso.OptimizerConfig(grad_clip=3.0, policy_lr=3.0)
    config = stso.TrainConfig(
        iterations=12, rollouts=4, optimizer=optimizer, max_cost_jump=1.05, devices=1
    )
    init_fn, step_fn = make_train(problem, config)
    state, undone = init_fn(), []
    for iteration in range(12):
        state, metrics = step_fn(state)
        undone.append(bool(metrics["undone"]))
        leaves = jax.tree.leaves(state.opt_state, is_leaf=lambda x: hasattr(x, "norms"))
        counts = sorted(int(leaf.count) for leaf in leaves if hasattr(leaf, "norms"))
        assert counts == [0, iteration + 1, iteration + 1]  # width (frozen), policy, position
    assert sum(undone) >= 2
