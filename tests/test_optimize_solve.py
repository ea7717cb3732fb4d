"""optimize: the solver (grid-search reference, barrier path, statuses, vmap, no recompiles).

Every solve here is on the planar block's shapes, so the compiled functions are
shared across tests (compilation dominates this file's runtime).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
from optimize._frames import ActionParams, params_to_action, random_params
from optimize._objective import Weights, feasible, objective, terms_at
from optimize import _solve as solve_module
from optimize._solve import RESULTS, default_solver, make_solver, solve
from optimize.goal import make_problem
from optimize.random_problems import random_problem, to_problem
from optimize.search import search_batch

from block_problems import GOAL_X, block_problem  # beside this file

WEIGHTS = Weights(crash=1.0)  # slide etc. only through the barrier
START_ALPHAS = (-0.6, -0.2, 0.3, 0.7)
RESTARTS = 4


@functools.partial(jax.jit, static_argnames=())
def solve_restarts(problem, params, weights):
    return jax.vmap(lambda p: solve(problem, p, weights))(params)


def random_starts(problem, key, count=RESTARTS, b_D=0.0):
    keys = jax.random.split(key, count)
    return jax.vmap(lambda k: random_params(problem, k, jnp.full(problem.n_af, b_D)))(keys)


def alpha_of(C):
    """Angle of the finger direction, modulo pi (C and -C are the same command)."""
    a = np.arctan2(np.asarray(C)[..., 4], np.asarray(C)[..., 3])
    return (a + np.pi / 2) % np.pi - np.pi / 2


def alpha_params(problem, alpha, b_D):
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    rotation = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    force = jnp.arctanh(jnp.atleast_1d(b_D) / problem.force_limit)
    return ActionParams(base=problem.basis.T @ rotation, skew=jnp.zeros((2, 2)), force=force)


def test_block_alpha_matches_dense_grid_search_from_every_restart():
    """alpha as the only velocity freedom: optimizer vs a dense grid of the same objective.

    Restarts at alpha in START_ALPHAS with b_D = 0 (infeasible: the feasibility phase
    runs first). The feasible alpha set of this block has a thin separate sliver near
    -73 deg (one corner sliding hard, the other barely); starts there stay there, so
    the restarts cover the main band only.

    The barrier on the force scores makes the best force command the budget (every
    score grows with it), so the grid profile puts b_D at +-(1 - 1e-9) of the limit.
    """
    problem = block_problem()
    starts = jax.vmap(lambda a: alpha_params(problem, a, 0.0))(jnp.asarray(START_ALPHAS))
    solutions = solve_restarts(problem, starts, WEIGHTS)
    assert np.all(np.asarray(solutions.status) == RESULTS.successful), solutions.status
    assert np.all(np.abs(np.asarray(solutions.action.b_D)) > 0.99 * 50.0)

    edge = 50.0 * (1.0 - 1e-9)

    @jax.jit
    def profile(alphas):
        def best_force(alpha):
            values = jnp.stack([objective(alpha_params(problem, alpha, b), problem, WEIGHTS) for b in (edge, -edge)])
            return jnp.max(values)

        return jax.vmap(best_force)(alphas)

    coarse = np.linspace(-np.pi / 2, np.pi / 2, 361)
    best = coarse[np.argmax(np.asarray(profile(jnp.asarray(coarse))))]
    fine = np.linspace(best - 0.01, best + 0.01, 2001)  # 1e-5 rad spacing
    grid_alpha = fine[np.argmax(np.asarray(profile(jnp.asarray(fine))))]
    around = np.asarray(profile(jnp.asarray([grid_alpha - 0.05, grid_alpha + 0.05])))
    assert np.all(around < float(profile(jnp.asarray([grid_alpha]))[0]) - 1e-4)  # a sharp optimum
    found = alpha_of(solutions.action.C[:, 0, :])
    np.testing.assert_allclose(found, grid_alpha, atol=1e-3)


def test_barrier_keeps_scores_positive_and_step_never_recompiles():
    problem = block_problem()
    solver = default_solver()
    step = jax.jit(solver.step)
    # b_D = 0 and pressing nearly straight down: infeasible start, phase 0 first.
    params = alpha_params(problem, 1.4, 0.0)
    state = solver.init(params, problem, WEIGHTS)
    assert int(state.phase) == 0
    phases = []
    for _ in range(40):
        state = step(state, problem, WEIGHTS)
        phases.append(int(state.phase))
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves((state.params, state.value)))
        # optax's line search keeps +inf sentinels in its state; NaN must never appear.
        floats = [np.asarray(x) for x in jax.tree.leaves(state.opt_state) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
        assert not any(np.any(np.isnan(x)) for x in floats)
        if state.phase == 1:
            terms = terms_at(state.params, problem, WEIGHTS)
            assert bool(feasible(terms))
            exact = jaxscore.scores(problem.system, params_to_action(state.params, problem))
            assert float(exact.crash) > 0
            assert np.all(np.asarray(exact.engage) > 1.0)  # min_normal_force
            assert np.all(np.asarray(exact.slide)[np.asarray(exact.slide_mask)] > 0)
            assert np.all(np.asarray(exact.stick)[np.asarray(exact.stick_mask)] > 0)
    assert phases[0] == 0 or phases[-1] == 1
    assert phases[-1] == 1  # the feasibility phase found a start
    assert step._cache_size() == 1


@pytest.mark.parametrize("method, options", [("lbfgs", {"linesearch_steps": 0}), ("lbfgs", {}), ("adam", {})])
def test_optimizer_state_leaves_out_the_constant_chart_base(method, options):
    # The chart's centre (base) has zero gradient: the optimizer moves skew's strict
    # upper triangle (only X - X^T reaches the action) and force, and carries no
    # memory for base or skew's other half (L-BFGS's memory is most of the state).
    problem = block_problem()
    solver = make_solver(method, max_steps=20, **options)
    params = alpha_params(problem, 0.4, 5.0)
    state = solver.init(params, problem, WEIGHTS)
    step = jax.jit(solver.step)
    for _ in range(6):
        state = step(state, problem, WEIGHTS)
        np.testing.assert_array_equal(state.params.base, params.base)
    with_base = jax.eval_shape(lambda: solver.optimizer.init(params))
    whole_skew = jax.eval_shape(lambda: solver.optimizer.init((params.skew, params.force)))
    n_a = params.skew.shape[0]
    upper = jax.eval_shape(lambda: solver.optimizer.init((jnp.zeros(n_a * (n_a - 1) // 2), params.force)))
    size = lambda tree: sum(int(np.prod(x.shape)) for x in jax.tree.leaves(tree))  # noqa: E731
    assert size(state.opt_state) == size(upper) < size(whole_skew) < size(with_base)
    skew = np.asarray(state.params.skew)
    np.testing.assert_allclose(skew, -skew.T, atol=0)  # the optimizer's skew stays antisymmetric
    assert int(state.step) == 6 and np.isfinite(float(state.value))


def test_free_coordinates_keep_the_action_and_carry_its_gradient():
    # _free / _with_free: v = (X_ij - X_ji) / sqrt(2) over i < j. Rebuilding X from v
    # keeps A = X - X^T (so the action), even from a non-antisymmetric X, and the
    # gradient in v is _free of the gradient in X (an isometry on antisymmetric X).
    problem = to_problem(random_problem(np.random.default_rng(3), 3, 2), force_limit=20.0)
    n_a = problem.system.n_actuated
    params = random_params(problem, jax.random.key(2))
    params = params._replace(skew=0.3 * jax.random.normal(jax.random.key(4), (n_a, n_a)))
    rebuilt = solve_module._with_free(params, solve_module._free(params))
    for a, b in zip(jax.tree.leaves(params_to_action(params, problem)), jax.tree.leaves(params_to_action(rebuilt, problem))):
        np.testing.assert_allclose(a, b, atol=1e-13)
    assert solve_module._free(params)[0].shape == (n_a * (n_a - 1) // 2,)

    weights = jax.random.normal(jax.random.key(5), (problem.n_av, problem.system.n))
    value = lambda p: jnp.sum(weights * params_to_action(p, problem).C)  # noqa: E731
    by_x = solve_module._free(jax.grad(value)(rebuilt))
    by_v = jax.grad(lambda free: value(solve_module._with_free(rebuilt, free)))(solve_module._free(rebuilt))
    np.testing.assert_allclose(by_v[0], by_x[0], rtol=1e-12, atol=1e-13)


def test_degenerate_start_sigma_min_zero_and_statuses():
    """One vmapped call: a sigma_min = 0 start, an unreachable score, an infeasible goal."""
    problem = block_problem()
    start = alpha_params(problem, jnp.pi / 2, 0.0)  # C in Row(N): S_crash = 0
    starts = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b[1:]]), start, random_starts(problem, jax.random.key(1)))
    solutions = solve_restarts(problem, starts, WEIGHTS)
    assert int(solutions.status[0]) == RESULTS.successful
    assert float(solutions.scores.crash[0]) > 0.4
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(solutions.params))

    # 100 N required on every contact: no action works (the force certificate says
    # so, whatever the budget: optimize.force.force_margin_bound); names the scores.
    hopeless = block_problem(force_limit=1.0, min_normal_force=100.0)
    assert float(hopeless.force_margin_bound) < 0
    out = solve_restarts(hopeless, random_starts(hopeless, jax.random.key(2)), WEIGHTS)
    assert np.all(np.asarray(out.status) == RESULTS.forces_infeasible)
    l = hopeless.system.n_contacts
    engage_negative = np.asarray(out.negative)[:, 1 : 1 + l]
    assert np.all(engage_negative.any(axis=1))
    assert np.all(np.isfinite(np.asarray(out.action.C)))

    # The block can't move up while on the ground: goal_infeasible, not an exception.
    up = jnp.array([[0.0, 1.0, 0.0, 0.0, 0.0]])
    infeasible = block_problem(G=up)
    out = solve_restarts(infeasible, random_starts(infeasible, jax.random.key(3)), WEIGHTS)
    assert np.all(np.asarray(out.status) == RESULTS.goal_infeasible)


def test_throw_raises_on_failure():
    hopeless = block_problem(force_limit=1.0, min_normal_force=100.0)
    params = alpha_params(hopeless, 0.0, 0.5)
    solver = default_solver()._replace(max_steps=3)
    with pytest.raises(Exception, match="forces_infeasible"):
        jax.block_until_ready(solve(hopeless, params, WEIGHTS, solver=solver, throw=True))


def test_search_batch_over_systems_and_restarts():
    problems = [block_problem(p_x=x) for x in (-0.2, 0.3)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    best = search_batch(stacked, jax.random.key(0), restarts=RESTARTS, weights=WEIGHTS, chunk_size=1)
    assert best.status.shape == (2,)
    assert np.all(np.asarray(best.status) == RESULTS.successful)
    assert np.all(np.asarray(best.goal_included))
    for index, problem in enumerate(problems):
        action = jax.tree.map(lambda x: x[index], best.action)
        exact = jaxscore.scores(problem.system, action)
        np.testing.assert_allclose(exact.engage, best.scores.engage[index], rtol=1e-9)
        assert float(exact.crash) > 0.4


def test_search_batch_sharded_over_a_mesh_equals_the_plain_batch():
    # The mesh path goes through jaxscore.sharded_map; on this machine's one device
    # it must give the plain path's answer.
    from jaxscore._batch import default_mesh

    problems = [block_problem(p_x=x) for x in (-0.2, 0.1, 0.3)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    # The two paths compile to different programs whose rounding differs at 1e-16;
    # the iterative solve carries that up to its own tolerance (the default solver
    # stops at a relative change of 1e-6) along flat directions of the objective, so
    # values are compared to that tolerance. (The plain path is the lane schedule,
    # the sharded one goes by chunks.)
    plain = search_batch(stacked, jax.random.key(1), restarts=RESTARTS, weights=WEIGHTS, chunk_size=3)
    sharded = search_batch(stacked, jax.random.key(1), restarts=RESTARTS, weights=WEIGHTS, chunk_size=3, mesh=default_mesh())
    assert sharded.status.shape == (3,)
    np.testing.assert_array_equal(np.asarray(sharded.status), np.asarray(plain.status))
    np.testing.assert_allclose(sharded.objective, plain.objective, rtol=1e-6)
    # C and -C (with b_C = C v*) are the same command; restarts reaching both tie in
    # the objective, and rounding picks either.
    C_sharded, C_plain = np.asarray(sharded.action.C), np.asarray(plain.action.C)
    sign = np.sign(np.sum(C_sharded * C_plain, axis=-1, keepdims=True))
    np.testing.assert_allclose(sign * C_sharded, C_plain, atol=1e-4)
    np.testing.assert_allclose(sharded.scores.crash, plain.scores.crash, atol=1e-6)


def test_force_margin_keeps_the_force_command_inside_the_budget():
    """Weights.force_margin: force arguments enter the barrier as -log(s) + s/c, so the
    optimum stops pushing the command to its budget (the default sends it there)."""
    problem = block_problem()
    starts = jax.vmap(lambda a: alpha_params(problem, a, 0.0))(jnp.asarray(START_ALPHAS[:2]))
    weights = WEIGHTS._replace(barrier=1e-3, force_margin=2.0)
    solutions = solve_restarts(problem, starts, weights)
    assert np.all(np.isin(np.asarray(solutions.status), [RESULTS.successful, RESULTS.max_steps_reached]))
    b_D = np.abs(np.asarray(solutions.action.b_D))
    assert np.all(b_D < 0.5 * 50.0), b_D  # well inside the 50 N budget
    engage = np.asarray(solutions.scores.engage)
    assert np.all(engage > 1.0)  # min_normal_force still met
    gradient = jax.grad(objective)(solutions.params._replace(**{k: v[0] for k, v in solutions.params._asdict().items()}), problem, weights)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(gradient))


def test_search_without_a_feasible_action_ranks_by_the_weights_and_never_loses_to_ochs():
    """No action meets 100 N of normal force on a 1 N budget. "weighted" (the default)
    returns the candidate with the highest S_crash (w_crash dominant), at least the
    OCHS start's; "fewest_negative" has no more non-positive scores than it."""
    from optimize.baselines import ochs
    from optimize.search import search

    hopeless = block_problem(force_limit=1.0, min_normal_force=100.0)
    # No second round: its forces fail, so it would not run (test_retry_...), but it
    # would double the compilation.
    run = jax.jit(functools.partial(search, retry_restarts=0), static_argnames=("restarts", "infeasible_rank"))
    weighted = run(hopeless, jax.random.key(0), restarts=1, weights=WEIGHTS)
    fewest = run(hopeless, jax.random.key(0), restarts=1, weights=WEIGHTS, infeasible_rank="fewest_negative")
    # Certified (optimize.force.force_margin_bound): the starts are ranked unsolved.
    assert int(weighted.status) == RESULTS.forces_infeasible and int(fewest.status) == RESULTS.forces_infeasible
    baseline = jaxscore.crash_score(hopeless.system, ochs(hopeless).action)
    assert float(weighted.scores.crash) >= float(baseline) - 1e-12
    assert float(weighted.scores.crash) >= float(fewest.scores.crash) - 1e-12
    assert int(np.sum(fewest.negative)) <= int(np.sum(weighted.negative))
    with pytest.raises(ValueError, match="infeasible_rank"):
        search(hopeless, jax.random.key(0), restarts=1, infeasible_rank="best")
    stacked = jax.tree.map(lambda x: x[None], hopeless)
    with pytest.raises(ValueError, match="ascent_steps: expected an integer >= 0"):
        search(hopeless, jax.random.key(0), restarts=1, ascent_steps=-1)
    with pytest.raises(ValueError, match="retry_restarts: expected an integer >= 0"):
        search(hopeless, jax.random.key(0), restarts=1, retry_restarts=-1)
    bad = (
        ("schedule", {"schedule": "fifo"}),
        ("infeasible_rank", {"infeasible_rank": "best"}),
        ("ascent_steps", {"ascent_steps": 2.5}),
        ("retry_ascent_steps", {"retry_ascent_steps": -3}),
    )
    for field, kwargs in bad:
        with pytest.raises(ValueError, match=field) as error:
            search_batch(stacked, jax.random.key(0), restarts=1, **kwargs)
        assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    "kwargs, field",
    [({"method": "sgd"}, "method"), ({"max_steps": -1}, "max_steps"), ({"linesearch_steps": -1}, "linesearch_steps"),
     ({"memory_size": 0}, "memory_size"), ({"learning_rate": 0.0}, "learning_rate"), ({"patience": 0}, "patience"),
     ({"feasibility_steps": -2}, "feasibility_steps"), ({"feasibility_window": 0}, "feasibility_window")],
)
def test_make_solver_bad_hyperparameters_give_one_line_errors(kwargs, field):
    from optimize._solve import make_solver

    with pytest.raises(ValueError, match=field) as error:
        make_solver(**kwargs)
    assert "\n" not in str(error.value)


