"""Rollouts: one trajectory as a ``lax.scan`` over time, a batch as a ``vmap`` over keys.

Per step ``n`` (time ``t_n = n dt``), for one rollout:

    u_n   = gain * policy(X_n, t_n / T)                     (N,)
    Phi_n = actuation.force(u_n, X_n)                       (noise channels, *grid)
    dW_n  ~ Normal(0, dt / dV) i.i.d.                       (noise channels, *grid)
    X_{n+1} = spde.step(X_n, t_n, dt Phi_n + rho^{-1/2} dW_n)
    J += running_cost(t_n, X_n) dt (n >= 1),  N += <Phi_n, dW_n> dV,  P += |Phi_n|^2 dV dt

and ``J += running_cost(t_K, X_K) dt + terminal_cost(X_K)`` at the end: ``J`` sums the
running cost over ``X_1 .. X_K``. ``exp(-sqrt(rho) N - rho/2 P)`` is then exactly the
density of the uncontrolled chain over the controlled one along the sampled path. Under
coloured noise (:meth:`~stso_jax.spde.base.AbstractSPDE.with_noise_covariance`) the step
draws the white coefficients ``xi_n = B^T dW_n``, the impulse carries ``Q^{1/2} dW_n`` and
``N``, ``P`` pair ``Q^{-1/2} Phi_n`` with ``dW_n`` (:mod:`stso_jax.coloured_noise`).

Modal coordinates. When the SPDE has a :attr:`~stso_jax.spde.base.AbstractSPDE.modal_solver`
(a semi-implicit step that is diagonal in an orthonormal basis ``Q``, e.g. the heat equation
with the separable solve) and the actuation is a footprint, the carry is ``c_n = Q^T X_n``
instead of ``X_n``: ``X_n = Q c_n`` is formed once per step for the policy and the cost, the
footprints are changed to the basis once per rollout, ``dW_n`` is drawn as modal coefficients
and ``c_{n+1} = s * (c_n + dt Q^T Phi_n + rho^{-1/2} dW_n)``. Because ``Q`` is orthogonal this
is the same chain in law (white noise is white in any orthonormal basis) and the same
``N``, ``P`` (inner products are kept), at one change of basis per step instead of the solve's
two.
A :class:`~stso_jax.policies.ModalMLP` policy on the separable solve's basis reads its
coefficients off ``c_n`` (a gather: its modes are the basis's, up to sign), and a
:class:`~stso_jax.cost.TrackingCost` is then scored on ``X_n`` formed only on the rows of each
axis where its weights are nonzero, and of those only at the nodes it weights
(:func:`~stso_jax.cost.cost_support`): at 64 x 64 heat2d's five regions need 40 of 64 rows
per axis and 872 of the 4096 nodes, so the change of basis shrinks to 40 / 64 of its work and
the state a rematerialised step keeps to 872 values per rollout. A key gives another noise
path in modal coordinates than in the state's (e.g. ``solver="dense"``): the same law, not
common random numbers.

Keys: a rollout splits its key into ``(key_init, key_noise)``; the increment of step ``n`` is a
pure function of ``(key_noise, n)`` (:mod:`stso_jax.noise`), and the step index is the scan
input. Rollout ``r`` of a batch with key ``k`` has the key :func:`rollout_keys` gives it,
``split(k, R)[r]``, which does not depend on ``R`` (JAX's partitionable Threefry): the same
noise however many rollouts a batch has and however they are chunked (held-out evaluation)
or laid out over devices.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import flax.struct
import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name
from jax.custom_batching import custom_vmap
from jax.sharding import Mesh

from stso_jax import _checks
from stso_jax.actuation import FootprintActuation
from stso_jax.coloured_noise import noise_model
from stso_jax.cost import cost_support
from stso_jax.policies.modal import ModalMLP, coefficient_reader
from stso_jax.problem import Design, Problem
from stso_jax.sharding import check_divisible, shard_rollouts
from stso_jax.solvers import SeparableImplicitSolver, SpectralImplicitSolver
from stso_jax.spde.base import AbstractSPDE

# Named scopes of the parts of a step; they label the compiled ops, forward and backward, for
# benchmarks/profile_update.py.
STEP_SCOPES = ("policy", "actuation", "noise", "dynamics", "cost", "girsanov")
POLICY, ACTUATION, NOISE, DYNAMICS, COST, GIRSANOV = STEP_SCOPES


@flax.struct.dataclass
class Trajectory:
    """What one rollout returns (a batch adds a leading rollout axis to every field).

    Attributes:
        state_cost: ``J``, scalar.
        noise_term: ``N = sum_n <Phi_n, dW_n> dV``, scalar; under Q-Wiener noise
            ``sum_n <Q^{-1/2} Phi_n, dW_n> dV`` with ``dW_n`` the white increments that
            ``Q^{1/2}`` colours (the pairing of the Cameron–Martin norm, docs/concepts.md §2).
        energy_term: ``P = sum_n |Phi_n|^2 dV dt``, scalar; under Q-Wiener noise
            ``sum_n |Q^{-1/2} Phi_n|^2 dV dt``.
        surrogate: the likelihood-ratio surrogate, scalar (None unless ``score_function``).
        controls: ``u_n``, ``(K, N)``.
        states: ``X`` at times ``0, s dt, 2 s dt, ..., T`` for ``save_every = s``,
            ``(K / s + 1, C, *grid)``; None when states are not saved.
    """

    state_cost: jax.Array
    noise_term: jax.Array
    energy_term: jax.Array
    surrogate: jax.Array | None
    controls: jax.Array
    states: jax.Array | None = None


class _StateCoordinates:
    """The rollout's carry is the state itself; the step is ``spde.step``."""

    modal = False

    def __init__(self, problem: Problem, spde: AbstractSPDE | None = None):
        self.problem = problem
        self.spde = problem.spde if spde is None else spde
        self.actuation = problem.actuation
        self.cost = problem.cost  # what observe's cost view is scored by
        self.noise_shape = self.spde.noise_shape

    def encode(self, x):
        return x

    def decode(self, z):
        return z

    def observe(self, z):
        """``(what the policy reads, what the cost scores)`` of the carry ``z``."""
        x = self.decode(z)
        return x, x

    def controls(self, policy_params, seen, t):
        return self.problem.controls(policy_params, seen, t)

    def prepare(self, params):
        return self.actuation.prepare(params)

    def force(self, prepared, u, x):
        return self.actuation.force(prepared, u, x)

    def advance(self, z, t, impulse):
        return self.spde.step(z, t, impulse)


