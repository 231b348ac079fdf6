"""The Euler–Bernoulli beam: modal frequencies, modal decay, simply supported ends, schemes."""

import dataclasses
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from conftest import short_default_run

import stso_jax as stso
from stso_jax.problems.eb1d import EB1DConfig


def _discrete_stiffness(grid, k):
    """lam_k of A_0 = L^2 on sin(k pi x / a): ((4 / dx^2) sin^2(k pi dx / (2 a)))^2."""
    return ((4 / grid.dx**2) * np.sin(k * np.pi * grid.dx / (2 * grid.lengths[0])) ** 2) ** 2


def test_undamped_modal_frequencies_match_the_continuum_within_discretisation_error():
    # A = [[0, I], [-A_0, 0]] has eigenvalues +-i omega_k, omega_k = sqrt(lam_k) =
    # (k pi / a)^2 (sin(theta) / theta)^2 with theta = k pi dx / (2 a). Since
    # 1 >= (sin(theta) / theta)^2 >= 1 - theta^2 / 3, the relative error lies in
    # [0, (k pi dx / a)^2 / 12]: the second difference's leading truncation term, which bounds it.
    with jax.enable_x64(True):
        grid = stso.Grid1D(31, 2.0)
        beam = stso.EulerBernoulliBeam(grid, 0.01)
        eigenvalues = np.linalg.eigvals(stso.dense_matrix(beam.linear, beam.state_shape))
        np.testing.assert_allclose(eigenvalues.real, 0.0, atol=1e-8)
        omega = np.sort(np.abs(eigenvalues.imag))[::2]  # each frequency appears as +-omega
        k = np.arange(1, 5)
        np.testing.assert_allclose(omega[:4], np.sqrt(_discrete_stiffness(grid, k)), rtol=1e-10)
        continuum = (k * np.pi / 2.0) ** 2
        relative = 1 - omega[:4] / continuum
        assert np.all(relative >= 0)
        assert np.all(relative <= (k * np.pi * grid.dx / 2.0) ** 2 / 12)


def _mode_solution(lam, zeta2, t):
    """y(t) of y'' + 2 zeta y' + lam y = 0, y(0) = 1, y'(0) = 0 (underdamped), and y'(t)."""
    zeta = zeta2 / 2
    wd = np.sqrt(lam - zeta**2)
    decay = np.exp(-zeta * t)
    y = decay * (np.cos(wd * t) + zeta / wd * np.sin(wd * t))
    v = -decay * (lam / wd) * np.sin(wd * t)
    return y, v


@pytest.mark.parametrize("k", [1, 3])
def test_exponential_scheme_decays_each_mode_at_the_kelvin_voigt_plus_viscous_rate(k):
    # Mode k obeys y'' + (C_d lam_k + mu) y' + lam_k y = 0 exactly (A_0 and I share the sine
    # eigenvectors), so the exact propagator reproduces the damped oscillator at the grid
    # nodes to round-off, decay rate (C_d lam_k + mu) / 2 included.
    with jax.enable_x64(True):
        grid = stso.Grid1D(24, 1.0)
        cd, mu, dt, n = 2e-4, 0.3, 0.004, 250
        shape = np.sin(k * np.pi * grid.x)
        beam = stso.EulerBernoulliBeam(
            grid,
            dt,
            kelvin_voigt=cd,
            viscous_damping=mu,
            initial=np.stack([shape, 0 * shape]),
            scheme="exponential",
        )
        states = np.asarray(stso.integrate(beam, beam.initial_state(None), n))
        lam = _discrete_stiffness(grid, k)
        y, v = _mode_solution(lam, cd * lam + mu, dt * np.arange(n + 1))
        scale = np.sqrt(lam)  # velocities are omega times larger than displacements
        np.testing.assert_allclose(states[:, 0], y[:, None] * shape, atol=1e-10)
        np.testing.assert_allclose(states[:, 1] / scale, (v / scale)[:, None] * shape, atol=1e-10)


