"""optimize: goal-compatible problem, the params <-> Action chart, the objective (no solves)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
from optimize._frames import ActionParams, params_from_action, params_to_action, random_params
from optimize._objective import Weights, crash_from_angles, crash_surrogate, objective, terms_at
from optimize._solve import finish
from optimize.goal import goal_inclusion, make_problem
from optimize.random_problems import random_problem, to_problem

from block_problems import GOAL_X, block_problem  # beside this file


def alpha_params(problem, alpha, u):
    """Chart point whose C is the finger direction (cos a, sin a) (the block has r = n_a = 2)."""
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    rotation = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    return ActionParams(base=problem.basis.T @ rotation, skew=jnp.zeros((2, 2)), force=jnp.atleast_1d(u))


def test_block_problem_dimensions():
    problem = block_problem()
    assert problem.n_av == 1 and int(problem.n_goal_rows) == 1
    assert int(problem.n_compatible) == 2  # Null([N; G]) = {0}: every finger direction is compatible
    assert bool(problem.goal_realizable)
    np.testing.assert_allclose(problem.goal_velocity, [1.0, 0.0, 0.0, 1.0, 0.0], atol=1e-12)


def test_bad_input_one_line_errors():
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    with pytest.raises(ValueError, match=r"^goal\.G: expected shape \(n_g, 5\)"):
        make_problem(system, jnp.ones((1, 4)), jnp.ones(1))
    with pytest.raises(ValueError, match=r"^goal\.b_G: expected shape \(1,\)"):
        make_problem(system, GOAL_X, jnp.ones(2))
    with pytest.raises(ValueError, match=r"^n_av: too large; at most 1"):
        make_problem(system, GOAL_X, jnp.ones(1), n_av=2)
    with pytest.raises(ValueError, match=r"^n_av: the goal needs at least"):
        make_problem(system, GOAL_X, jnp.ones(1), n_av=0)
    for error in (pytest.raises(ValueError),):
        with error as info:
            make_problem(system, jnp.ones((1, 4)), jnp.ones(1))
        assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(G=GOAL_X.at[0, 0].set(jnp.nan)), r"^goal\.G\[0, 0\]: expected a finite number, got nan$"),
        (dict(b_G=jnp.array([jnp.inf])), r"^goal\.b_G\[0\]: expected a finite number, got inf$"),
        (dict(force_limit=-1.0), r"^force_limit: expected a number > 0 \(inf: no budget\), got -1\.0$"),
        (dict(force_limit=jnp.nan), r"^force_limit: expected a number > 0"),
        (dict(force_limit=jnp.ones(2)), r"^force_limit: expected a scalar, got shape \(2,\)$"),
        (dict(min_normal_force=-0.5), r"^min_normal_force: expected a finite number >= 0, got -0\.5$"),
        (dict(min_normal_force=jnp.nan), r"^min_normal_force: expected a finite number >= 0, got nan$"),
        (dict(min_normal_force=jnp.ones(3)), r"^min_normal_force: expected a scalar, got shape \(3,\)$"),
        (dict(n_av=1.5), r"^n_av: expected an integer, got 1\.5$"),
        (dict(n_av=True), r"^n_av: expected an integer, got True$"),
        (dict(mu=jnp.array([0.3, -0.3, 0.8])), r"^system\.mu\[1\]: expected >= 0, got -0\.3$"),
        (dict(jacobian_nan=True), r"^system\.jacobian\[0, 0, 0\]: "),
    ],
)
def test_bad_values_give_one_line_errors_naming_the_field(change, message):
    """Non-finite goals, budgets and minimum forces, non-integer n_av and bad systems
    are refused by make_problem itself (before: a NaN goal came back as a realized goal)."""
    import dataclasses

    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    change = dict(change)
    if "mu" in change:
        system = dataclasses.replace(system, mu=change.pop("mu"))
    if change.pop("jacobian_nan", False):
        system = dataclasses.replace(system, jacobian=system.jacobian.at[0, 0, 0].set(jnp.nan))
    arguments = dict(G=GOAL_X, b_G=jnp.ones(1), force_limit=50.0)
    arguments.update(change)
    with pytest.raises(ValueError, match=message) as info:
        make_problem(system, arguments.pop("G"), arguments.pop("b_G"), **arguments)
    assert "\n" not in str(info.value)


def test_a_goal_needing_more_directions_than_the_robot_has_says_so():
    """n_av defaulted from the goal (2 directions: a free block's v_x and rotation rate,
    the finger sticking on it) against a robot of one actuated coordinate (the finger's
    x): the error says what the goal needs, not "got 2"."""
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    one_actuated = jaxscore.builders.from_matrices(
        system.jacobian[..., :4], ["slide", "slide", "stick"], system.mu, n_actuated=1,
        slide_direction=system.slide_direction, external_force=system.external_force[:4],
        active=jnp.array([False, False, True]),  # no floor
    )
    G = jnp.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    with pytest.raises(ValueError, match=r"^n_av: the goal needs rank\(\[N; G\]\) - rank\(N\) = 2 velocity-controlled directions, "
                       r"more than the system's n_a = 1 actuated coordinates$"):
        make_problem(one_actuated, G, jnp.array([1.0, 0.5]))


def test_unrealizable_goal_is_flagged():
    """A finger touching nothing can't move a free block: consistent but unrealizable."""
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    free = jaxscore.builders.from_matrices(
        system.jacobian[:1], ["stick"], 0.5, n_actuated=2, active=jnp.array([False])
    )
    problem = make_problem(free, GOAL_X, jnp.array([1.0]))
    assert float(problem.goal_residual) < 1e-12 and not bool(problem.goal_realizable)