class _ModalCoordinates(_StateCoordinates):
    """The carry is ``c = Q^T X`` of the SPDE's modal solver (module docstring); forces, noise
    and impulses are modal coefficients of shape ``solver.modal_shape``."""

    modal = True

    def __init__(self, problem: Problem):
        super().__init__(problem)
        self.solver = self.spde.modal_solver
        self.noise_shape = self.solver.modal_shape
        # A ModalMLP reads its coefficients off the carry, and the cost then needs X only
        # where its weights are (module docstring).
        self.reader = self.support = None
        if (
            type(problem.policy) is ModalMLP
            and type(problem).controls is Problem.controls
            and isinstance(self.solver, SeparableImplicitSolver)
        ):
            self.reader = coefficient_reader(
                problem.policy, self.solver.bases, self.solver.axis_order
            )
        if self.reader is not None:
            self.support = cost_support(problem.cost, self.spde.state_shape)
            if self.support is not None:
                self.cost = self.support.cost

    def encode(self, x):
        return self.solver.to_modal(x)

    def decode(self, z):
        # named, so that a rematerialised step keeps X_n rather than recomputing it
        return checkpoint_name(self.solver.from_modal(z), "state")

    def observe(self, z):
        if self.reader is None:
            return super().observe(z)
        # X where the cost sees it (the whole field, or the nodes of its support) and the
        # policy's coefficients, both kept by a rematerialised step: its backward then
        # needs no c_n
        if self.support is None:
            x = self.solver.from_modal(z)
        else:
            x = self.solver.from_modal(z, self.support.rows)
            if self.support.points is not None:
                x = x.reshape(-1)[self.support.points]
        return checkpoint_name(self.reader(z), "state"), checkpoint_name(x, "state")

    def controls(self, policy_params, seen, t):
        if self.reader is None:
            return super().controls(policy_params, seen, t)
        return self.problem.controls(policy_params, seen, t, method="head")

    def prepare(self, params):
        return self.solver.to_modal(self.actuation.prepare(params))  # (N, *modal field)

    def force(self, prepared, u, x):
        return _combine(prepared, u)[None]

    def advance(self, z, t, impulse):
        return jnp.asarray(self.solver.modal_symbol, z.dtype) * (z + impulse)