def test_backward_euler_damps_a_mode_by_its_exact_discrete_multiplier():
    # semi_implicit: (y, v)_{n+1} = (I - dt B_k)^{-1} (y, v)_n per mode, B_k the 2x2 oscillator
    # matrix; its decay rate log|1 - dt s| / dt = zeta + dt lam / 2 + O(dt^2) over-damps by the
    # known numerical term (s = -zeta + i omega_d), which vanishes as dt -> 0.
    with jax.enable_x64(True):
        grid = stso.Grid1D(24, 1.0)
        cd, mu, dt, n, k = 2e-4, 0.3, 0.002, 100, 2
        shape = np.sin(k * np.pi * grid.x)
        beam = stso.EulerBernoulliBeam(
            grid, dt, kelvin_voigt=cd, viscous_damping=mu, initial=np.stack([shape, 0 * shape])
        )
        states = np.asarray(stso.integrate(beam, beam.initial_state(None), n, save_every=n))
        lam = _discrete_stiffness(grid, k)
        block = np.array([[0.0, 1.0], [-lam, -(cd * lam + mu)]])
        step = np.linalg.inv(np.eye(2) - dt * block)
        y, v = np.linalg.matrix_power(step, n) @ np.array([1.0, 0.0])
        np.testing.assert_allclose(states[-1, 0], y * shape, atol=1e-11)
        np.testing.assert_allclose(states[-1, 1], v * shape, atol=1e-9)
        s = np.linalg.eigvals(block)[0]
        rate = np.log(np.abs(1 - dt * s)) / dt
        zeta = (cd * lam + mu) / 2
        assert zeta < rate <= zeta + dt * lam / 2


def test_simply_supported_static_deflection_under_uniform_load():
    # Steady state under a constant force q on v: A_0 y = q. The continuum solution with
    # y = y_xx = 0 at both ends is y_c = q x (a^3 - 2 a x^2 + x^3) / 24. The discrete operator is
    # L^2 with L exact on quadratics and L y_c = y_c'' + dx^2 q / 12, so the discrete solution is
    # exactly y_c + (dx^2 q / 24) x (a - x): compared to round-off, it checks both conditions
    # (a clamped end or a wrong ghost value changes the answer at O(1)). Round-off: the dense
    # inverse of I - dt A has condition ~ dt lam_max ~ 3e7, so relative errors up to ~1e-9.
    with jax.enable_x64(True):
        a, q, n = 1.5, 2.0, 29
        grid = stso.Grid1D(n, a)
        dt = 10.0  # backward Euler: mode 1 shrinks by ~1 / (dt omega_1) = 0.02 per step
        beam = stso.EulerBernoulliBeam(grid, dt, kelvin_voigt=1e-3, viscous_damping=1.0)
        x = grid.x
        exact = q * x * (a**3 - 2 * a * x**2 + x**3) / 24 + grid.dx**2 * q / 24 * x * (a - x)
        final = np.asarray(_steady(beam, jnp.full((1, n), q * dt), 200))
        np.testing.assert_allclose(final[0], exact, rtol=1e-9)
        np.testing.assert_allclose(final[1], 0.0, atol=1e-9 * exact.max())


def _steady(beam, impulse, n_steps):
    """The state after ``n_steps`` steps from rest with a constant impulse (force * dt)."""

    def step(x, _):
        return beam.step(x, 0.0, impulse), None

    return jax.lax.scan(step, jnp.zeros(beam.state_shape), None, length=n_steps)[0]


def test_exact_propagator_equals_the_matrix_exponential():
    with jax.enable_x64(True):
        grid = stso.Grid1D(20, 1.0)
        beam = stso.EulerBernoulliBeam(
            grid, 0.01, kelvin_voigt=1e-3, viscous_damping=0.5, scheme="exponential"
        )
        matrix = stso.dense_matrix(beam.linear, beam.state_shape)
        expected = scipy.linalg.expm(0.01 * matrix)
        np.testing.assert_allclose(beam.propagator(), expected, atol=1e-10 * np.abs(expected).max())


