"""optimize._velocity: the optimizer's Lambda^+ from N^+, against the numpy reference."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxscore
import reference
from random_systems import largest_problem_groups
from jaxscore._nominal import natural_constraint, velocity_constraint
from jaxscore._scores import contact_scores
from optimize._frames import params_to_action, random_params
from optimize._velocity import slide_scores, stacked_pinv
from optimize.random_problems import batch_problems, random_problem, to_problem


def _random_action(problem, key):  # noqa: ANN001, ANN202
    params = random_params(problem, key)
    params = params._replace(skew=jax.random.normal(jax.random.fold_in(key, 1), params.skew.shape))
    return params, params_to_action(params, problem)


def _ours(problem, key):  # noqa: ANN001, ANN202
    _, action = _random_action(problem, key)
    cutoff = jnp.asarray(1e-12)
    inverse = stacked_pinv(action.C, problem.natural_pinv, problem.natural_projector, cutoff)
    return action, inverse, slide_scores(problem.system, action, problem.natural_pinv, problem.natural_projector)


@pytest.mark.parametrize("d", [2, 3])
def test_matches_the_reference_where_crash_is_positive(d):
    """On 200-300 random problems and actions per dimension: where the reference
    S_crash exceeds 1e-3 and every rank decision is clear (``reference.clear_rank_decisions``,
    the bar of tests/test_reference.py), our ``Lambda^+`` equals numpy's ``pinv([C;
    N])`` and our sliding scores equal the reference's eq. (33) at every active
    sliding contact. (Two of the skipped spatial actions, a singular value of ``K``
    within 1.4x of its cut-off, give 0.38 vs 0.71: the core's and the literal eq. (28)
    agree with ours there, the reference decides the rank the other way.)"""
    checked = contacts = 0
    for group in largest_problem_groups(800, d, seed=60 + d, keep=3):
        batch = batch_problems(group, force_limit=100.0)
        keys = jax.random.split(jax.random.key(d), len(group))
        actions, inverses, slides = jax.jit(jax.vmap(_ours))(batch, keys)
        for index in range(len(group)):
            system = jax.tree.map(lambda x: x[index], batch.system)
            action = jax.tree.map(lambda x: x[index], actions)
            s, a = reference._as_numpy(system, action)
            if reference.crash_score(s, a) <= 1e-3:
                continue
            if not reference.clear_rank_decisions(system, action):  # near-ambiguous (as tests/test_reference.py)
                continue
            stacked = np.asarray(velocity_constraint(system, action)[0])
            expected = reference.pinv(stacked)
            scale = np.abs(expected).max()
            np.testing.assert_allclose(np.asarray(inverses[index]), expected, atol=1e-9 * scale)
            sliding = np.flatnonzero(np.asarray(system.sliding & system.active))
            for i in sliding:
                np.testing.assert_allclose(float(slides[index, i]), reference.slide_score_one(s, a, int(i)), atol=1e-8)
            contacts += len(sliding)
            checked += 1
    assert checked >= 200 and contacts >= 100, (checked, contacts)


def _planar_problem():  # noqa: ANN202
    rng = np.random.default_rng(3)
    while True:
        p = random_problem(rng, 2, 2)
        if bool(np.any(p.sliding & p.active)):
            return to_problem(p, force_limit=100.0)


def test_gradient_matches_finite_differences():
    """d/d(skew) of the summed sliding scores: jacfwd, jacrev and central differences agree."""
    problem = _planar_problem()
    params, _ = _random_action(problem, jax.random.key(5))

    def total(skew):  # noqa: ANN001, ANN202
        action = params_to_action(params._replace(skew=skew), problem)
        return jnp.sum(jnp.where(problem.system.sliding, slide_scores(problem.system, action, problem.natural_pinv, problem.natural_projector), 0.0))

    forward = jax.jacfwd(total)(params.skew)
    backward = jax.jacrev(total)(params.skew)
    flat = np.asarray(params.skew).ravel()
    step = 1e-6
    numeric = np.zeros_like(flat)
    for k in range(flat.size):
        up, down = flat.copy(), flat.copy()
        up[k] += step
        down[k] -= step
        numeric[k] = (float(total(jnp.asarray(up.reshape(params.skew.shape)))) - float(total(jnp.asarray(down.reshape(params.skew.shape))))) / (2 * step)
    np.testing.assert_allclose(np.asarray(forward).ravel(), np.asarray(backward).ravel(), atol=1e-10)
    np.testing.assert_allclose(np.asarray(forward).ravel(), numeric, atol=1e-5 * (1.0 + np.abs(numeric).max()))
    assert np.abs(numeric).max() > 1e-3  # the check is not vacuous


def test_degenerate_command_gives_finite_values_and_gradients():
    """Velocity commands inside ``Row(N)`` (S_crash = 0: ``E = 0``) and zero ones."""
    problem = _planar_problem()
    _, action = _random_action(problem, jax.random.key(7))
    natural = natural_constraint(problem.system)
    inside = natural[0] / jnp.linalg.norm(natural[0])  # the first contact's normal row of N

    def with_C(C):  # noqa: ANN001, ANN202
        return jaxscore.Action(C=C, b_C=action.b_C, D=action.D, b_D=action.b_D)

    def total(C):  # noqa: ANN001, ANN202
        return jnp.sum(slide_scores(problem.system, with_C(C), problem.natural_pinv, problem.natural_projector))

    for C in (jnp.tile(inside, (action.C.shape[0], 1)), jnp.zeros_like(action.C)):
        if float(jnp.abs(C).max()) > 0:
            assert float(jaxscore.crash_score(problem.system, with_C(C))) < 1e-6  # really degenerate
        value, grad = jax.value_and_grad(total)(C)
        assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(grad)))


def test_vmap_over_each_argument_equals_single_calls():
    group = largest_problem_groups(60, 2, seed=8, keep=1)[0][:4]
    batch = batch_problems(group, force_limit=100.0)
    actions = jax.vmap(lambda p, k: _random_action(p, k)[1])(batch, jax.random.split(jax.random.key(1), 4))
    batched = jax.vmap(lambda p, a: slide_scores(p.system, a, p.natural_pinv, p.natural_projector))(batch, actions)
    first = jax.tree.map(lambda x: x[0], batch)
    over_actions = jax.vmap(lambda a: slide_scores(first.system, a, first.natural_pinv, first.natural_projector))(actions)
    for index in range(4):
        problem = jax.tree.map(lambda x: x[index], batch)
        action = jax.tree.map(lambda x: x[index], actions)
        single = slide_scores(problem.system, action, problem.natural_pinv, problem.natural_projector)
        np.testing.assert_allclose(np.asarray(batched[index]), np.asarray(single), atol=1e-12)
        action_on_first = slide_scores(first.system, action, first.natural_pinv, first.natural_projector)
        np.testing.assert_allclose(np.asarray(over_actions[index]), np.asarray(action_on_first), atol=1e-12)


def test_precomputed_pieces_of_the_wrong_shape_are_one_line_errors():
    """The core's optional precomputed arguments name themselves and their shape."""
    problem = _planar_problem()
    _, action = _random_action(problem, jax.random.key(2))
    system = problem.system
    l, d, n = system.jacobian.shape
    good = stacked_pinv(action.C, problem.natural_pinv, problem.natural_projector, jnp.asarray(1e-12))
    with pytest.raises(ValueError, match=r"stacked_pinv: expected shape \(%d, %d\)" % (n, action.C.shape[0] + l * d)):
        jaxscore.local_velocity_commands(system, action, good[:, 1:])
    with pytest.raises(ValueError, match="normal_leverage: expected shape"):
        jaxscore.local_velocity_commands(system, action, good, jnp.zeros(l + 1))
    with pytest.raises(ValueError, match="slide: expected shape"):
        contact_scores(system, action, jnp.zeros((l, d)), jnp.zeros(l - 1))
