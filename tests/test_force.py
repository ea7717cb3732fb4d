"""The force-command QP (optimize/force.py) against scipy, on the paper's block and on
random systems: constraints at the solution, infeasibility, vmap, gradients."""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

import jaxscore
import random_systems
import reference
from optimize.force import INFEASIBLE, NO_EQUILIBRIUM, SOLVED, ForceCommand, force_command, margin_force_command

MIN_NORMAL = 0.5
FACETS = 8


# --- an independent reference: lambda(b_D) from tests/reference.py, scipy solvers ----


def reference_rows(system, action, min_normal=MIN_NORMAL, facets=FACETS):
    """Rows ``R b <= h`` of the QP's constraints, from the numpy reference forces.

    lambda(b) is affine in b (least-norm solution of the force equalities), so it is
    sampled at b = 0 and b = e_k. Planar cone exact, spatial one the inscribed pyramid.
    """
    s, a = reference._as_numpy(system, action)
    n_af = a["D"].shape[0]

    def forces(b):
        return reference.nominal_forces(s, dict(a, b_D=b))[0]

    lambda_0 = forces(np.zeros(n_af))
    gain = np.stack([forces(np.eye(n_af)[k]) - lambda_0 for k in range(n_af)], axis=-1)  # (l, d, n_af)
    rows, bounds = [], []
    l, d = lambda_0.shape
    for i in range(l):
        if not s["active"][i]:
            continue
        rows.append(-gain[i, 0])
        bounds.append(lambda_0[i, 0] - min_normal)
        if s["sliding"][i]:
            continue
        mu = s["mu"][i]
        if d == 2:
            cone = [(np.array([1.0]), mu), (np.array([-1.0]), mu)]
        else:
            angles = 2 * np.pi * np.arange(facets) / facets
            cone = [(np.array([np.cos(t), np.sin(t)]), mu * np.cos(np.pi / facets)) for t in angles]
        for direction, mu_eff in cone:
            rows.append(direction @ gain[i, 1:] - mu_eff * gain[i, 0])
            bounds.append(-(direction @ lambda_0[i, 1:] - mu_eff * lambda_0[i, 0]))
    return np.array(rows).reshape(-1, n_af), np.array(bounds), lambda_0, gain


def reference_least_violation(rows, bounds):
    """``min t`` s.t. ``r_i b / |r_i| - t <= h_i / |r_i|``, ``t >= 0`` (scipy linprog)."""
    norms = np.linalg.norm(rows, axis=1)
    nonzero = norms > 1e-12
    unit_rows = np.where(nonzero[:, None], rows / np.where(nonzero, norms, 1.0)[:, None], 0.0)
    unit_bounds = np.where(nonzero, bounds / np.where(nonzero, norms, 1.0), bounds)
    n_af = rows.shape[1]
    cost = np.zeros(n_af + 1)
    cost[-1] = 1.0
    result = scipy.optimize.linprog(
        cost,
        A_ub=np.concatenate([unit_rows, -np.ones((len(bounds), 1))], axis=1),
        b_ub=unit_bounds,
        bounds=[(None, None)] * n_af + [(0, None)],
        method="highs",
    )
    assert result.status == 0, result.message
    return result.x[-1], max(np.max(np.abs(unit_bounds)), 1e-300)


