"""The discrete Girsanov identity (DESIGN.md §2) under a nonzero *feedback* policy.

Along a controlled path, exp(-sqrt(rho) N - rho/2 P) is exactly the density of the uncontrolled
chain over the controlled one, so for any f:
    E_ctrl[ratio] = 1   and   E_ctrl[ratio f(X_T)] = E_unc[f(X_T)].
Checked within 4 Monte Carlo standard errors, and shown to have power: dropping the energy
term (a wrong density) fails the same check.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_heat_problem

import stso_jax as stso

N_PATHS = 20000


def _simulate(problem, design, key, controlled):
    def one(k):
        traj = stso.rollout(
            problem,
            design,
            k,
            options=stso.RolloutOptions(save_every=problem.n_steps, controlled=controlled),
        )
        return traj.noise_term, traj.energy_term, traj.states[-1, 0]

    return jax.jit(jax.vmap(one))(jax.random.split(key, N_PATHS))


@pytest.mark.slow
def test_discrete_girsanov_identity_with_a_feedback_policy():
    with jax.enable_x64(True):
        rho = 2.0
        problem = small_heat_problem(n_points=12, dt=0.05, horizon=0.5, rho=rho, gain=12.0)
        design = problem.init_design(jax.random.key(0))
        # a policy that genuinely feeds back: control varies with the state along a path
        traj = stso.rollout(problem, design, jax.random.key(9))
        assert float(jnp.std(traj.controls[:, 0])) > 0.05

        noise, energy, final = _simulate(problem, design, jax.random.key(1), controlled=True)
        _, _, final_free = _simulate(problem, design, jax.random.key(2), controlled=False)
        noise, energy = np.asarray(noise), np.asarray(energy)
        ratio = np.exp(-np.sqrt(rho) * noise - 0.5 * rho * energy)
        assert 0.05 < energy.mean() * rho < 2.0  # control is felt, weights stay estimable

        def within(samples, value, other=None):
            se = samples.std() / np.sqrt(samples.size)
            if other is not None:
                se = np.hypot(se, other.std() / np.sqrt(other.size))
            return abs(samples.mean() - value) < 4 * se

        assert within(ratio, 1.0)
        f = np.asarray(final).sum(axis=1) * problem.grid.dV  # integral of h(T)
        f_free = np.asarray(final_free).sum(axis=1) * problem.grid.dV
        assert abs(f.mean() - f_free.mean()) > 8 * f.std() / np.sqrt(N_PATHS)  # control moves f
        assert within(ratio * f, f_free.mean(), other=f_free)

        wrong = np.exp(-np.sqrt(rho) * noise)  # without the -rho/2 P term
        assert not within(wrong, 1.0)


def periodic_problem(scheme, rho):
    """Allen–Cahn on a periodic 10-node ring (a nonlinear F, so the chain is not Gaussian), the
    spectral semi-implicit solve or an exponential scheme, two Gaussian actuators whose
    footprints wrap, a feedback MLP."""
    grid = stso.Grid1D(10, 1.0, "periodic")
    spde = stso.SemilinearSPDE(
        grid,
        0.05,
        linear=lambda x: (0.05 * stso.laplacian(x[0], grid) + x[0])[None],
        nonlinear=lambda t, x: -(x**3),
        initial_state=lambda key: jnp.zeros((1, 10)),
        scheme=scheme,
        solver="spectral",
    )
    cost = stso.region_tracking_cost(grid, [((0.0, 0.3), 1.0)], kappa=10.0)
    actuation = stso.GaussianActuation(grid, 2, gain=4.0, width=0.15, init_low=0.0, init_high=0.1)
    policy = stso.MLP(2, hidden=(8, 8))
    return stso.Problem(spde, actuation, policy, cost, horizon=0.5, rho=rho, name="ring")


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["semi_implicit", "etd1", "etdrk2"])
def test_discrete_girsanov_identity_on_a_periodic_grid(scheme):
    """The same identity and power check on a periodic grid: the spectral solve and the
    exponential steps keep the impulse-to-state map affine and injective, so the density is
    still exp(-sqrt(rho) N - rho/2 P) (4 Monte Carlo standard errors, 20000 paths). Slow
    (~5 s each): two batches of 20000 rollouts, as the test above."""
    with jax.enable_x64(True):
        rho = 2.0
        problem = periodic_problem(scheme, rho)
        solver = problem.spde.implicit_solve or problem.spde.exponential_propagator
        assert "Spectral" in type(solver).__name__
        design = problem.init_design(jax.random.key(0))
        # an actuator near x = 0 whose footprint reaches across to x = L - dx
        m = problem.actuation.footprints(design["actuators"])
        assert float(jnp.max(m[:, -1])) > 0.1
        traj = stso.rollout(problem, design, jax.random.key(9))
        assert float(jnp.std(traj.controls[:, 0])) > 0.05

        noise, energy, final = _simulate(problem, design, jax.random.key(1), controlled=True)
        _, _, final_free = _simulate(problem, design, jax.random.key(2), controlled=False)
        noise, energy = np.asarray(noise), np.asarray(energy)
        ratio = np.exp(-np.sqrt(rho) * noise - 0.5 * rho * energy)
        assert 0.05 < energy.mean() * rho < 2.0

        def within(samples, value, other=None):
            se = samples.std() / np.sqrt(samples.size)
            if other is not None:
                se = np.hypot(se, other.std() / np.sqrt(other.size))
            return abs(samples.mean() - value) < 4 * se

        assert within(ratio, 1.0)
        f = np.asarray(final).sum(axis=1) * problem.grid.dV
        f_free = np.asarray(final_free).sum(axis=1) * problem.grid.dV
        assert abs(f.mean() - f_free.mean()) > 8 * f.std() / np.sqrt(N_PATHS)
        assert within(ratio * f, f_free.mean(), other=f_free)
        assert not within(np.exp(-np.sqrt(rho) * noise), 1.0)  # a wrong density fails
