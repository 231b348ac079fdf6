"""A new learnable actuator parameter takes one file: this one. ``AmplitudeGaussian`` gives each
Gaussian footprint a learned strength ``a_i`` (``m_i = a_i exp(-|x - x_i|^2 / 2 s_i^2)``); it
declares the parameter, initialises it and uses it, and nothing else in the library changes:
the optimiser learns it, ``metrics.csv`` gets its columns, the evaluation and ``summary.json``
carry it, and a checkpoint restores it."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso


class AmplitudeGaussian(stso.GaussianActuation):
    """Gaussian footprints with a learned amplitude per actuator (starting at 1)."""

    def parameters(self):
        return {**super().parameters(), "amplitude": stso.ActuatorParameter(learning_rate=0.05)}

    def init_params(self, key):
        params = super().init_params(key)
        return {**params, "amplitude": jnp.ones((self.n_actuators,), params["width"].dtype)}

    def footprints(self, params):
        amplitude = params["amplitude"].reshape((self.n_actuators,) + (1,) * self.grid.ndim)
        return amplitude * super().footprints(params)


def problem():
    grid = stso.Grid1D(12, 1.0, "dirichlet")
    spde = stso.HeatEquation(grid, 0.1, diffusivity=0.5)
    actuation = AmplitudeGaussian(grid, 2, gain=3.0, width=0.1)
    cost = stso.region_tracking_cost(grid, [((0.2, 0.4), 1.0)], kappa=20.0)
    return stso.Problem(spde, actuation, stso.MLP(2, hidden=(8,)), cost, horizon=0.5, rho=1.0)


@pytest.mark.slow
def test_a_new_actuator_parameter_is_learned_recorded_evaluated_and_restored(tmp_path):
    out = tmp_path / "run"
    options = dict(iterations=6, rollouts=8, devices=1, eval_rollouts=8, checkpoint_every=3)
    result = stso.train(problem(), out=out, progress=False, **options)
    assert result.status == "completed"
    amplitude = np.asarray(result.design["actuators"]["amplitude"])
    assert amplitude.shape == (2,) and not np.allclose(amplitude, 1.0)  # it was learned
    history = result.history
    assert history["amplitude_0"][0] == 1.0 and history["amplitude_1"][-1] != 1.0
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"amplitude_0", "amplitude_1", "position_0", "width_1"} <= set(header)
    summary = json.loads((out / "summary.json").read_text())
    np.testing.assert_allclose(summary["actuator_amplitude"], amplitude, rtol=1e-6)
    evaluation = stso.Evaluation.load(out / "evaluation.npz")
    np.testing.assert_allclose(evaluation.actuators["amplitude"], amplitude, rtol=1e-6)
    restored = stso.load_run(out, problem=problem())
    np.testing.assert_array_equal(restored.design["actuators"]["amplitude"], amplitude)
    # its learning rate is an optimiser setting by name, 0 freezes it
    frozen = stso.train(
        problem(), progress=False, **options, **{"optimizer.learning_rates": {"amplitude": 0.0}}
    )
    np.testing.assert_array_equal(frozen.design["actuators"]["amplitude"], [1.0, 1.0])
    assert jax.tree.structure(frozen.design) == jax.tree.structure(result.design)


def test_a_learning_rate_for_a_parameter_the_actuation_has_not_is_refused():
    """A misspelt name would leave the parameter at its default rate without a word."""
    grid = stso.Grid1D(12, 1.0, "dirichlet")
    actuation = AmplitudeGaussian(grid, 2, gain=3.0, width=0.1)
    for rates, message in (
        ({"amplitud": 0.1}, r"'amplitud' \(did you mean 'amplitude'\?\).* those are: amplitude"),
        ({"position": 0.1}, "whose rate is position_lr"),
    ):
        config = stso.OptimizerConfig(learning_rates=rates)
        with pytest.raises(ValueError, match=message):
            stso.make_optimizer(grid, config, actuation=actuation)

    class Misnamed(AmplitudeGaussian):
        def parameters(self):
            return {**super().parameters(), "amplitude": stso.ActuatorParameter("amp_lr")}

    with pytest.raises(ValueError, match="'amp_lr', which is no learning-rate field"):
        stso.make_optimizer(grid, actuation=Misnamed(grid, 2, width=0.1))

    class NotARate(AmplitudeGaussian):
        def parameters(self):
            return {**super().parameters(), "amplitude": stso.ActuatorParameter("snap")}

    with pytest.raises(ValueError, match="'snap', which is no learning-rate field"):
        stso.make_optimizer(grid, actuation=NotARate(grid, 2, width=0.1))
    plain = stso.OptimizerConfig(learning_rates={"amplitude": 0.1})
    with pytest.raises(ValueError, match="those are: none"):
        stso.make_optimizer(grid, plain, actuation=stso.GaussianActuation(grid, 2, width=0.1))
    stso.make_optimizer(grid, plain, actuation=actuation)


def test_another_declared_rate_or_constraint_is_another_problem_for_a_resume():
    """How a parameter is learned is part of the run: an edited default rate would make a
    resumed run another one (the probe, which rolls the problem out, cannot see it)."""
    from stso_jax.training.fingerprint import check_fingerprint, fingerprint
    from stso_jax.training.run_config import RunConfig

    class Faster(AmplitudeGaussian):
        def parameters(self):
            return {**super().parameters(), "amplitude": stso.ActuatorParameter(0.5)}

    base = problem()
    stored = RunConfig(None, None, stso.TrainConfig(), fingerprint=fingerprint(base))
    assert stored.fingerprint["actuator_parameters"]["amplitude"] == [0.05, None]
    assert check_fingerprint(stored, fingerprint(problem()), "resume", base) == stored.fingerprint
    actuation = Faster(base.grid, 2, gain=3.0, width=0.1)
    faster = stso.Problem(base.spde, actuation, base.policy, base.cost, horizon=0.5, rho=1.0)
    with pytest.raises(ValueError, match=r"cannot resume this run: .*actuator_parameters"):
        check_fingerprint(stored, fingerprint(faster), "resume", faster)
    # a rate does not change how the trained design scores: it is evaluated as it is
    assert check_fingerprint(stored, fingerprint(faster), "evaluate", faster) == stored.fingerprint
    # a parameter fewer is another design too (not one version's entries against another's)
    fewer = stso.Problem(
        base.spde,
        stso.GaussianActuation(base.grid, 2, gain=3.0, width=0.1),
        base.policy,
        base.cost,
        horizon=0.5,
        rho=1.0,
    )
    with pytest.raises(ValueError, match=r"cannot evaluate this run: .*actuator_parameters"):
        check_fingerprint(stored, fingerprint(fewer), "evaluate", fewer)