def reference_least_norm(rows, bounds):
    """``min |b|^2`` s.t. ``rows b <= bounds`` (scipy SLSQP from b = 0, objective scaled
    by a feasible point's norm: SLSQP's line search wants O(1) data)."""
    n_af = rows.shape[1]
    feasible = scipy.optimize.linprog(
        np.zeros(n_af), A_ub=rows, b_ub=bounds, bounds=[(None, None)] * n_af, method="highs"
    ).x
    scale = max(1.0, float(np.linalg.norm(feasible)))
    result = scipy.optimize.minimize(
        lambda b: b @ b / scale**2,
        np.zeros(n_af),
        jac=lambda b: 2 * b / scale**2,
        constraints=[{"type": "ineq", "fun": lambda b: (bounds - rows @ b) / scale, "jac": lambda b: -rows / scale}],
        method="SLSQP",
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    assert result.success, result.message
    return result.x


def _in_equilibrium(system, action):
    s, a = reference._as_numpy(system, action)
    residual = reference.nominal_forces(s, a)[2]
    return residual < 1e-9


SHAPES = [
    random_systems.Shape("raw", d=2, n_contacts=3, n_av=1, n=4, n_actuated=3),  # n_af = 2
    random_systems.Shape("raw", d=3, n_contacts=2, n_av=1, n=5, n_actuated=4),  # n_af = 3, spatial
]


@pytest.fixture(scope="module", params=range(len(SHAPES)), ids=["planar", "spatial"])
def random_problems(request):
    shape = SHAPES[request.param]
    # Half feasible, half not (random spatial systems are mostly infeasible).
    wanted = {"feasible": 20, "infeasible": 20}

    def accept(system, action):
        if not _in_equilibrium(system, action):
            return False
        least_violation, scale = reference_least_violation(*reference_rows(system, action)[:2])
        verdict = "infeasible" if least_violation > 1e-5 * scale else "feasible" if least_violation < 1e-9 * scale else None
        if verdict is None or wanted[verdict] == 0:
            return False
        wanted[verdict] -= 1
        return True

    pairs = random_systems.random_group(np.random.default_rng(7 + request.param), shape, 40, accept=accept)
    systems = random_systems.stack([p[0] for p in pairs])
    actions = random_systems.stack([p[1] for p in pairs])
    jax_systems, jax_actions = random_systems.to_jaxscore(systems, actions)
    solve = jax.jit(jax.vmap(lambda s, a: force_command(s, a, min_normal_force=MIN_NORMAL, friction_facets=FACETS)))
    return pairs, solve(jax_systems, jax_actions)


def test_matches_scipy_on_random_problems(random_problems):
    """80 random problems (planar and spatial, 40 each): same feasibility verdict as scipy's linprog,
    same least-norm command as SLSQP where feasible, constraints met at our solution."""
    pairs, out = random_problems
    verdicts = []
    for k, (system, action) in enumerate(pairs):
        rows, bounds, lambda_0, gain = reference_rows(system, action)
        least_violation, scale = reference_least_violation(rows, bounds)
        status = int(out.status[k])
        b_D = np.asarray(out.b_D[k])
        if least_violation > 1e-5 * scale:
            verdicts.append("infeasible")
            assert status == INFEASIBLE, (k, status, least_violation)
            assert not bool(out.feasible[k])
            assert float(out.violation[k]) > 0
            assert np.all(np.isfinite(b_D))
        elif least_violation < 1e-9 * scale:
            verdicts.append("feasible")
            assert status == SOLVED, (k, status)
            assert bool(out.feasible[k])
            want = reference_least_norm(rows, bounds)
            np.testing.assert_allclose(b_D, want, atol=1e-6 * max(1.0, np.abs(want).max()))
            # Our solution meets the reference constraints, and its forces are the reference's.
            assert np.all(rows @ b_D - bounds <= 1e-7 * scale * np.linalg.norm(rows, axis=1).max())
            np.testing.assert_allclose(np.asarray(out.contact_force[k]), lambda_0 + gain @ b_D, atol=1e-8)
    # Both verdicts occur (otherwise the comparison would prove little).
    assert verdicts.count("feasible") == 20 and verdicts.count("infeasible") == 20, verdicts


# --- the paper's block ---------------------------------------------------------------
# Every block case has the same shapes, so one compiled batch serves them all (modes,
# active masks and the budget are data; an infinite budget imposes nothing).

BLOCK_CASES = {
    # name: (alpha, p_x, min_normal, max_force, only the finger holds the block)
    "press_left": (0.0, -0.2, 1.0, np.inf, False),
    "press_centre": (0.0, 0.0, 1.0, np.inf, False),
    "press_right": (0.0, 0.3, 1.0, np.inf, False),
    "budget_too_small": (0.0, 0.0, 1.0, 3.0, False),
    "budget_enough": (0.0, 0.0, 1.0, 6.0, False),
    "off_the_block": (0.0, 0.6, 1.0, np.inf, False),
    "no_equilibrium": (0.0, 0.2, 0.0, np.inf, True),
    "tilted": (0.4, 0.1, 1.0, np.inf, False),
}


def _block(alpha, p_x, finger_only, dtype=jnp.float64):
    system, action = jaxscore.builders.planar_block(alpha, p_x, dtype=dtype)
    # Only a sliding finger holds the block up: friction fixes the force's direction,
    # so no force command balances gravity and torque (eq. 8 has no solution).
    active = jnp.where(finger_only, jnp.array([False, False, True]), system.active)
    sliding = jnp.where(finger_only, jnp.array([True, True, True]), system.sliding)
    return dataclasses.replace(system, active=active, sliding=sliding), action


def _block_command(alpha, p_x, min_normal, max_force, finger_only):
    system, action = _block(alpha, p_x, finger_only)
    return force_command(system, action, min_normal_force=min_normal, max_force=max_force)


_block_batch = jax.jit(jax.vmap(_block_command))


@pytest.fixture(scope="module")
def block_results():
    columns = [jnp.asarray(np.array(c)) for c in zip(*BLOCK_CASES.values(), strict=True)]
    out = _block_batch(*columns)
    return {name: jax.tree_util.tree_map(lambda x, k=k: x[k], out) for k, name in enumerate(BLOCK_CASES)}


@pytest.mark.parametrize("case", ["press_left", "press_centre", "press_right"])
def test_block_pressing_down_closed_form(block_results, case):
    """alpha = 0: the finger's friction carries the ground's sliding friction
    mu_g (mg + b) <= mu_f b, so the least b_D is mu_g mg / (mu_f - mu_g) for any p_x."""
    alpha, p_x, *_ = BLOCK_CASES[case]
    command = block_results[case]
    assert int(command.status) == SOLVED and bool(command.feasible)
    np.testing.assert_allclose(float(command.b_D[0]), 0.3 * 9.81 / (0.8 - 0.3), rtol=1e-9)
    # Its forces are exactly the least-norm ones the numpy reference gives for that command.
    system, action = jaxscore.builders.planar_block(alpha, p_x)
    s, a = reference._as_numpy(system, action)
    forces = reference.nominal_forces(s, dict(a, b_D=np.asarray(command.b_D)))[0]
    np.testing.assert_allclose(np.asarray(command.contact_force), forces, atol=1e-10)
    assert np.all(forces[:, 0] >= 1.0 - 1e-9)
    np.testing.assert_allclose(0.8 * forces[2, 0] - abs(forces[2, 1]), 0.0, atol=1e-9)  # the cone is active


def test_infeasible_budget_is_reported(block_results):
    command = block_results["budget_too_small"]  # needs 5.886 N, may use 3
    assert int(command.status) == INFEASIBLE and not bool(command.feasible)
    assert float(command.violation) > 0.1
    assert all(np.all(np.isfinite(np.asarray(x))) for x in command)
    # The least-violation command keeps the budget (a hard limit): it presses as hard
    # as it may, 3 N, leaving the finger's cone violated instead.
    np.testing.assert_allclose(abs(float(command.b_D[0])), 3.0, atol=1e-6)
    assert abs(float(command.b_D[0])) <= 3.0 + 1e-9
    roomy = block_results["budget_enough"]
    assert int(roomy.status) == SOLVED and bool(roomy.feasible)
    np.testing.assert_allclose(float(roomy.b_D[0]), float(block_results["press_centre"].b_D[0]), rtol=1e-9)


def test_finger_off_the_block_is_infeasible(block_results):
    """Pressing outside the support: the far corner would have to pull."""
    command = block_results["off_the_block"]
    assert int(command.status) == INFEASIBLE and not bool(command.feasible)


def test_no_equilibrium_is_reported(block_results):
    command = block_results["no_equilibrium"]
    assert int(command.status) == NO_EQUILIBRIUM and not bool(command.feasible)
    assert np.all(np.isfinite(np.asarray(command.b_D)))


def test_vmap_equals_single_call(block_results):
    single = force_command(*jaxscore.builders.planar_block(0.4, 0.1), min_normal_force=1.0, max_force=jnp.inf)
    assert isinstance(single, ForceCommand)
    for got, want in zip(block_results["tilted"], single, strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-9, atol=1e-10)
    assert int(single.status) == SOLVED and float(single.violation) < 1e-12


def test_pure_velocity_control_has_nothing_to_choose():
    system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    n = system.n
    velocity_only = jaxscore.Action(
        C=jnp.zeros((2, n)).at[0, 3].set(1.0).at[1, 4].set(1.0), b_C=jnp.array([1.0, 0.0]), D=jnp.zeros((0, n)), b_D=jnp.zeros(0)
    )
    command = force_command(system, velocity_only, min_normal_force=0.1)
    assert command.b_D.shape == (0,)
    # The least-norm forces are fixed; the verdict must be the direct check's.
    s, a = reference._as_numpy(system, velocity_only)
    forces = reference.nominal_forces(s, a)[0]
    expected = bool(np.all(forces[:, 0] >= 0.1 - 1e-12)) and abs(forces[2, 1]) <= 0.8 * forces[2, 0] + 1e-12
    assert bool(command.feasible) == expected
    assert int(command.status) == (SOLVED if expected else INFEASIBLE)


# --- spatial ---------------------------------------------------------------------------

def _spatial_pusher(alpha=0.3, side_force=0.0, dtype=jnp.float64):
    """A unit cube on a table (4 sliding corners) pushed along +x by a sticking point
    finger on its top face at (0, 0, 1) (off the centre line it would need a yaw moment the ground can't give); velocity along (cos alpha, 0, sin alpha),
    force control in the two perpendicular directions. ``side_force`` pushes the cube
    along +y at the top face's centre (so it makes the same moment as the finger's
    reaction and the ground's normal forces needn't tilt): the ground's friction
    (all along -x) can't resist it, so the finger's y force must
    balance it exactly (only one command is in equilibrium)."""
    b = jaxscore.builders
    n = 9
    cube = b.Body(offset=0, kind="rigid", center=jnp.array([0.0, 0.0, 0.5], dtype))
    finger = b.Body(offset=6, kind="point")
    up = jnp.array([0.0, 0.0, 1.0], dtype)
    corners = [jnp.array([x, y, 0.0], dtype) for x in (-0.5, 0.5) for y in (-0.5, 0.5)]
    jac = [b.contact_jacobian(p, up, None, cube, n) for p in corners]
    jac.append(b.contact_jacobian(jnp.array([0.0, 0.0, 1.0], dtype), -up, finger, cube, n))
    direction = b.slide_direction_for(jnp.array([1.0, 0.0, 0.0], dtype), up)
    system = b.from_matrices(
        jnp.stack(jac),
        ["slide"] * 4 + ["stick"],
        jnp.array([0.3, 0.3, 0.3, 0.3, 0.9], dtype),
        n_actuated=3,
        external_force=jnp.zeros(n, dtype).at[2].set(-9.81).at[1].set(side_force).at[3].set(-0.5 * side_force),
        slide_direction=jnp.stack([direction] * 4 + [direction]),
    )
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    zero = jnp.zeros((), dtype)
    C = jnp.stack([zero] * 6 + [c, zero, s])[None, :]
    D = jnp.stack([jnp.stack([zero] * 6 + [s, zero, -c]), jnp.stack([zero] * 7 + [jnp.ones((), dtype), zero])])
    action = jaxscore.Action(C=C, b_C=jnp.ones(1, dtype), D=D, b_D=jnp.zeros(2, dtype))
    return system, action




@pytest.fixture(scope="module")
def spatial_results():
    """The spatial pusher at alpha = 0.3 +- h (finite differences) and with a side force."""
    h = 1e-6
    alphas = jnp.array([0.3, 0.3 + h, 0.3 - h, 0.3])
    side = jnp.array([0.0, 0.0, 0.0, 1.5])
    solve = jax.jit(jax.vmap(lambda a, f: force_command(*_spatial_pusher(a, f), min_normal_force=0.2, friction_facets=6)))
    return solve(alphas, side), h


@pytest.mark.parametrize("index,side_force", [(0, 0.0), (3, 1.5)])
def test_spatial_pyramid_is_inside_the_cone(spatial_results, index, side_force):
    """The spatial solution's sticking forces satisfy the true (circular) cone, and the
    command keeps the system in equilibrium (with a side force only b_D[1] = -side does)."""
    out, _ = spatial_results
    command = jax.tree_util.tree_map(lambda x: x[index], out)
    system, action = _spatial_pusher(side_force=side_force)
    assert int(command.status) == SOLVED and bool(command.feasible)
    np.testing.assert_allclose(float(command.b_D[1]), -side_force, atol=1e-9)
    s, a = reference._as_numpy(system, action)
    forces, _, residual = reference.nominal_forces(s, dict(a, b_D=np.asarray(command.b_D)))
    assert residual < 1e-9
    sticking = np.asarray(system.active & ~system.sliding)
    tangential = np.linalg.norm(forces[:, 1:], axis=1)
    assert np.all((tangential <= np.asarray(system.mu) * forces[:, 0] + 1e-9)[sticking])
    assert np.all(forces[:, 0] >= 0.2 - 1e-9)


def test_spatial_gradient_matches_finite_differences(spatial_results):
    out, h = spatial_results
    f = lambda a: jnp.sum(force_command(*_spatial_pusher(a), min_normal_force=0.2, friction_facets=6).b_D ** 2)  # noqa: E731
    g = float(jax.jit(jax.grad(f))(jnp.asarray(0.3)))
    fd = float((jnp.sum(out.b_D[1] ** 2) - jnp.sum(out.b_D[2] ** 2)) / (2 * h))
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-5)