def test_fast_solver_realizes_the_goal_and_reaches_the_default_objective():
    """optimize.fast_solver (L-BFGS, 40 steps, no line search) on the block from every
    restart: every score positive, the goal realized, and the best objective within
    1e-6 of the default solver's."""
    import optimize

    problem = block_problem()
    starts = jax.vmap(lambda a: alpha_params(problem, a, 0.0))(jnp.asarray(START_ALPHAS))
    run = jax.jit(jax.vmap(lambda p, solver: solve(problem, p, WEIGHTS, solver), in_axes=(0, None)), static_argnums=1)
    fast = run(starts, optimize.fast_solver())
    default = run(starts, optimize.default_solver())
    assert np.all(np.isin(np.asarray(fast.status), [RESULTS.successful, RESULTS.max_steps_reached])), fast.status
    assert np.all(np.asarray(fast.goal_included))
    assert np.all(np.asarray(fast.steps) <= optimize.fast_solver().max_steps)
    assert float(jnp.max(fast.objective)) >= float(jnp.max(default.objective)) - 1e-6


def test_hopeless_start_stops_when_its_feasibility_penalty_stalls():
    """No action meets 100 N of normal force on a 1 N budget: the default solver stops
    the feasibility phase once its penalty stalls, long before max_steps, and a
    feasibility_steps budget stops it exactly there."""
    from optimize._solve import make_solver

    hopeless = block_problem(force_limit=1.0, min_normal_force=100.0)
    params = alpha_params(hopeless, 0.0, 0.5)
    run = jax.jit(solve, static_argnames="solver")
    stalled = run(hopeless, params, WEIGHTS, solver=default_solver())
    assert int(stalled.status) == RESULTS.forces_infeasible  # solve() itself never skips
    assert 0 < int(stalled.steps) < default_solver().max_steps, int(stalled.steps)
    budget = run(hopeless, params, WEIGHTS, solver=make_solver("lbfgs", 100, linesearch_steps=0, feasibility_steps=7))
    assert int(budget.steps) == 7 and int(budget.status) == RESULTS.forces_infeasible


