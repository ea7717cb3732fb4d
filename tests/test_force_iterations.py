"""The force solves' interior-point iteration counts (``optimize/force.py``).

qpax never reports convergence at our tolerance, so every solve runs its
``max_iter``; phase 2, OCHS's force QP and the margin LP of a force command run
fewer than phase 1's 60 (benchmarks/bench_qp_iterations.py). These tests check that
the fewer are enough: the same results as 60 iterations everywhere, on random
problems.
"""

from __future__ import annotations

import importlib

import jax
import numpy as np
import pytest

from optimize import force
from optimize._frames import params_from_action, params_to_action
from optimize.baselines import FRICTION_FACETS, _guard_command, ochs_velocity_command, with_qp_forces
from optimize.random_problems import batch_problems, random_problem

search_module = importlib.import_module("optimize.search")


def _force_parts(problem, key):  # noqa: ANN001, ANN202
    """Every site's result at OCHS's velocity command: phase 1 and 2 (the guard
    command), OCHS's QP (its forces) and the OCHS start's margin LP (whether it is
    taken, and its margin)."""
    velocity = ochs_velocity_command(problem)
    command = _guard_command(problem, velocity, FRICTION_FACETS)
    chart = params_to_action(params_from_action(problem, velocity, key), problem)
    # The margin LP _margin_force solves, solved once: whether its command is taken, and
    # its value. Its maximizer is not compared: where the margin reaches its cap the
    # maximizers form a set, and the command moves along it between iteration counts
    # (30, 40, 50 and 60 all differ on such a spatial benchmark problem, the margin the same).
    best = search_module._start_margin_command(problem, chart)
    take, _ = search_module._usable_margin_force(problem, best)
    margin = best.margin
    ochs = with_qp_forces(problem, velocity)
    return command.status, command.b_D, ochs.action.b_D, ochs.guards_met, take, margin


def _at_counts(counts, batch, keys):  # noqa: ANN001, ANN202
    saved = (force._QP_MAX_ITER, force._LP_MAX_ITER)
    force._QP_MAX_ITER, force._LP_MAX_ITER = counts
    jax.clear_caches()  # the counts are read when the solves are traced
    try:
        return [np.asarray(x) for x in jax.jit(jax.vmap(_force_parts))(batch, keys)]
    finally:
        force._QP_MAX_ITER, force._LP_MAX_ITER = saved
        jax.clear_caches()


@pytest.mark.parametrize("d, shape", [(2, (6, 1)), (3, (6, 1))])
def test_site_iteration_counts_give_the_sixty_iteration_results(d, shape):
    rng = np.random.default_rng(29 + d)
    drawn = [random_problem(rng, d, int(rng.integers(1, 4))) for _ in range(200)]
    problems = [p for p in drawn if (p.n_actuated, p.n_av) == shape][:24]
    assert len(problems) >= 12
    batch = batch_problems(problems, force_limit=100.0, min_normal_force=0.1)
    keys = jax.random.split(jax.random.key(d), len(problems))
    counts = (force._QP_MAX_ITER, force._LP_MAX_ITER)
    status, command, ochs_b_D, guards_met, take, margin = _at_counts(counts, batch, keys)
    want = _at_counts((force._MAX_ITER, force._MAX_ITER), batch, keys)
    # Both kinds of problem are here: guards met (phase 2 and OCHS's QP used) and not.
    assert (want[0] == force.SOLVED).any() and (want[0] == force.INFEASIBLE).any(), want[0]
    for got, expected in zip((status, guards_met, take), (want[0], want[3], want[4])):
        np.testing.assert_array_equal(got, expected)
    for got, expected in zip((command, ochs_b_D, margin), (want[1], want[2], want[5])):
        np.testing.assert_array_less(np.abs(got - expected), 1e-9 * (1.0 + np.abs(expected)))
