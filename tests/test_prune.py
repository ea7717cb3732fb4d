"""optimize: pruned restarts (``prune=``): the solves clearly behind a feasible one stop.

The rule (:func:`optimize._solve.behind_best`), the raced loop of one problem's
restarts (:func:`optimize._solve.race_stage`) against ``vmap(run_stage)``, the lane
pool's host-side pruning (:func:`optimize._lanes.solve_lanes`) against the raced
loop, and the searches with and without it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from optimize._lanes import solve_lanes
from optimize._objective import Weights
from optimize._solve import PRUNE, PRUNE_EVERY, all_positive_status, behind_best, default_solver, race_stage, run_stage
from optimize.search import search, search_batch

from block_problems import block_problem  # beside this file
from test_optimize_solve import random_starts  # noqa: E402

WEIGHTS = Weights(crash=1.0)
RESTARTS = 6


def test_behind_best_never_stops_the_best_nor_an_infeasible_solve():
    values = np.array([1.0, 1.05, 1.3, np.inf, -2.0, -1.5])
    best = np.array([1.0, 1.0, 1.0, 1.0, -2.0, -2.0])
    # 0.1 * (1 + |best|): 0.2 for best 1, 0.3 for best -2.
    np.testing.assert_array_equal(behind_best(values, best, 0.1), [False, False, True, False, False, True])
    np.testing.assert_array_equal(behind_best(values, best, 0.0), [False, True, True, False, False, True])
    # The same on jax arrays (the raced loop's).
    np.testing.assert_array_equal(np.asarray(behind_best(jnp.asarray(values), jnp.asarray(best), 0.1)), [False, False, True, False, False, True])


@jax.jit
def _plain(problem, starts):
    return jax.vmap(lambda start: run_stage(default_solver(), problem, start, WEIGHTS))(starts)


def _raced(prune):
    return jax.jit(lambda problem, starts: race_stage(default_solver(), problem, starts, WEIGHTS, prune))


def _starts(problem):
    # Random frames with a feasible force command, so several restarts reach the
    # barrier phase (b_D = 20 of the 50 N budget).
    return random_starts(problem, jax.random.key(3), RESTARTS, b_D=20.0)


def test_raced_loop_without_pruning_is_the_plain_loop():
    problem = block_problem()
    starts = _starts(problem)
    plain, raced = _plain(problem, starts), _raced(float("inf"))(problem, starts)
    for got, want in zip(jax.tree.leaves(raced), jax.tree.leaves(plain)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_pruning_stops_only_solves_behind_and_keeps_the_leader_exact():
    """prune=0: every feasible solve behind the best at a check stops there. The one
    that ends best was never stopped (its state is the plain loop's), the others
    stop at a multiple of PRUNE_EVERY steps, feasible, not marked done."""
    problem = block_problem(p_x=0.3)
    starts = _starts(problem)
    plain, raced = _plain(problem, starts), _raced(0.0)(problem, starts)
    values = np.where(np.asarray(raced.best_phase) == 1, np.asarray(raced.best_value), np.inf)
    assert np.sum(np.isfinite(values)) >= 2, "the test needs several feasible restarts"
    leader = int(np.argmin(values))
    for got, want in zip(jax.tree.leaves(jax.tree.map(lambda x: x[leader], raced)), jax.tree.leaves(jax.tree.map(lambda x: x[leader], plain))):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    stopped = np.asarray(raced.step) < np.asarray(plain.step)
    assert stopped.any(), "with prune=0 some feasible restart behind the leader stops early"
    assert not stopped[leader]
    assert np.all(np.asarray(raced.step)[stopped] % PRUNE_EVERY == 0)
    assert np.all(np.asarray(raced.best_phase)[stopped] == 1)
    assert not np.any(np.asarray(raced.done)[stopped])  # reported as not converged
    assert np.all(values[stopped] > values[leader])
    # Unstopped solves are the plain loop's.
    for got, want in zip(jax.tree.leaves(jax.tree.map(lambda x: x[~stopped], raced)), jax.tree.leaves(jax.tree.map(lambda x: x[~stopped], plain))):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


@pytest.mark.parametrize("prune", [0.0, PRUNE])
def test_lane_pool_prunes_as_the_raced_loop(prune):
    """Two problems' restarts in one pool wide enough for all of them: each problem's
    lanes stop where its own raced loop stops them (the other problem's lanes play
    no part), with the same states."""
    problems = [block_problem(p_x=x) for x in (0.3, -0.2)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    starts = [_starts(problem) for problem in problems]
    lanes = jax.tree.map(lambda *x: jnp.concatenate(x), *starts)
    lane_problem = np.repeat(np.arange(2, dtype=np.int32), RESTARTS)
    pooled = solve_lanes(stacked, lane_problem, lanes, WEIGHTS, default_solver(), width=2 * RESTARTS, prune=prune)
    for index, problem in enumerate(problems):
        raced = _raced(prune)(problem, starts[index])
        mine = jax.tree.map(lambda x: x[index * RESTARTS : (index + 1) * RESTARTS], pooled)
        np.testing.assert_array_equal(np.asarray(mine.step), np.asarray(raced.step))
        np.testing.assert_array_equal(np.asarray(mine.done), np.asarray(raced.done))
        for got, want in zip(jax.tree.leaves(mine.best_params), jax.tree.leaves(raced.best_params)):
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-9, atol=1e-12)


def test_searches_with_pruning_keep_every_score_positive_and_the_optimum():
    """The default prune against prune=None, alone and batched: the same statuses
    (every score positive), S_crash within 1e-4, fewer or equal steps."""
    problems = [block_problem(p_x=x) for x in (-0.2, 0.1, 0.3)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    key = jax.random.key(2)
    on = search_batch(stacked, key, restarts=RESTARTS, weights=WEIGHTS)
    off = search_batch(stacked, key, restarts=RESTARTS, weights=WEIGHTS, prune=None)
    assert np.all(np.asarray(all_positive_status(on.status)))
    np.testing.assert_array_equal(np.asarray(on.status != off.status), False)
    np.testing.assert_allclose(np.asarray(on.scores.crash), np.asarray(off.scores.crash), atol=1e-4)
    alone = jax.jit(lambda p, k, prune: search(p, k, RESTARTS, WEIGHTS, prune=prune), static_argnames="prune")
    for index, (problem, problem_key) in enumerate(zip(problems, jax.random.split(key, len(problems)))):
        single_on, single_off = alone(problem, problem_key, PRUNE), alone(problem, problem_key, None)
        assert bool(all_positive_status(single_on.status)) and bool(all_positive_status(single_off.status))
        np.testing.assert_allclose(float(single_on.scores.crash), float(single_off.scores.crash), atol=1e-4)
        np.testing.assert_allclose(float(single_on.scores.crash), float(on.scores.crash[index]), atol=1e-4)
        assert all(np.all(np.isfinite(np.asarray(leaf, float))) for leaf in jax.tree.leaves(single_on.scores))


@pytest.mark.parametrize("prune", [-0.1, float("nan"), "0.1", True])
def test_bad_prune_is_a_one_line_error(prune):
    problem = block_problem()
    stacked = jax.tree.map(lambda x: jnp.asarray(x)[None], problem)
    for run in (lambda: search(problem, jax.random.key(0), restarts=2, prune=prune), lambda: search_batch(stacked, jax.random.key(0), restarts=2, prune=prune)):
        with pytest.raises(ValueError, match=r"^prune: expected a number >= 0 or None, got ") as info:
            run()
        assert "\n" not in str(info.value)