def test_infeasible_goal_is_flagged_not_raised():
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    # The block can't move up while both ground contacts hold: v_y = 1 contradicts N v = 0.
    problem = make_problem(system, jnp.array([[0.0, 1.0, 0.0, 0.0, 0.0]]), jnp.array([1.0]))
    assert float(problem.goal_residual) > 0.1


def _check_chart(problem, params):
    action = params_to_action(params, problem)
    n_u = problem.system.n - problem.system.n_actuated
    rows = jnp.concatenate([action.C, action.D])
    np.testing.assert_allclose(rows @ rows.T, np.eye(problem.system.n_actuated), atol=1e-10)
    np.testing.assert_array_equal(np.asarray(rows[:, :n_u]), 0.0)
    np.testing.assert_allclose(action.b_C, action.C @ problem.goal_velocity, atol=1e-12)
    return action


def test_chart_orthonormal_and_roundtrip():
    problem = block_problem(force_limit=50.0)
    params = random_params(problem, jax.random.key(3), b_D=jnp.array([-12.0]))
    action = _check_chart(problem, params)
    np.testing.assert_allclose(action.b_D, [-12.0], atol=1e-9)
    back = params_to_action(params_from_action(problem, action, jax.random.key(9)), problem)
    np.testing.assert_allclose(back.C, action.C, atol=1e-10)
    # The rebuilt D may have the other sign: the commanded generalized force is what
    # must survive (comparing b_D alone passed while the force was reversed).
    np.testing.assert_allclose(back.D.T @ back.b_D, action.D.T @ action.b_D, atol=1e-9)


def _random_problems(count, d, n_fingers, seed):
    rng = np.random.default_rng(seed)
    found = []
    while len(found) < count:
        p = random_problem(rng, d, n_fingers)
        if p.n_av == (1 if d == 2 else 3):
            found.append(p)
    return found


def _stacked_problems(count, d, n_fingers, seed):
    """``count`` random problems (:func:`_random_problems`), leaves stacked on axis 0."""
    problems = [to_problem(p) for p in _random_problems(count, d, n_fingers, seed)]
    return jax.tree.map(lambda *x: jnp.stack(x), *problems)


def _random_action(problem, key, spread=1.0):
    """The action of a random chart point: a random frame moved by a random skew of scale ``spread``."""
    params = random_params(problem, key)
    params = params._replace(skew=spread * jax.random.normal(jax.random.fold_in(key, 1), params.skew.shape))
    return params, params_to_action(params, problem)


