"""The Burgers kernel against exact steady states, a refined grid, and its flux identity."""

import dataclasses
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from conftest import short_default_run

import stso_jax as stso
from stso_jax.problems.burgers1d import Burgers1DConfig


@pytest.mark.slow
def test_the_boundary_value_is_an_exact_fixed_point():
    # h = g everywhere: the ghost nodes equal the field, so both the diffusion forcing and the
    # flux difference cancel exactly; any error in how g enters would show above round-off.
    with jax.enable_x64(True):
        grid = stso.Grid1D(20, 1.0)
        for g in (1.0, -0.7):
            spde = stso.BurgersEquation(grid, 0.01, viscosity=0.1, boundary_values=g)
            final = stso.integrate(spde, jnp.full((1, 20), g), 200, save_every=200)[-1]
            np.testing.assert_allclose(final, g, rtol=0, atol=1e-13)


def test_steady_viscous_shock_converges_at_second_order():
    # h(0) = 1, h(a) = -1: the steady state is h = -c tanh(c (x - a/2) / (2 eps)) with
    # c tanh(c a / (4 eps)) = 1. The steady discrete solution does not depend on dt; its error is
    # C dx^2 (1 + O((dx / shock width)^2)), width 2 eps / c = 0.2, so the observed order on
    # dx = 1/32 -> 1/64 is 2 within (dx / 0.2)^2 ~ 3 %, i.e. +-0.05; we allow 0.1.
    with jax.enable_x64(True):
        eps = 0.1
        c = scipy.optimize.brentq(lambda c: c * np.tanh(c / (4 * eps)) - 1, 0.5, 2.0)
        errors = []
        for n in (31, 63):
            grid = stso.Grid1D(n, 1.0)
            spde = stso.BurgersEquation(
                grid, 0.015, viscosity=eps, boundary_values=(1.0, -1.0), max_speed=1.0
            )
            # 1500 steps = 22 time units: the slowest mode (rate >= eps pi^2) has decayed by e^-21
            final = stso.integrate(spde, jnp.zeros((1, n)), 1500, save_every=1500)[-1, 0]
            exact = -c * np.tanh(c * (grid.x - 0.5) / (2 * eps))
            errors.append(np.max(np.abs(np.asarray(final) - exact)))
        assert np.log2(errors[0] / errors[1]) == pytest.approx(2.0, abs=0.1)


@pytest.mark.slow
def test_smooth_solution_converges_to_a_refined_grid_at_second_order():
    # h_0 = 1 + sin(pi x) / 2 (compatible with h = 1 at both ends), T = 0.25, the same dt on
    # every grid, so the time error is common to all and cancels against the reference; what
    # is left is the spatial error C dx^2. The reference (255 nodes) carries 1/16 of the 63-node
    # error, which biases that order estimate by at most log2(16/15) = 0.09; we allow 0.15.
    with jax.enable_x64(True):
        dt, n_steps = 1.0 / 1024, 256

        def final_state(n):
            grid = stso.Grid1D(n, 1.0)
            h0 = 1.0 + 0.5 * np.sin(np.pi * grid.x)
            spde = stso.BurgersEquation(grid, dt, viscosity=0.1, max_speed=2.0, initial=h0)
            return np.asarray(stso.integrate(spde, spde.initial_state(None), n_steps)[-1, 0])

        reference = final_state(255)
        errors = []
        for n in (15, 31, 63):
            stride = 256 // (n + 1)  # node j of the coarse grid is node stride (j+1) - 1 here
            errors.append(np.max(np.abs(final_state(n) - reference[stride - 1 :: stride])))
        orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
        np.testing.assert_allclose(orders, 2.0, atol=0.15)


def test_flux_form_changes_the_integral_only_through_the_boundary_fluxes():
    # sum_j (F_{j+1/2} - F_{j-1/2}) telescopes: dx sum_j (h^2/2)_x = F_right - F_left with the
    # face fluxes F = (h_edge^2 + g^2) / 4; exact up to round-off for any field.
    with jax.enable_x64(True):
        grid = stso.Grid1D(17, 2.0)
        spde = stso.BurgersEquation(
            grid, 0.01, viscosity=0.5, boundary_values=(1.5, -0.5), max_speed=2.0
        )
        h = jnp.asarray(np.random.default_rng(0).normal(size=17))
        total = float(jnp.sum(spde.advection(h)) * grid.dx)
        faces = (h[-1] ** 2 + 0.5**2) / 4 - (h[0] ** 2 + 1.5**2) / 4
        assert total == pytest.approx(float(faces), rel=1e-12)