# --- precision, gradients ----------------------------------------------------------------


def test_float32_close_to_float64(block_results):
    got = force_command(*jaxscore.builders.planar_block(0.4, 0.1, dtype=jnp.float32), min_normal_force=1.0)
    want = block_results["tilted"]
    assert got.b_D.dtype == jnp.float32 and int(got.status) == SOLVED
    np.testing.assert_allclose(np.asarray(got.b_D), np.asarray(want.b_D), rtol=1e-4)


def _b_D_of(alpha, p_x, min_normal, max_force):
    return _block_command(alpha, p_x, min_normal, max_force, False).b_D[0]


_b_D_grad = jax.jit(jax.grad(_b_D_of, argnums=(0, 1, 2, 3)))
_b_D_batch = jax.jit(jax.vmap(_b_D_of))


@pytest.mark.parametrize("alpha,max_force", [(-0.3, np.inf), (0.3, np.inf), (1.2, np.inf), (0.0, 3.0)])
def test_gradient_matches_finite_differences(alpha, max_force):
    """d b_D / d (alpha, p_x, n_min, f_max) against central differences; the last case
    is infeasible, where the returned least-violation command is differentiable too.
    (atol 1e-5: the interior point floors s, z at sqrt(eps), which blurs exact zeros.)"""
    args = [jnp.asarray(alpha), jnp.asarray(0.1), jnp.asarray(1.0), jnp.asarray(max_force)]
    grads = _b_D_grad(*args)
    h = 1e-6
    # All 8 shifted points in one batched call (inf - h = inf: that derivative is 0).
    shifted = [jnp.stack([a + (sign * h if j == k else 0.0) for k in range(4) for sign in (1.0, -1.0)]) for j, a in enumerate(args)]
    values = np.asarray(_b_D_batch(*shifted)).reshape(4, 2)
    for k in range(4):
        fd = (values[k, 0] - values[k, 1]) / (2 * h)
        assert np.isfinite(float(grads[k]))
        np.testing.assert_allclose(float(grads[k]), fd, rtol=1e-4, atol=1e-5)


