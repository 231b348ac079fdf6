"""Bad input fails with a ValueError naming the parameter, before anything is compiled."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_heat_problem

import stso_jax as stso


@pytest.fixture
def pieces():
    grid = stso.Grid1D(8)
    spde = stso.HeatEquation(grid, 0.1)
    actuation = stso.GaussianActuation(grid, 2)
    cost = stso.region_tracking_cost(grid, [((0.2, 0.4), 1.0)], kappa=1.0)
    problem = small_heat_problem()
    return grid, spde, actuation, cost, problem, stso.make_optimizer(problem.grid)


@pytest.fixture
def no_compilation(pieces, caplog):
    """Fail the test if XLA compiles anything while its body runs."""
    caplog.set_level(logging.WARNING)
    with jax.log_compiles(True):
        yield
    compiled = [r.getMessage() for r in caplog.records if "XLA compilation" in r.getMessage()]
    assert not compiled, f"compiled before the error: {compiled}"


def test_bad_spde_inputs(pieces, no_compilation):
    grid = pieces[0]
    for dt in (0.0, -0.1, float("inf")):
        with pytest.raises(ValueError, match="dt must be"):
            stso.HeatEquation(grid, dt)
    with pytest.raises(ValueError, match="diffusivity"):
        stso.HeatEquation(grid, 0.1, diffusivity=-1.0)
    with pytest.raises(ValueError, match="scheme"):
        stso.HeatEquation(grid, 0.1, scheme="rk4")
    with pytest.raises(ValueError, match="grid must be"):
        stso.HeatEquation("not a grid", 0.1)
    with pytest.raises(ValueError, match="grid size"):
        stso.Grid1D(0)
    with pytest.raises(ValueError, match="boundary"):
        stso.Grid1D(8, 1.0, "absorbing")
    with pytest.raises(ValueError, match="initial must have shape"):
        stso.HeatEquation(grid, 0.1, initial=jnp.zeros(9))


def test_bad_problem_inputs(pieces, no_compilation):
    grid, spde, actuation, cost, _, _ = pieces
    with pytest.raises(ValueError, match="horizon"):
        stso.Problem(spde, actuation, stso.MLP(2), cost, horizon=0.25, rho=1.0)
    with pytest.raises(ValueError, match="rho"):
        stso.Problem(spde, actuation, stso.MLP(2), cost, horizon=1.0, rho=0.0)
    with pytest.raises(ValueError, match="policy output"):
        stso.Problem(spde, actuation, stso.MLP(3), cost, horizon=1.0, rho=1.0)
    other = stso.GaussianActuation(stso.Grid1D(9), 2)
    with pytest.raises(ValueError, match="force shape"):
        stso.Problem(spde, other, stso.MLP(2), cost, horizon=1.0, rho=1.0)
    with pytest.raises(ValueError, match="n_actuators"):
        stso.GaussianActuation(grid, 0)
    with pytest.raises(ValueError, match="width"):
        stso.GaussianActuation(grid, 2, width=0.0)
    with pytest.raises(ValueError, match="region"):
        stso.region_tracking_cost(grid, [((0.42, 0.43), 1.0)], kappa=1.0)
    # same shape, another side or boundary: regions and footprints in the wrong coordinates
    for kind, other_grid in (
        ("actuation", stso.Grid1D(8, 2.0)),
        ("cost", stso.Grid1D(8, 1.0, "neumann")),
    ):
        other_actuation = (
            stso.GaussianActuation(other_grid, 2) if kind == "actuation" else actuation
        )
        other_cost = stso.region_tracking_cost(other_grid, [((0.2, 0.4), 1.0)], kappa=1.0)
        other_cost = other_cost if kind == "cost" else cost
        with pytest.raises(ValueError, match=rf"{kind} is on Grid\(shape=\(8,\).*the SPDE on"):
            stso.Problem(spde, other_actuation, stso.MLP(2), other_cost, horizon=1.0, rho=1.0)
    # the same grid up to the rounding of its side (3 * 0.1 against 0.3) is the same grid
    ulp = stso.GaussianActuation(stso.Grid1D(8, 3 * 0.1), 2)
    stso.Problem(
        stso.HeatEquation(stso.Grid1D(8, 0.3), 0.1),
        ulp,
        stso.MLP(2),
        stso.region_tracking_cost(stso.Grid1D(8, 0.3), [((0.06, 0.12), 1.0)], kappa=1.0),
        horizon=1.0,
        rho=1.0,
    )
    # weights or a target that broadcast to another shape than the state's (1, 8): a (8, 1)
    # weight would sum an 8 x 8 square, eight times the cost
    for label, target, weight in (("weight", 0.0, np.ones((8, 1))), ("target", np.ones(7), 1.0)):
        with pytest.raises(ValueError, match=rf"cost {label} has shape .* state's shape \(1, 8\)"):
            stso.Problem(
                spde,
                actuation,
                stso.MLP(2),
                stso.TrackingCost(grid, target, weight),
                horizon=1.0,
                rho=1.0,
            )
    field = stso.TrackingCost(grid, 0.0, np.ones(8))  # the grid's shape broadcasts: taken
    stso.Problem(spde, actuation, stso.MLP(2), field, horizon=1.0, rho=1.0)
    extra = stso.TrackingCost(grid, 0.0, np.ones((1, 1, 8)))  # a leading 1 more: the same sum
    stso.Problem(spde, actuation, stso.MLP(2), extra, horizon=1.0, rho=1.0)

    class PerStep(stso.TrackingCost):  # a subclass reads its arrays its own way: not checked
        def running(self, t, x):
            step = jnp.asarray(t / 0.1, jnp.int32)
            return jnp.sum(self.weight * (x - self.target[step]) ** 2) * self.grid.dV

    ramp = PerStep(grid, np.zeros((11, 1, 8)), 1.0)
    stso.Problem(spde, actuation, stso.MLP(2), ramp, horizon=1.0, rho=1.0)
    plate = stso.Grid((6, 6), (1.0, 1.0))
    pair = r"one \(low, high\) pair per axis, \(\(x0, x1\), \(y0, y1\)\) on this 2D grid"
    for box in ((0.0, 1.0), (0.0, 1.0, 0.0, 1.0), ((0.0, 1.0),)):  # a 1D box, flat, one axis
        with pytest.raises(ValueError, match=pair):
            stso.region_tracking_cost(plate, [(box, 0.0)], kappa=1.0)


class _FlatStep(stso.HeatEquation):
    """A step of one's own that drops the channel axis: (8,) for a state (1, 8)."""

    def step(self, x, t, impulse):
        return super().step(x, t, impulse)[0]