def test_explicit_scheme_limit_is_the_forward_euler_stability_bound():
    # forward Euler multiplies mode k by 1 + dt s; |1 + dt s| <= 1 iff dt <= -2 Re s / |s|^2
    with jax.enable_x64(True):
        grid = stso.Grid1D(16, 1.0)
        kw = dict(kelvin_voigt=1e-3, viscous_damping=0.5)
        limit = stso.EulerBernoulliBeam(grid, 1e-6, scheme="semi_implicit", **kw).max_stable_dt()
        blocks = stso.EulerBernoulliBeam(grid, 1e-6, **kw).modal_blocks()
        for dt, stable in ((0.999 * limit, True), (1.001 * limit, False)):
            radius = np.abs(1 + dt * np.linalg.eigvals(blocks)).max()
            assert (radius <= 1) == stable
        stso.EulerBernoulliBeam(grid, 0.999 * limit, scheme="explicit", **kw)
        with pytest.raises(ValueError, match="dt must be <="):
            stso.EulerBernoulliBeam(grid, 1.001 * limit, scheme="explicit", **kw)
        with pytest.raises(ValueError, match="unstable at every dt"):  # undamped: never stable
            stso.EulerBernoulliBeam(grid, 1e-9, scheme="explicit")


def test_bad_beam_inputs_raise_value_errors():
    grid = stso.Grid1D(16, 1.0)
    with pytest.raises(ValueError, match="boundary='dirichlet'"):
        stso.EulerBernoulliBeam(stso.Grid1D(16, 1.0, "neumann"), 0.01)
    with pytest.raises(ValueError, match="kelvin_voigt"):
        stso.EulerBernoulliBeam(grid, 0.01, kelvin_voigt=-1.0)
    with pytest.raises(ValueError, match="scheme"):
        stso.EulerBernoulliBeam(grid, 0.01, scheme="crank_nicolson")
    with pytest.raises(ValueError, match="initial must have shape"):
        stso.EulerBernoulliBeam(grid, 0.01, initial=np.zeros(16))


def test_bad_inputs_raise_before_any_compilation(caplog):
    grid = stso.Grid1D(16, 1.0)
    caplog.set_level(logging.WARNING)
    with jax.log_compiles(True):
        for kwargs, message in (
            (dict(dt=0.01, scheme="explicit"), "unstable at every dt"),
            (dict(dt=0.01, scheme="explicit", kelvin_voigt=1e-3, viscous_damping=0.5), "dt must"),
            (dict(dt=0.01, viscous_damping=-1.0), "viscous_damping"),
            (dict(dt=0.0), "dt must be"),
        ):
            with pytest.raises(ValueError, match=message):
                stso.EulerBernoulliBeam(grid, **kwargs)
    compiled = [r.getMessage() for r in caplog.records if "XLA compilation" in r.getMessage()]
    assert not compiled, compiled


@pytest.mark.slow
def test_shortened_default_run_lowers_the_state_cost_well_below_uncontrolled():
    # eb1d's default task (64 nodes, dt = 0.01) with 32-wide hidden layers, 32 rollouts, 150
    # iterations with the registered rates and estimator (measured ratio 0.32); held-out noise
    config = dataclasses.replace(EB1DConfig(), hidden=(32, 32))
    controlled, uncontrolled = short_default_run("eb1d", config, iterations=150)
    assert controlled <= 0.5 * uncontrolled, (controlled, uncontrolled)


def test_a_periodic_beam_has_the_fourier_modes_with_the_squared_second_difference_frequencies():
    """On a periodic grid A_0 is the periodic fourth difference: the undamped frequencies are
    (4 / dx^2) sin^2(pi f dx / a), each Fourier frequency f >= 1 a double pair +-i omega
    (cosine and sine), f = 0 the rigid translation (omega = 0)."""
    with jax.enable_x64(True):
        grid = stso.Grid1D(16, 2.0, "periodic")
        beam = stso.EulerBernoulliBeam(grid, 0.01)
        eigenvalues = np.linalg.eigvals(stso.dense_matrix(beam.linear, beam.state_shape))
        omega = np.sort(np.abs(eigenvalues.imag))
        f = np.arange(9)
        expected = (4 / grid.dx**2) * np.sin(np.pi * f * grid.dx / 2.0) ** 2
        multiplicity = np.where((f == 0) | (f == 8), 2, 4)
        np.testing.assert_allclose(omega, np.sort(np.repeat(expected, multiplicity)), atol=1e-6)
    with pytest.raises(ValueError, match="dirichlet"):
        stso.EulerBernoulliBeam(stso.Grid1D(8, 1.0, "neumann"), 0.01)