# --- the margin command (margin_force_command) -----------------------------------------


def reference_margin_weights(system, action):
    """Score margin per unit of each :func:`reference_rows` row's slack, in its order:
    1 for a normal row, ``sqrt(1 + mu^2)`` for a cone row (eq. 20)."""
    s, _ = reference._as_numpy(system, action)
    d = s["jacobian"].shape[1]
    weights = []
    for i in range(len(s["active"])):
        if not s["active"][i]:
            continue
        weights.append(1.0)
        if not s["sliding"][i]:
            weights += [np.sqrt(1.0 + s["mu"][i] ** 2)] * (2 if d == 2 else FACETS)
    return np.array(weights)


def reference_margin(rows, bounds, weights, budget, cap):
    """``max t`` s.t. ``rows b + weights t <= bounds``, ``|b|_inf <= budget``, ``t <= cap`` (linprog)."""
    n_af = rows.shape[1]
    cost = np.zeros(n_af + 1)
    cost[-1] = -1.0
    result = scipy.optimize.linprog(
        cost,
        A_ub=np.concatenate([rows, weights[:, None]], axis=1),
        b_ub=bounds,
        bounds=[(-budget, budget)] * n_af + [(None, cap)],
        method="highs",
    )
    assert result.status == 0, result.message
    return -result.fun