@jax.custom_vjp
def _combine(prepared, u):
    """``sum_i u_i m_i``: the modal force of footprints ``prepared`` ``(N, *field)`` and
    controls ``u`` ``(N,)``.

    Its VJP is written out for the rollouts' ``vmap`` (:func:`_combine_vjp`): autodiff's own
    rule gives every rollout its own footprint cotangent ``(N, *field)``, accumulated over the
    steps and summed over the rollouts at the end, and makes XLA:CPU copy the force's
    cotangent transposed every step; at 64 x 64 that was most of the actuation's backward
    pass (``benchmarks/profile_update.py --workload heat2d --set n=64``)."""
    return jnp.tensordot(u, prepared, axes=1)


def _combine_fwd(prepared, u):
    return _combine(prepared, u), (prepared, u)


def _combine_bwd(res, g):
    return _combine_vjp(*res, g)


def _combine_cotangents(prepared, u, g, rollout_axis: bool):
    """``(ct_prepared, ct_u)`` of :func:`_combine` for the force's cotangent ``g``; with
    ``rollout_axis``, ``u`` ``(R, N)`` and ``g`` ``(R, *field)`` are R rollouts' and
    ``ct_prepared`` is summed over them (one matrix product contracting R)."""
    lead = 1 if rollout_axis else 0
    field_axes = tuple(range(lead, g.ndim))
    ct_u = jnp.tensordot(g, prepared, axes=(field_axes, tuple(range(1, prepared.ndim))))
    ct_prepared = jnp.tensordot(u, g, axes=(tuple(range(lead)), tuple(range(lead))))
    return ct_prepared, ct_u


@custom_vmap
def _combine_vjp(prepared, u, g):
    return _combine_cotangents(prepared, u, g, rollout_axis=False)


@_combine_vjp.def_vmap
def _combine_vjp_batched(axis_size, in_batched, prepared, u, g):
    """Under ``vmap`` over rollouts with shared footprints, the footprints' cotangent comes
    out summed over the batch, as the gradient of a batched loss needs (``grad(vmap(...))``,
    how the library differentiates rollouts); per-example gradients of the footprints
    (``vmap(grad(...))``) would get that sum for every example. Footprints batched too (e.g.
    ``vmap`` over designs): the default batching."""
    prepared_batched, u_batched, g_batched = in_batched
    if prepared_batched:
        args = [
            a if b else jnp.broadcast_to(a, (axis_size, *a.shape))
            for a, b in zip((prepared, u, g), in_batched)
        ]
        per_example = functools.partial(_combine_cotangents, rollout_axis=False)
        return jax.vmap(per_example)(*args), (True, True)
    if not u_batched:
        u = jnp.broadcast_to(u, (axis_size, *u.shape))
    if not g_batched:
        g = jnp.broadcast_to(g, (axis_size, *g.shape))
    return _combine_cotangents(prepared, u, g, rollout_axis=True), (False, True)


_combine.defvjp(_combine_fwd, _combine_bwd)


def state_coordinates(problem: Problem, spde: AbstractSPDE | None = None) -> _StateCoordinates:
    """The coordinates a rollout of ``problem`` steps in: modal where the SPDE has a
    ``modal_solver`` (one channel, by its contract) and the actuation is a
    :class:`~stso_jax.actuation.FootprintActuation` with its linear force ``m^T u``, the state
    otherwise. Under coloured noise only a spectral modal solver qualifies (its basis is the
    covariance's). With ``spde`` in place of the problem's own (one bound to traced
    coefficients, ``design["physics"]``) always the state: the modal basis is built once, for
    the problem's coefficients."""
    actuation = problem.actuation
    spde = problem.spde if spde is None else spde
    if spde is not problem.spde:
        return _StateCoordinates(problem, spde)
    solver = spde.modal_solver
    if (
        solver is not None
        and isinstance(actuation, FootprintActuation)
        and actuation.linear_force
        and (spde.noise_covariance is None or isinstance(solver, SpectralImplicitSolver))
    ):
        return _ModalCoordinates(problem)
    return _StateCoordinates(problem)


