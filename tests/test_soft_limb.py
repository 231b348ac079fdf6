"""The soft limb: lattice mechanics, its explicit step, the hydrostat actuation, the run."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stso_jax as stso
from stso_jax import problems
from stso_jax.actuation.hydrostat import HydrostatActuation, rest_lengths
from stso_jax.problems.softlimb2d import SoftLimb2DConfig
from stso_jax.spde import soft_limb
from stso_jax.spde.soft_limb import SoftLimb, limb_grid

PHYSICS = {"tensile": 3e6, "shear": 1.5e6, "retardation": 4e-4}


def make_limb(fraction, grid=None, **kwargs):
    """A limb whose (single-substep) dt is ``fraction`` of its stability limit."""
    grid = grid or limb_grid()
    params = {**PHYSICS, **kwargs}
    limit = SoftLimb(grid, 1e-9, **params).max_stable_dt()
    return SoftLimb(grid, fraction * limit, **params)


def equilibrium_solver(nx, ny, spacing, free, tensile, shear, gravity=0.0, iterations=10):
    """``(rest_h, rest_v) -> positions``: Newton's method on elastic + gravitational energy
    over the ``free`` coordinates (bool ``(nx + 1, ny, 2)``; the others stay at rest)."""
    weights = {k: jnp.asarray(w) for k, w in soft_limb.quadrature_weights(nx, ny, spacing).items()}
    rest = jnp.asarray(soft_limb.rest_positions(nx, ny, spacing))
    index = np.flatnonzero(free.reshape(-1))
    mass = jnp.broadcast_to(weights["particle"][..., None], rest.shape).reshape(-1)[index]
    is_y = (np.arange(rest.size) % 2 == 1)[index]

    def place(q):
        return rest.reshape(-1).at[index].add(q).reshape(rest.shape)

    def solve(rest_h, rest_v):
        def energy(q):
            elastic = soft_limb.elastic_energy(
                place(q), rest_h, rest_v, spacing, weights, tensile, shear
            )
            return elastic + gravity * jnp.sum(jnp.where(is_y, mass * q, 0.0))

        def newton(_, q):
            return q - jnp.linalg.solve(jax.hessian(energy)(q), jax.grad(energy)(q))

        return place(jax.lax.fori_loop(0, iterations, newton, jnp.zeros(index.size)))

    return solve


# -- equilibrium and forces ---------------------------------------------------------------


@pytest.mark.slow
def test_rest_state_is_an_equilibrium_without_gravity_noise_or_control():
    with jax.enable_x64(True):
        grid = limb_grid(9, 3, spacing=0.7)
        limb = make_limb(0.5, grid, gravity=0.0)
        states = stso.integrate(limb, limb.initial_state(None), 200, save_every=50)
        # every Green strain vanishes at rest up to the round-off of |Delta|^2 / l^2 - 1
        # (~1e-16), so accelerations are <~ k 1e-16 / (rho_m l) ~ 1e-9 and the state after
        # t = 200 dt ~ 0.02 stays below 1e-10
        np.testing.assert_allclose(states, 0.0, atol=1e-10)
        # not vacuously: with gravity one step from rest moves every particle by -g h^2
        # (symplectic Euler, zero elastic force at rest), and a displaced state feels a force
        falling = make_limb(0.5, grid)
        moved = falling.step(jnp.zeros(falling.state_shape), 0.0, jnp.zeros(falling.noise_shape))
        # (the elastic round-off accelerations, <~1e-9, add <~1e-9 h^2 ~ 1e-17)
        np.testing.assert_allclose(moved[1], -falling.gravity * falling.dt**2, atol=1e-15)
        d = jnp.asarray(np.random.default_rng(0).normal(scale=0.01, size=(2, 9, 3)))
        assert float(jnp.max(jnp.abs(limb.forces(d, jnp.zeros_like(d))))) > 1e3


@pytest.mark.slow
def test_forces_are_the_energy_gradient_plus_a_dissipative_damping():
    with jax.enable_x64(True):
        limb = make_limb(0.5, gravity=0.0)
        rng = np.random.default_rng(1)
        d = jnp.asarray(rng.normal(scale=0.05, size=(2, 9, 3)))
        v = jnp.asarray(rng.normal(scale=5.0, size=(2, 9, 3)))
        elastic = limb.forces(d, jnp.zeros_like(v))
        potential = jax.grad(lambda d: limb.energy(jnp.concatenate([d, jnp.zeros_like(d)])))(d)
        np.testing.assert_allclose(elastic, -potential, rtol=1e-10, atol=1e-6)
        # Kelvin-Voigt: F_damp = -tau J^T (w C) J v, linear in v and power -2R = -2 tau W(J v)
        damping = limb.forces(d, v) - elastic
        np.testing.assert_allclose(limb.forces(d, 2 * v) - elastic, 2 * damping, rtol=1e-10)
        rates = jax.jvp(
            lambda p: soft_limb.green_strains(p, 1.0, 1.0, 1.0),
            (limb.positions(d),),
            (limb.velocities(v),),
        )[1]
        weights = {k: jnp.asarray(w) for k, w in limb.weights.items()}
        dissipation = (
            2
            * limb.retardation
            * (
                0.5
                * limb.tensile
                * (
                    jnp.sum(weights["horizontal"] * rates[0] ** 2)
                    + jnp.sum(weights["vertical"] * rates[1] ** 2)
                )
                + limb.shear * jnp.sum(weights["cell"] * rates[2] ** 2)
            )
        )
        np.testing.assert_allclose(jnp.sum(damping * v), -dissipation, rtol=1e-10)


# -- the explicit step: energy stability ----------------------------------------------------


def linearised_step(stiffness, mass, tau, h):
    """Symplectic Euler about rest: ``v' = v - h M^-1 (K d + tau K v)``, ``d' = d + h v'``."""
    n = mass.size
    accel = -np.concatenate([stiffness, tau * stiffness], axis=1) / mass[:, None]
    kick = np.eye(2 * n)
    kick[n:] += h * accel
    drift = np.eye(2 * n)
    drift[:n, n:] = h * np.eye(n)
    return drift @ kick


