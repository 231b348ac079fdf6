"""Q-Wiener noise (stso_jax/coloured_noise.py): its covariance against the stated spectrum, and
the discrete Girsanov identity with the Cameron–Martin terms of Q, with a power check.

With impulse dt Phi + rho^{-1/2} Q^{1/2} dW, the density of the uncontrolled chain over the
controlled one along a controlled path is exp(-sqrt(rho) N - rho/2 P) with
N = sum_n <Q^{-1/2} Phi_n, dW_n> dV and P = sum_n |Q^{-1/2} Phi_n|^2 dV dt, so
E_ctrl[ratio] = 1 and E_ctrl[ratio f(X_T)] = E_unc[f(X_T)]; the white-noise terms
<Phi, dW> dV and |Phi|^2 dV dt with coloured noise are a wrong density, which must fail.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_heat_problem, with_coloured_noise

import stso_jax as stso
from stso_jax import rollouts
from stso_jax.coloured_noise import (
    QWienerNoise,
    SpectralCovariance,
    noise_model,
    power_law_eigenvalues,
)
from stso_jax.problems.common import NoiseFields
from stso_jax.transforms import SpectralBasis, transform_matrix

GRIDS = [
    stso.Grid1D(8, 1.0, "dirichlet"),
    stso.Grid1D(8, 2.0, "periodic"),
    stso.Grid2D(4, 3, 1.0, 0.5, ("periodic", "neumann")),
]


@pytest.mark.parametrize("grid", GRIDS, ids=["dirichlet", "periodic", "periodic-neumann"])
def test_the_covariance_matrix_is_the_basis_times_the_eigenvalues(grid):
    """Q = B diag(q) B^T, with B the closed-form transform matrices (Kronecker product over
    axes, in the basis's coefficient order), to float64 round-off."""
    q = power_law_eigenvalues(grid, 1.5)
    covariance = SpectralCovariance(grid, q)
    basis = SpectralBasis(grid)
    # column p of B: the field whose coefficients are the unit vector e_p
    columns = []
    for p in range(grid.size):
        unit = np.zeros(basis.shape)
        unit.flat[p] = 1.0
        with jax.enable_x64(True):
            columns.append(np.asarray(basis.inverse(jnp.asarray(unit))).reshape(-1))
    b = np.stack(columns, axis=1)
    np.testing.assert_allclose(b.T @ b, np.eye(grid.size), atol=1e-12)
    np.testing.assert_allclose(covariance.matrix(), b @ np.diag(q.reshape(-1)) @ b.T, atol=1e-12)
    if grid.ndim == 1:  # and B is the closed-form matrix M of forward(x) = x @ M = M^T x
        np.testing.assert_allclose(b, transform_matrix(grid.size, grid.boundary), atol=1e-12)


def test_power_law_eigenvalues_follow_the_laplacian():
    """q_k = (1 + lambda_k / lambda_1)^(-alpha) with lambda_k = -(Laplacian symbol): 1 on the
    periodic zero mode, 2^-alpha on the first nonzero mode, decreasing in lambda; alpha = 0 is
    white noise."""
    grid = stso.Grid1D(16, 3.0, "periodic")
    lam = -SpectralBasis(grid).laplacian_symbol()
    q = power_law_eigenvalues(grid, 2.0)
    order = np.argsort(lam)
    assert q[order[0]] == 1.0 and lam[order[0]] == pytest.approx(0.0, abs=1e-9)
    assert q[order[1]] == pytest.approx(0.25)
    assert np.all(np.diff(q[order]) <= 1e-15)
    np.testing.assert_allclose(power_law_eigenvalues(grid, 0.0), 1.0)
    dirichlet = stso.Grid1D(10, 1.0)
    assert power_law_eigenvalues(dirichlet, 1.0).max() == pytest.approx(0.5)


@pytest.mark.parametrize("grid", GRIDS, ids=["dirichlet", "periodic", "periodic-neumann"])
def test_one_step_of_coloured_noise_has_the_covariance_dt_over_dv_q(grid):
    """One explicit step of u_t = 0 from 0 under stso.integrate is rho^{-1/2} Q^{1/2} dW, of
    covariance (dt / (rho dV)) Q. Empirical covariance of M = 40000 steps against it, entry by
    entry: the estimator of C_ij has standard error sqrt((C_ii C_jj + C_ij^2) / M), and every
    entry must be within 5 of them (at most 144 entries, a 5-sigma miss has probability below
    1e-4). The variance profile has power: white noise (q = 1) is off by more than 10 standard
    errors on the diagonal."""
    with jax.enable_x64(True):
        dt, rho, m = 0.05, 4.0, 40000
        spde = stso.SemilinearSPDE(
            grid,
            dt,
            linear=lambda x: 0.0 * x,
            initial_state=lambda key: jnp.zeros((1, *grid.shape)),
            scheme="explicit",
        ).with_noise_covariance(SpectralCovariance.power_law(grid, 1.5))
        x0 = jnp.zeros(spde.state_shape)

        def one(key):
            return stso.integrate(spde, x0, 1, key=key, rho=rho)[-1].reshape(-1)

        samples = np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(0), m)))
        exact = dt / (rho * grid.dV) * spde.noise_covariance.matrix()
        empirical = samples.T @ samples / m  # mean zero by construction
        diag = np.diag(exact)
        se = np.sqrt((np.outer(diag, diag) + exact**2) / m)
        assert np.max(np.abs(empirical - exact) / se) < 5.0
        white = dt / (rho * grid.dV)
        assert np.max(np.abs(np.diag(empirical) - white) / np.diag(se)) > 10.0