@pytest.mark.parametrize("d, n_fingers", [(2, 2), (3, 1)])
def test_chart_realizes_goal_on_random_problems(d, n_fingers):
    """Every chart point with S_crash > 0 includes the goal (rank test and residual)."""
    stacked = _stacked_problems(4, d, n_fingers, seed=10 + d)

    def check(problem, key):
        params, action = _random_action(problem, key)
        included, gap, residual = goal_inclusion(problem.system, action, problem.goal_matrix, problem.goal_rhs)
        rows = jnp.concatenate([action.C, action.D])
        # What solve() returns for these parameters (its final bookkeeping, no loop).
        solution = finish(params, problem, Weights(), jnp.zeros((), jnp.int32), jnp.ones((), bool))
        return included, gap, residual, jaxscore.crash_score(problem.system, action), rows @ rows.T, solution

    keys = jax.random.split(jax.random.key(d), 4)
    included, gap, residual, crash, gram, solution = jax.jit(jax.vmap(check))(stacked, keys)
    assert np.all(np.asarray(stacked.goal_realizable))  # the generator redraws others
    assert np.all(np.asarray(crash) > 1e-6), crash
    assert np.all(np.asarray(included)), (gap, residual)
    assert np.all(np.asarray(solution.goal_included)) and np.all(np.asarray(solution.goal_rank_gap) == 0)
    np.testing.assert_allclose(solution.scores.crash, crash, atol=1e-12)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(gram.shape[-1]), gram.shape), atol=1e-9)


def test_crash_surrogate_gap_shrinks_and_is_a_lower_bound():
    problem = block_problem()
    system = problem.system
    alphas = jnp.linspace(-1.5, 1.5, 13)

    def exact_and_surrogates(alpha):
        C = jnp.stack([0.0, 0.0, 0.0, jnp.cos(alpha), jnp.sin(alpha)])[None, :]
        action = jaxscore.Action(C=C, b_C=jnp.ones(1), D=C[:, ::-1], b_D=jnp.ones(1))
        exact = jaxscore.crash_score(system, action)
        return exact, jnp.stack([crash_surrogate(system, C, t) for t in (1e-1, 1e-2, 1e-3, 1e-4)])

    exact, surrogate = jax.vmap(exact_and_surrogates)(alphas)
    gap = np.asarray(exact[:, None] - surrogate)
    assert np.all(gap >= -1e-12)  # a lower bound
    assert np.all(np.diff(gap, axis=1) <= 1e-12)  # shrinks with the temperature
    assert gap[:, -1].max() < 2e-2 and gap[:, -2].max() > gap[:, -1].max()


def test_crash_surrogate_never_positive_where_sigma_min_is_zero():
    problem = block_problem()
    system = problem.system
    # Pressing straight down: C in Row(N), S_crash = 0 (paper Fig. 8 at alpha = 90 deg).
    C = jnp.array([[0.0, 0.0, 0.0, 0.0, 1.0]])
    action = jaxscore.Action(C=C, b_C=jnp.zeros(1), D=jnp.array([[0.0, 0.0, 0.0, 1.0, 0.0]]), b_D=jnp.ones(1))
    assert float(jaxscore.crash_score(system, action)) < 1e-7
    for t in (1e-1, 1e-3, 1e-6):
        assert float(crash_surrogate(system, C, t)) <= 0.0
        grad = jax.grad(lambda c: crash_surrogate(system, c, t))(C)
        assert np.all(np.isfinite(np.asarray(grad)))


def _crash_reference(C, projector):
    """numpy, from the definition (eq. 18): sigma_m([C; Row(N)]), m = n_av + rank N,
    with Row(N) as its projector (the same Gram matrix); 0 unless 1 <= m <= n."""
    n = projector.shape[0]
    m = C.shape[0] + int(round(np.trace(projector)))
    sigma = np.linalg.svd(np.concatenate([C, projector]), compute_uv=False)
    return sigma[m - 1] if 1 <= m <= n else 0.0