@dataclasses.dataclass(frozen=True)
class RolloutOptions:
    """How a rollout runs: what it saves, whether it is controlled, how it is differentiated.

    Attributes:
        save_every: save the state every this many steps (must divide the step count); None
            saves no states, which is what training needs.
        controlled: False sets ``u = 0`` (the uncontrolled system; the policy is not called).
        score_function: the likelihood-ratio mode (what
            :class:`~stso_jax.loss.LikelihoodRatio` needs): the policy sees
            ``stop_gradient(X)``, the dynamics see ``stop_gradient(Phi)``, and ``surrogate``
            accumulates ``-sqrt(rho) <Phi, dW + sqrt(rho) sg(Phi) dt> dV + rho/2 |Phi|^2 dV dt``,
            whose gradient is ``-sqrt(rho) sum_n <dPhi/dTheta, dW_n> dV``.
        noise_term_gradient: False accumulates the noise term ``N = sum_n <Phi_n, dW_n> dV``
            with ``Phi`` held constant: the same value, no gradient, and the backward pass
            keeps a noise increment only where the SPDE's step needs it for its own
            derivative (a step nonlinear in the impulse). For an estimator whose value does
            not use ``N`` (``direct``) the gradient is the same and the update faster
            (heat2d: 5-8 %, docs/extending.md §7).
        remat: rematerialise each step in the backward pass; only the carry, the noise
            increment of each step (where the gradient needs it) and in modal coordinates
            ``X_n`` are kept (memory ~ n_steps x (state + noise), or 2 state + noise in modal
            coordinates, per rollout at most).
        unroll: ``lax.scan`` unroll factor (>= 1).
    """

    save_every: int | None = None
    controlled: bool = True
    score_function: bool = False
    noise_term_gradient: bool = True
    remat: bool = False
    unroll: int = 1

    def __post_init__(self):
        if self.save_every is not None:
            _checks.positive_int("save_every", self.save_every)
        _checks.positive_int("unroll", self.unroll)
        if self.score_function and not self.controlled:
            raise ValueError("score_function=True needs controlled=True")