@pytest.mark.slow
def test_in_modal_coordinates_unit_eigenvalues_give_the_white_noise_trajectory():
    """Where the rollout steps in the spectral basis, the coloured kick is sqrt(q) xi and the
    pairing q^{-1/2} Phi of the same white coefficients xi: with q = 1 the trajectory is the
    white-noise one, on the same noise, up to float32 rounding (XLA fuses the products by 1
    differently)."""
    grid = stso.Grid1D(16, 1.0, "periodic")
    spde = stso.HeatEquation(grid, 0.05, diffusivity=0.05, solver="spectral")
    actuation = stso.GaussianActuation(grid, 2, gain=3.0, width=0.1, init_low=0.0, init_high=1.0)
    cost = stso.region_tracking_cost(grid, [((0.2, 0.5), 1.0)], kappa=10.0)
    white = stso.Problem(spde, actuation, stso.MLP(2, hidden=(8,)), cost, horizon=0.5, rho=2.0)
    unit = spde.with_noise_covariance(SpectralCovariance(grid, np.ones(16)))
    coloured = stso.Problem(unit, actuation, white.policy, cost, horizon=0.5, rho=2.0)
    assert rollouts.state_coordinates(coloured).modal
    design = white.init_design(jax.random.key(0))
    a, b = (
        stso.rollout(p, design, jax.random.key(3), options=stso.RolloutOptions(save_every=5))
        for p in (white, coloured)
    )
    for name in ("state_cost", "noise_term", "energy_term", "controls", "states"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_a_separable_modal_solver_falls_back_to_state_coordinates_under_coloured_noise():
    """The separable eigen-solve's basis is not the covariance's: rollouts then step in the
    state, where the covariance is applied by its own transforms."""
    grid = stso.Grid2D(6, 5)
    spde = stso.HeatEquation(grid, 0.05, solver="separable")
    cost = stso.region_tracking_cost(grid, [(((0.2, 0.5), (0.2, 0.5)), 1.0)], kappa=1.0)
    actuation = stso.GaussianActuation(grid, 1, width=0.2)
    problem = stso.Problem(spde, actuation, stso.MLP(1, hidden=()), cost, horizon=0.1, rho=1.0)
    assert rollouts.state_coordinates(problem).modal
    coloured = stso.Problem(
        spde.with_noise_covariance(SpectralCovariance.power_law(grid, 1.0)),
        actuation,
        problem.policy,
        cost,
        horizon=0.1,
        rho=1.0,
    )
    assert not rollouts.state_coordinates(coloured).modal


def test_bad_covariances_are_refused_naming_the_argument():
    grid = stso.Grid1D(8)
    with pytest.raises(ValueError, match="eigenvalues must have shape"):
        SpectralCovariance(grid, np.ones(7))
    with pytest.raises(ValueError, match="eigenvalues must be finite and > 0"):
        SpectralCovariance(grid, np.r_[np.ones(7), 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the message, not NumPy's all-NaN warning first
        with pytest.raises(ValueError, match="got nan at 8 of 8 modes"):
            SpectralCovariance(grid, np.full(8, np.nan))
    # eigenvalues laid out as the field: the message names the permutation to use
    box = stso.Grid3D(5, 4, 3, 1.0, 1.0, 1.0, ("periodic", "dirichlet", "neumann"))
    with pytest.raises(ValueError, match=r"got \(5, 4, 3\): .*to_coefficient_layout"):
        SpectralCovariance(box, np.ones((5, 4, 3)))
    with pytest.raises(ValueError, match="alpha must be"):
        SpectralCovariance.power_law(grid, -1.0)
    spde = stso.HeatEquation(grid, 0.01)
    with pytest.raises(ValueError, match="covariance must be on the SPDE's grid"):
        spde.with_noise_covariance(SpectralCovariance.power_law(stso.Grid1D(9), 1.0))
    with pytest.raises(ValueError, match="covariance must be a stso_jax.SpectralCovariance"):
        spde.with_noise_covariance(np.eye(8))
    with pytest.raises(ValueError, match="noise_alpha must be"):
        NoiseFields(noise_alpha=-0.5)
    assert spde.with_noise_covariance(None).noise_covariance is None
    assert spde.noise_covariance is None  # with_noise_covariance returns a copy


# -- the discrete Girsanov identity under coloured noise ---------------------------------------

N_PATHS = 20000


def _simulate(problem, design, key, controlled):
    """Per path: N, P, and the statistic F: the time sums of the coefficients of the four lowest
    modes of the grid's transform basis, ``sum_n B^T X_n`` over steps 1..K."""
    basis = SpectralBasis(problem.grid)

    def one(k):
        options = stso.RolloutOptions(controlled=controlled, save_every=1)
        traj = stso.rollout(problem, design, k, options=options)
        coefficients = basis.forward(traj.states[1:, 0]).reshape(problem.n_steps, -1)
        return traj.noise_term, traj.energy_term, coefficients[:, :4].sum(axis=0)

    return jax.jit(jax.vmap(one))(jax.random.split(key, N_PATHS))


class _WhitePairing(QWienerNoise):
    """Coloured kick, white-noise N and P (<Phi, dW> dV, |Phi|^2 dV dt): a wrong density."""

    def cameron_martin(self, phi):
        return phi if self.modal else self.covariance.basis.forward(phi)


def _coloured(problem, alpha):
    return with_coloured_noise(problem, alpha)


def _ring(rho):
    """Allen–Cahn on a periodic 10-node ring (a nonlinear F), the spectral semi-implicit solve,
    two Gaussian actuators whose footprints wrap."""
    grid = stso.Grid1D(10, 1.0, "periodic")
    spde = stso.SemilinearSPDE(
        grid,
        0.05,
        linear=lambda x: (0.05 * stso.laplacian(x[0], grid) + x[0])[None],
        nonlinear=lambda t, x: -(x**3),
        initial_state=lambda key: jnp.zeros((1, 10)),
        solver="spectral",
    )
    cost = stso.region_tracking_cost(grid, [((0.0, 0.3), 1.0)], kappa=10.0)
    actuation = stso.GaussianActuation(grid, 2, gain=6.0, width=0.15, init_low=0.0, init_high=0.1)
    return stso.Problem(spde, actuation, stso.MLP(2, hidden=(8, 8)), cost, horizon=0.5, rho=rho)


def _modal_ring(rho):
    """The heat equation on a periodic ring with the spectral solve: modal rollouts, where the
    coloured noise is a pointwise product."""
    grid = stso.Grid1D(12, 1.0, "periodic")
    spde = stso.HeatEquation(grid, 0.05, diffusivity=0.05, solver="spectral")
    cost = stso.region_tracking_cost(grid, [((0.0, 0.3), 1.0)], kappa=10.0)
    actuation = stso.GaussianActuation(grid, 2, gain=4.0, width=0.15, init_low=0.0, init_high=0.1)
    return stso.Problem(spde, actuation, stso.MLP(2, hidden=(8, 8)), cost, horizon=0.5, rho=rho)


CASES = {
    "dirichlet-dense": lambda rho: small_heat_problem(
        n_points=12, dt=0.05, horizon=0.5, rho=rho, gain=6.0
    ),
    "periodic-allen-cahn": _ring,
    "periodic-modal": _modal_ring,
}


ALPHAS = {"dirichlet-dense": 1.0, "periodic-allen-cahn": 2.0, "periodic-modal": 2.0}


def _girsanov_check(case, monkeypatch):
    """The identities within 4 Monte Carlo standard errors: the weight's mean, and each of the
    four statistics of F (4.5 expected misses in 1e5 if the density is right). F is the
    power: the control moves it by > 8 standard errors, and the white-noise pairing on the same
    paths removes only a fraction sqrt(q_k) of the control's drift from mode k (q_k = 1/2 or
    1/4 on the first nonzero mode here), which leaves that mode's statistic 8 to 17 standard
    errors off (measured), far beyond the 4 the check allows."""
    rho = 2.0
    problem = _coloured(CASES[case](rho), alpha=ALPHAS[case])
    design = problem.init_design(jax.random.key(0))
    traj = stso.rollout(problem, design, jax.random.key(9))
    assert float(jnp.std(traj.controls[:, 0])) > 0.05  # a feedback policy
    assert rollouts.state_coordinates(problem).modal == (case == "periodic-modal")

    noise, energy, stats = _simulate(problem, design, jax.random.key(1), controlled=True)
    _, _, stats_free = _simulate(problem, design, jax.random.key(2), controlled=False)
    noise, energy = np.asarray(noise), np.asarray(energy)
    stats, stats_free = np.asarray(stats), np.asarray(stats_free)
    ratio = np.exp(-np.sqrt(rho) * noise - 0.5 * rho * energy)
    assert 0.05 < energy.mean() * rho < 12.0  # control is felt, weights stay estimable

    def z_scores(weights):
        """(weighted controlled mean - uncontrolled mean) / standard error, per statistic."""
        weighted = weights[:, None] * stats
        se = np.hypot(weighted.std(axis=0), stats_free.std(axis=0)) / np.sqrt(N_PATHS)
        return (weighted.mean(axis=0) - stats_free.mean(axis=0)) / se

    assert abs(ratio.mean() - 1.0) < 4 * ratio.std() / np.sqrt(N_PATHS)
    assert np.max(np.abs(z_scores(np.ones(N_PATHS)))) > 8  # the control moves F
    assert np.all(np.abs(z_scores(ratio)) < 4)

    # power: the same coloured paths weighed with the white-noise terms
    def white_pairing(spde, shape, *, modal):
        law = noise_model(spde, shape, modal=modal)
        return _WhitePairing(law.covariance, shape[0], modal=modal)

    monkeypatch.setattr(rollouts, "noise_model", white_pairing)
    noise_w, energy_w, stats_w = _simulate(problem, design, jax.random.key(1), controlled=True)
    np.testing.assert_array_equal(stats_w, stats)  # the same paths, other weights
    wrong = np.exp(-np.sqrt(rho) * np.asarray(noise_w) - 0.5 * rho * np.asarray(energy_w))
    assert np.max(np.abs(z_scores(wrong))) > 4


@pytest.mark.slow
def test_discrete_girsanov_identity_under_coloured_noise(monkeypatch):
    """Dirichlet heat, dense solve, state coordinates, alpha = 1, 20000 paths; the white-noise
    terms on the same paths fail."""
    with jax.enable_x64(True):
        _girsanov_check("dirichlet-dense", monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["periodic-allen-cahn", "periodic-modal"])
def test_discrete_girsanov_identity_under_coloured_noise_on_a_periodic_grid(case, monkeypatch):
    """The same on a periodic ring: Allen–Cahn with the spectral solve (state coordinates), and
    the heat equation in modal coordinates, alpha = 2. Three batches of 20000 rollouts each."""
    with jax.enable_x64(True):
        _girsanov_check(case, monkeypatch)
