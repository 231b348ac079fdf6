"""The shared shell of every SPDE: grid, time step, channels and the two step kernels.

A semilinear SPDE (paper eq. 1)

    dX = (A X + F(t, X)) dt + G (Phi dt + rho^{-1/2} dW)

is stored on a grid as a state of shape ``(n_channels, *grid.shape)``: one channel for a
first-order field, two (displacement, velocity) for a second-order one. ``G`` adds its argument,
times ``noise_gain``, to the channels ``noise_channels``; the control ``Phi`` and the cylindrical
noise increment ``dW`` have shape ``(len(noise_channels), *grid.shape)``.

Step kernels (one state, no batch axis; ``jax.vmap`` over rollouts):

* ``"semi_implicit"`` Euler–Maruyama — stiff linear part implicit, nonlinear part explicit:
  ``X_{n+1} = (I - dt A)^{-1} [X_n + dt F(t_n, X_n) + G impulse_n]``;
* ``"explicit"`` Euler–Maruyama: ``X_{n+1} = X_n + dt (A X_n + F(t_n, X_n)) + G impulse_n``,

with ``impulse_n = dt Phi_n + rho^{-1/2} dW_n``. The step never sees ``rho``: the rollout forms
the impulse, so one kernel serves controlled, uncontrolled and noise-free runs. Since the map
from ``impulse_n`` to ``X_{n+1}`` is affine and injective, the Girsanov density of the discrete
chain is exactly ``exp(-sqrt(rho) N - rho/2 P)`` (docs/concepts.md §4).
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import jax
import jax.numpy as jnp

from stso_jax import _checks
from stso_jax.grid import Grid
from stso_jax.operators import dense_matrix
from stso_jax.solvers import DenseImplicitSolver, SeparableImplicitSolver

SCHEMES = ("semi_implicit", "explicit")


class AbstractSPDE(abc.ABC):
    """Base of every SPDE: a static object holding the grid, ``dt`` and precomputed operators.

    Subclasses set their physical parameters, then call ``super().__init__(grid, dt, ...)``,
    and implement :meth:`linear` and :meth:`initial_state`; :meth:`nonlinear` defaults to 0.
    All methods that take a state are pure and traceable; the constructor is not (it builds the
    implicit solver), so build SPDEs outside ``jit``.

    Args:
        grid: the spatial grid.
        dt: time step (> 0), in the units of the equation's time.
        scheme: ``"semi_implicit"`` (default) or ``"explicit"``.
        n_channels: number of state channels (1 for a field, 2 for displacement + velocity).
        noise_channels: indices of the channels where control and noise enter (G).
        noise_gain: the constant in G (e.g. ``1 / rho_m`` for a force on a mass density).
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        scheme: str = "semi_implicit",
        n_channels: int = 1,
        noise_channels: tuple[int, ...] = (0,),
        noise_gain: float = 1.0,
    ):
        if not isinstance(grid, Grid):
            raise ValueError(f"grid must be a stso_jax.Grid, got {type(grid).__name__}")
        self.grid = grid
        self.dt = float(_checks.positive("dt", dt))
        self.scheme = _checks.one_of("scheme", scheme, SCHEMES)
        self.n_channels = _checks.positive_int("n_channels", n_channels)
        noise_channels = tuple(int(c) for c in noise_channels)
        if (
            not noise_channels
            or len(set(noise_channels)) != len(noise_channels)
            or any(not 0 <= c < n_channels for c in noise_channels)
        ):
            raise ValueError(
                f"noise_channels must be distinct indices in [0, {n_channels - 1}], "
                f"got {noise_channels}"
            )
        self.noise_channels = noise_channels
        self.noise_gain = float(_checks.positive("noise_gain", noise_gain))
        stable = self.max_stable_dt()
        if scheme == "explicit" and stable is not None and self.dt > stable:
            raise ValueError(
                f"dt must be <= {stable:.6g} for the explicit scheme of {type(self).__name__} "
                f"(its stability limit on this grid), got {self.dt}"
            )
        self.implicit_solve = self.make_implicit_solver() if scheme == "semi_implicit" else None

    # -- what a subclass defines -------------------------------------------------------------

    @abc.abstractmethod
    def linear(self, x: jax.Array) -> jax.Array:
        """The linear part ``A X`` (homogeneous: boundary offsets belong in :meth:`nonlinear`)."""

    def nonlinear(self, t: jax.Array, x: jax.Array) -> jax.Array:
        """The explicit part ``F(t, X)``, including constant boundary forcing. Default 0."""
        return jnp.zeros_like(x)

    @abc.abstractmethod
    def initial_state(self, key: jax.Array) -> jax.Array:
        """``X_0``, shape ``state_shape``; may use ``key`` for a random initial condition."""

    def max_stable_dt(self) -> float | None:
        """Largest stable ``dt`` of the explicit scheme on this grid, or None if not known."""
        return None

    @property
    def modal_solver(self) -> SeparableImplicitSolver | None:
        """A solver whose orthonormal modal coordinates ``c = Q^T X`` make the whole step
        pointwise, ``c_{n+1} = s * (c_n + Q^T impulse_n)``, or None (the default).

        Only a semi-implicit step with ``F = 0`` and ``G`` the identity on the one channel has
        that form; the rollout then steps in modal coordinates, which takes one change of
        basis per step (to give the policy and the cost ``X_n``) instead of the solve's two.
        """
        return None

    def make_implicit_solver(self) -> Callable[[jax.Array], jax.Array]:
        """Builds ``rhs -> (I - dt A)^{-1} rhs``; default: a dense inverse of ``A``'s matrix."""
        matrix = dense_matrix(self.linear, self.state_shape)
        return DenseImplicitSolver(matrix, self.dt, self.state_shape)

    # -- shapes -----------------------------------------------------------------------------

    @property
    def state_shape(self) -> tuple[int, ...]:
        """``(n_channels, *grid.shape)``."""
        return (self.n_channels, *self.grid.shape)

    @property
    def noise_shape(self) -> tuple[int, ...]:
        """``(len(noise_channels), *grid.shape)``: shape of ``Phi``, ``dW`` and an impulse."""
        return (len(self.noise_channels), *self.grid.shape)

    # -- kernels ----------------------------------------------------------------------------

    def drift(self, t: jax.Array, x: jax.Array) -> jax.Array:
        """``A X + F(t, X)``."""
        return self.linear(x) + self.nonlinear(t, x)

    def inject(self, x: jax.Array, impulse: jax.Array) -> jax.Array:
        """``X + G impulse``."""
        index = jnp.asarray(self.noise_channels)
        return x.at[index].add(self.noise_gain * impulse)

    def step(self, x: jax.Array, t: jax.Array, impulse: jax.Array) -> jax.Array:
        """One time step from ``x`` at time ``t`` with ``impulse = dt Phi + rho^{-1/2} dW``.

        Args:
            x: state, shape ``state_shape``.
            t: time of ``x`` (scalar).
            impulse: shape ``noise_shape``.
        Returns:
            the state at ``t + dt``, shape ``state_shape``.
        """
        if tuple(x.shape) != self.state_shape:
            raise ValueError(
                f"x must have shape {self.state_shape} (one state); got {tuple(x.shape)}. "
                "Step kernels take one state: use jax.vmap over rollouts."
            )
        if tuple(impulse.shape) != self.noise_shape:
            raise ValueError(
                f"impulse must have shape {self.noise_shape}, got {tuple(impulse.shape)}"
            )
        if self.scheme == "explicit":
            return self.inject(x + self.dt * self.drift(t, x), impulse)
        rhs = self.inject(x + self.dt * self.nonlinear(t, x), impulse)
        return self.implicit_solve(rhs)


