"""Trainer: resume is bit-identical, the NaN guard stops and keeps the last good state, key
streams are disjoint, and configs survive a JSON round trip."""

import json
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import cli, keys, problems
from stso_jax.training import core
from stso_jax.training.checkpoints import Checkpoints
from stso_jax.training.run_config import RunConfig
from stso_jax.training.run_dir import RunDirectory

# A heat1d small enough to compile in about a second: 8 nodes, 5 steps, 8 rollouts.
TINY = {
    "n_points": 8,
    "dt": 0.1,
    "horizon": 0.5,
    "hidden": (8,),
    "n_actuators": 2,
    "rollouts": 8,
    "eval_rollouts": 16,
    "iterations": 12,
    "checkpoint_every": 5,
    "policy_lr": 1e-2,
}


def tiny_run_config(**overrides):
    return RunConfig.default("heat1d").with_overrides({**TINY, **overrides})


def trainer(run_config, run_dir=None, callback=None):
    problem = problems.build(run_config.problem, run_config.problem_config)
    return stso.Trainer(
        problem, run_config.train, run_dir=run_dir, progress=False, callback=callback
    )


def assert_trees_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_interrupted_and_resumed_run_ends_bit_identical(tmp_path):
    """Also the gradient clip's running norms: grad_clip = 1 starts clipping at update 8,
    the first after the interruption, from the half-filled buffer the checkpoint kept."""
    run_config = tiny_run_config(grad_clip=1.0)
    straight = trainer(run_config, tmp_path / "straight").fit()
    assert straight.status == "completed" and straight.iterations == 12

    def ctrl_c_after_7(iteration, row, state):
        if iteration == 7:
            raise KeyboardInterrupt

    first = trainer(run_config, tmp_path / "cut", callback=ctrl_c_after_7).fit()
    assert first.status == "interrupted" and first.iterations == 8
    assert "checkpoint 8" in first.message
    resumed = trainer(run_config, tmp_path / "cut").fit(resume=True)
    assert resumed.status == "completed" and resumed.iterations == 12

    assert_trees_equal(resumed.design, straight.design)
    assert_trees_equal(resumed.state.opt_state, straight.state.opt_state)
    for column, values in straight.history.items():
        if column != "seconds":
            np.testing.assert_array_equal(resumed.history[column], values, err_msg=column)
    # metrics.csv holds every iteration once, also after the resume rewrote it
    a = RunDirectory(tmp_path / "straight").read_metrics()
    b = RunDirectory(tmp_path / "cut").read_metrics()
    assert b["iteration"] == list(range(12))
    assert {k: v for k, v in a.items() if k != "seconds"} == {
        k: v for k, v in b.items() if k != "seconds"
    }


def poison_from(monkeypatch, first, what, last=None):
    """Make the core's update bad from iteration ``first`` (to ``last``) on: a non-finite loss
    or a 100x state cost (the design's rollouts went bad), or an infinite updated design (the
    step itself did)."""
    real = core.apply_update

    def poisoned(loss_fn, optimizer, design, opt_state, key):
        design_new, opt_state, metrics = real(loss_fn, optimizer, design, opt_state, key)
        # the key says which iteration this is
        hit = jnp.zeros((), bool)
        for i in range(first, last or 40):
            hit |= jnp.all(jax.random.key_data(key) == jax.random.key_data(keys.train_key(0, i)))
        if what == "loss":
            metrics = {**metrics, "loss": jnp.where(hit, jnp.nan, metrics["loss"])}
        elif what == "cost":
            cost = metrics["state_cost_mean"]
            metrics = {**metrics, "state_cost_mean": jnp.where(hit, 100 * cost, cost)}
        else:
            design_new = jax.tree.map(lambda x: jnp.where(hit, jnp.inf, x), design_new)
        return design_new, opt_state, metrics

    monkeypatch.setattr(core, "apply_update", poisoned)


def steps_in(run_dir):
    return sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())


