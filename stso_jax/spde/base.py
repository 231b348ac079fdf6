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
* ``"explicit"`` Euler–Maruyama: ``X_{n+1} = X_n + dt (A X_n + F(t_n, X_n)) + G impulse_n``;
* ``"exponential"`` — the kicked state carried by the exact linear flow,
  ``X_{n+1} = e^{hA} [X_n + h F(t_n, X_n) + G impulse_n]`` (a Lie splitting; for a linear SPDE,
  ``F`` constant, the exact propagator of the deterministic part, no stability limit), with
  ``e^{hA}`` from :meth:`AbstractSPDE.make_exponential_map` (dense by default);
* ``"etd1"`` exponential Euler (exponential time differencing, Cox & Matthews 2002):
  ``X_{n+1} = e^{hA} X_n + h phi_1(hA) F(t_n, X_n) + phi_1(hA) G impulse_n``, ``h = dt``;
* ``"etdrk2"`` (Cox & Matthews' ETD2RK): the stage ``a = e^{hA} X_n + h phi_1(hA) F(t_n, X_n)``,
  then ``X_{n+1} = a + h phi_2(hA) (F(t_n + h, a) - F(t_n, X_n)) + phi_1(hA) G impulse_n``,

with ``impulse_n = dt Phi_n + rho^{-1/2} dW_n`` and ``phi_k`` as in :mod:`stso_jax.exponential`.
The step never sees ``rho``: the rollout forms the impulse, so one kernel serves controlled,
uncontrolled and noise-free runs. Since the map from ``impulse_n`` to ``X_{n+1}`` is affine and
injective, the Girsanov density of the discrete chain is exactly
``exp(-sqrt(rho) N - rho/2 P)`` (docs/concepts.md §4). :meth:`AbstractSPDE.with_noise_covariance`
swaps the white noise for spatially coloured Q-Wiener noise (:mod:`stso_jax.coloured_noise`),
with the Girsanov terms of its Cameron–Martin norm.

The exponential schemes keep that form by adding the impulse *outside* the nonlinear stages:
the deterministic step is the ETD (or ETDRK2) step, and the impulse enters through the fixed,
invertible ``phi_1(hA)`` (``phi_1(z) > 0`` for real ``z``). ``phi_1(hA) impulse`` is what the
step gives a force held constant over the step — exactly how it integrates ``F`` — and, for the
noise, ``phi_1(hA) dW_n`` is the conditional mean of the exact stochastic convolution
``int_0^h e^{(h - s) A} dW(s)`` given its increment ``dW_n``: the best approximation of it by
a multiple of ``dW_n``. Orders on a fixed grid: without noise ETD1 is first order in ``dt``,
ETDRK2 second order (both exact for ``F = 0``); with additive noise both are strongly first
order (the local error of the stochastic convolution is ``O(dt^{3/2})``), like
Euler–Maruyama. In mode ``lambda`` the noise variance per step is ``dt phi_1(h lambda)^2``
against the exact ``dt phi_1(2 h lambda)``: equal to first order for ``|h lambda| << 1``,
smaller for stiff modes (``1 / (h lambda^2)`` against ``1 / (2 |lambda|)``), as for the
semi-implicit step (``dt / (1 - h lambda)^2``). Use them where the linear part is stiff and
diagonal in the grid's transform basis (:func:`~stso_jax.solvers.diagonal_symbol`; e.g.
Kuramoto–Sivashinsky or Cahn–Hilliard on a periodic grid, or species that each diffuse at
their own rate, channel by channel, as in Gray–Scott): the propagator is then pointwise
in that basis, a transform pair per vector; otherwise it is dense (:mod:`stso_jax.exponential`).
Explicit nonlinear terms still bound ``dt``: Kuramoto–Sivashinsky on ``L = 22`` with 64 nodes
(explicit limit ``~2e-3``) runs with ETDRK2 at ``dt = 0.05 .. 0.25`` on its attractor
(tests/test_schemes.py), while ETD1 overshoots the attractor's amplitude by half at
``dt = 0.2`` and diverges at 0.25 (forward Euler in the advection); Cahn–Hilliard needs the
usual stabilising split of ``Δ(u^3 - u)`` (tests/test_schemes.py).
"""

from __future__ import annotations

import abc
import copy
from collections.abc import Callable
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from stso_jax import _checks
from stso_jax.coloured_noise import SpectralCovariance
from stso_jax.exponential import DENSE_MAX_SIZE, DensePropagator, SpectralPropagator
from stso_jax.grid import Grid, check_grid
from stso_jax.operators import dense_matrix
from stso_jax.solvers import (
    DenseImplicitSolver,
    DenseLinearMap,
    SeparableImplicitSolver,
    SpectralImplicitSolver,
    diagonal_symbol,
    use_spectral,
)
from stso_jax.transforms import SpectralBasis

SCHEMES = ("semi_implicit", "explicit", "exponential", "etd1", "etdrk2")
# the largest non-symmetric linear part whose eigenvalues the explicit check computes
EXPLICIT_CHECK_MAX_NONSYMMETRIC = 1024
EXPONENTIAL_SCHEMES = ("etd1", "etdrk2")
SOLVERS = ("auto", "dense", "spectral")


class AbstractSPDE(abc.ABC):
    """Base of every SPDE: a static object holding the grid, ``dt`` and precomputed operators.

    Subclasses set their physical parameters, then call ``super().__init__(grid, dt, ...)``,
    and implement :meth:`linear`; :meth:`nonlinear` defaults to 0 and :meth:`initial_state`
    to :attr:`initial` (zero if None).
    All methods that take a state are pure and traceable; the constructor is not (it builds the
    implicit solver), so build SPDEs outside ``jit``.

    Args:
        grid: the spatial grid.
        dt: time step (> 0), in the units of the equation's time.
        scheme: ``"semi_implicit"`` (default), ``"explicit"``, ``"exponential"``, ``"etd1"``
            or ``"etdrk2"`` (module docstring).
        n_channels: number of state channels (1 for a field, 2 for displacement + velocity).
        noise_channels: indices of the channels where control and noise enter (G).
        noise_gain: the constant in G (e.g. ``1 / rho_m`` for a force on a mass density).
        channel_names: a name per channel for figures' labels (``("u", "v")``); default None:
            ``state X(t, x)`` for one channel, ``state channel c`` for several.

    Capabilities are declared as class attributes, which the engine reads instead of guessing
    from the methods: :attr:`constant_drift`.
    """

    #: ``F(t, X)`` is a constant (zero, or a forcing from boundary values), so a step is affine
    #: in the state with a fixed offset. True for the base (``F = 0``); a subclass that
    #: overrides :meth:`nonlinear` is False unless it declares the attribute itself.
    constant_drift: ClassVar[bool] = True

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "nonlinear" in cls.__dict__ and "constant_drift" not in cls.__dict__:
            cls.constant_drift = False

    def __init__(
        self,
        grid: Grid,
        dt: float,
        *,
        scheme: str = "semi_implicit",
        n_channels: int = 1,
        noise_channels: tuple[int, ...] = (0,),
        noise_gain: float = 1.0,
        channel_names: tuple[str, ...] | None = None,
    ):
        self.grid = check_grid(grid, type(self).__name__)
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
        if channel_names is None:  # a subclass may name its channels as a class attribute
            channel_names = type(self).channel_names
        self.channel_names = check_channel_names(channel_names, self.n_channels)
        # the explicit scheme's limit only (it may cost an eigenvalue solve)
        stable = self.max_stable_dt() if scheme == "explicit" else None
        if stable == 0.0:
            raise ValueError(
                f"scheme='explicit' is unstable at every dt for this {type(self).__name__}: "
                "its linear part has oscillating modes that do not decay (Euler amplifies them "
                "at each step); use an exponential scheme ('exponential', 'etd1' or 'etdrk2'), "
                "which keeps their amplitude ('semi_implicit' is stable but damps a mode of "
                "frequency w by about (dt w)^2 / 2 per step)"
            )
        if stable is not None and self.dt > stable:
            raise ValueError(
                f"dt must be <= {stable:.6g} for the explicit scheme of {type(self).__name__} "
                f"(its stability limit on this grid), got {self.dt}"
            )
        self.implicit_solve = self.make_implicit_solver() if scheme == "semi_implicit" else None
        self.exponential_map = self.make_exponential_map() if scheme == "exponential" else None
        self.exponential_propagator = (
            self.make_propagator() if scheme in EXPONENTIAL_SCHEMES else None
        )

    # -- what a subclass defines -------------------------------------------------------------

    @abc.abstractmethod
    def linear(self, x: jax.Array) -> jax.Array:
        """The linear part ``A X`` (homogeneous: boundary offsets belong in :meth:`nonlinear`)."""

    def nonlinear(self, t: jax.Array, x: jax.Array) -> jax.Array:
        """The explicit part ``F(t, X)``, including constant boundary forcing. Default 0."""
        return jnp.zeros_like(x)

    #: names of the state channels for figures (the constructor's ``channel_names``)
    channel_names: tuple[str, ...] | None = None

    #: ``X_0`` as :func:`parse_initial` leaves it: None (zero), an array of a state's values,
    #: or ``key -> array``; read by the default :meth:`initial_state`.
    initial: np.ndarray | Callable[[jax.Array], jax.Array] | None = None

    def initial_state(self, key: jax.Array) -> jax.Array:
        """``X_0``, shape ``state_shape``; may use ``key`` for a random initial condition.
        Default: from :attr:`initial` (zero if None)."""
        if self.initial is None:
            return jnp.zeros(self.state_shape)
        if callable(self.initial):
            return jnp.reshape(self.initial(key), self.state_shape)
        return jnp.asarray(self.initial, dtype=jnp.zeros(()).dtype).reshape(self.state_shape)

    def max_stable_dt(self) -> float | None:
        """Largest stable ``dt`` of the explicit scheme on this grid, or None if not known."""
        return None

    # -- physical coefficients as traced values ---------------------------------------------

    def coefficients(self) -> dict[str, float]:
        """The physical coefficients that :meth:`bind` can replace by traced values (e.g.
        ``{"diffusivity": 0.1}``); none by default."""
        return {}

    def bind(self, values: dict) -> AbstractSPDE:
        """This SPDE with some of its :meth:`coefficients` set to ``values`` (JAX scalars,
        traced under ``jit``, ``vmap`` or ``grad``): a copy whose step is a differentiable
        function of them. A rollout binds ``design["physics"]`` this way, so a study can
        ``vmap`` over coefficients, or ``jax.grad`` a loss with respect to one (the co-design of
        physical parameters)."""
        known = self.coefficients()
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(
                f"{type(self).__name__} has no traceable coefficient(s) {', '.join(unknown)}; "
                f"it has: {', '.join(known) or 'none'}"
            )
        return self._bound(dict(values))

    def _bound(self, values: dict) -> AbstractSPDE:
        """The copy :meth:`bind` returns; a subclass with coefficients implements it."""
        raise NotImplementedError

    # -- noise ------------------------------------------------------------------------------

    noise_covariance = None  # None: cylindrical (white) noise; see with_noise_covariance

    def with_noise_covariance(self, covariance) -> AbstractSPDE:
        """A copy of this SPDE driven by Q-Wiener noise ``Q^{1/2} dW`` instead of white noise.

        Args:
            covariance: a :class:`~stso_jax.coloured_noise.SpectralCovariance` on this SPDE's
                grid (the same ``Q`` on every noise channel), or None for white noise.
        Returns:
            a shallow copy (grid, solvers and operators shared) whose rollouts draw coloured
            noise and weigh the control by its Cameron–Martin norm under ``Q``
            (:mod:`stso_jax.coloured_noise`); this SPDE is unchanged.
        """
        if covariance is not None:
            if not isinstance(covariance, SpectralCovariance):
                raise ValueError(
                    "covariance must be a stso_jax.SpectralCovariance or None, got "
                    f"{type(covariance).__name__}"
                )
            if not self.grid.matches(covariance.grid):
                raise ValueError(
                    f"covariance must be on the SPDE's grid {self.grid}, got {covariance.grid}"
                )
        other = copy.copy(self)
        other.noise_covariance = covariance
        return other

    @property
    def modal_solver(self) -> SeparableImplicitSolver | SpectralImplicitSolver | None:
        """A solver whose orthonormal modal coordinates ``c = Q^T X`` make the whole step
        pointwise, ``c_{n+1} = s * (c_n + Q^T impulse_n)``, or None (the default).

        Only a semi-implicit step with ``F = 0`` and ``G`` the identity on the one channel has
        that form; the rollout then steps in modal coordinates, which takes one change of
        basis per step (to give the policy and the cost ``X_n``) instead of the solve's two.
        """
        return None

    def linear_symbol(self) -> np.ndarray | None:
        """The eigenvalues of :meth:`linear` if it is diagonal in the grid's transform basis
        (:func:`~stso_jax.solvers.diagonal_symbol`), float64 in the basis's coefficient layout
        (``SpectralBasis(grid).shape``); else None."""
        return diagonal_symbol(self.linear, SpectralBasis(self.grid), self.state_shape)

    def make_implicit_solver(self) -> Callable[[jax.Array], jax.Array]:
        """Builds ``rhs -> (I - dt A)^{-1} rhs``. Default: the spectral solve where ``A`` is
        diagonal in the grid's transform basis and the grid is at least as large as
        :func:`~stso_jax.solvers.use_spectral` asks, else a dense inverse of ``A``'s matrix."""
        if use_spectral(self.grid):
            symbol = self.linear_symbol()
            if symbol is not None:
                return SpectralImplicitSolver(SpectralBasis(self.grid), symbol, self.dt)
        matrix = dense_matrix(self.linear, self.state_shape)
        return DenseImplicitSolver(matrix, self.dt, self.state_shape)

    def make_exponential_map(self) -> Callable[[jax.Array], jax.Array]:
        """Builds ``x -> e^{dt A} x`` for the ``"exponential"`` scheme. Default: the dense matrix
        exponential of ``A``'s matrix (states of at most 2048 values)."""
        size = int(np.prod(self.state_shape))
        if size > DENSE_MAX_SIZE:
            raise ValueError(
                f"scheme 'exponential' needs a dense e^(dt A) here, at most {DENSE_MAX_SIZE} "
                f"state values, got {size}; use 'etd1' or 'etdrk2' on a grid where A is "
                "diagonal in the transform basis"
            )
        matrix = dense_matrix(self.linear, self.state_shape)
        return DenseLinearMap(scipy.linalg.expm(self.dt * matrix), self.state_shape)

    def make_propagator(self) -> SpectralPropagator | DensePropagator:
        """``e^{hA}``, ``phi_1(hA)``, ``phi_2(hA)`` for the exponential schemes: spectral where
        ``A`` is diagonal in the grid's transform basis (any grid size), else dense (states of
        at most 2048 values)."""
        symbol = self.linear_symbol()
        if symbol is not None:
            return SpectralPropagator(SpectralBasis(self.grid), symbol, self.dt)
        size = int(np.prod(self.state_shape))
        if size > DENSE_MAX_SIZE:
            raise ValueError(
                f"scheme {self.scheme!r} needs a linear part diagonal in the grid's transform "
                f"basis on a state of more than {DENSE_MAX_SIZE} values (got {size}): "
                f"{type(self).__name__}.linear is not (stso_jax.solvers.diagonal_symbol: "
                "it couples channels, varies in space, or has odd-order differences such as "
                "advection)"
            )
        matrix = dense_matrix(self.linear, self.state_shape)
        return DensePropagator(matrix, self.dt, self.state_shape)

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
        if self.scheme == "exponential":
            return self.exponential_map(self.inject(x + self.dt * self.nonlinear(t, x), impulse))
        if self.scheme in EXPONENTIAL_SCHEMES:
            return self._exponential_step(x, t, impulse)
        rhs = self.inject(x + self.dt * self.nonlinear(t, x), impulse)
        return self.implicit_solve(rhs)

    def _exponential_step(self, x, t, impulse):
        """ETD1 / ETDRK2 (module docstring), each vector taken to the propagator's basis once."""
        p, h = self.exponential_propagator, self.dt
        forcing = h * self.nonlinear(t, x)
        kick = self.inject(jnp.zeros_like(x), impulse)  # G impulse
        if self.scheme == "etd1":
            c = p.apply("exp", p.to_basis(x)) + p.apply("phi1", p.to_basis(forcing + kick))
            return p.from_basis(c)
        c = p.apply("exp", p.to_basis(x)) + p.apply("phi1", p.to_basis(forcing))
        stage = p.from_basis(c)
        correction = h * self.nonlinear(t + h, stage) - forcing
        c = c + p.apply("phi2", p.to_basis(correction)) + p.apply("phi1", p.to_basis(kick))
        return p.from_basis(c)