def test_margin_command_matches_scipy_on_random_problems(random_problems):
    """The 80 random problems, with a budget: our largest margin is linprog's, and our
    command attains it on the reference forces, inside the budget."""
    pairs, _ = random_problems
    systems = random_systems.stack([p[0] for p in pairs])
    actions = random_systems.stack([p[1] for p in pairs])
    jax_systems, jax_actions = random_systems.to_jaxscore(systems, actions)
    budgets = 3.0 * (1.0 + np.linalg.norm(np.asarray(jax_systems.external_force), axis=1))
    solve = jax.jit(jax.vmap(lambda s, a, f: margin_force_command(s, a, MIN_NORMAL, FACETS, max_force=f)))
    out = solve(jax_systems, jax_actions, jnp.asarray(budgets))
    signs = []
    for k, (system, action) in enumerate(pairs):
        rows, bounds, _, _ = reference_rows(system, action)
        weights = reference_margin_weights(system, action)
        cap = 1.0 + np.linalg.norm(np.asarray(system.external_force)) + MIN_NORMAL
        want = reference_margin(rows, bounds, weights, budgets[k], cap)
        b_D = np.asarray(out.b_D[k])
        tol = 1e-5 * cap
        assert abs(float(out.margin[k]) - want) <= tol, (k, float(out.margin[k]), want)
        attained = min(np.min((bounds - rows @ b_D) / weights), cap)
        assert attained >= want - tol, (k, attained, want)
        assert np.all(np.abs(b_D) <= budgets[k])
        assert bool(out.in_equilibrium[k])
        signs.append(np.sign(want))
    # Both signs occur (otherwise the comparison would prove little).
    assert signs.count(1.0) >= 5 and signs.count(-1.0) >= 5, signs