class _HalfStep(stso.HeatEquation):
    def step(self, x, t, impulse):
        return super().step(x, t, impulse).astype(jnp.float16)


class _PairStep(stso.HeatEquation):
    def step(self, x, t, impulse):
        y = super().step(x, t, impulse)
        return y, y


def test_an_spde_whose_step_returns_another_shape_is_refused_by_the_problem(pieces, no_compilation):
    grid, _, actuation, cost, _, _ = pieces
    with pytest.raises(
        ValueError, match=r"_FlatStep.step\(x, t, impulse\) must have shape \(1, 8\)"
    ):
        stso.Problem(_FlatStep(grid, 0.1), actuation, stso.MLP(2), cost, horizon=1.0, rho=1.0)
    with pytest.raises(ValueError, match="_PairStep.step.* must return one array"):
        stso.Problem(_PairStep(grid, 0.1), actuation, stso.MLP(2), cost, horizon=1.0, rho=1.0)
    with pytest.raises(ValueError, match="_HalfStep.step.* must return the state's dtype float32"):
        stso.Problem(_HalfStep(grid, 0.1), actuation, stso.MLP(2), cost, horizon=1.0, rho=1.0)


def test_bad_run_inputs(pieces, no_compilation):
    *_, problem, optimizer = pieces
    for bad in (0, -3, 2.5):
        with pytest.raises(ValueError, match="n_rollouts"):
            stso.make_update(problem, optimizer, n_rollouts=bad)
    with pytest.raises(ValueError, match="estimator"):
        stso.make_update(problem, optimizer, n_rollouts=4, estimator="ppo")
    with pytest.raises(ValueError, match="devices"):
        stso.make_update(problem, optimizer, n_rollouts=4, devices=len(jax.devices()) + 1)