class SemilinearSPDE(AbstractSPDE):
    """An SPDE given by plain functions, for equations defined in a user's own script.

    Args:
        grid, dt, scheme, n_channels, noise_channels, noise_gain, channel_names: as
            :class:`AbstractSPDE`.
        linear: ``x -> A x``, state shape in and out; must be linear in ``x`` (checked at
            construction on random states in float64: a cubic or a constant term belongs in
            ``nonlinear``).
        initial_state: ``key -> X_0``; a random one whose law is known may say so with a
            ``moments()`` method returning the mean ``state_shape`` and the covariance
            ``(size, size)`` of the flattened state (C order, channel by channel), which the
            exact LQ baselines need (:func:`stso_jax.baselines.initial_moments`).
        nonlinear: ``(t, x) -> F(t, x)``; default 0.
        solver: the implicit solve of ``"semi_implicit"``: ``"auto"`` (spectral where
            ``linear`` is diagonal in the grid's transform basis and the grid is large enough,
            :func:`~stso_jax.solvers.use_spectral`; else dense), ``"dense"``, or
            ``"spectral"`` (a ValueError if ``linear`` is not diagonal in that basis).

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
        channel_names: tuple[str, ...] | None = None,
        solver: str = "auto",
    ):
        self.solver = _checks.one_of("solver", solver, SOLVERS)
        for name, fn in (("linear", linear), ("initial_state", initial_state)):
            if not callable(fn):
                raise ValueError(f"{name} must be a callable, got {type(fn).__name__}")
        if nonlinear is not None and not callable(nonlinear):
            raise ValueError(
                f"nonlinear must be a callable or None, got {type(nonlinear).__name__}"
            )
        check_grid(grid, "SemilinearSPDE")
        state_shape = (_checks.positive_int("n_channels", n_channels), *grid.shape)
        x0 = jax.eval_shape(initial_state, jax.random.key(0))
        _checks.shape("initial_state(key)", x0.shape, state_shape)
        _checks.shape("linear(x)", jax.eval_shape(linear, x0).shape, state_shape)
        if nonlinear is not None:
            t0 = jax.ShapeDtypeStruct((), x0.dtype)
            _checks.shape("nonlinear(t, x)", jax.eval_shape(nonlinear, t0, x0).shape, state_shape)
        check_linear(linear, state_shape)
        self._linear = linear
        self._nonlinear = nonlinear
        self.initial = initial_state  # a moments() method states its law (the LQ baselines)
        super().__init__(
            grid,
            dt,
            scheme=scheme,
            n_channels=n_channels,
            noise_channels=noise_channels,
            noise_gain=noise_gain,
            channel_names=channel_names,
        )

    def linear(self, x):
        return self._linear(x)

    def max_stable_dt(self) -> float | None:
        """The explicit scheme's limit from ``linear`` alone, None for the other schemes.

        Euler's step multiplies a mode of eigenvalue ``lambda`` by ``1 + dt lambda``; the
        decaying modes (``Re lambda < 0``) stay bounded for ``dt <= -2 Re(lambda) /
        |lambda|^2``, the smallest of which is returned (``2 / |lambda|`` for the Laplacian's
        ``lambda ~ -4 d eps / dx^2``: ``dx^2 / (2 d eps)``). An oscillating mode that does not
        decay (``Re lambda >= 0``, ``Im lambda != 0``: central advection without diffusion) is
        amplified at every ``dt``, and the limit is then 0 (the scheme is refused, as the
        beam's is); real growing modes are the equation's own. The eigenvalues come from the
        symbol where ``linear`` is diagonal in the grid's transform basis, else from its dense
        matrix (states of at most 2048 values, 1024 where the matrix is not symmetric: seconds
        of eigenvalues at that size; None above, unchecked). The condition is on the
        eigenvalues only: for a non-normal linear part (advection between walls) it is
        necessary, not sufficient, and the nonlinear part is not looked at either, so a
        smaller ``dt`` may still be needed."""
        if self.scheme != "explicit":
            return None
        symbol = self.linear_symbol()
        size = int(np.prod(self.state_shape))
        if symbol is not None:
            eigenvalues = np.asarray(symbol, complex).ravel()
        elif size > DENSE_MAX_SIZE:
            return None
        elif _symmetric(self.linear, self.state_shape):
            matrix = dense_matrix(self.linear, self.state_shape)
            eigenvalues = np.linalg.eigvalsh(0.5 * (matrix + matrix.T)).astype(complex)
        elif size <= EXPLICIT_CHECK_MAX_NONSYMMETRIC:
            eigenvalues = np.linalg.eigvals(dense_matrix(self.linear, self.state_shape))
        else:
            return None
        tolerance = 1e-9 * max(float(np.abs(eigenvalues).max()), 1e-300)
        oscillating = np.abs(eigenvalues.imag) > tolerance
        if np.any(oscillating & (eigenvalues.real >= -tolerance)):
            return 0.0
        decaying = eigenvalues[eigenvalues.real < -tolerance]
        if decaying.size == 0:
            return None
        return float(np.min(-2.0 * decaying.real / np.abs(decaying) ** 2))

    def make_implicit_solver(self):
        if self.solver == "auto":
            return super().make_implicit_solver()
        if self.solver == "dense":
            matrix = dense_matrix(self.linear, self.state_shape)
            return DenseImplicitSolver(matrix, self.dt, self.state_shape)
        symbol = self.linear_symbol()
        if symbol is None:
            raise ValueError(
                "solver='spectral' needs linear to be diagonal in the grid's transform basis "
                "(constant-coefficient even-order differences, each channel on its own; "
                "stso_jax.solvers.diagonal_symbol); use solver='auto' or 'dense'"
            )
        return SpectralImplicitSolver(SpectralBasis(self.grid), symbol, self.dt)

    def nonlinear(self, t, x):
        if self._nonlinear is None:
            return jnp.zeros_like(x)
        return self._nonlinear(t, x)


def _symmetric(fn: Callable[[jax.Array], jax.Array], state_shape: tuple[int, ...]) -> bool:
    """Whether the linear map ``fn`` is symmetric, ``<fn(x), y> = <x, fn(y)>``, on two random
    states (float64): decides the eigensolver without building the matrix twice."""
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        x, y = (jnp.asarray(rng.normal(size=state_shape)) for _ in range(2))
        left, right = float(jnp.vdot(fn(x), y)), float(jnp.vdot(x, fn(y)))
        scale = float(jnp.linalg.norm(fn(x)) * jnp.linalg.norm(y)) + 1e-300
    return abs(left - right) <= 1e-10 * scale


def check_channel_names(names, n_channels: int) -> tuple[str, ...] | None:
    """``names`` as a tuple of ``n_channels`` non-empty strings (or None), else a
    ``ValueError`` naming ``channel_names``."""
    if names is None:
        return None
    if not isinstance(names, tuple | list) or not all(isinstance(n, str) and n for n in names):
        raise ValueError(f"channel_names must be a tuple of non-empty strings, got {names!r}")
    names = tuple(names)
    if len(names) != n_channels:
        raise ValueError(
            f"channel_names must name each of the {n_channels} channel(s), got {len(names)}: "
            f"{names!r}"
        )
    return names


def parse_initial(initial, shape: tuple[int, ...]):
    """An SPDE's ``initial`` argument checked: None, ``key -> array``, or an array of
    ``shape`` (returned as float64); ``ValueError`` naming ``initial`` otherwise."""
    if initial is None or callable(initial):
        return initial
    initial = np.asarray(initial, dtype=np.float64)
    _checks.shape("initial", initial.shape, tuple(shape))
    return initial


def check_linear(fn: Callable[[jax.Array], jax.Array], state_shape: tuple[int, ...]) -> None:
    """Raise ``ValueError`` naming ``linear`` unless ``fn(a x + b y) = a fn(x) + b fn(y)`` for
    random states ``x, y`` and scalars ``a, b`` (float64, relative tolerance 1e-9).

    The implicit and exponential steps factorise ``A`` from its action on unit vectors; a map
    that is not linear would be replaced, silently, by some linear map.
    """
    rng = np.random.default_rng(0)
    x, y = rng.standard_normal((2, *state_shape))
    a, b = 1.7, -0.6
    with jax.enable_x64(True):
        images = jax.jit(jax.vmap(fn))(jnp.asarray(np.stack([x, y, a * x + b * y])))
        fx, fy, combined = np.asarray(images, dtype=np.float64)
    expected = a * fx + b * fy
    scale = max(np.abs(a * fx).max(), np.abs(b * fy).max(), np.finfo(np.float64).tiny)
    error = np.abs(combined - expected).max()
    if not np.isfinite(error) or error > 1e-9 * scale:
        raise ValueError(
            "linear must be a linear map of the state (linear(a x + b y) = a linear(x) + "
            f"b linear(y)); on random states it is off by {error:.3g} (relative "
            f"{error / scale:.3g}). Put nonlinear terms and constant forcing in nonlinear."
        )
