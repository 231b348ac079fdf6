"""The exponential schemes ``"etd1"`` and ``"etdrk2"`` (stso_jax/spde/base.py).

Closed forms: with ``F = 0`` both are exact (a mode is multiplied by ``e^{h lambda}``); the
impulse enters through ``phi_1(hA)`` (checked against scipy's matrix exponential of the block
matrix that defines it); the observed orders in ``dt`` without noise are 1 and 2; stiff
equations (Kuramoto–Sivashinsky, Cahn–Hilliard) run at time steps far above the explicit limit.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import stso_jax as stso
from stso_jax.exponential import DensePropagator, SpectralPropagator, phi_functions
from stso_jax.operators import biharmonic, derivative, fourth_derivative


def test_phi_functions_equal_the_matrix_exponential_of_their_block_matrix():
    """[[z, 1, 0], [0, 0, 1], [0, 0, 0]] exponentiates to [[e^z, phi_1, phi_2], ...]; the series
    branch (|z| < 0.1) and the closed forms meet it to round-off on both sides of the switch."""
    z = np.array([-300.0, -20.0, -1.0, -0.1001, -0.0999, -1e-3, -1e-9, 0.0, 1e-6, 0.0999, 0.5, 3.0])
    got = phi_functions(z)
    for i, zi in enumerate(z):
        top = scipy.linalg.expm(np.array([[zi, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]))[0]
        for j, name in enumerate(("exp", "phi1", "phi2")):
            assert got[name][i] == pytest.approx(top[j], rel=1e-12, abs=1e-300), (name, zi)


def periodic_allen_cahn(n=32, dt=0.05, scheme="etd1", length=2 * np.pi, **kwargs):
    """u_t = 0.1 u_xx + u - u^3 on a periodic grid, from a smooth initial field."""
    grid = stso.Grid1D(n, length, "periodic")
    x0 = 0.6 * np.sin(2 * np.pi * grid.x / length) + 0.3 * np.cos(4 * np.pi * grid.x / length)
    return stso.SemilinearSPDE(
        grid,
        dt,
        linear=lambda x: (0.1 * stso.laplacian(x[0], grid) + x[0])[None],
        nonlinear=lambda t, x: -(x**3),
        initial_state=lambda key: jnp.asarray(x0)[None],
        scheme=scheme,
        **kwargs,
    )


@pytest.mark.parametrize("scheme", ["etd1", "etdrk2"])
def test_without_forcing_the_exponential_schemes_are_exact(scheme):
    with jax.enable_x64(True):
        grid = stso.Grid2D(8, 6, 2.0, 1.0, ("periodic", "neumann"))
        spde = stso.HeatEquation(grid, 0.05, diffusivity=0.3, scheme=scheme)
        assert isinstance(spde.exponential_propagator, SpectralPropagator)
        X, Y = grid.points[..., 0], grid.points[..., 1]
        mode = np.cos(2 * np.pi * X / 2.0) * np.cos(np.pi * Y / 1.0)
        hx, hy = grid.spacing
        lam = -0.3 * (
            (4 / hx**2) * np.sin(np.pi * hx / 2.0) ** 2 + (4 / hy**2) * np.sin(np.pi * hy / 2) ** 2
        )
        states = stso.integrate(spde, jnp.asarray(mode)[None], 10)
        expected = mode[None, None] * np.exp(0.05 * lam * np.arange(11))[:, None, None, None]
        np.testing.assert_allclose(states, expected, atol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["etd1", "etdrk2"])
@pytest.mark.parametrize("propagator", ["spectral", "dense"])
def test_the_impulse_enters_through_phi_1_of_the_linear_part(scheme, propagator):
    """step(x, t, impulse) - step(x, t, 0) = phi_1(hA) G impulse for any x: the map from the
    impulse to X_{n+1} is affine with an invertible, state-independent matrix (DESIGN.md §2)."""
    with jax.enable_x64(True):
        grid = stso.Grid1D(12, 3.0, "periodic")
        dt = 0.1
        if propagator == "spectral":
            linear = lambda x: (0.2 * stso.laplacian(x[0], grid) + 0.5 * x[0])[None]  # noqa: E731
        else:  # advection is not diagonal in a real basis: the dense propagator
            linear = lambda x: (0.2 * stso.laplacian(x[0], grid) - derivative(x[0], grid))[None]  # noqa: E731
        spde = stso.SemilinearSPDE(
            grid,
            dt,
            linear=linear,
            nonlinear=lambda t, x: jnp.sin(x) * (1 + t),
            initial_state=lambda key: jnp.zeros((1, 12)),
            scheme=scheme,
        )
        kind = SpectralPropagator if propagator == "spectral" else DensePropagator
        assert isinstance(spde.exponential_propagator, kind)
        rng = np.random.default_rng(0)
        x, impulse = (jnp.asarray(rng.normal(size=(1, 12))) for _ in range(2))
        a = stso.dense_matrix(linear, (1, 12))
        n = a.shape[0]
        block = np.zeros((2 * n, 2 * n))
        block[:n, :n], block[:n, n:] = dt * a, np.eye(n)
        phi1 = scipy.linalg.expm(block)[:n, n:]
        kick = spde.step(x, 0.3, impulse) - spde.step(x, 0.3, jnp.zeros_like(impulse))
        np.testing.assert_allclose(np.ravel(kick), phi1 @ np.ravel(impulse), atol=1e-12)
        if scheme == "etd1":  # and the deterministic part is e^{hA} x + h phi_1(hA) F(t, x)
            expm = scipy.linalg.expm(dt * a)
            forcing = np.ravel(np.sin(np.asarray(x)) * 1.3)
            expected = expm @ np.ravel(x) + dt * phi1 @ forcing
            np.testing.assert_allclose(
                np.ravel(spde.step(x, 0.3, jnp.zeros_like(impulse))), expected, atol=1e-12
            )


@pytest.mark.parametrize("scheme, order", [("etd1", 1.0), ("etdrk2", 2.0), ("semi_implicit", 1.0)])
def test_observed_order_in_dt_without_noise(scheme, order):
    """Allen–Cahn on a fixed periodic grid to T = 1: errors against an ETDRK2 run at 1/16 of
    the finest dt (its own error is below 1 % of the finest ETDRK2 run's) halve (etd1,
    semi-implicit) or quarter (etdrk2) with dt. Measured orders 1.02, 1.01 (etd1), 2.07, 2.04
    (etdrk2), 1.07, 1.03 (semi-implicit) on dt = 0.1, 0.05, 0.025; within 0.1 of the nominal
    order is what the next term of the error expansion (below 10 % here) allows."""
    with jax.enable_x64(True):
        T, steps = 1.0, (10, 20, 40)
        fine = periodic_allen_cahn(dt=T / (16 * steps[-1]), scheme="etdrk2")
        reference = stso.integrate(
            fine, fine.initial_state(None), 16 * steps[-1], save_every=16 * steps[-1]
        )[-1]
        errors = []
        for n in steps:
            spde = periodic_allen_cahn(dt=T / n, scheme=scheme, solver="spectral")
            final = stso.integrate(spde, spde.initial_state(None), n, save_every=n)[-1]
            errors.append(float(jnp.max(jnp.abs(final - reference))))
        orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
        np.testing.assert_allclose(orders, order, atol=0.1)


def kuramoto_sivashinsky(dt, scheme, n=64, length=22.0):
    """u_t = -u_xx - u_xxxx - (u^2 / 2)_x on a periodic grid of length 22 (chaotic)."""
    grid = stso.Grid1D(n, length, "periodic")
    x = grid.x
    x0 = np.cos(2 * np.pi * x / length) * (1 + np.sin(2 * np.pi * x / length))
    return stso.SemilinearSPDE(
        grid,
        dt,
        linear=lambda u: (-stso.laplacian(u[0], grid) - fourth_derivative(u[0], grid))[None],
        nonlinear=lambda t, u: -0.5 * derivative(u[0] ** 2, grid)[None],
        initial_state=lambda key: jnp.asarray(x0)[None],
        scheme=scheme,
    )


@pytest.mark.parametrize("dt", [0.05, 0.25])
def test_kuramoto_sivashinsky_runs_at_the_time_steps_of_its_dynamics(dt):
    """ETDRK2 at dt = 0.05 and 0.25 (the explicit limit on this grid is ~2e-3) stays on the
    attractor to T = 150: bounded, neither blowing up nor decaying, mean zero."""
    spde = kuramoto_sivashinsky(dt, "etdrk2")
    n_steps = int(round(150 / dt))
    states = stso.integrate(spde, spde.initial_state(None), n_steps, save_every=n_steps // 10)
    amplitude = np.asarray(jnp.max(jnp.abs(states[1:]), axis=(1, 2)))
    assert np.all(np.isfinite(amplitude))
    assert np.all((amplitude > 1.5) & (amplitude < 4.0)), amplitude
    np.testing.assert_allclose(jnp.mean(states, axis=(1, 2)), 0.0, atol=1e-4)


@pytest.mark.parametrize("scheme", ["etd1", "etdrk2"])
def test_cahn_hilliard_runs_at_a_hundred_times_the_explicit_step_and_keeps_its_mass(scheme):
    """u_t = Δ(u^3 - u) - g Δ²u on a periodic 2D grid, split with the usual stabilising term
    (Zhu, Chen, Shen 1999): linear part (s - 1) Δu - g Δ²u, explicit part Δ(u^3 - s u), s = 2,
    so the explicit part's derivative 3u^2 - s stays within the implicit diffusion's reach.
    The zero mode of every term vanishes, so the mean is kept to float64 round-off; at
    dt = 1e-2 (explicit hyper-diffusion alone would need dt < h^4 / (32 g) ~ 1e-4) the phases
    separate to +-1 (the pure phases, |u| <= 1 + 2 %) by T = 2."""
    with jax.enable_x64(True):
        grid = stso.Grid2D(24, 24, 1.0, 1.0, "periodic")
        g, s = 1e-3, 2.0
        x0 = 0.1 + 0.05 * np.random.default_rng(0).standard_normal(grid.shape)
        spde = stso.SemilinearSPDE(
            grid,
            1e-2,
            linear=lambda u: ((s - 1) * stso.laplacian(u[0], grid) - g * biharmonic(u[0], grid))[
                None
            ],
            nonlinear=lambda t, u: stso.laplacian(u[0] ** 3 - s * u[0], grid)[None],
            initial_state=lambda key: jnp.asarray(x0)[None],
            scheme=scheme,
        )
        states = stso.integrate(spde, spde.initial_state(None), 200, save_every=50)
        np.testing.assert_allclose(jnp.mean(states, axis=(1, 2, 3)), x0.mean(), atol=1e-12)
        amplitude = np.asarray(jnp.max(jnp.abs(states[1:]), axis=(1, 2, 3)))
        assert np.all((amplitude > 0.98) & (amplitude < 1.02)), amplitude
        assert float(jnp.std(states[-1])) > 0.8  # two phases near +-1 (mean 0.1)


def test_exponential_schemes_reject_dense_propagators_of_large_states():
    grid = stso.Grid1D(3000, 1.0, "periodic")
    with pytest.raises(ValueError, match="diagonal"):
        stso.SemilinearSPDE(
            grid,
            0.01,
            linear=lambda x: derivative(x[0], grid)[None],
            initial_state=lambda key: jnp.zeros((1, 3000)),
            scheme="etd1",
        )


def test_the_explicit_limit_of_an_own_equation_is_that_of_its_linear_part():
    """Euler keeps a decaying mode ``lambda`` bounded for ``dt <= -2 Re(lambda) / |lambda|^2``.
    Periodic Laplacians of even size have ``lambda_max = 4 / dx^2`` per axis exactly, so the
    limit is ``dx^2 / 2`` in 1D and ``1 / (2 / dx^2 + 2 / dy^2)`` in 2D (from the symbol);
    central advection-diffusion is not diagonal in a real basis, and its dense matrix's
    eigenvalues ``-eps 4 sin^2(k dx / 2) / dx^2 - i c sin(k dx) / dx`` give the closed form.
    A larger ``dt`` is a ValueError naming dt and the limit, before anything is compiled."""
    ring = stso.Grid1D(32, 1.0, "periodic")

    def own(grid, dt, linear, scheme="explicit"):
        zero = jnp.zeros((1, *grid.shape))
        return stso.SemilinearSPDE(
            grid, dt, linear=linear, initial_state=lambda key: zero, scheme=scheme
        )

    def lap(grid):
        return lambda x: stso.laplacian(x[0], grid)[None]

    assert own(ring, 1e-6, lap(ring)).max_stable_dt() == pytest.approx(ring.dx**2 / 2, rel=1e-9)
    plate = stso.Grid((16, 12), (1.0, 0.5), "periodic")
    dx, dy = plate.spacing
    limit = own(plate, 1e-6, lap(plate)).max_stable_dt()
    assert limit == pytest.approx(1.0 / (2 / dx**2 + 2 / dy**2), rel=1e-9)

    eps, c = 0.01, 1.0
    k = 2 * np.pi * np.fft.fftfreq(32, d=ring.dx)
    lam = (
        -eps * 4 * np.sin(k * ring.dx / 2) ** 2 / ring.dx**2
        - 1j * c * np.sin(k * ring.dx) / ring.dx
    )
    lam = lam[lam.real < -1e-9]
    expected = np.min(-2 * lam.real / np.abs(lam) ** 2)

    def advection_diffusion(x):
        return (eps * stso.laplacian(x[0], ring) - c * derivative(x[0], ring))[None]

    got = own(ring, 1e-6, advection_diffusion).max_stable_dt()
    assert got == pytest.approx(expected, rel=1e-9)
    # a symmetric linear part that no transform diagonalises (a reaction varying in space):
    # its dense matrix's eigenvalues, here by the symmetric solver
    rod = stso.Grid1D(24, 1.0, "dirichlet")
    decay = jnp.asarray(1.0 + 50.0 * rod.x**2)

    def varying(x):
        return (stso.laplacian(x[0], rod) - decay * x[0])[None]

    lam = np.linalg.eigvals(stso.dense_matrix(varying, (1, 24))).real
    expected = np.min(-2 * lam / lam**2)
    assert own(rod, 1e-6, varying).max_stable_dt() == pytest.approx(expected, rel=1e-9)
    # central advection alone: oscillating modes that never decay, amplified at every dt
    with pytest.raises(ValueError, match="unstable at every dt .* oscillating modes"):
        own(ring, 1e-6, lambda x: -c * derivative(x[0], ring)[None])
    with pytest.raises(ValueError, match=r"dt must be <= 0\.000488281 for the explicit scheme"):
        own(ring, 1e-3, lap(ring))
    assert own(ring, 1e-3, lap(ring), scheme="semi_implicit").max_stable_dt() is None