def test_margin_command_clears_the_least_norm_boundary():
    """Pressing the block down: the least-norm command sits on its finger's cone edge or
    at n_min; the margin command has every engaging / sticking score above n_min by its
    margin, and a larger margin than the least-norm command."""
    system, action = jaxscore.builders.planar_block(0.0, 0.0)
    least_norm = force_command(system, action, min_normal_force=1.0, max_force=50.0)
    best = margin_force_command(system, action, min_normal_force=1.0, max_force=50.0)
    scores = jaxscore.scores(system, dataclasses.replace(action, b_D=best.b_D))
    margin = float(best.margin)
    assert margin > 1.0
    engage = np.asarray(scores.engage)[np.asarray(scores.engage_mask)]
    stick = np.asarray(scores.stick)[np.asarray(scores.stick_mask)]
    assert np.all(engage - 1.0 >= margin - 1e-6) and np.all(stick >= margin - 1e-6)
    assert np.isclose(min(np.min(engage - 1.0), np.min(stick)), margin, atol=1e-6)
    at_least_norm = jaxscore.scores(system, dataclasses.replace(action, b_D=least_norm.b_D))
    least_norm_margin = min(
        np.min(np.asarray(at_least_norm.engage)[np.asarray(at_least_norm.engage_mask)] - 1.0),
        np.min(np.asarray(at_least_norm.stick)[np.asarray(at_least_norm.stick_mask)]),
    )
    assert least_norm_margin < 1e-6 < margin