def test_lane_pool_refills_and_drains_like_vmap_of_the_solve():
    """optimize._lanes.solve_lanes with fewer slots than lanes (refills) and a pool that
    shrinks as it drains gives each lane the solve vmap(solve) gives it."""
    from optimize._lanes import solve_lanes
    from optimize._solve import solution_of

    problems = [block_problem(p_x=x) for x in (-0.2, 0.3)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    starts = [random_starts(problem, jax.random.key(i), b_D=2.0 * i) for i, problem in enumerate(problems)]
    lanes = jax.tree.map(lambda *x: jnp.concatenate(x), *starts)
    lane_problem = jnp.repeat(jnp.arange(2, dtype=jnp.int32), RESTARTS)
    states = solve_lanes(stacked, lane_problem, lanes, WEIGHTS, default_solver(), width=3, segment=2, min_width=1)
    lane_problems = jax.tree.map(lambda x: x[lane_problem], stacked)
    pooled = jax.vmap(lambda state, problem: solution_of(state, problem, WEIGHTS))(states, lane_problems)
    for index, problem in enumerate(problems):
        reference = solve_restarts(problem, starts[index], WEIGHTS)
        lane = slice(index * RESTARTS, (index + 1) * RESTARTS)
        np.testing.assert_array_equal(np.asarray(pooled.status)[lane], np.asarray(reference.status))
        np.testing.assert_allclose(np.asarray(pooled.objective)[lane], np.asarray(reference.objective), rtol=1e-9)
        np.testing.assert_allclose(np.asarray(pooled.scores.crash)[lane], np.asarray(reference.scores.crash), atol=1e-9)
        # Step counts are not compared: XLA rounds a batch of 3 slots differently from
        # one of 4 lanes, and on the flat optimum that moves when the 1e-6
        # convergence test first holds (seen: 21 against 39 steps, same objective).



def test_ochs_start_takes_the_force_command_of_largest_margin():
    """OCHS's own force QP leaves the block's contact forces on a guard (margin 0 on the
    scores' force model); the search's OCHS start keeps OCHS's velocity command and takes
    the margin LP's force command, so it starts with every score positive."""
    from optimize._solve import finish
    from optimize.baselines import ochs
    from optimize.search import initial_params

    problem = block_problem()
    baseline = ochs(problem).action
    own = jaxscore.scores(problem.system, baseline)
    own_margin = min(
        float(jnp.min(jnp.where(own.engage_mask, own.engage - problem.min_normal_force, jnp.inf))),
        float(jnp.min(jnp.where(own.stick_mask, own.stick, jnp.inf))),
    )
    assert own_margin < 1e-6  # on the boundary: the case the margin start is for

    first = jax.tree.map(lambda x: x[0], initial_params(problem, jax.random.key(0), 2))
    start = finish(first, problem, WEIGHTS, jnp.zeros((), jnp.int32), jnp.zeros((), bool))
    assert int(start.status) in (RESULTS.successful, RESULTS.max_steps_reached), int(start.status)
    np.testing.assert_allclose(np.abs(np.asarray(start.action.C)), np.abs(np.asarray(baseline.C)), atol=1e-9)
    scores = start.scores
    assert float(jnp.min(jnp.where(scores.engage_mask, scores.engage - problem.min_normal_force, jnp.inf))) > 1e-3
    assert float(jnp.min(jnp.where(scores.stick_mask, scores.stick, jnp.inf))) > 1e-3


def test_random_starts_are_the_best_screened_frame_by_velocity_scores():
    """Each random start is, of its SCREEN random frames, the one with the largest
    min(S_crash, S_slide) (exact scores of that frame's action), and vmaps like one."""
    from optimize.search import SCREEN, _screened_frame

    assert SCREEN > 1
    problem = block_problem()
    key = jax.random.key(3)
    start = jax.jit(lambda k: _screened_frame(problem, k, SCREEN))(key)
    candidates = jax.vmap(lambda k: random_params(problem, k))(jax.random.split(key, SCREEN))
    actions = jax.vmap(lambda p: params_to_action(p, problem))(candidates)
    scores = jax.vmap(lambda a: jaxscore.scores(problem.system, a))(actions)
    slide = jnp.min(jnp.where(scores.slide_mask, scores.slide, jnp.inf), axis=1)
    margin = np.minimum(np.asarray(scores.crash), np.asarray(slide))
    assert np.ptp(margin) > 1e-3  # the frames differ, so the choice means something
    chosen = int(np.argmax(margin))
    np.testing.assert_allclose(np.asarray(start.base), np.asarray(candidates.base[chosen]), atol=1e-12)
    keys = jax.random.split(jax.random.key(4), 3)
    batched = jax.vmap(lambda k: _screened_frame(problem, k, SCREEN))(keys)
    for i in range(3):
        one = _screened_frame(problem, keys[i], SCREEN)
        np.testing.assert_allclose(np.asarray(batched.base[i]), np.asarray(one.base), atol=1e-12)


def _finished(problem, alphas, forces):
    """Solutions (unconverged, as a solve that ran out of steps) of the block's frames
    at finger angles ``alphas`` with force commands ``forces``."""
    from optimize._solve import finish

    params = jax.vmap(lambda a, b: alpha_params(problem, a, b))(jnp.asarray(alphas), jnp.asarray(forces))
    return jax.vmap(lambda p: finish(p, problem, WEIGHTS, jnp.zeros((), jnp.int32), jnp.zeros((), bool)))(params)


def test_best_of_rescores_a_force_short_solve_with_the_margin_lp():
    """Solves that end with S_crash and S_slide positive but a sticking or engaging
    score negative (here: the finger pushes too little) get one more candidate: the
    velocity command of the one nearest to working forces, with the margin LP's force
    command. It has every score positive, so it wins; once any solve has every score
    positive, no solve is re-scored."""
    from optimize.search import _rescore_priority, best_of

    problem = block_problem()
    solutions = _finished(problem, [0.3, 0.0], [0.5, -1.0])
    assert np.all(np.asarray(solutions.status) == RESULTS.scores_negative)
    assert np.all(np.asarray(solutions.scores.crash) > 0)
    slide = np.where(solutions.scores.slide_mask, solutions.scores.slide, np.inf).min(axis=1)
    assert np.all(slide > 0)
    priority = np.asarray(_rescore_priority(problem, solutions))
    assert np.all(np.isfinite(priority)) and int(np.argmax(priority)) == 1  # the larger smallest force margin
    starts = solutions.params
    best = best_of(problem, starts, solutions, WEIGHTS, False, "weighted")
    assert int(best.status) == RESULTS.max_steps_reached, int(best.status)
    np.testing.assert_allclose(np.asarray(best.action.C), np.asarray(solutions.action.C[1]), atol=1e-12)
    exact = jaxscore.scores(problem.system, best.action)
    assert float(jnp.min(jnp.where(exact.engage_mask, exact.engage - problem.min_normal_force, jnp.inf))) > 0
    assert float(jnp.min(jnp.where(exact.stick_mask, exact.stick, jnp.inf))) > 0
    assert float(jnp.max(jnp.abs(best.action.b_D))) <= problem.force_limit
    plain = best_of(problem, starts, solutions, WEIGHTS, False, "weighted", rescore=False)
    assert int(plain.status) == RESULTS.scores_negative

    # A solve with every score positive: nothing is re-scored, and it wins.
    mixed = _finished(problem, [0.3, 0.0, 0.1], [0.5, -1.0, -30.0])
    assert int(mixed.status[2]) == RESULTS.max_steps_reached
    assert np.all(np.asarray(_rescore_priority(problem, mixed)) == -np.inf)
    best = best_of(problem, mixed.params, mixed, WEIGHTS, False, "weighted")
    np.testing.assert_allclose(np.asarray(best.action.b_D), np.asarray(mixed.action.b_D[2]), atol=1e-12)


def test_lane_schedule_rescores_the_lanes_the_single_search_would():
    """search_batch's lanes schedule picks the lanes to re-score on the host and
    re-scores only those; the candidates equal vmap of the in-graph choice."""
    from optimize.search import _rescore_one, _rescored_lanes

    problems = [block_problem(p_x=x) for x in (-0.2, 0.1, 0.3)]
    per_problem = [
        _finished(problems[0], [0.3, 0.0], [0.5, -1.0]),  # both short of forces
        _finished(problems[1], [0.1, 0.0], [-30.0, -1.0]),  # one solved: none re-scored
        _finished(problems[2], [0.2, -0.1], [5.0, 0.5]),
    ]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    solutions = jax.tree.map(lambda *x: jnp.stack(x), *per_problem)
    in_graph = jax.vmap(lambda p, s: _rescore_one(p, s, WEIGHTS))(stacked, solutions)
    lanes = _rescored_lanes(stacked, 2, jax.tree.map(lambda x: x.reshape((6,) + x.shape[2:]), solutions), WEIGHTS)
    np.testing.assert_array_equal(np.asarray(lanes.status), np.asarray(in_graph.status))
    # Re-scored where every lane is short of forces; problem 1's candidate is its
    # lane 0 as it was (the solved one).
    assert np.all(np.asarray(lanes.status)[:, 0] == RESULTS.max_steps_reached)
    assert float(lanes.action.b_D[1, 0, 0]) == float(solutions.action.b_D[1, 0, 0])
    assert np.all(np.asarray(lanes.action.b_D[[0, 2], 0]) != np.asarray(solutions.action.b_D[[0, 2], 0]))
    np.testing.assert_allclose(np.asarray(lanes.action.b_D), np.asarray(in_graph.action.b_D), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(lanes.action.C), np.asarray(in_graph.action.C), atol=1e-12)


def test_velocity_ascent_moves_a_start_into_positive_velocity_scores():
    """A start whose velocity scores are not all positive (the block's finger at 1.5
    rad: S_slide < 0) climbs min(S_crash, S_slide) to near its maximum over the finger
    angle (a dense grid), stays a chart point (skew 0, orthonormal frame), and gets
    the margin LP's force command: every score positive. A start already positive is
    left as it is."""
    from optimize.search import _ascended_frame, _ascended_where_needed, _velocity_margin

    problem = block_problem()
    margin = jax.jit(lambda p: _velocity_margin(problem, p))
    start = alpha_params(problem, 1.5, 0.0)
    assert float(margin(start)) < 0
    grid = np.linspace(-np.pi / 2, np.pi / 2, 201)
    best = max(float(margin(alpha_params(problem, a, 0.0))) for a in grid)
    ascended = jax.jit(lambda p: _ascended_frame(problem, p, 100))(start)
    assert best - 0.01 < float(margin(ascended)) <= best + 1e-6, (float(margin(ascended)), best)
    assert float(jnp.max(jnp.abs(ascended.skew))) == 0.0
    np.testing.assert_allclose(np.asarray(ascended.base @ ascended.base.T), np.eye(2), atol=1e-12)
    action = params_to_action(ascended, problem)
    exact = jaxscore.scores(problem.system, action)
    assert float(jnp.min(jnp.where(exact.engage_mask, exact.engage - problem.min_normal_force, jnp.inf))) > 0
    assert float(jnp.min(jnp.where(exact.stick_mask, exact.stick, jnp.inf))) > 0
    assert float(jnp.max(jnp.abs(action.b_D))) <= problem.force_limit

    fine = alpha_params(problem, 0.5, 0.0)
    kept = jax.jit(lambda p: _ascended_where_needed(problem, p, 100))(fine)
    for leaf, original in zip(jax.tree.leaves(kept), jax.tree.leaves(fine)):
        np.testing.assert_array_equal(np.asarray(leaf), np.asarray(original))


def test_lane_schedule_ascends_the_starts_the_single_search_would():
    """search_batch's lanes schedule ascends only the random starts that need it
    (chosen on the host, the OCHS lane never), and gets the starts that
    initial_params(..., ascent_steps) gives in the graph."""
    from optimize.search import _ascended_lanes, _ascended_where_needed, initial_params, _velocity_margin

    steps = 30
    problems = [block_problem(p_x=x) for x in (0.2, -0.2)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    alphas = [[0.0, 1.5, 0.4], [1.5, -0.3, -1.5]]  # lane 0 stands for the OCHS start: never ascended
    per_problem = [jax.vmap(lambda a, p=p: alpha_params(p, a, 0.0))(jnp.asarray(row)) for p, row in zip(problems, alphas)]
    starts = jax.tree.map(lambda *x: jnp.stack(x), *per_problem)
    lanes = _ascended_lanes(stacked, starts, True, steps)
    ascend = jax.jit(lambda p, s: _ascended_where_needed(p, s, steps))
    for i, problem in enumerate(problems):
        for j in range(3):
            lane = jax.tree.map(lambda x: x[i, j], lanes)
            start = jax.tree.map(lambda x: x[i, j], starts)
            expected = start if j == 0 else ascend(problem, start)
            for leaf, want in zip(jax.tree.leaves(lane), jax.tree.leaves(expected)):
                np.testing.assert_allclose(np.asarray(leaf), np.asarray(want), atol=1e-9)
            moved = j > 0 and abs(alphas[i][j]) == 1.5
            assert float(jnp.max(jnp.abs(lane.base - start.base))) > 1e-3 if moved else bool(jnp.all(lane.base == start.base))
            if moved:
                assert float(_velocity_margin(problem, lane)) > 0
    # The in-graph path threads the same ascent through initial_params.
    key = jax.random.key(5)
    plain = initial_params(problems[0], key, 3, True)
    climbed = initial_params(problems[0], key, 3, True, ascent_steps=steps)
    for j in range(3):
        start = jax.tree.map(lambda x: x[j], plain)
        expected = start if j == 0 else ascend(problems[0], start)
        for leaf, want in zip(jax.tree.leaves(jax.tree.map(lambda x: x[j], climbed)), jax.tree.leaves(expected)):
            np.testing.assert_allclose(np.asarray(leaf), np.asarray(want), atol=1e-9)


def test_velocity_margin_matches_the_core_scores_under_vmap_and_its_gradient_matches_finite_differences():
    """The ascent's objective is min(S_crash, min S_slide) of the core's exact scores
    (float64), vmaps like one call, and its gradient in the chart (the one the ascent
    follows) agrees across jacfwd, jacrev and central differences where the min is
    smooth (the block's finger at 1.5 rad, S_slide binding)."""
    from optimize.search import _velocity_margin

    problem = block_problem()
    starts = jax.vmap(lambda a: alpha_params(problem, a, 0.0))(jnp.asarray([-1.5, -0.4, 0.0, 0.9, 1.5]))
    batched = jax.jit(jax.vmap(lambda p: _velocity_margin(problem, p)))(starts)
    for i in range(5):
        start = jax.tree.map(lambda x: x[i], starts)
        exact = jaxscore.scores(problem.system, params_to_action(start, problem))
        slide = jnp.min(jnp.where(exact.slide_mask, exact.slide, jnp.inf))
        np.testing.assert_allclose(float(batched[i]), float(jnp.minimum(exact.crash, slide)), rtol=1e-10, atol=1e-12)
    start = jax.tree.map(lambda x: x[4], starts)

    def margin(skew):
        return _velocity_margin(problem, start._replace(skew=skew))

    forward = jax.jacfwd(margin)(start.skew)
    reverse = jax.jacrev(margin)(start.skew)
    step = 1e-6
    central = np.zeros((2, 2))
    for index in np.ndindex(2, 2):
        bump = jnp.zeros((2, 2)).at[index].set(step)
        central[index] = (float(margin(start.skew + bump)) - float(margin(start.skew - bump))) / (2 * step)
    assert np.max(np.abs(central)) > 1e-3  # the margin moves with the frame
    np.testing.assert_allclose(np.asarray(forward), np.asarray(reverse), atol=1e-10)
    np.testing.assert_allclose(np.asarray(reverse), central, atol=1e-6)


def _finished_with_margin_force(problem, alpha):
    """The block's action at finger angle ``alpha`` with the margin LP's force command, finished (exact scores, status)."""
    from optimize._solve import finish
    from optimize.search import _with_margin_force

    params = _with_margin_force(problem, alpha_params(problem, alpha, 0.0))
    return finish(params, problem, WEIGHTS, jnp.zeros((), jnp.int32), jnp.zeros((), bool))


def test_retry_takes_the_problems_that_fail_on_velocity_alone_and_rescues_them():
    """The second round's criterion: the finger at 1.5 rad has working forces (the
    margin LP) and S_slide < 0, so it is retried; an all-positive action and one whose
    forces fail (100 N of normal force on a 1 N budget) are not, and come back bit for
    bit. The retried one comes back with every score positive, the better of both
    rounds; the batch (host choice, one lane pool) gives what the single search gives."""
    from optimize._solve import all_positive_status
    from optimize.search import _needs_retry, _retried, _retried_batch

    restarts, steps = 2, 30
    problems = [block_problem(p_x=0.2), block_problem(p_x=-0.2), block_problem(force_limit=1.0, min_normal_force=100.0)]
    bests = [_finished_with_margin_force(p, a) for p, a in zip(problems, (1.5, 0.0, 0.0))]
    assert [bool(_needs_retry(p, b)) for p, b in zip(problems, bests)] == [True, False, False]
    assert int(bests[0].status) == RESULTS.scores_negative
    assert int(bests[1].status) in (RESULTS.successful, RESULTS.max_steps_reached)
    assert int(bests[2].status) == RESULTS.forces_infeasible

    keys = jax.random.split(jax.random.key(3), 3)
    retry = jax.jit(lambda p, k, b: _retried(p, k, b, WEIGHTS, default_solver(), "weighted", True, restarts, steps))
    singles = [retry(p, k, b) for p, k, b in zip(problems, keys, bests)]
    assert bool(all_positive_status(singles[0].status)), singles[0].negative
    assert float(singles[0].scores.crash) > 0.4
    for kept, best in zip(singles[1:], bests[1:]):
        for leaf, original in zip(jax.tree.leaves(kept), jax.tree.leaves(best)):
            np.testing.assert_array_equal(np.asarray(leaf), np.asarray(original))

    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    stacked_best = jax.tree.map(lambda *x: jnp.stack(x), *bests)
    batch = _retried_batch(stacked, keys, stacked_best, WEIGHTS, default_solver(), "weighted", True, restarts, steps, 3)
    np.testing.assert_array_equal(np.asarray(batch.status), [int(s.status) for s in singles])
    np.testing.assert_allclose(float(batch.objective[0]), float(singles[0].objective), rtol=1e-6)
    np.testing.assert_allclose(float(batch.scores.crash[0]), float(singles[0].scores.crash), atol=1e-6)
    for i in (1, 2):
        for leaf, original in zip(jax.tree.leaves(jax.tree.map(lambda x: x[i], batch)), jax.tree.leaves(bests[i])):
            np.testing.assert_array_equal(np.asarray(leaf), np.asarray(original))


def test_padded_sizes_are_powers_of_two():
    """The host-chosen lane counts (pool widths, margin LPs, re-score, second round)
    pad to powers of two: one compilation per doubling, at most twice the count."""
    from optimize._lanes import ladder_floor
    from optimize.search import _padded_rows, _padded_size

    sizes = [_padded_size(count) for count in range(1, 301)]
    assert sizes[:9] == [1, 2, 4, 4, 8, 8, 8, 8, 16]
    for count, size in enumerate(sizes, start=1):
        assert count <= size < 2 * count and ladder_floor(count) <= count < 2 * ladder_floor(count), count
        assert ladder_floor(size) == size
    assert sizes == sorted(sizes) and len(set(sizes)) == 10  # 1, 2, 4, ..., 512
    np.testing.assert_array_equal(_padded_rows(np.array([5, 9, 11])), [5, 9, 11, 5])
    for bad in (0, -3):  # no lane to pad: a clear error, not 1 or a negative shift count
        for ladder in (_padded_size, ladder_floor):
            with pytest.raises(ValueError, match=f"count: expected a lane count >= 1, got {bad}"):
                ladder(bad)


def test_lane_pool_widths_depend_on_no_lane_count(monkeypatch):
    """solve_lanes steps its pool only at power-of-two widths, whatever the number of
    lanes that need steps (5, 6 or 7 here, the rest skipped): the widths a batch
    compiles are from a ladder, not from its data, and each lane still gets the
    steps vmap(solve) gives it (refilled from a pool of 4, then drained)."""
    import optimize._lanes as lanes_module
    from optimize._lanes import solve_lanes
    from optimize._solve import solution_of

    problem = block_problem(p_x=0.1)
    lanes = 7
    starts = random_starts(problem, jax.random.key(3), count=lanes, b_D=1.0)
    stacked = jax.tree.map(lambda x: x[None], problem)
    lane_problem = jnp.zeros(lanes, jnp.int32)
    reference = solve_restarts(problem, starts, WEIGHTS)
    original = lanes_module._advance
    seen: set[int] = set()

    def recording(states, slots, *rest, **options):
        seen.add(int(slots.shape[0]))
        return original(states, slots, *rest, **options)

    monkeypatch.setattr(lanes_module, "_advance", recording)
    for live in range(lanes - 2, lanes + 1):
        skip = np.arange(lanes) >= live
        states = solve_lanes(stacked, lane_problem, starts, WEIGHTS, default_solver(), width=64, segment=2, min_width=1, skip=skip)
        pooled = jax.vmap(lambda state: solution_of(state, problem, WEIGHTS))(states)
        np.testing.assert_array_equal(np.asarray(pooled.status)[:live], np.asarray(reference.status)[:live])
        np.testing.assert_allclose(np.asarray(pooled.objective)[:live], np.asarray(reference.objective)[:live], rtol=1e-9)
        assert not np.any(np.asarray(states.step)[live:])  # skipped lanes never stepped
    assert seen and all(width & (width - 1) == 0 for width in seen), seen


def test_search_batch_without_rescore_never_rescores_and_matches_the_single_search(monkeypatch):
    """``rescore=False``: the lane schedule computes no re-scored candidate (the
    functions that would are made to fail), and each problem's result is what
    ``search(..., rescore=False)`` gives it alone (same key, same ranking)."""
    import importlib

    from optimize.search import search

    search_module = importlib.import_module("optimize.search")

    def refuse(*args, **kwargs):
        raise AssertionError("a re-scored candidate was computed with rescore=False")

    monkeypatch.setattr(search_module, "_rescored_lanes", refuse)
    monkeypatch.setattr(search_module, "_rescore_one", refuse)
    problems = [block_problem(p_x=x) for x in (-0.2, 0.3)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    key = jax.random.key(5)
    best = search_batch(stacked, key, restarts=RESTARTS, weights=WEIGHTS, rescore=False, retry_restarts=0)
    alone = jax.jit(lambda p, k: search(p, k, RESTARTS, WEIGHTS, rescore=False, retry_restarts=0))
    for index, (problem, problem_key) in enumerate(zip(problems, jax.random.split(key, len(problems)))):
        single = alone(problem, problem_key)
        assert int(best.status[index]) == int(single.status)
        np.testing.assert_allclose(float(best.objective[index]), float(single.objective), rtol=1e-6)
        np.testing.assert_allclose(float(best.scores.crash[index]), float(single.scores.crash), atol=1e-6)


@pytest.mark.parametrize("restarts", [0, -1, 1.5, True])
def test_bad_restart_counts_are_one_line_errors(restarts):
    from optimize.search import search

    problem = block_problem()
    stacked = jax.tree.map(lambda x: jnp.asarray(x)[None], problem)
    for run in (lambda: search(problem, jax.random.key(0), restarts=restarts), lambda: search_batch(stacked, jax.random.key(0), restarts=restarts)):
        with pytest.raises(ValueError, match=r"^restarts: expected an integer >= 1, got ") as info:
            run()
        assert "\n" not in str(info.value)


def test_an_empty_batch_is_a_one_line_error():
    empty = jax.tree.map(lambda x: jnp.asarray(x)[None][:0], block_problem())
    for schedule in ("lanes", "chunks"):
        with pytest.raises(ValueError, match=r"^problems: expected a batch of at least one problem"):
            search_batch(empty, jax.random.key(0), restarts=2, schedule=schedule)


def test_no_velocity_controlled_direction_goes_through_every_schedule():
    """n_av = 0 (an empty goal: C has no rows): the lane schedule's re-score step used to
    fail reshaping the empty C; now both schedules return the single search's answer."""
    from optimize.search import search

    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    problem = make_problem(system, jnp.zeros((0, 5)), jnp.zeros(0), n_av=0, force_limit=50.0, min_normal_force=1.0)
    stacked = jax.tree.map(lambda x: jnp.asarray(x)[None], problem)
    alone = search(problem, jax.random.split(jax.random.key(0), 1)[0], restarts=2)  # the batch's key for it
    for schedule in ("lanes", "chunks"):
        best = search_batch(stacked, jax.random.key(0), restarts=2, schedule=schedule)
        assert best.action.C.shape == (1, 0, 5)
        assert int(best.status[0]) == int(alone.status)
        assert all(np.all(np.isfinite(np.asarray(leaf, float))) for leaf in jax.tree.leaves(best.scores))