def rollout(
    problem: Problem,
    design: Design,
    key: jax.Array,
    *,
    options: RolloutOptions = RolloutOptions(),
) -> Trajectory:
    """Simulate one controlled (or uncontrolled) trajectory.

    Args:
        problem: the static problem.
        design: ``{"policy", "actuators"}`` pytree (traced).
        key: PRNG key of this rollout.
        options: what to save, whether to control, how to differentiate
            (:class:`RolloutOptions`; the default: controlled, no states saved).
    """
    save_every, controlled = options.save_every, options.controlled
    score_function, remat, unroll = options.score_function, options.remat, options.unroll
    noise_term_gradient = options.noise_term_gradient
    n_steps = problem.n_steps
    _check_save_every(problem, save_every)
    spde, actuation = problem.spde, problem.actuation
    if "physics" in design:  # physical coefficients as design variables (AbstractSPDE.bind)
        spde = spde.bind(design["physics"])
    dt, dV, rho = problem.dt, problem.grid.dV, problem.rho
    sqrt_rho = math.sqrt(rho)
    sg = jax.lax.stop_gradient
    coords = state_coordinates(problem, spde)
    cost = coords.cost
    noise_law = noise_model(spde, coords.noise_shape, modal=coords.modal)

    key_init, key_noise = jax.random.split(key)
    x0 = spde.initial_state(key_init)
    dtype = x0.dtype
    prepared = coords.prepare(design["actuators"]) if controlled else None

    def step(carry, n):
        z, (j, noise, energy, surrogate) = carry
        t = n * dt
        with jax.named_scope(DYNAMICS):
            seen, x = coords.observe(z)
        seen = sg(seen) if score_function else seen
        if controlled:
            with jax.named_scope(POLICY):
                u = coords.controls(design["policy"], seen, t)
            with jax.named_scope(ACTUATION):
                phi = coords.force(prepared, u, seen).astype(dtype)
        else:
            u = jnp.zeros((actuation.n_actuators,), dtype)
            phi = jnp.zeros(coords.noise_shape, dtype)
        with jax.named_scope(NOISE):
            dw = checkpoint_name(noise_law.increment(key_noise, n, dt, dV, dtype), "noise")
            kick = noise_law.kick(dw)
        phi_dynamics = sg(phi) if score_function else phi
        with jax.named_scope(DYNAMICS):
            z_next = coords.advance(z, t, dt * phi_dynamics + kick / sqrt_rho)
        with jax.named_scope(COST):
            # the cost of X_n (n >= 1) here and X_K's after the scan: the sum of
            # running(t_n, X_n) dt over n = 1..K in that order. Scoring the carry X_n rather
            # than X_{n+1} lets a rematerialised step's backward pass skip recomputing
            # X_{n+1} (and keeping dW_n for it); a modal step does not form X_{n+1} at all.
            j = j + jnp.where(n > 0, cost.running(t, x), 0.0) * dt
        with jax.named_scope(GIRSANOV):
            # Phi as it pairs with dW: Phi itself under white noise, Q^{-1/2} Phi under coloured
            paired = noise_law.cameron_martin(phi_dynamics)
            noise = noise + jnp.sum((paired if noise_term_gradient else sg(paired)) * dw) * dV
            energy = energy + jnp.sum(paired**2) * dV * dt
            if score_function:
                shifted = dw + sqrt_rho * paired * dt
                paired_phi = noise_law.cameron_martin(phi)
                surrogate = surrogate + (
                    -sqrt_rho * jnp.sum(paired_phi * shifted) * dV
                    + 0.5 * rho * jnp.sum(paired_phi**2) * dV * dt
                )
        return (z_next, (j, noise, energy, surrogate)), u

    if remat:
        # Saves the carry, the noise increment (if the gradient needs it) and (in modal
        # coordinates, where it is not the carry) the state per step and recomputes the rest
        # of the step backwards: memory O(n_steps * (state + noise)) and, on CPU, faster than
        # storing every residual (and than regenerating the noise, the costliest part of a step).
        step = jax.checkpoint(
            step, policy=jax.checkpoint_policies.save_only_these_names("noise", "state")
        )

    def chunk(carry, steps):
        carry, u = jax.lax.scan(step, carry, steps, unroll=unroll)
        return carry, (u, coords.decode(carry[0]))

    zero = jnp.zeros((), dtype)
    carry0 = (coords.encode(x0), (zero, zero, zero, zero))
    if save_every is None:
        (z_final, sums), controls = jax.lax.scan(step, carry0, jnp.arange(n_steps), unroll=unroll)
        states = None
    else:
        steps = jnp.arange(n_steps).reshape(n_steps // save_every, save_every)
        (z_final, sums), (controls, saved) = jax.lax.scan(chunk, carry0, steps)
        controls = controls.reshape(n_steps, -1)
        states = jnp.concatenate([x0[None], saved], axis=0)
    x_final = coords.observe(z_final)[1]

    j, noise, energy, surrogate = sums
    j = j + cost.running(jnp.asarray(n_steps, jnp.int32) * dt, x_final) * dt  # as t_n in the scan
    return Trajectory(
        state_cost=j + cost.terminal(x_final),
        noise_term=noise,
        energy_term=energy,
        surrogate=surrogate if score_function else None,
        controls=controls,
        states=states,
    )


def rollout_keys(key: jax.Array, count: int) -> jax.Array:
    """The keys of rollouts ``0 .. count - 1`` of a batch with key ``key``, shape ``(count,)``:
    rollout ``r``'s key is the same whatever the batch size (needs
    ``jax_threefry_partitionable``, JAX's default)."""
    _checks.positive_int("count", count)
    return jax.random.split(key, count)


def _check_save_every(problem: Problem, save_every: int | None) -> None:
    if save_every is not None and problem.n_steps % save_every:
        raise ValueError(f"save_every must divide n_steps={problem.n_steps}, got {save_every}")


def batch_rollout(
    problem: Problem,
    design: Design,
    key: jax.Array,
    n_rollouts: int,
    *,
    mesh: Mesh | None = None,
    options: RolloutOptions = RolloutOptions(),
) -> Trajectory:
    """``n_rollouts`` independent rollouts, rollout ``r`` from ``split(key, n_rollouts)[r]``.

    Args:
        problem, design: as :func:`rollout`.
        key: batch key.
        n_rollouts: R (>= 1; a multiple of the mesh size).
        mesh: optional :func:`~stso_jax.sharding.rollout_mesh`; the rollouts are split over its
            devices (same values as without a mesh).
        options: :class:`RolloutOptions` of every rollout.
    Returns:
        a :class:`Trajectory` whose fields have a leading axis of length R.
    Raises:
        ValueError: a concrete (not traced) ``design`` that :meth:`Problem.check_design`
            refuses (positions off the grid, a width <= 0, another policy's shapes), which
            would otherwise simulate without a word or give NaN.
    """
    _checks.positive_int("n_rollouts", n_rollouts)
    check_divisible(n_rollouts, mesh)
    _check_save_every(problem, options.save_every)  # here, not from inside the vmap
    if not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(design)):
        problem.check_design(jax.device_get(design))
    keys = rollout_keys(key, n_rollouts)
    return keyed_rollouts(problem, design, keys, mesh=mesh, options=options)


