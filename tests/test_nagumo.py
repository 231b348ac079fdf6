"""The Nagumo kernel: its exact front, what zero-flux ends conserve, and the front speed."""

import dataclasses
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import short_default_run

import stso_jax as stso
from stso_jax.problems.nagumo1d import Nagumo1DConfig
from stso_jax.spde.nagumo import travelling_wave, wave_speed


@pytest.mark.parametrize("alpha", [-0.5, 0.25])
def test_travelling_wave_solves_the_equation(alpha):
    # residual h_t - eps h_xx - f(h) of the closed form, by autodiff: zero to round-off
    with jax.enable_x64(True):
        eps = 0.7

        def h(x, t):
            return travelling_wave(x, t, diffusivity=eps, alpha=alpha, position=1.0)

        def residual(x, t):
            h_t = jax.grad(h, argnums=1)(x, t)
            h_xx = jax.grad(jax.grad(h))(x, t)
            value = h(x, t)
            return h_t - eps * h_xx - value * (1 - value) * (value - alpha)

        xs = jnp.linspace(-5.0, 8.0, 27)
        np.testing.assert_allclose(jax.vmap(residual, (0, None))(xs, 0.8), 0.0, atol=1e-12)


@pytest.mark.slow
def test_zero_flux_step_changes_the_integral_by_exactly_reaction_plus_impulse():
    # The mirror-ghost Laplacian has zero column sums, so 1^T (I - dt A)^{-1} = 1^T: one
    # semi-implicit step moves sum h dx by dt sum f(h) dx + sum impulse dx, to round-off, for
    # any state and any (noise + control) impulse. With the reaction at a fixed point it is
    # conservation of the integral.
    with jax.enable_x64(True):
        grid = stso.Grid1D(40, 10.0, "neumann")
        spde = stso.NagumoEquation(grid, 0.1, alpha=-0.5)
        rng = np.random.default_rng(0)
        x = jnp.asarray(rng.uniform(-0.5, 1.0, size=(1, 40)))
        impulse = jnp.asarray(rng.normal(size=(1, 40)))
        after = spde.step(x, 0.0, impulse)
        expected = jnp.sum(x + 0.1 * spde.reaction(x) + impulse)
        assert float(jnp.sum(after)) == pytest.approx(float(expected), rel=1e-13)
        for state in (0.0, 1.0, -0.5):  # the zeros of f: constant states stay exactly put
            constant = jnp.full((1, 40), state)
            np.testing.assert_allclose(spde.step(constant, 0.0, 0 * impulse), state, atol=1e-14)


@pytest.mark.parametrize(
    "alpha, dx, dt",
    [(-0.5, 0.1, 0.01), (0.25, 0.1, 0.01), (-0.5, 20 / 64, 0.05)],  # last: nagumo1d's grid
)
def test_front_speed_matches_the_travelling_wave(alpha, dx, dt):
    # Speed of the h = 1/2 crossing between t = 2 and t = 8, from the exact front at x = 5 on
    # [0, 40] (the tail exp(-x / sqrt 2) is 1e-11 at the far end). Errors: the semi-implicit step
    # is first order in dt with rates |f'| <= 1.5, about 0.16 dt relative (measured: 0.16 % at
    # dt = 0.01, 0.3 % at 0.02); the second difference adds ~dx^2 / (24 eps) = 0.4 % at
    # dx = 0.31. Both are far inside the 3 % the issue allows; the linear interpolation of the
    # crossing is O(dx^2) in position, a further ~1e-3 in speed.
    with jax.enable_x64(True):
        length = 40.0
        grid = stso.Grid1D(int(round(length / dx)), length, "neumann")
        front = travelling_wave(grid.x, 0.0, diffusivity=1.0, alpha=alpha, position=5.0)
        spde = stso.NagumoEquation(grid, dt, diffusivity=1.0, alpha=alpha)
        every = int(round(2.0 / dt))
        states = stso.integrate(spde, jnp.asarray(front)[None], 4 * every, save_every=every)
        positions = [_crossing(grid.x, np.asarray(s[0])) for s in states]
        speed = (positions[4] - positions[1]) / 6.0
        assert speed == pytest.approx(wave_speed(1.0, alpha), rel=0.03)


def _crossing(x, h):
    """Where h falls through 1/2, by linear interpolation between the bracketing nodes."""
    j = int(np.nonzero(h < 0.5)[0][0])
    return x[j - 1] + (h[j - 1] - 0.5) / (h[j - 1] - h[j]) * (x[j] - x[j - 1])


def test_time_step_limits_raise_value_errors():
    grid = stso.Grid1D(64, 20.0, "neumann")
    # max |f'| on [-0.5, 1] is |f'(1)| = 1 - alpha = 1.5, so the reaction limit is 2 / 1.5
    stso.NagumoEquation(grid, 1.3, alpha=-0.5)
    with pytest.raises(ValueError, match="dt must be <= 2 / max"):
        stso.NagumoEquation(grid, 1.4, alpha=-0.5)
    limit = grid.dx**2 / 2  # explicit diffusion, eps = 1
    stso.NagumoEquation(grid, 0.99 * limit, scheme="explicit")
    with pytest.raises(ValueError, match="dt must be <="):
        stso.NagumoEquation(grid, 1.01 * limit, scheme="explicit")
    with pytest.raises(ValueError, match="alpha"):
        stso.NagumoEquation(grid, 0.1, alpha=float("nan"))
    with pytest.raises(ValueError, match="diffusivity"):
        stso.NagumoEquation(grid, 0.1, diffusivity=-1.0)


def test_bad_inputs_raise_before_any_compilation(caplog):
    grid = stso.Grid1D(64, 20.0, "neumann")
    caplog.set_level(logging.WARNING)
    with jax.log_compiles(True):
        for kwargs, message in (
            (dict(dt=1.4), "dt must be <= 2 / max"),
            (dict(dt=0.1, scheme="explicit"), "dt must be <="),
            (dict(dt=0.1, alpha=float("nan")), "alpha"),
            (dict(dt=0.1, diffusivity=0.0), "diffusivity"),
        ):
            with pytest.raises(ValueError, match=message):
                stso.NagumoEquation(grid, **kwargs)
    compiled = [r.getMessage() for r in caplog.records if "XLA compilation" in r.getMessage()]
    assert not compiled, compiled


@pytest.mark.slow
def test_shortened_default_run_lowers_the_state_cost_well_below_uncontrolled():
    # nagumo1d's default task on its default grid with 32-wide hidden layers, 32 rollouts, 150
    # iterations with the registered rates and estimator (measured ratio 0.07); held-out noise
    config = dataclasses.replace(Nagumo1DConfig(), hidden=(32, 32))
    controlled, uncontrolled = short_default_run("nagumo1d", config, iterations=150)
    assert controlled <= 0.5 * uncontrolled, (controlled, uncontrolled)