def energy_norm(step, stiffness, mass):
    """Operator norm of ``step`` in the energy norm ``|z|^2 = d^T K d + v^T M v``."""
    factor = np.linalg.cholesky(
        np.block(
            [
                [stiffness, np.zeros_like(stiffness)],
                [np.zeros_like(stiffness), np.diag(mass)],
            ]
        )
    )
    return np.linalg.norm(factor.T @ step @ np.linalg.inv(factor.T), 2)


def test_stability_limit_is_where_the_step_stops_contracting_the_energy():
    with jax.enable_x64(True):
        limb = make_limb(0.999, gravity=0.0)
        n = 2 * limb.grid.size

        def flat(state):  # (4, nx, ny) -> [d (particle-major, x/y interleaved), v]
            return jnp.concatenate(
                [jnp.moveaxis(state[:2], 0, -1).ravel(), jnp.moveaxis(state[2:], 0, -1).ravel()]
            )

        def unflat(z):
            d, v = z[:n].reshape(9, 3, 2), z[n:].reshape(9, 3, 2)
            return jnp.concatenate([jnp.moveaxis(d, -1, 0), jnp.moveaxis(v, -1, 0)])

        def energy_of_d(q):
            return limb.energy(unflat(jnp.concatenate([q, jnp.zeros(n)])))

        stiffness = np.asarray(jax.jit(jax.hessian(energy_of_d))(jnp.zeros(n)))
        mass = np.repeat(limb.mass.ravel(), 2)
        zero_impulse = jnp.zeros(limb.noise_shape)
        jacobian = np.asarray(
            jax.jit(jax.jacfwd(lambda z: flat(limb.step(unflat(z), 0.0, zero_impulse))))(
                jnp.zeros(2 * n)
            )
        )
        h, tau = limb.dt, limb.retardation
        # the kernel's linearisation is symplectic Euler with Kelvin-Voigt damping tau K
        np.testing.assert_allclose(
            jacobian, linearised_step(stiffness, mass, tau, h), rtol=1e-9, atol=1e-12
        )
        # its energy norm is <= 1 up to the limit 2 tau / (1 + tau^2 w_max^2) and > 1 beyond:
        # per mode, I - A^T A >= 0 iff |1 - b| <= sqrt(1 - a^2), a = w h, b = tau w^2 h, which
        # is h <= 2 tau / (1 + tau^2 w^2) (module docstring); round-off ~1e-13
        assert energy_norm(jacobian, stiffness, mass) <= 1.0 + 1e-10
        beyond = linearised_step(stiffness, mass, tau, 1.02 * h / 0.999)
        assert energy_norm(beyond, stiffness, mass) > 1.0 + 1e-4
        with pytest.raises(ValueError, match="dt must be <="):
            SoftLimb(limb.grid, 1.01 * h / 0.999, gravity=0.0, **PHYSICS)