class SemilinearSPDE(AbstractSPDE):
    """An SPDE given by plain functions, for equations defined in a user's own script.

    Args:
        grid, dt, scheme, n_channels, noise_channels, noise_gain: as :class:`AbstractSPDE`.
        linear: ``x -> A x`` (linear in ``x``), state shape in and out.
        initial_state: ``key -> X_0``.
        nonlinear: ``(t, x) -> F(t, x)``; default 0.

    Example (Allen–Cahn, ``u_t = eps u_xx + u - u^3``, linear part ``eps u_xx + u`` implicit)::

        grid = stso.Grid1D(64, 1.0, "neumann")
        allen_cahn = stso.SemilinearSPDE(
            grid, 0.01,
            linear=lambda x: 0.01 * stso.laplacian(x[0], grid)[None] + x,
            nonlinear=lambda t, x: -x**3,
            initial_state=lambda key: jnp.zeros((1, 64)),
        )
    """

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        linear: Callable[[jax.Array], jax.Array],
        initial_state: Callable[[jax.Array], jax.Array],
        nonlinear: Callable[[jax.Array, jax.Array], jax.Array] | None = None,
        scheme: str = "semi_implicit",
        n_channels: int = 1,
        noise_channels: tuple[int, ...] = (0,),
        noise_gain: float = 1.0,
    ):
        for name, fn in (("linear", linear), ("initial_state", initial_state)):
            if not callable(fn):
                raise ValueError(f"{name} must be a callable, got {type(fn).__name__}")
        if nonlinear is not None and not callable(nonlinear):
            raise ValueError(
                f"nonlinear must be a callable or None, got {type(nonlinear).__name__}"
            )
        if not isinstance(grid, Grid):
            raise ValueError(f"grid must be a stso_jax.Grid, got {type(grid).__name__}")
        state_shape = (_checks.positive_int("n_channels", n_channels), *grid.shape)
        x0 = jax.eval_shape(initial_state, jax.random.key(0))
        _checks.shape("initial_state(key)", x0.shape, state_shape)
        _checks.shape("linear(x)", jax.eval_shape(linear, x0).shape, state_shape)
        if nonlinear is not None:
            t0 = jax.ShapeDtypeStruct((), x0.dtype)
            _checks.shape("nonlinear(t, x)", jax.eval_shape(nonlinear, t0, x0).shape, state_shape)
        self._linear = linear
        self._nonlinear = nonlinear
        self._initial_state = initial_state
        super().__init__(
            grid,
            dt,
            scheme=scheme,
            n_channels=n_channels,
            noise_channels=noise_channels,
            noise_gain=noise_gain,
        )

    def linear(self, x):
        return self._linear(x)

    def nonlinear(self, t, x):
        if self._nonlinear is None:
            return jnp.zeros_like(x)
        return self._nonlinear(t, x)

    def initial_state(self, key):
        return self._initial_state(key)