def keyed_rollouts(
    problem: Problem,
    design: Design,
    keys: jax.Array,
    *,
    mesh: Mesh | None = None,
    options: RolloutOptions = RolloutOptions(),
) -> Trajectory:
    """One rollout per key of ``keys`` (shape ``(R,)``), vmapped, and split over the devices of
    ``mesh`` (R a multiple of its size): the one batch path, of training
    (:func:`batch_rollout`) and of held-out evaluation (chunks of :func:`rollout_keys`)."""

    def local(design, keys):
        return jax.vmap(lambda k: rollout(problem, design, k, options=options))(keys)

    if mesh is None or mesh.size == 1:
        return local(design, keys)
    return shard_rollouts(local, mesh)(design, keys)


def integrate(
    spde: AbstractSPDE,
    x0: jax.Array,
    n_steps: int,
    *,
    key: jax.Array | None = None,
    rho: float = 1.0,
    save_every: int = 1,
) -> jax.Array:
    """Free evolution of ``spde`` from ``x0``: noise-free if ``key`` is None, else noise
    ``rho^{-1/2} dW``. Returns the states at steps ``0, s, 2s, ..., n_steps`` for
    ``save_every = s``, shape ``(n_steps / s + 1, *state_shape)``.

    The same law as :func:`rollout` with ``controlled=False``, not the same draws for one
    key: ``key`` here is the noise's, where :func:`rollout` splits its key into the initial
    state's and the noise's. ``rollout(problem, design, k, ...)`` uncontrolled is this with
    ``x0 = spde.initial_state(k1)`` and ``key=k2`` for ``k1, k2 = jax.random.split(k)``, equal
    to float32 rounding (a rollout may step in modal coordinates).
    """
    _checks.positive_int("n_steps", n_steps)
    _checks.positive_int("save_every", save_every)
    if n_steps % save_every:
        raise ValueError(f"save_every must divide n_steps={n_steps}, got {save_every}")
    _checks.positive("rho", rho)
    scale = 1.0 / math.sqrt(rho)
    noise_law = noise_model(spde, spde.noise_shape, modal=False)

    def step(x, n):
        if key is None:
            impulse = jnp.zeros(spde.noise_shape, x.dtype)
        else:
            dw = noise_law.increment(key, n, spde.dt, spde.grid.dV, x.dtype)
            impulse = scale * noise_law.kick(dw)
        return spde.step(x, n * spde.dt, impulse), None

    def chunk(x, steps):
        x, _ = jax.lax.scan(step, x, steps)
        return x, x

    steps = jnp.arange(n_steps).reshape(n_steps // save_every, save_every)
    _, saved = jax.lax.scan(chunk, x0, steps)
    return jnp.concatenate([x0[None], saved], axis=0)