@pytest.mark.slow
def test_mechanical_energy_never_increases_with_damping_and_no_forcing():
    with jax.enable_x64(True):
        config = SoftLimb2DConfig()
        limb = SoftLimb(limb_grid(), config.dt / config.substeps, **PHYSICS)  # default substep
        # far from the linear regime: tip lifted 1.5 (a sixth of the length) and random
        # velocities of 20 (high modes excited); gravity is conservative and in the energy
        x = limb.grid.points[..., 0] / limb.grid.upper[0]
        d = np.stack([np.zeros_like(x), 1.5 * x**2])
        v = np.random.default_rng(2).normal(scale=20.0, size=(2, 9, 3))
        states = stso.integrate(limb, jnp.asarray(np.concatenate([d, v])), 2000)
        energy = np.asarray(jax.vmap(limb.energy)(states))
        increases = np.diff(energy)
        # each step loses energy (module docstring); the margin covers float64 round-off
        assert increases.max() <= 1e-12 * energy[0], increases.max()
        assert energy[-1] < 0.1 * energy[0]


# -- the hydrostat: volume at first order ---------------------------------------------------


def area_changes(free):
    """``(patterns (P, 9, 3), amplitude) -> A - A_0`` at equilibrium, ``(P,)``, for a support."""
    solve = equilibrium_solver(9, 3, 1.0, free, 3e6, 1.5e6)
    area0 = soft_limb.outline_area(jnp.asarray(soft_limb.rest_positions(9, 3, 1.0)))

    def change(pattern, amplitude):
        return soft_limb.outline_area(solve(*rest_lengths(amplitude * pattern, 1.0))) - area0

    batched = jax.jit(jax.vmap(change, in_axes=(0, None)))
    return lambda patterns, amplitude: np.asarray(batched(patterns, amplitude))


@pytest.mark.slow
def test_small_actuation_changes_the_enclosed_area_at_second_order():
    with jax.enable_x64(True):
        free = np.ones((10, 3, 2), bool)
        free[0, 1] = False  # pin the middle root particle ...
        free[0, 0, 0] = False  # ... and roll the bottom one along y: statically determinate
        singles = np.eye(27).reshape(27, 9, 3)
        changes = area_changes(free)
        plus, minus = changes(singles, 1e-4), changes(singles, -1e-4)
        # the odd part (A(a) - A(-a)) / 2a is c1 + O(a^2): c1 = 0 leaves c3 a^2 ~ 1e-9 here
        # (c3 ~ 0.1 l^2) and Newton's round-off, ~1e-15 / 1e-4; a first-order term of the size
        # a one-sided muscle has (~2 l^2) would show a billion times over
        np.testing.assert_allclose((plus - minus) / 2e-4, 0.0, atol=1e-8)
        # area change / amplitude -> 0 linearly: a tenth of the amplitude, a tenth of the
        # ratio (the even part, c2 a^2 with c2 = O(l^2), dominates; c3 shifts it by ~1e-3)
        assert np.all(np.abs(plus) > 1e-3 * 1e-8)
        big = changes(singles, 1e-3)
        np.testing.assert_allclose((plus / 1e-4) / (big / 1e-3), 0.1, rtol=0.02)

        # the clamped root holds the limb's height there, which adds a first-order term to
        # patterns that are not up-down antisymmetric; bending patterns (top +a, bottom -a)
        # keep the exact second order
        clamped = np.ones((10, 3, 2), bool)
        clamped[0] = False
        bending = np.random.default_rng(3).normal(size=(4, 9, 3))
        bending[:, :, 1] = 0.0
        bending[:, :, 0] = -bending[:, :, 2]
        changes = area_changes(clamped)
        np.testing.assert_allclose(
            (changes(bending, 1e-4) - changes(bending, -1e-4)) / 2e-4, 0.0, atol=1e-8
        )

        # not vacuous: a muscle that only shortens its horizontal members changes the area
        # at first order, by about -2 a l^2 per particle
        horizontal_only = equilibrium_solver(9, 3, 1.0, free, 3e6, 1.5e6)(
            rest_lengths(1e-4 * singles[13], 1.0)[0], 1.0
        )
        change = float(soft_limb.outline_area(horizontal_only)) - 18.0
        assert change / 1e-4 < -1.0