def test_time_step_and_peclet_limits_raise_value_errors():
    grid = stso.Grid1D(64, 1.0)  # dx = 1/65
    limit = grid.dx / 3.0  # CFL; with cell Péclet <= 1 it is below 2 eps / U^2 = 0.022
    stso.BurgersEquation(grid, 0.99 * limit, viscosity=0.1, max_speed=3.0)
    with pytest.raises(ValueError, match="dt must be <= dx / max_speed"):
        stso.BurgersEquation(grid, 1.01 * limit, viscosity=0.1, max_speed=3.0)
    with pytest.raises(ValueError, match="Péclet"):
        stso.BurgersEquation(grid, 1e-4, viscosity=0.01, max_speed=3.0)
    with pytest.raises(ValueError, match="max_speed must be >="):
        stso.BurgersEquation(grid, 1e-3, boundary_values=2.0, max_speed=1.5)
    with pytest.raises(ValueError, match="viscosity"):
        stso.BurgersEquation(grid, 1e-3, viscosity=0.0)
    with pytest.raises(ValueError, match="dt must be <="):  # explicit diffusion dx^2 / (2 eps)
        stso.BurgersEquation(grid, 0.004, viscosity=0.1, scheme="explicit")


def test_bad_inputs_raise_before_any_compilation(caplog):
    grid = stso.Grid1D(64, 1.0)
    caplog.set_level(logging.WARNING)
    with jax.log_compiles(True):
        for kwargs, message in (
            (dict(dt=0.01), "dt must be <= dx / max_speed"),
            (dict(dt=1e-4, viscosity=0.01), "Péclet"),
            (dict(dt=1e-3, boundary_values=2.0, max_speed=1.5), "max_speed must be >="),
            (dict(dt=1e-3, viscosity=-1.0), "viscosity"),
            (dict(dt=1e-3, scheme="rk4"), "scheme"),
        ):
            with pytest.raises(ValueError, match=message):
                stso.BurgersEquation(grid, **kwargs)
    compiled = [r.getMessage() for r in caplog.records if "XLA compilation" in r.getMessage()]
    assert not compiled, compiled


@pytest.mark.slow
def test_shortened_default_run_lowers_the_state_cost_well_below_uncontrolled():
    # burgers1d's default task on a 32-node grid (dt = 0.01 keeps the CFL number at 0.99),
    # 100 iterations with the registered rates and estimator (measured ratio 0.23); held-out
    # noise, common to both systems.
    config = dataclasses.replace(Burgers1DConfig(), n_points=32, dt=0.01, hidden=(32, 32))
    controlled, uncontrolled = short_default_run("burgers1d", config, iterations=100)
    assert controlled <= 0.5 * uncontrolled, (controlled, uncontrolled)


@pytest.mark.slow
def test_on_a_periodic_grid_the_default_has_no_boundary_and_the_integral_is_kept():
    """The default boundary values follow the grid (1 on Dirichlet ends, none on a periodic
    grid); with no boundary fluxes the flux form keeps sum_j h_j dx to round-off, with any
    scheme, while a sine travels and steepens."""
    with jax.enable_x64(True):
        grid = stso.Grid1D(64, 2 * np.pi, "periodic")
        h0 = 0.3 + np.sin(grid.x)
        assert stso.BurgersEquation(stso.Grid1D(32), 0.005).boundary_values == ((1.0, 1.0),)
        for scheme in ("semi_implicit", "etdrk2"):
            spde = stso.BurgersEquation(
                grid, 0.02, viscosity=0.1, max_speed=1.5, initial=h0, scheme=scheme
            )
            assert spde.boundary_values == ((0.0, 0.0),)
            states = stso.integrate(spde, spde.initial_state(None), 100, save_every=50)
            np.testing.assert_allclose(states.sum(axis=(1, 2)) * grid.dx, h0.sum() * grid.dx)
            assert float(jnp.max(jnp.abs(states[-1] - states[0]))) > 0.1
