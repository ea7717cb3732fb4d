"""The search's two-stage scoring: every candidate by its quick scores, the best few exactly.

``optimize._solve.quick_finish`` scores a candidate from the objective's own force
solve and ``S_crash`` from principal angles; ``best_of`` scores its ``finalists``
best exactly (``finish``: the core's ``jaxscore.scores`` and goal check) and returns
the best of those. These tests check the quick scores against the exact ones on
random problems, that the returned action's scores are the core's, and that two
finalists pick what scoring every candidate exactly picks.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
import reference
from random_systems import largest_problem_groups
from optimize._frames import random_params
from optimize._objective import Weights
from optimize._solve import RESULTS, finish, quick_finish
from optimize.random_problems import batch_problems
from optimize.search import FINALISTS, search, search_batch

from block_problems import block_problem  # beside this file

WEIGHTS = Weights(crash=1.0, barrier=1e-5)  # the benchmark's: w_crash dominates


def _both(problem, key, force_spread):  # noqa: ANN001, ANN202
    """``finish`` and ``quick_finish`` of a random chart point with a random force
    command (``force_spread`` its scale; 0: ``b_D = 0``)."""
    params = random_params(problem, key)
    params = params._replace(
        skew=jax.random.normal(jax.random.fold_in(key, 1), params.skew.shape),
        force=force_spread * jax.random.normal(jax.random.fold_in(key, 2), params.force.shape),
    )
    zero, no = jnp.zeros((), jnp.int32), jnp.zeros((), bool)
    return finish(params, problem, WEIGHTS, zero, no), quick_finish(params, problem, WEIGHTS, zero, no)


@pytest.mark.parametrize("d", [2, 3])
def test_quick_scores_equal_the_exact_ones_where_an_equilibrium_exists(d):
    """On the three largest shape groups of 800 random problems, at random chart points:
    wherever the numpy reference's force solve has an equilibrium and S_crash > 1e-6,
    the quick scores equal the core's (1e-8 relative), so do the negative flags and the
    status wherever no score is within 1e-9 of 0; the goal is realized there, as the
    quick scores assume. Two passes: random force commands, and ``b_D = 0`` (with a
    random ``b_D`` most spatial force systems have no equilibrium)."""
    checked = 0
    for group in largest_problem_groups(800, d, seed=70 + d, keep=3):
        batch = batch_problems(group, force_limit=100.0, min_normal_force=0.1)
        keys = jax.random.split(jax.random.key(d), len(group))
        both = jax.jit(jax.vmap(_both, in_axes=(0, 0, None)))
        for exact, quick in (both(batch, keys, 3.0), both(batch, keys, 0.0)):
            checked += _compare(batch, exact, quick)
    assert checked >= 150, checked


def _compare(batch, exact, quick) -> int:  # noqa: ANN001
    """Checks of one pass (see the test above); returns how many candidates were compared."""
    checked = 0
    for index in range(exact.status.shape[0]):
        one = jax.tree.map(lambda x: x[index], exact)
        fast = jax.tree.map(lambda x: x[index], quick)
        system = jax.tree.map(lambda x: x[index], batch.system)
        s, a = reference._as_numpy(system, one.action)
        expected, _, residual = reference.nominal_forces(s, a)
        scale = 1.0 + np.abs(expected).max()
        if residual > 1e-9 * scale or float(one.scores.crash) <= 1e-6:
            continue
        assert bool(one.goal_included) and int(one.goal_rank_gap) == 0
        for name in ("crash", "engage", "stick", "slide"):
            np.testing.assert_allclose(
                np.asarray(getattr(fast.scores, name)), np.asarray(getattr(one.scores, name)), atol=1e-8 * scale, err_msg=name
            )
        args = np.concatenate([[float(one.scores.crash)], np.asarray(one.scores.engage) - 0.1, one.scores.stick, one.scores.slide])
        if np.all(np.abs(args) > 1e-9 * scale):
            np.testing.assert_array_equal(np.asarray(fast.negative), np.asarray(one.negative))
            assert int(fast.status) == int(one.status)
            np.testing.assert_allclose(float(fast.objective), float(one.objective), rtol=1e-9)
        checked += 1
    return checked


def _planar_group(count: int):  # noqa: ANN202
    """``count`` planar problems of one shape (the largest group of 300 draws), batched as the benchmark's."""
    group = largest_problem_groups(300, 2, seed=5, keep=1)[0][:count]
    return batch_problems(group, force_limit=100.0, min_normal_force=0.1)


def test_two_finalists_pick_what_scoring_every_candidate_exactly_picks():
    """search_batch with the default two finalists against finalists=0 (every candidate
    scored exactly, as before the quick scores): the same status on every problem, the
    same S_crash, and each returned action's scores are the core's own."""
    assert FINALISTS == 2
    batch = _planar_group(24)
    options = dict(restarts=4, weights=WEIGHTS, retry_restarts=0, progress=False)
    two = search_batch(batch, jax.random.key(1), **options)
    every = search_batch(batch, jax.random.key(1), finalists=0, **options)
    status = np.asarray(two.status)
    np.testing.assert_array_equal(status, np.asarray(every.status))
    assert np.any(np.isin(status, [RESULTS.successful, RESULTS.max_steps_reached]))  # some solved: a real ranking
    assert np.any(status == RESULTS.forces_infeasible) or np.any(status == RESULTS.scores_negative)
    np.testing.assert_allclose(np.asarray(two.scores.crash), np.asarray(every.scores.crash), atol=1e-9)
    core = jax.vmap(jaxscore.scores)(batch.system, two.action)
    for name in ("crash", "engage", "stick", "slide"):
        np.testing.assert_allclose(np.asarray(getattr(two.scores, name)), np.asarray(getattr(core, name)), atol=1e-12, err_msg=name)
    assert np.all(np.asarray(two.goal_included))


def test_search_one_problem_with_one_finalist_or_all():
    """One problem's search: one finalist, two and all give the block's same solved action."""
    problem = block_problem()
    found = [
        jax.jit(lambda k, f=f: search(problem, k, restarts=3, weights=WEIGHTS, finalists=f))(jax.random.key(0))
        for f in (1, 2, 0)
    ]
    for best in found:
        assert int(best.status) == RESULTS.successful
        np.testing.assert_allclose(np.asarray(best.action.C), np.asarray(found[-1].action.C), atol=1e-12)
        np.testing.assert_allclose(float(best.scores.crash), float(jaxscore.crash_score(problem.system, best.action)), atol=1e-12)


@pytest.mark.parametrize("finalists", [-1, 1.5, True])
def test_bad_finalists_is_a_one_line_error(finalists):
    problem = block_problem()
    batch = jax.tree.map(lambda x: x[None], problem)
    message = rf"^finalists: expected an integer >= 0, got {finalists!r}$".replace(".", r"\.")
    with pytest.raises(ValueError, match=message):
        search_batch(batch, jax.random.key(0), restarts=2, finalists=finalists)
    with pytest.raises(ValueError, match=message):
        search(problem, jax.random.key(0), restarts=2, finalists=finalists)