# -- the static sag -------------------------------------------------------------------------


def timoshenko_tip_deflection(nx, ny, spacing, tensile, shear, density, gravity):
    """Tip deflection of a cantilever with the lattice's point loads at its columns.

    Bending ``P a^2 (3 L - a) / (6 EI)`` plus shear ``P a / (G A)`` per load ``P`` at ``a``,
    with the lattice's ``EI = k sum_j (w_j / l) y_j^2`` (rows as fibres), ``G = mu / 2`` (the
    engineering shear modulus of ``W = mu eps_xy^2``) and ``A = (ny - 1) l``.
    """
    weights = soft_limb.quadrature_weights(nx, ny, spacing)
    load = density * gravity * weights["particle"][1:].sum(axis=1)
    a = spacing * np.arange(1, nx + 1)
    y = spacing * (np.arange(ny) - (ny - 1) / 2)
    bending_stiffness = tensile * np.sum(weights["horizontal"][0] / spacing * y**2)
    shear_stiffness = 0.5 * shear * (ny - 1) * spacing
    length = a[-1]
    return np.sum(load * (a**2 * (3 * length - a) / (6 * bending_stiffness) + a / shear_stiffness))


def lattice_tip_deflection(nx, ny, spacing, tensile, shear, density, gravity):
    free = np.ones((nx + 1, ny, 2), bool)
    free[0] = False
    solve = equilibrium_solver(nx, ny, spacing, free, tensile, shear, gravity * density)
    positions = jax.jit(solve)(spacing, spacing)
    rest = soft_limb.rest_positions(nx, ny, spacing)
    return -float(np.mean(positions[-1, :, 1] - rest[-1, :, 1]))


@pytest.mark.slow
def test_static_sag_agrees_with_the_cantilever_formula():
    with jax.enable_x64(True):
        # small load (linear): Timoshenko theory misses only the end effects at the clamp and
        # the tip, which decay within about one height h, i.e. O((h / L)^2) of the deflection;
        # we allow (h / L)^2 / 5: 1.0 % at L / h = 4.5 (the default limb), 0.2 % at L / h = 10
        errors = []
        for nx in (9, 20):
            reference = timoshenko_tip_deflection(nx, 3, 1.0, 1.0, 0.5, 1.0, 1e-7)
            sag = lattice_tip_deflection(nx, 3, 1.0, 1.0, 0.5, 1.0, 1e-7)
            errors.append(abs(sag / reference - 1))
        assert errors[0] <= (2 / 9) ** 2 / 5 and errors[1] <= (2 / 20) ** 2 / 5, errors
        assert errors[1] < 0.5 * errors[0]  # and they shrink with the aspect ratio
        # the default limb under 100x gravity: geometric nonlinearity adds O((sag / L)^2)
        # = 0.4 %; allow 2 % in all
        config = SoftLimb2DConfig()
        args = (9, 3, 1.0, config.tensile, config.shear, config.density, config.gravity)
        sag = lattice_tip_deflection(*args)
        assert sag == pytest.approx(timoshenko_tip_deflection(*args), rel=0.02)
        assert sag > 0.5  # the uncontrolled limb sags by more than half the target lift


# -- the actuation model --------------------------------------------------------------------


def test_hydrostat_force_is_the_change_of_elastic_force_density():
    with jax.enable_x64(True):
        limb = make_limb(0.5)
        act = HydrostatActuation(limb, 3, gain=1.0)
        params = act.init_params(jax.random.key(0))
        params = {**params, "position": limb.grid.snap(params["position"])}
        footprints = act.prepare(params)
        d = jnp.asarray(np.random.default_rng(4).normal(scale=0.05, size=(2, 9, 3)))
        x = jnp.concatenate([d, jnp.zeros_like(d)])
        np.testing.assert_array_equal(act.force(footprints, jnp.zeros(3), x), 0.0)
        u = jnp.array([0.02, -0.01, 0.03])
        rest_h, rest_v = rest_lengths(act.activation(footprints, u), 1.0)
        expected = (
            limb.forces(d, 0 * d, rest_h, rest_v, damping=False)
            - limb.forces(d, 0 * d, damping=False)
        ) / limb.weights["particle"][1:]
        np.testing.assert_allclose(act.force(footprints, u, x), expected, rtol=1e-12)
        # each actuator acts on its own particle with weight 1, saturating at a_max
        a = act.activation(footprints, jnp.array([100.0, 0.0, 0.0]))
        i, j = np.unravel_index(int(jnp.argmax(footprints[0])), (9, 3))
        assert float(a[i, j]) == pytest.approx(act.max_activation, rel=1e-6)


