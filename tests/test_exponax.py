"""Deterministic trajectories (noise off) against exponax, an outside reference (Koehler et al.,
"APEBench", NeurIPS 2024: Fourier pseudo-spectral ETDRK steppers on periodic domains; exponax
also uses ``N`` points ``x_j = j L / N`` on ``[0, L)``, as our periodic grid does).

Two comparisons per equation (heat, Burgers, Kuramoto–Sivashinsky, Allen–Cahn, Fisher–KPP):

* **In dt, on a fixed grid.** exponax's ETDRK4 integrates *our* semi-discrete system when its
  steppers are given our finite-difference symbols in place of the spectral ones (its steppers
  are built from the derivative operator ``i k``: we pass ``i (2 / h) sin(k h / 2)`` to the
  linear part, whose square is the 3-point second difference and whose fourth power the 5-point
  fourth difference, and ``i sin(k h) / h``, the central first difference, to the convection)
  and no dealiasing (so ``u^3`` and ``u^2`` are pointwise, as ours). Against it at dt / 16 the
  expected orders are 1 (``semi_implicit``, ``etd1``) and 2 (``etdrk2``); heat has no ``F``, so
  both exponential schemes are exact (error at round-off) and semi-implicit Euler is first
  order.
* **In dx, against the PDE.** exponax's own spectral ETDRK4 on 256 points (dealiased, spectrally
  accurate: its error is far below ours) against our ETDRK2 at a dt whose time error is below
  0.1 % of the spatial one: central differences give order 2.

The observed order is ``log2(e(h) / e(h / 2))``; the tolerance (0.15 in dt, 0.2 in dx) is what
the next term of each error expansion allows at these resolutions (measured orders: in dt
0.99-1.08 and 1.98-2.04, in dx 1.83-2.03 from n = 32 to 64; Burgers, the steepest solution, is
the furthest from its asymptote). T = 1, float64.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax.operators import derivative, fourth_derivative

exponax = pytest.importorskip("exponax")

T = 1.0


class FiniteDifference:
    """Mixin for an exponax stepper: our finite-difference symbols instead of ``i k``."""

    def _symbol(self, derivative_operator, parity):
        k = derivative_operator.imag
        h = self.domain_extent / self.num_points
        if parity == "even":  # (2 / h) sin(kh / 2): squared, the 3-point second difference
            return 1j * (2.0 / h) * jnp.sin(k * h / 2)
        return 1j * jnp.sin(k * h) / h  # the central first difference

    def _build_linear_operator(self, derivative_operator):
        return super()._build_linear_operator(self._symbol(derivative_operator, "even"))

    def _build_nonlinear_fun(self, derivative_operator):
        return super()._build_nonlinear_fun(self._symbol(derivative_operator, "odd"))


def finite_difference(stepper_class):
    return type(f"FiniteDifference{stepper_class.__name__}", (FiniteDifference, stepper_class), {})


def equation(name, n):
    """Our SPDE pieces and the matching exponax stepper factory for equation ``name`` on an
    ``n``-point periodic grid: ``(grid, linear, nonlinear, u0, make)``, ``make(n, dt, fd)``."""
    length = 22.0 if name == "ks" else 2 * np.pi
    grid = stso.Grid1D(n, length, "periodic")
    x, lap = grid.x, lambda u: stso.laplacian(u, grid)
    s = exponax.stepper
    if name == "heat":  # u_t = 0.1 u_xx
        linear, nonlinear = lambda u: 0.1 * lap(u[0])[None], None
        u0 = np.sin(x) + 0.5 * np.cos(3 * x)
        cls, kwargs = s.Diffusion, dict(diffusivity=0.1)
    elif name == "allen_cahn":  # u_t = 0.1 u_xx + u - u^3
        linear, nonlinear = lambda u: (0.1 * lap(u[0]) + u[0])[None], lambda t, u: -(u**3)
        u0 = 0.6 * np.sin(x) + 0.3 * np.cos(2 * x)
        cls = s.reaction.AllenCahn
        kwargs = dict(diffusivity=0.1, first_order_coefficient=1.0, third_order_coefficient=-1.0)
    elif name == "fisher_kpp":  # u_t = 0.1 u_xx + u (1 - u)
        linear, nonlinear = lambda u: (0.1 * lap(u[0]) + u[0])[None], lambda t, u: -(u**2)
        u0 = 0.5 + 0.4 * np.sin(x)
        cls, kwargs = s.reaction.FisherKPP, dict(diffusivity=0.1, reactivity=1.0)
    elif name == "burgers":  # u_t = 0.1 u_xx - (u^2 / 2)_x
        linear = lambda u: 0.1 * lap(u[0])[None]  # noqa: E731
        nonlinear = lambda t, u: -0.5 * derivative(u[0] ** 2, grid)[None]  # noqa: E731
        u0 = 0.3 + np.sin(x)
        cls = s.Burgers
        kwargs = dict(diffusivity=0.1, conservative=True, single_channel=True)
    else:  # Kuramoto–Sivashinsky, u_t = -u_xx - u_xxxx - (u^2 / 2)_x, L = 22
        linear = lambda u: (-lap(u[0]) - fourth_derivative(u[0], grid))[None]  # noqa: E731
        nonlinear = lambda t, u: -0.5 * derivative(u[0] ** 2, grid)[None]  # noqa: E731
        u0 = np.cos(2 * np.pi * x / length) * (1 + np.sin(2 * np.pi * x / length))
        cls = s.KuramotoSivashinskyConservative
        kwargs = dict(single_channel=True)

    def make(points, dt, fd):
        options = dict(kwargs)
        if name != "heat":
            options["order"] = 4
            if fd:
                options["dealiasing_fraction"] = None
        stepper = (finite_difference(cls) if fd else cls)(1, length, points, dt, **options)
        return stepper

    return grid, linear, nonlinear, u0, make


def ours(grid, linear, nonlinear, u0, n_steps, scheme):
    spde = stso.SemilinearSPDE(
        grid,
        T / n_steps,
        linear=linear,
        nonlinear=nonlinear,
        initial_state=lambda key: jnp.asarray(u0)[None],
        scheme=scheme,
        solver="spectral",
    )
    return np.asarray(stso.integrate(spde, spde.initial_state(None), n_steps, save_every=n_steps))[
        -1, 0
    ]


def exponax_final(stepper, u0, n_steps):
    return np.asarray(jax.jit(exponax.repeat(stepper, n_steps))(jnp.asarray(u0)[None]))[0]


EQUATIONS = ["heat", "burgers", "ks", "allen_cahn", "fisher_kpp"]


@pytest.mark.slow
@pytest.mark.parametrize("name", EQUATIONS)
def test_observed_order_in_dt_against_exponax_on_our_semi_discrete_system(name):
    """Slow (~5 s each): six of our integrations (three schemes, two steps) and exponax's, each
    compiled."""
    with jax.enable_x64(True):
        grid, linear, nonlinear, u0, make = equation(name, 32)
        reference = exponax_final(make(32, T / 640, fd=True), u0, 640)
        for scheme, order in (("semi_implicit", 1.0), ("etd1", 1.0), ("etdrk2", 2.0)):
            errors = [
                np.abs(ours(grid, linear, nonlinear, u0, n, scheme) - reference).max()
                for n in (20, 40)
            ]
            if name == "heat" and scheme != "semi_implicit":
                assert max(errors) < 1e-12, (scheme, errors)  # exact: e^{hA} of the same A
                continue
            observed = np.log2(errors[0] / errors[1])
            assert abs(observed - order) < 0.15, (scheme, errors, observed)


@pytest.mark.slow
@pytest.mark.parametrize("name", EQUATIONS)
def test_observed_order_in_dx_against_exponax_spectral_solution(name):
    with jax.enable_x64(True):
        points = 256
        _, _, _, u0_fine, make = equation(name, points)
        reference = exponax_final(make(points, T / 400, fd=False), u0_fine, 400)
        errors = []
        for n in (32, 64):
            grid, linear, nonlinear, u0, _ = equation(name, n)
            final = ours(grid, linear, nonlinear, u0, 400, "etdrk2")
            errors.append(np.abs(final - reference[:: points // n]).max())
        observed = np.log2(errors[0] / errors[1])
        assert abs(observed - 2.0) < 0.2, (errors, observed)
