"""HS (ICRA 2019) and OCHS (ICRA 2021) baselines on hand-checkable cases."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
from optimize.baselines import hs, ochs, ochs_velocity_command, with_qp_forces
from optimize.goal import goal_inclusion, make_problem
from optimize.random_problems import random_problem, to_problem

GOAL_X = jnp.array([[1.0, 0.0, 0.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def block():
    system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
    return make_problem(system, GOAL_X, jnp.array([1.0]), force_limit=50.0, min_normal_force=1.0)


def _finger_direction(action):
    return np.abs(np.asarray(action.C)[0, 3:])


def test_block_pushed_right_velocity_is_the_finger_horizontal(block):
    """Both baselines command the finger's horizontal direction (up to sign), b_C = C v*.

    HS's projected gradient descent converges to it: with 200 iterations to 1e-6.
    The paper's 50 leave it within 5e-3 (2.8e-3 from this start), with its cost
    within 1e-5 of the optimum -1/2 (the finger's whole direction in Null(N))."""
    outs = (jax.jit(ochs)(block), jax.jit(lambda p: hs(p, jax.random.key(0), iterations=200))(block))
    for out in outs:
        np.testing.assert_allclose(_finger_direction(out.action), [1.0, 0.0], atol=1e-6)
        np.testing.assert_array_equal(np.asarray(out.action.C)[0, :3], 0.0)
        # b_C = C v* with v* = (1, 0, 0, 1, 0): the finger moves right at 1 m/s.
        np.testing.assert_allclose(out.action.b_C, out.action.C @ jnp.array([1.0, 0, 0, 1, 0]), atol=1e-12)
        np.testing.assert_allclose(np.abs(np.asarray(out.action.D)[0, 3:]), [0.0, 1.0], atol=1e-6)
        assert bool(out.guards_met)
        included, _, _ = goal_inclusion(block.system, out.action, block.goal_matrix, block.goal_rhs)
        assert bool(included)
        scores = jaxscore.scores(block.system, out.action)
        assert np.all(np.asarray(scores.engage) >= 1.0 - 1e-6)  # min normal force guard
        assert float(scores.stick[2]) >= -1e-6  # friction-cone guard at the finger
    paper = jax.jit(lambda p: hs(p, jax.random.key(0)))(block)
    np.testing.assert_allclose(_finger_direction(paper.action), [1.0, 0.0], atol=5e-3)
    assert abs(float(paper.cost) + 0.5) < 1e-5


def test_block_force_is_the_least_norm_one(block):
    """HS's QP minimizes |b_D|: the finger's friction must carry the ground's
    0.3 (mg + b_D), so |b_D| = 0.3 mg / (0.8 - 0.3) = 5.886 N (pressing down), once
    HS's direction has converged (200 iterations; the paper's 50 give 5.899 N here)."""
    out = jax.jit(lambda p: hs(p, jax.random.key(0), iterations=200))(block)
    np.testing.assert_allclose(np.abs(np.asarray(out.action.b_D)), [5.886], atol=1e-6)
    pressing = float(out.action.D[0, 4] * out.action.b_D[0])
    assert pressing < 0  # the finger pushes down on the block


def test_ochs_general_branch_free_finger():
    """A free point finger (no active contact), goal v_x = 1: rows(U_bar) = 2 != n_av = 1,
    so C_bar = Null(K)^T U_bar with K = (U_bar Null(G))^T = e_y^T, i.e. C = +-e_x."""
    system = jaxscore.builders.from_matrices(
        jnp.array([[[0.0, 1.0], [1.0, 0.0]]]), ["stick"], 0.5, n_actuated=2, active=jnp.array([False])
    )
    problem = make_problem(system, jnp.array([[1.0, 0.0]]), jnp.array([1.0]))
    assert problem.n_av == 1
    out = ochs(problem, force_objective="command")
    np.testing.assert_allclose(np.abs(np.asarray(out.action.C)), [[1.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(out.action.b_C * out.action.C[0, 0], [1.0], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.asarray(out.action.D)), [[0.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(out.action.b_D, [0.0], atol=1e-6)


def test_bad_force_objective(block):
    message = "^force_objective: expected 'all' or 'command', got 'nope'$"
    with pytest.raises(ValueError, match=message):
        ochs(block, force_objective="nope")
    with pytest.raises(ValueError, match=message):
        with_qp_forces(block, ochs_velocity_command(block), force_objective="nope")


@pytest.mark.parametrize("d", [2, 3])
def test_ochs_defaults_are_with_qp_forces_defaults(d):
    """The search's OCHS start calls ``with_qp_forces`` with its defaults for ``ochs``'s
    forces: those defaults must stay ``ochs``'s (objective; facets, which only spatial
    cones have)."""
    problem = to_problem(random_problem(np.random.default_rng(d), d, n_fingers=2), force_limit=50.0, min_normal_force=1.0)
    velocity = ochs_velocity_command(problem)
    np.testing.assert_array_equal(velocity.b_D, 0.0)
    composed = with_qp_forces(problem, velocity)
    for got, want in zip(jax.tree.leaves(composed), jax.tree.leaves(ochs(problem))):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    if d == 3:  # the facet count reaches the forces
        coarse = with_qp_forces(problem, velocity, friction_facets=4)
        assert float(jnp.max(jnp.abs(coarse.action.b_D - composed.action.b_D))) > 1e-9


@pytest.mark.parametrize("d, shape", [(2, (6, 1)), (3, (6, 1))])
def test_infeasible_guards_keep_the_least_violation_command(d, shape):
    """Where the guards can't be met (``force_command``'s status ``INFEASIBLE``),
    ``with_qp_forces`` keeps the least-violation command and skips OCHS's QP (a
    ``lax.cond``). That rests on the QP having no acceptable solution there: checked
    on random problems (its solution rejected on every infeasible one), with both
    branches exercised, batched (vmap runs both branches) and alone (the cond skips).
    (Alone and batched may differ: phase 1's optimum can be flat, and qpax ends on
    other points of it.)"""
    from optimize.baselines import FRICTION_FACETS, _all_forces_qp, _guard_command
    from optimize.force import INFEASIBLE
    from optimize.goal import finite_force_limit
    from optimize.random_problems import batch_problems

    rng = np.random.default_rng(11 + d)
    drawn = [random_problem(rng, d, int(rng.integers(1, 4))) for _ in range(160)]
    problems = [p for p in drawn if (p.n_actuated, p.n_av) == shape][:24]
    batch = batch_problems(problems, force_limit=100.0, min_normal_force=0.1)

    def parts(problem):
        velocity = ochs_velocity_command(problem)
        command = _guard_command(problem, velocity, FRICTION_FACETS)
        nan = jnp.full(problem.n_af, jnp.nan)  # the QP's result where it is rejected
        qp = _all_forces_qp(problem, velocity, nan, finite_force_limit(problem), FRICTION_FACETS)
        return command.status, command.b_D, qp, with_qp_forces(problem, velocity).action.b_D

    def check(status, command_b_D, qp, b_D):
        infeasible = status == INFEASIBLE
        assert not np.isfinite(qp[infeasible]).any()  # rejected wherever the guards can't be met
        close = dict(rtol=1e-12, atol=1e-12)  # the same solves in other fusions
        np.testing.assert_allclose(b_D[infeasible], command_b_D[infeasible], **close)
        accepted = ~infeasible & np.isfinite(qp).all(axis=-1)
        np.testing.assert_allclose(b_D[accepted], qp[accepted], **close)
        return infeasible, accepted

    batched = [np.asarray(x) for x in jax.jit(jax.vmap(parts))(batch)]
    infeasible, accepted = check(*batched)
    assert len(problems) >= 12 and infeasible.any() and accepted.any(), batched[0]
    alone = jax.jit(parts)
    for index in [*np.flatnonzero(infeasible)[:3], *np.flatnonzero(accepted)[:2]]:
        got = [np.asarray(x)[None] for x in alone(jax.tree.map(lambda x: x[index], batch))]
        assert got[0][0] == batched[0][index], index  # the same status alone
        check(*got)