def test_actuators_start_uniformly_over_the_particles():
    limb = SoftLimb(limb_grid(), 1e-4, **PHYSICS)
    act = HydrostatActuation(limb, 27000)
    snapped = np.asarray(limb.grid.snap(act.init_params(jax.random.key(5))["position"]))
    index = np.round(snapped / limb.spacing).astype(int) - 1
    counts = np.bincount(index[:, 0] * 3 + index[:, 1], minlength=27)
    # multinomial, 1000 expected per particle, sd 31: 5 sd covers all 27 with room to spare
    assert np.all(np.abs(counts - 1000) < 5 * 31), counts


def test_log_weights_stay_normalised_when_rho_jt_is_huge_in_float32():
    costs = jnp.asarray(np.random.default_rng(6).normal(3.5e12, 4e10, 50), jnp.float32)
    zeros = jnp.zeros(50, jnp.float32)
    batch = stso.Trajectory(costs, zeros, zeros, zeros, jnp.zeros((50, 1, 1)))
    value, stats = jax.jit(lambda t: stso.objective(t, 0.01, "pathwise"))(batch)
    # rho Jt ~ 3.5e10, rollouts 4e8 apart in log-weight: one rollout carries all the weight
    assert float(stats["max_weight"]) == 1.0 and float(stats["ess"]) == 1.0
    assert np.isfinite(float(value))


# -- validation and the default run --------------------------------------------------------


def test_bad_soft_limb_inputs_raise_before_compiling():
    with pytest.raises(ValueError, match="equal spacing"):
        SoftLimb(stso.Grid2D(9, 3, 10.0, 2.0), 1e-4, **PHYSICS)
    with pytest.raises(ValueError, match="retardation"):
        SoftLimb(limb_grid(), 1e-4, tensile=1.0, shear=1.0, retardation=0.0)
    limb = SoftLimb(limb_grid(), 1e-4, **PHYSICS)
    with pytest.raises(ValueError, match="max_activation"):
        HydrostatActuation(limb, 2, max_activation=0.3)
    with pytest.raises(ValueError, match="substeps"):
        SoftLimb2DConfig(substeps=0)
    with pytest.raises(ValueError, match="dt must be <="):
        problems.build("softlimb2d", SoftLimb2DConfig(substeps=2))
    with pytest.raises(ValueError, match="velocity_scale"):
        SoftLimb2DConfig(velocity_scale=0.0)


def test_the_policy_sees_scaled_velocities_unless_told_otherwise():
    problem = problems.build("softlimb2d", SoftLimb2DConfig())
    assert problem.policy.input_scale == (1.0, 1.0, 1 / 50, 1 / 50)
    raw = SoftLimb2DConfig(velocity_scale=None)
    assert problems.build("softlimb2d", raw).policy.input_scale is None


@pytest.mark.slow
def test_shortened_default_run_lowers_the_state_cost():
    # the default problem and training config (direct estimator, its learning rates),
    # shortened: T = 0.06 (40 control steps), 8 rollouts, 60 iterations (measured: 0.37x)
    problem = problems.build("softlimb2d", SoftLimb2DConfig(horizon=0.06))
    train = stso.RunConfig.default("softlimb2d").train
    key_design, key_train = jax.random.split(jax.random.key(0))
    design = problem.init_design(key_design)
    optimizer = stso.make_optimizer(problem.grid, train.optimizer)
    update = stso.make_update(problem, optimizer, n_rollouts=8, estimator=train.estimator)
    state = optimizer.init(design)
    costs = []
    for i in range(60):
        design, state, metrics = update(design, state, jax.random.fold_in(key_train, i))
        costs.append(float(metrics["state_cost_mean"]))
    assert np.mean(costs[-5:]) < 0.5 * costs[0], costs