def test_crash_from_angles_matches_the_definition_on_random_subspaces():
    rng = np.random.default_rng(5)
    checked = 0
    for n in (3, 6, 12):
        for k in (0, 1, 2, 3):  # k = 0: no velocity command, sigma_m of [P] alone
            for r in range(0, n + 1, max(1, n // 4)):
                for _ in range(8):
                    basis = np.linalg.qr(rng.normal(size=(n, n)))[0]
                    projector = basis[:, :r] @ basis[:, :r].T
                    if k == 0:
                        C = np.zeros((0, n))
                    elif r and rng.random() < 0.3:  # C partly inside Row(N): S_crash = 0
                        C = np.linalg.qr(np.concatenate([basis[:, :1], rng.normal(size=(n, k - 1))], axis=1))[0][:, :k].T
                    else:
                        C = np.linalg.qr(rng.normal(size=(n, k)))[0].T
                    ours = float(crash_from_angles(jnp.asarray(C), jnp.asarray(projector)))
                    # sqrt(1 - cos) resolves S_crash to about sqrt(eps) near 0, eps / S_crash above.
                    np.testing.assert_allclose(ours, _crash_reference(C, projector), atol=3e-8)
                    checked += 1
    assert checked > 400


@pytest.mark.parametrize("d, n_fingers", [(2, 2), (3, 1)])
def test_crash_from_angles_matches_the_core_on_random_frames(d, n_fingers):
    stacked = _stacked_problems(4, d, n_fingers, seed=30 + d)

    def both(problem, key):
        _, action = _random_action(problem, key, spread=0.3)
        return crash_from_angles(action.C, problem.natural_projector), jaxscore.crash_score(problem.system, action)

    keys = jax.random.split(jax.random.key(d), (4, 64))
    ours, core = jax.jit(jax.vmap(jax.vmap(both, in_axes=(None, 0))))(stacked, keys)
    assert np.asarray(core).min() > 1e-6  # the test compares scores away from the kink at 0
    # 1 - sigma_max is formed to about eps, so S_crash to about eps / S_crash.
    ours, core = np.asarray(ours), np.asarray(core)
    assert np.all(np.abs(ours - core) <= 1e-14 + 1e-10 * core + 8 * np.finfo(float).eps / core)


def test_crash_from_angles_gradient():
    problem = block_problem()
    # Away from 0: d/dalpha of the exact score, against central differences.
    def f(alpha):
        C = jnp.stack([0.0, 0.0, 0.0, jnp.cos(alpha), jnp.sin(alpha)])[None, :]
        return crash_from_angles(C, problem.natural_projector)

    for alpha in (0.2, -0.7):
        h = 1e-6
        fd = (f(alpha + h) - f(alpha - h)) / (2 * h)
        assert abs(float(fd)) > 1e-3
        np.testing.assert_allclose(jax.grad(f)(alpha), fd, rtol=1e-6)
        np.testing.assert_allclose(jax.jacfwd(f)(alpha), jax.jacrev(f)(alpha), rtol=1e-12)
    # Pressing straight down (C in Row(N)): the score is 0 and the gradient finite.
    assert float(f(jnp.pi / 2)) == 0.0
    assert np.isfinite(float(jax.grad(f)(jnp.pi / 2)))


def test_objective_gradient_matches_finite_differences():
    problem = block_problem(force_limit=50.0, min_normal_force=1.0)
    weights = Weights(crash=1.0, engage=0.01, stick=0.01, slide=1.0)
    params = alpha_params(problem, 0.1, -1.0)
    assert np.isfinite(float(objective(params, problem, weights)))

    def f(x, u):  # x rotates C through the Cayley parameter; u is the force parameter
        skew = jnp.zeros((2, 2)).at[0, 1].set(x)
        return objective(params._replace(skew=skew, force=jnp.atleast_1d(u)), problem, weights)

    f = jax.jit(f)
    g_x, g_u = jax.grad(f, argnums=(0, 1))(0.0, -1.0)
    h = 1e-6
    fd_x = (f(h, -1.0) - f(-h, -1.0)) / (2 * h)
    fd_u = (f(0.0, -1.0 + h) - f(0.0, -1.0 - h)) / (2 * h)
    assert abs(float(fd_x)) > 1e-3  # the test can fail: the objective does depend on x
    np.testing.assert_allclose([g_x, g_u], [fd_x, fd_u], rtol=1e-5, atol=1e-7)
    # Forward mode agrees with reverse mode (jvp along the same direction).
    _, tangent = jax.jvp(f, (0.0, -1.0), (1.0, 0.0))
    np.testing.assert_allclose(tangent, g_x, rtol=1e-9, atol=1e-12)


def test_no_nan_gradients_on_degenerate_problems():
    """Redundant contacts (a duplicated ground corner) and sigma_min = 0 at the start."""
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    duplicated = jaxscore.builders.from_matrices(
        jnp.concatenate([system.jacobian, system.jacobian[:1]]),
        ["slide", "slide", "stick", "slide"],
        jnp.concatenate([system.mu, system.mu[:1]]),
        n_actuated=2,
        external_force=system.external_force,
        slide_direction=jnp.ones((4, 1)),
    )
    problem = make_problem(duplicated, GOAL_X, jnp.array([1.0]), force_limit=50.0)
    for alpha in (jnp.pi / 2, 0.0):  # pressing straight down (S_crash = 0), and along the goal
        params = alpha_params(problem, alpha, 0.0)
        terms = terms_at(params, problem, Weights())
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(terms))
        grads = jax.grad(objective)(params, problem, Weights(engage=0.1, stick=0.1, slide=1.0))
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(grads))