def _margin_of(alpha, min_normal, max_force):  # noqa: ANN001, ANN202
    system, action = _block(alpha, 0.1, False)
    return margin_force_command(system, action, min_normal_force=min_normal, max_force=max_force).margin


_margin_grad = jax.jit(jax.grad(_margin_of, argnums=(0, 1, 2)))
_margin_batch = jax.jit(jax.vmap(_margin_of))


@pytest.mark.parametrize("alpha,max_force", [(-0.3, 50.0), (0.3, 50.0), (0.0, 3.0)])
def test_margin_gradient_matches_finite_differences(alpha, max_force):
    """d margin / d (alpha, n_min, f_max) of the margin LP on the block, against central
    differences (the optimum's active set does not change within the step)."""
    args = [jnp.asarray(alpha), jnp.asarray(1.0), jnp.asarray(max_force)]
    grads = _margin_grad(*args)
    h = 1e-6
    shifted = [jnp.stack([a + (sign * h if j == k else 0.0) for k in range(3) for sign in (1.0, -1.0)]) for j, a in enumerate(args)]
    values = np.asarray(_margin_batch(*shifted)).reshape(3, 2)
    fds = (values[:, 0] - values[:, 1]) / (2 * h)
    for k in range(3):
        assert np.isfinite(float(grads[k]))
        np.testing.assert_allclose(float(grads[k]), fds[k], rtol=1e-4, atol=1e-5)
    assert np.abs(fds).max() > 1e-2  # the margin moves with the inputs: the check is not vacuous


def test_margin_command_rejects_too_few_facets():
    system, action = _spatial_pusher(0.0)
    with pytest.raises(ValueError, match="friction_facets"):
        margin_force_command(system, action, friction_facets=2)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(C=jnp.ones((1, 4))), r"^action\.C: expected shape \(n_av, 5\) \(n = 5 coordinates\), got \(1, 4\)"),
        (dict(b_C=jnp.ones(2)), r"^action\.b_C: expected shape \(1,\) \(one entry per row of C\), got \(2,\)"),
        (dict(D=jnp.ones((2, 5))), r"^action\.D: expected shape \(1, 5\) \(n_af = n_a - n_av = 2 - 1 rows\), got \(2, 5\)"),
        (dict(min_normal_force=jnp.ones(2)), r"^min_normal_force: expected shape \(\) or \(3,\) \(one per contact\), got \(2,\)"),
        (dict(max_force=jnp.ones(3)), r"^max_force: expected shape \(\) or \(1,\) \(one per force-controlled direction\), got \(3,\)"),
    ],
)
def test_wrong_shapes_are_one_line_errors(change, message):
    """Both force programs check the action's and the bounds' shapes (statically, so
    also under jit) instead of broadcasting a wrong one or failing inside JAX."""
    system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    change = dict(change)
    options = {name: change.pop(name) for name in ("min_normal_force", "max_force") if name in change}
    action = dataclasses.replace(action, **change)
    for program in (force_command, margin_force_command, jax.jit(margin_force_command)):
        with pytest.raises(ValueError, match=message) as info:
            program(system, action, **options)
        # Under jit JAX appends a note on its filtered traceback after a blank line.
        assert re.fullmatch(message, str(info.value).split("\n")[0]), str(info.value)


def test_the_bound_checks_its_precomputed_pieces():
    from optimize._equilibrium import static_forces
    from optimize.force import force_margin_bound

    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    x_0, projector, _ = static_forces(system)
    with pytest.raises(ValueError, match=r"^particular: expected shape \(8,\) \(l d \+ n_a\), got \(7,\)"):
        force_margin_bound(system, x_0[:-1], projector)
    with pytest.raises(ValueError, match=r"^null_projector: expected shape \(8, 8\)"):
        force_margin_bound(system, x_0, projector[:-1])
    with pytest.raises(ValueError, match=r"^min_normal_force: expected shape \(\) or \(3,\)"):
        force_margin_bound(system, x_0, projector, jnp.ones(2))