@pytest.mark.slow
def test_a_non_finite_loss_undoes_the_update_before_it_until_the_run_stops(tmp_path, monkeypatch):
    # iterations 6, 7, 8 give NaN losses: design_6 (made by update 5) is bad, so each undoes
    # update 5 (back to design_5, which checkpoint 5 holds); after the third the run stops
    poison_from(monkeypatch, 6, "loss")
    run_dir = tmp_path / "run"
    t = trainer(tiny_run_config(max_skips=2), run_dir)
    result = t.fit()
    assert result.status == "non_finite"
    assert "stopped at iteration 8: the loss was not finite" in result.message
    assert "intervene 3 time(s) with no update kept in between" in result.message
    assert "kept as checkpoint 9" in result.message
    assert result.iterations == 9 and result.checkpoint == 9 and steps_in(run_dir) == [5, 9]
    at_5, _ = t.restore(5)
    assert_trees_equal(result.design, at_5.design)
    restored, history = t.restore()
    assert_trees_equal(restored.design, result.design)
    assert len(history["loss"]) == 9 and float(restored.lr_scale) == 0.125
    np.testing.assert_array_equal(history["undone"], [0] * 6 + [1] * 3)
    assert len(RunDirectory(run_dir).read_metrics()["loss"]) == 9


@pytest.mark.slow
def test_a_non_finite_update_is_skipped_and_the_design_before_it_kept(tmp_path, monkeypatch):
    # the update of iterations 6, 7, 8 gives an infinite design: each is skipped (design_6
    # stays, its loss was finite) and halves the learning rates; the run stops after the third
    poison_from(monkeypatch, 6, "design")
    run_dir = tmp_path / "run"
    t = trainer(tiny_run_config(max_skips=2), run_dir)
    result = t.fit()
    assert result.status == "non_finite"
    assert "the gradient or the updated design was not finite" in result.message
    assert result.iterations == 9 and steps_in(run_dir) == [5, 9]
    assert float(result.state.lr_scale) == 0.125
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(result.design))
    np.testing.assert_array_equal(result.history["skipped"], [0] * 6 + [1] * 3)
    np.testing.assert_array_equal(result.history["undone"], [0] * 9)
    restored, _ = t.restore()
    assert_trees_equal(restored.design, result.design)