def test_params_from_action_keeps_the_commanded_force_when_D_flips():
    # D is rebuilt as C's complement; an action whose D has the other sign must keep
    # its generalized force D^T b_D, not its coefficients b_D.
    import dataclasses

    problem = block_problem(force_limit=50.0)
    action = params_to_action(random_params(problem, jax.random.key(3), b_D=jnp.array([-12.0])), problem)
    flipped = dataclasses.replace(action, D=-action.D, b_D=-action.b_D)
    back = params_to_action(params_from_action(problem, flipped, jax.random.key(9)), problem)
    np.testing.assert_allclose(back.D.T @ back.b_D, action.D.T @ action.b_D, atol=1e-9)
    np.testing.assert_allclose(back.C, action.C, atol=1e-10)


@pytest.mark.parametrize("d", [2, 3])
def test_random_problems_do_not_depend_on_the_svd_basis(d, monkeypatch):
    """The benchmark's draw depends on the seed alone: with every SVD's singular
    vectors sign-flipped and its null-space rows rotated (as another LAPACK build may
    return them), the same seed draws the same problems."""
    reference_draw = _random_problems(6, d, 2, seed=70 + d)
    original_svd = np.linalg.svd
    flips = np.random.default_rng(0)

    def other_basis(a, full_matrices=True, compute_uv=True, **kwargs):  # noqa: ANN001, ANN202
        if not compute_uv:
            return original_svd(a, full_matrices=full_matrices, compute_uv=False, **kwargs)
        u, s, vt = original_svd(a, full_matrices=full_matrices, **kwargs)
        signs = flips.choice([-1.0, 1.0], size=len(s))
        u = u.copy()
        u[:, : len(s)] *= signs
        vt = vt.copy()
        vt[: len(s)] *= signs[:, None]
        rank = int(np.sum(s > 1e-10 * max(s[0], 1.0)))
        null = vt[rank:]
        if null.shape[0] > 1:  # another orthonormal basis of the null space
            q, _ = np.linalg.qr(flips.normal(size=(null.shape[0], null.shape[0])))
            vt[rank:] = q @ null
        return u, s, vt

    monkeypatch.setattr(np.linalg, "svd", other_basis)
    other_draw = _random_problems(6, d, 2, seed=70 + d)
    for ours, theirs in zip(reference_draw, other_draw, strict=True):
        np.testing.assert_allclose(theirs.jacobian, ours.jacobian, atol=1e-12)
        np.testing.assert_allclose(theirs.b_G, ours.b_G, atol=1e-9)
        np.testing.assert_allclose(theirs.slide_direction, ours.slide_direction, atol=1e-9)
        assert theirs.n_av == ours.n_av


def test_random_frames_do_not_depend_on_the_basis():
    """``random_params`` draws the same frame ``Q`` (actuated coordinates) whatever
    orthonormal basis of each block the problem carries, so the optimizer's random
    starts do not change with the LAPACK build that computed the basis."""
    import dataclasses

    from optimize._frames import frame

    problem = to_problem(_random_problems(1, 3, 2, seed=5)[0])
    r, n_a = int(problem.n_compatible), problem.system.n_actuated
    rng = np.random.default_rng(1)
    rotation = np.zeros((n_a, n_a))
    rotation[:r, :r] = np.linalg.qr(rng.normal(size=(r, r)))[0]
    rotation[r:, r:] = np.linalg.qr(rng.normal(size=(n_a - r, n_a - r)))[0]
    other = dataclasses.replace(problem, basis=problem.basis @ jnp.asarray(rotation))
    for seed in range(3):
        key = jax.random.key(seed)
        ours, theirs = frame(random_params(problem, key), problem), frame(random_params(other, key), other)
        np.testing.assert_allclose(theirs, ours, atol=1e-12)