def test_bad_train_arguments_name_themselves(no_compilation):
    """stso.train's own arguments: a bare TypeError, dataclasses' 'asdict() should be called
    on dataclass instances', and a callback that failed 4 s later, before."""
    cases = [
        ({"out": 5}, "out must be a path"),
        ({"config": "x"}, "config must be a stso_jax.TrainConfig or None, got str"),
        ({"callback": 5}, "callback must be callable or None"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            stso.train("heat1d", progress=False, **kwargs)


def test_a_problem_field_given_with_a_problem_object_says_it_has_no_config(
    pieces, tmp_path, no_compilation
):
    problem = pieces[4]
    with pytest.raises(ValueError, match="'kappa': a Problem object has no problem config"):
        stso.train(problem, out=tmp_path / "run", kappa=3.0)
    with pytest.raises(ValueError, match=r"'iteratons' \(did you mean 'iterations'\?\)"):
        stso.train(problem, out=tmp_path / "run", iteratons=3)
    assert not (tmp_path / "run").exists()


def test_a_first_design_its_own_actuation_refuses_is_refused_before_training(pieces, tmp_path):
    """An ``init_params`` out of its ``check_params`` range (here a negative width, which the
    Gaussian's square hides from the rollout) is refused when the run starts, as the held-out
    evaluation would refuse the design after training."""
    problem = pieces[4]

    class Negative(stso.GaussianActuation):
        def init_params(self, key):
            params = super().init_params(key)
            return {**params, "width": -params["width"]}

    actuation = Negative(problem.grid, problem.actuation.n_actuators, width=problem.actuation.width)
    bad = stso.Problem(
        problem.spde,
        actuation,
        problem.policy,
        problem.cost,
        horizon=problem.horizon,
        rho=problem.rho,
        name="negative",
    )
    with pytest.raises(ValueError, match=r"actuators.width must be > 0"):
        stso.train(bad, out=tmp_path / "run", iterations=2, rollouts=4, progress=False)
    assert not (tmp_path / "run").exists()


def test_batch_rollout_refuses_a_save_every_that_does_not_divide_the_steps(pieces, no_compilation):
    *_, problem, _ = pieces  # 10 steps
    design = problem.init_design(jax.random.key(0))
    options = stso.RolloutOptions(save_every=7)
    with pytest.raises(ValueError, match="save_every must divide n_steps=10, got 7"):
        stso.batch_rollout(problem, design, jax.random.key(1), 4, options=options)


def test_batch_rollout_refuses_a_concrete_design_its_problem_refuses(pieces, no_compilation):
    """A negative width gave NaN states and an off-grid position simulated without a word;
    inside jit the design is traced and not checked (evaluate and training check it)."""
    *_, problem, _ = pieces
    design = problem.init_design(jax.random.key(0))
    actuators = design["actuators"]
    for bad, match in (
        ({**actuators, "width": -actuators["width"]}, "width must be > 0"),
        ({**actuators, "position": actuators["position"] + 5.0}, "position must lie"),
    ):
        with pytest.raises(ValueError, match=match):
            stso.batch_rollout(problem, {**design, "actuators": bad}, jax.random.key(1), 2)


def test_an_actuator_parameter_declared_or_returned_only_once_is_refused(pieces):
    grid, spde, _, cost, problem, _ = pieces

    class Undeclared(stso.GaussianActuation):
        def init_params(self, key):
            return {**super().init_params(key), "gain": jnp.ones(self.n_actuators)}

    with pytest.raises(ValueError, match=r"Undeclared.init_params returns \['gain', 'position', "):
        stso.Problem(spde, Undeclared(grid, 2), problem.policy, cost, horizon=0.1, rho=1.0)


def test_bad_designs(pieces, no_compilation):
    *_, problem, _ = pieces
    good = {"position": jnp.array([[0.5], [0.6]]), "width": jnp.array([0.1, 0.1])}
    with pytest.raises(ValueError, match="position must lie"):
        problem.actuation.check_params({**good, "position": jnp.array([[0.5], [1.5]])})
    with pytest.raises(ValueError, match="width must be > 0"):
        problem.actuation.check_params({**good, "width": jnp.array([0.1, -0.1])})
    with pytest.raises(ValueError, match="policy"):
        problem.check_design({"policy": {"params": {}}, "actuators": good})
    # a design of the problem on another grid: the layer that differs, both shapes
    policy = problem.init_design(jax.random.key(0))["policy"]
    kernel = policy["params"]["Dense_0"]["kernel"]
    wider = {"params": {**policy["params"], "Dense_0": {**policy["params"]["Dense_0"]}}}
    wider["params"]["Dense_0"]["kernel"] = jnp.zeros((kernel.shape[0] * 2, kernel.shape[1]))
    shapes = (
        rf"params/Dense_0/kernel is \({kernel.shape[0] * 2}, {kernel.shape[1]}\) in the design, "
        rf"\({kernel.shape[0]}, {kernel.shape[1]}\) in the policy"
    )
    with pytest.raises(ValueError, match=shapes):
        problem.check_design({"policy": wider, "actuators": good})


def test_a_single_channel_cost_of_a_state_with_two_channels_is_refused(no_compilation):
    grid = stso.Grid1D(8)
    beam = stso.EulerBernoulliBeam(grid, 0.01)  # state: displacement and velocity
    actuation = stso.GaussianActuation(grid, 1)
    single = stso.region_tracking_cost(grid, [((0.2, 0.8), 0.5)], kappa=1.0)
    with pytest.raises(ValueError, match=r"would track all 2 channels.*n_channels=2"):
        stso.Problem(beam, actuation, stso.MLP(1), single, horizon=0.02, rho=1.0)
    displacement = stso.region_tracking_cost(
        grid, [((0.2, 0.8), 0.5)], kappa=1.0, n_channels=2, channel=0
    )
    problem = stso.Problem(beam, actuation, stso.MLP(1), displacement, horizon=0.02, rho=1.0)
    assert problem.cost.weight.shape == (2, 8)


def test_a_factory_without_an_annotation_and_an_operator_on_a_whole_state_say_what_to_do():
    from stso_jax.problems.registry import entry_from_factory

    def build(config):
        return None

    with pytest.raises(ValueError, match="parameter 'config' has no annotation; annotate it"):
        entry_from_factory(build, name="lab")

    def undocumented(config: stso.config.TrainConfig):
        return None

    # without a docstring of its own, a factory is described by its module's first line
    described = entry_from_factory(undocumented, name="lab").description
    assert described == __doc__.splitlines()[0]

    def runs_on(config: stso.config.TrainConfig):
        """A 3D reaction-diffusion on a box, periodic in x,
        Dirichlet in y. More detail follows.

        And a second paragraph."""

    # a first sentence that runs on into the next line is joined, not cut at the line's end
    described = entry_from_factory(runs_on, name="lab").description
    assert described == "A 3D reaction-diffusion on a box, periodic in x, Dirichlet in y."
    grid = stso.Grid1D(8)
    with pytest.raises(ValueError, match=r"pass one channel, x\[0\], .* with \[None\]"):
        stso.laplacian(jnp.zeros((1, 8)), grid)


def test_an_actuator_channel_of_the_state_says_what_the_index_counts(no_compilation):
    grid = stso.Grid1D(8)
    with pytest.raises(ValueError, match=r"must be in \[0, 0\], got 1: it counts the force"):
        stso.GaussianActuation(grid, 1, channel=1)


def test_one_field_given_twice_from_python_is_refused(pieces, no_compilation):
    """Two spellings of one field in one call: either would win over the other silently."""
    from stso_jax.training.run_config import RunConfig

    *_, problem, _ = pieces
    with pytest.raises(ValueError, match=r"seed is given twice \(as seed, train.seed\)"):
        stso.train(problem, seed=1, **{"train.seed": 2}, progress=False)
    default = RunConfig.default("heat1d")
    with pytest.raises(ValueError, match="optimizer.policy_lr is given twice"):
        default.with_overrides({"policy_lr": 1e-3, "optimizer.policy_lr": 2e-3})
    with pytest.raises(ValueError, match="kappa is given twice"):
        default.with_overrides({"kappa": 1.0, "problem.kappa": 2.0})
    assert default.with_overrides({"train.seed": 3, "kappa": 2.0}).train.seed == 3