@pytest.mark.slow
def test_a_completed_run_counts_its_undone_updates_where_the_user_sees_them(
    tmp_path, monkeypatch, capsys
):
    """Two cost jumps in a run that completes: summary.json and stso train's last line say so."""
    poison_from(monkeypatch, 6, "cost", last=8)
    out = tmp_path / "run"
    argv = ["train", "heat1d", "--out", str(out), "--devices", "1", "--quiet", "--no-plot"]
    settings = [f"{k}={list(v) if isinstance(v, tuple) else v}" for k, v in TINY.items()]
    assert cli.main([*argv, "--set", *settings]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["undone_updates"] == 2 and summary["skipped_updates"] == 2
    assert "the guard intervened in 2 of the 12 updates (2 undone" in capsys.readouterr().out


@pytest.mark.slow
def test_a_run_with_grad_clip_counts_its_clipped_updates_where_the_user_sees_them(tmp_path, capsys):
    """grad_clip = 1 clips every update whose gradient is above the median of the last 16
    (from update 9 on): summary.json counts the applied updates of metrics.csv with a scale
    below 1, and stso train's last lines say how many."""
    out = tmp_path / "run"
    argv = ["train", "heat1d", "--out", str(out), "--devices", "1", "--quiet", "--no-plot"]
    fields = {**TINY, "iterations": 16, "grad_clip": 1.0}
    settings = [f"{k}={list(v) if isinstance(v, tuple) else v}" for k, v in fields.items()]
    assert cli.main([*argv, "--set", *settings]) == 0
    summary = json.loads((out / "summary.json").read_text())
    metrics = RunDirectory(out).read_metrics()
    scales, skipped = np.asarray(metrics["grad_clip_scale"]), np.asarray(metrics["skipped"])
    assert np.all(scales[:8] == 1.0)
    clipped = int(np.sum((scales < 1.0) & (skipped == 0)))
    assert clipped >= 1 and summary["clipped_updates"] == clipped
    printed = capsys.readouterr().out
    applied = 16 - int(np.sum(skipped))
    assert f"grad_clip scaled the gradient down in {clipped} of the {applied} applied" in printed


@pytest.mark.slow
def test_a_run_whose_every_update_is_undone_stops_though_undos_alternate(monkeypatch):
    """Every design but the initial one gives NaN rollouts: undo, an accepted update from the
    restored design, undo, ... The accepted updates are thrown away each time, so the count
    goes on (it was reset by each, and such a run 'completed' on its initial design)."""
    run_config = tiny_run_config(max_skips=2)
    problem = problems.build(run_config.problem, run_config.problem_config)
    initial = jax.device_get(core.make_train(problem, run_config.train)[0]().design)
    real = core.apply_update

    def bad_once_moved(loss_fn, optimizer, design, opt_state, key):
        design_new, opt_state, metrics = real(loss_fn, optimizer, design, opt_state, key)
        moved = jnp.any(
            jnp.stack(
                [jnp.any(a != b) for a, b in zip(jax.tree.leaves(design), jax.tree.leaves(initial))]
            )
        )
        return (
            design_new,
            opt_state,
            {**metrics, "loss": jnp.where(moved, jnp.nan, metrics["loss"])},
        )

    monkeypatch.setattr(core, "apply_update", bad_once_moved)
    result = trainer(run_config).fit()
    assert result.status == "non_finite" and result.iterations == 6
    np.testing.assert_array_equal(result.history["undone"], [0, 1, 0, 1, 0, 1])
    assert "intervene 3 time(s) with no update kept in between" in result.message
    assert_trees_equal(result.design, initial)


def test_isolated_undos_in_a_run_whose_updates_leave_the_design_as_it_was_do_not_add_up(
    monkeypatch,
):
    """policy_lr = 0: accepted updates leave the design unchanged (its positions on their
    nodes), so only the optimiser's counters tell an undo from a kept update. NaN rollouts at
    iterations 2, 5 and 8 are three separate interventions, each followed by kept updates:
    with max_skips = 2 the run completes."""
    real = core.apply_update

    def nan_at_2_5_8(loss_fn, optimizer, design, opt_state, key):
        design_new, opt_state, metrics = real(loss_fn, optimizer, design, opt_state, key)
        data = jax.random.key_data(key)
        hit = jnp.any(
            jnp.stack(
                [jnp.all(data == jax.random.key_data(keys.train_key(0, i))) for i in (2, 5, 8)]
            )
        )
        return design_new, opt_state, {**metrics, "loss": jnp.where(hit, jnp.nan, metrics["loss"])}

    monkeypatch.setattr(core, "apply_update", nan_at_2_5_8)
    result = trainer(tiny_run_config(max_skips=2, policy_lr=0.0)).fit()
    assert result.status == "completed" and result.iterations == 12
    np.testing.assert_array_equal(np.flatnonzero(result.history["undone"]), [2, 5, 8])


@pytest.mark.slow
@pytest.mark.parametrize("what", ["loss", "cost"])
def test_one_bad_design_is_undone_and_the_run_goes_on(tmp_path, monkeypatch, what):
    poison_from(monkeypatch, 6, what, last=7)
    result = trainer(tiny_run_config(), tmp_path / "run").fit()
    assert result.status == "completed" and result.iterations == 12
    np.testing.assert_array_equal(result.history["undone"], [0] * 6 + [1] + [0] * 5)
    # halved by the guard, then back by lr_recovery per accepted update (float32 arithmetic)
    scale, grown = np.float32(0.5), []
    for _ in range(6):
        grown.append(scale)
        scale = np.minimum(np.float32(1.0), scale * np.float32(1.05))
    np.testing.assert_allclose(result.history["lr_scale"], [1.0] * 6 + grown, rtol=1e-7)
    # iteration 7 starts again from design_6's predecessor: its actuators are row 6's
    for column in ("position_0", "position_1"):
        assert result.history[column][7] == result.history[column][6]


@pytest.mark.slow
def test_a_run_whose_first_design_is_bad_keeps_no_checkpoint(tmp_path, monkeypatch):
    poison_from(monkeypatch, 0, "loss")
    run_dir = tmp_path / "run"
    result = trainer(tiny_run_config(max_skips=1), run_dir).fit()
    assert result.status == "non_finite" and result.state is None
    assert "none is kept" in result.message and "checkpoint" not in result.message
    assert steps_in(run_dir) == []
    assert RunDirectory(run_dir).read_metrics()["loss"] == []


@pytest.mark.slow
def test_a_resume_may_not_lower_the_iterations(tmp_path):
    run_config = tiny_run_config(iterations=6)
    trainer(run_config, tmp_path / "run").fit()
    fewer = run_config.with_overrides({"iterations": 4})
    with pytest.raises(ValueError, match="iterations must be >= 6 to resume"):
        trainer(fewer, tmp_path / "run").fit(resume=True)


@pytest.mark.slow
def test_the_best_checkpoint_of_a_resumed_run_is_the_uninterrupted_runs(tmp_path):
    run_config = tiny_run_config(iterations=20, checkpoint_every=4, keep_checkpoints=1)
    trainer(run_config, tmp_path / "straight").fit()

    def stop_after_9(iteration, row, state):
        if iteration == 9:
            raise KeyboardInterrupt

    trainer(run_config, tmp_path / "cut", callback=stop_after_9).fit()
    trainer(run_config, tmp_path / "cut").fit(resume=True)
    with Checkpoints(tmp_path / "straight" / "checkpoints") as a:
        with Checkpoints(tmp_path / "cut" / "checkpoints") as b:
            assert a.best_step() == b.best_step() and a.best_step() is not None


@pytest.mark.slow
def test_python_train_returns_history_design_and_validation():
    result = stso.train(
        "heat1d", progress=False, devices=1, **{**TINY, "iterations": 3, "eval_every": 2}
    )
    assert result.status == "completed" and result.iterations == 3
    assert result.history["loss"].shape == (3,)
    assert np.all(np.isfinite(result.history["state_cost_mean"]))
    assert result.design["actuators"]["position"].shape == (2, 1)
    # validation on rows 0 and 2 only, on the validation stream: row 0 is the initial design
    validation = result.history["validation_state_cost_mean"]
    assert np.isfinite(validation[[0, 2]]).all() and math.isnan(validation[1])
    run_config = tiny_run_config(eval_every=2)
    problem = problems.build("heat1d", run_config.problem_config)
    initial = core.make_train(problem, run_config.train)[0]().design
    costs = stso.batch_rollout(problem, initial, keys.validation_key(0), 16).state_cost
    np.testing.assert_allclose(validation[0], float(np.mean(costs)), rtol=1e-6)


@pytest.mark.slow
def test_init_from_a_given_design_starts_there_with_a_fresh_optimizer_state():
    run_config = tiny_run_config(devices=1)
    problem = problems.build("heat1d", run_config.problem_config)
    init_fn, step_fn = core.make_train(problem, run_config.train)
    drawn = init_fn()
    assert_trees_equal(init_fn(drawn.design), drawn)
    moved = jax.tree.map(lambda x: x, drawn.design)
    moved["actuators"]["position"] = jnp.asarray([[0.25], [0.75]], jnp.float32)
    state = init_fn(moved)
    assert_trees_equal(state.design, moved)
    assert_trees_equal(state.fallback_design, moved)
    # the grid snap's virtual positions start at the given design, not the drawn one
    snap_state = [x for x in jax.tree.leaves(state.opt_state) if np.shape(x) == (2, 1)]
    assert any(np.array_equal(np.asarray(x), [[0.25], [0.75]]) for x in snap_state)
    after, metrics = step_fn(state)
    assert int(after.iteration) == 1 and not bool(metrics["skipped"])


def test_an_undone_update_drops_the_subcell_progress_of_the_positions(monkeypatch):
    # iteration 4's loss is NaN: update 3 is undone, and the virtual positions restored with
    # it sit on their nodes, so a step of any size does not at once repeat update 3's jumps
    poison_from(monkeypatch, 4, "loss", last=5)
    run_config = tiny_run_config(devices=1, position_lr=0.02)
    problem = problems.build("heat1d", run_config.problem_config)
    init_fn, step_fn = core.make_train(problem, run_config.train)
    state = init_fn()

    def virtual(state):
        (snap,) = [
            node
            for node in jax.tree.leaves(
                state.opt_state, is_leaf=lambda n: isinstance(n, stso.GridSnapState)
            )
            if isinstance(node, stso.GridSnapState)
        ]
        return np.asarray(snap.virtual["actuators"]["position"])

    for _ in range(4):
        state, metrics = step_fn(state)
    assert not np.array_equal(virtual(state), np.asarray(state.design["actuators"]["position"]))
    state, metrics = step_fn(state)
    assert bool(metrics["undone"])
    np.testing.assert_array_equal(virtual(state), state.design["actuators"]["position"])
    np.testing.assert_array_equal(virtual(state), np.asarray(problem.grid.snap(virtual(state))))


@pytest.mark.slow
def test_a_screened_run_continues_from_the_best_start_and_repeats_its_screening(tmp_path):
    run_config = tiny_run_config(starts=3, start_iterations=4, iterations=6, devices=1)
    result = trainer(run_config, tmp_path / "run").fit()
    assert result.status == "completed" and result.iterations == 6
    report = result.starts
    assert report["starts"] == 3 and report["start_iterations"] == 4
    scores = report["scores"]
    assert len(scores) == 3 and len(set(scores)) == 3  # distinct starts, distinct scores
    assert report["chosen"] == int(np.argmin(scores))
    # the run's first 4 iterations are the chosen start's screening, on the same noise
    costs = result.history["state_cost_mean"]
    assert float(np.mean(costs[2:4])) == pytest.approx(min(scores), rel=1e-6)
    # from that start's initial design
    problem = problems.build("heat1d", run_config.problem_config)
    initial = problem.init_design(keys.start_key(0, report["chosen"]))
    first = [result.history[f"position_{i}"][0] for i in range(2)]
    np.testing.assert_allclose(first, np.ravel(initial["actuators"]["position"]), rtol=1e-6)
    assert RunDirectory(tmp_path / "run").read_starts() == report


def test_start_zero_is_the_runs_own_initial_design_and_the_others_differ():
    data = [np.asarray(jax.random.key_data(keys.start_key(7, k))) for k in range(4)]
    np.testing.assert_array_equal(data[0], jax.random.key_data(keys.init_key(7)))
    assert len({d.tobytes() for d in data}) == 4


@pytest.mark.slow
def test_a_signal_during_the_screening_saves_nothing_and_says_so(tmp_path, monkeypatch):
    from stso_jax.training import signals

    calls = []

    def stop_on_the_third_check():
        calls.append(None)
        return len(calls) >= 3

    monkeypatch.setattr(signals, "stop_requested", stop_on_the_third_check)
    run_config = tiny_run_config(starts=2, start_iterations=3, iterations=6, devices=1)
    run_dir = RunDirectory(tmp_path / "run")
    result = trainer(run_config, run_dir).fit()
    assert result.status == "interrupted" and result.state is None
    assert "while screening 2 starts" in result.message
    assert "nothing new was saved" in result.message
    assert not run_dir.has_checkpoint() and not (run_dir.path / "starts.json").exists()


def test_the_screening_score_is_the_mean_of_the_finite_costs_of_the_second_half():
    from stso_jax.training.starts import screening_score

    assert screening_score([9.0, 9.0, 1.0, 3.0], 4) == 2.0
    assert screening_score([9.0, 9.0, 9.0, float("nan"), 1.0, 3.0], 6) == 2.0  # an undone row
    assert screening_score([9.0, 1.0, 3.0], 4) == math.inf  # the guard gave up at iteration 3
    assert screening_score([1.0, 2.0, float("nan"), float("inf")], 4) == math.inf


def test_the_screening_leaves_out_the_cost_of_an_update_the_guard_undid(monkeypatch):
    # iteration 3 (the last of each start's second half) reports a 100x cost, over
    # max_cost_jump = 10: the guard undoes that update, and its cost, finite but of a design
    # thrown away, is not the start's; each score is then iteration 2's cost alone
    from stso_jax.training.starts import screen

    config = tiny_run_config(starts=2, start_iterations=4, devices=1)
    problem = problems.build("heat1d", config.problem_config)

    def screening():
        costs, undone = [], []

        def on_step(metrics):
            costs.append(float(metrics["state_cost_mean"]))
            undone.append(bool(metrics["undone"]))

        report = screen(
            problem, config.train, *core.make_train(problem, config.train), on_step=on_step
        )
        return report, np.reshape(costs, (2, 4)), np.reshape(undone, (2, 4))

    clean, costs, _ = screening()
    np.testing.assert_allclose(clean["scores"], costs[:, 2:].mean(axis=1), rtol=1e-6)
    poison_from(monkeypatch, 3, "cost", last=4)
    report, poisoned, undone = screening()
    assert undone.tolist() == [[False, False, False, True]] * 2
    np.testing.assert_allclose(poisoned[:, 3], 100 * costs[:, 3], rtol=1e-6)
    np.testing.assert_allclose(report["scores"], costs[:, 2], rtol=1e-6)


def _policy_and_virtual_steps(schedule):
    """The policy's and the virtual positions' change in one update at iteration 3 of 12."""
    from stso_jax.optim import GridSnapState

    run_config = tiny_run_config(devices=1, lr_schedule=schedule)
    problem = problems.build("heat1d", run_config.problem_config)
    init_fn, step_fn = core.make_train(problem, run_config.train)
    state = init_fn()._replace(iteration=jnp.asarray(3, jnp.int32))
    after, _ = step_fn(state)

    def virtual(opt_state):
        leaves = jax.tree.leaves(opt_state, is_leaf=lambda x: isinstance(x, GridSnapState))
        snaps = [x.virtual for x in leaves if isinstance(x, GridSnapState)]
        return [np.asarray(v) for v in jax.tree.leaves(snaps)]

    policy = jax.tree.map(
        lambda a, b: np.asarray(a) - np.asarray(b), after.design["policy"], state.design["policy"]
    )
    moved = [a - b for a, b in zip(virtual(after.opt_state), virtual(state.opt_state))]
    return jax.tree.leaves(policy), moved


@pytest.mark.slow
def test_the_cosine_schedules_scale_each_update_by_their_factor():
    """Adam's step is linear in its learning rate: at iteration i a cosine-scheduled group's
    update is (1 + cos(pi i / iterations)) / 2 times the constant schedule's (the positions'
    before the snap, i.e. their virtual positions' step)."""
    factor = 0.5 * (1 + math.cos(math.pi * 3 / 12))
    policy, virtual = _policy_and_virtual_steps("constant")
    assert any(np.abs(leaf).max() > 1e-4 for leaf in policy)
    assert virtual and all(np.abs(v).max() > 1e-5 for v in virtual)
    # float32 parameters of order 0.1-1, steps of order 1e-2: round-off ~1e-7 absolute
    close = {"rtol": 1e-4, "atol": 1e-7}
    all_policy, all_virtual = _policy_and_virtual_steps("cosine")
    for const, scheduled in zip(policy + virtual, all_policy + all_virtual):
        np.testing.assert_allclose(scheduled, factor * const, **close)
    actuators_policy, actuators_virtual = _policy_and_virtual_steps("cosine_actuators")
    for const, scheduled in zip(policy, actuators_policy):
        np.testing.assert_array_equal(scheduled, const)
    for const, scheduled in zip(virtual, actuators_virtual):
        np.testing.assert_allclose(scheduled, factor * const, **close)


def test_a_run_that_never_had_a_finite_loss_says_whether_the_problem_diverges_by_itself():
    from stso_jax.training.trainer import _why_never_finite

    grid = stso.Grid1D(8, 1.0, "neumann")

    def problem(growth):
        spde = stso.SemilinearSPDE(
            grid,
            0.1,
            linear=lambda x: growth * x,
            nonlinear=lambda t, x: x**3,
            initial_state=lambda key: jnp.ones((1, 8)),
        )
        actuation = stso.GaussianActuation(grid, 1)
        cost = stso.TrackingCost(grid, 0.0, 1.0)
        return stso.Problem(spde, actuation, stso.MLP(1, hidden=(4,)), cost, horizon=2.0, rho=1e4)

    # u' = -5 u + u^3 from 1 decays; u' = 5 u + u^3 overflows in float32 within the horizon
    def why(growth):
        built = problem(growth)
        return _why_never_finite(built, built.init_design(jax.random.key(0)), 0, 4)

    assert "the uncontrolled system is finite" in why(-5.0)
    assert "dynamics diverge by themselves" in why(5.0)


def test_seeds_2_to_the_32_apart_are_different_streams_and_small_seeds_keep_their_keys():
    """A run's root key has both 32-bit words of its seed (JAX without 64-bit integers keeps
    the low one: seed 2^32 was seed 0's run); as with 64-bit integers on, and unchanged below
    2^32."""
    data = jax.random.key_data
    assert not jnp.array_equal(data(keys.root_key(2**32)), data(keys.root_key(0)))
    assert jnp.array_equal(data(keys.root_key(5)), data(jax.random.key(5)))
    seed = 2**40 + 7
    with jax.enable_x64(True):
        wide = data(jax.random.key(seed))
    assert jnp.array_equal(data(keys.root_key(seed)), wide)
    assert not jnp.array_equal(data(keys.init_key(2**32 + 3)), data(keys.init_key(3)))


@pytest.mark.slow
def test_a_run_trains_under_64_bit_floats():
    """Under jax_enable_x64 the rollouts' costs are float64; the training state keeps its
    float32 fields, so the update compiled once takes the state it returns."""
    with jax.enable_x64(True):
        result = trainer(tiny_run_config(iterations=3, devices=1)).fit()
        assert result.status == "completed" and result.iterations == 3
        assert np.all(np.isfinite(result.history["loss"]))
        assert result.state.cost_ema.dtype == np.float32


def blowing_up_problem(rho: float) -> stso.Problem:
    """``u_t = 0.01 u_xx + u^3`` from 0 on 8 nodes: a noise path that pushes ``u`` high enough
    blows up within the horizon, with control or without (rho 8: 13 % of the paths, rho 12 a
    few per cent)."""
    grid = stso.Grid1D(8, 1.0, "dirichlet")
    spde = stso.SemilinearSPDE(
        grid,
        0.05,
        linear=lambda x: 0.01 * stso.laplacian(x[0], grid)[None],
        nonlinear=lambda t, x: x**3,
        initial_state=lambda key: jnp.zeros((1, 8)),
    )
    cost = stso.region_tracking_cost(grid, [((0.2, 0.8), 0.0)], kappa=1.0)
    actuation = stso.GaussianActuation(grid, 2, gain=1.0, width=0.1)
    policy = stso.MLP(2, hidden=(8,))
    return stso.Problem(spde, actuation, policy, cost, horizon=1.0, rho=rho, name="blowup")


@pytest.mark.slow
def test_noise_paths_that_blow_up_without_control_are_named_as_the_cause():
    """A run the guard stops after finite iterations, and a held-out evaluation that is not
    finite, check the uncontrolled system on the same noise: it blows up on some of those
    rollouts too, so the message says the dynamics, not the design or the learning rates."""
    from stso_jax.training.summary import not_finite_evaluation

    result = stso.train(
        blowing_up_problem(12.0),
        iterations=30,
        rollouts=8,
        max_skips=1,
        devices=1,
        progress=False,
    )
    assert result.status == "non_finite" and 0 < result.iterations < 30
    assert "the loss was not finite" in result.message
    # iteration 7's controlled rollouts fail only where the uncontrolled ones do
    pattern = r"where it is not finite \([1-8] of iteration 7's 8 rollouts\) the uncontrolled"
    assert re.search(pattern, result.message) and "learning rates are unlikely" in result.message

    problem = blowing_up_problem(8.0)
    evaluation = stso.evaluate(problem, problem.init_design(jax.random.key(0)), rollouts=64)
    bad = int(np.sum(~np.isfinite(evaluation.uncontrolled.state_cost)))
    assert not evaluation.finite and 0 < bad < 64
    controlled = ~np.isfinite(evaluation.controlled.state_cost)
    alone = int(np.sum(controlled & np.isfinite(evaluation.uncontrolled.state_cost)))
    said = not_finite_evaluation(evaluation)
    assert f"diverges on {alone} of the 64 held-out rollouts where the uncontrolled" in said
    assert f"blows up by itself on {bad}" in said


def test_the_divergence_clause_compares_the_two_systems_rollout_by_rollout():
    from stso_jax.training.summary import divergence_clause

    inf, label = np.inf, "the 4 rollouts"
    assert divergence_clause([1, inf, 1, 1], [1, 1, 1, 1], label) == ""  # the design alone
    only_free = divergence_clause([1, 1, 1, 1], [1, inf, 1, 1], label)
    assert "the controlled rollouts are finite" in only_free and "on 1 of the 4" in only_free
    same = divergence_clause([1, inf, 1, 1], [inf, inf, 1, 1], label)
    assert "where it is not finite (1 of the 4 rollouts)" in same and "2 of them" in same
    mixed = divergence_clause([inf, inf, 1, 1], [1, inf, inf, 1], label)
    assert "the design diverges on 1 of the 4 rollouts" in mixed and "on 2" in mixed
