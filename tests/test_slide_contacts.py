"""ActionProblem.slide_contacts: the optimizer's sliding scores on the sliding contacts only.

``with_slide_contacts`` narrows a batch to its active sliding contacts; the scores,
the solver's loss and its gradient must be those of the unnarrowed problems.
"""

from __future__ import annotations

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from random_systems import largest_problem_groups
from optimize._frames import params_to_action, random_params
from optimize._objective import Weights, feasibility_penalty, terms_at
from optimize._velocity import slide_scores
from optimize.goal import with_slide_contacts
from optimize.random_problems import batch_problems

search_module = importlib.import_module("optimize.search")


def _random_params(problem, key):  # noqa: ANN001, ANN202
    params = random_params(problem, key)
    return params._replace(skew=jax.random.normal(jax.random.fold_in(key, 1), params.skew.shape))


def _loss(params, problem):  # noqa: ANN001, ANN202
    # The feasibility phase's loss: every score enters it, sliding ones included.
    return feasibility_penalty(terms_at(params, problem, Weights()))


def _slides(params, problem):  # noqa: ANN001, ANN202
    action = params_to_action(params, problem)
    return slide_scores(problem.system, action, problem.natural_pinv, problem.natural_projector, problem.slide_contacts)


@pytest.mark.parametrize("d", [2, 3])
def test_narrowed_scores_loss_and_gradient_equal_the_full_ones(d):
    """On the largest shape groups of 800 random problems per dimension, a random
    action each: at every active sliding contact the narrowed sliding scores equal
    the full ones, and so do the solver's loss and its gradient."""
    compared = 0
    for group in largest_problem_groups(800, d, seed=70 + d, keep=3):
        full = batch_problems(group, force_limit=100.0)
        narrow = with_slide_contacts(full)
        sliding = np.asarray(full.system.sliding & full.system.active)
        assert narrow.slide_contacts.shape == (len(group), int(sliding.sum(axis=1).max()))
        keys = jax.random.split(jax.random.key(d), len(group))
        params = jax.vmap(_random_params)(full, keys)
        slides = jax.jit(jax.vmap(_slides))
        np.testing.assert_allclose(
            np.where(sliding, np.asarray(slides(params, narrow)), 0.0), np.where(sliding, np.asarray(slides(params, full)), 0.0),
            rtol=0, atol=1e-12,
        )
        value_and_grad = jax.jit(jax.vmap(jax.value_and_grad(_loss)))
        (value_full, grad_full), (value_narrow, grad_narrow) = value_and_grad(params, full), value_and_grad(params, narrow)
        np.testing.assert_allclose(np.asarray(value_narrow), np.asarray(value_full), rtol=1e-10, atol=1e-12)
        for a, b in zip(jax.tree.leaves(grad_narrow), jax.tree.leaves(grad_full)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8, atol=1e-10)
        compared += int(sliding.any(axis=1).sum())
    assert compared >= 100


@pytest.mark.parametrize("batch_axes", [(), (1,), (3, 1, 2)])
def test_every_active_sliding_contact_is_listed_and_padding_does_not_slide(batch_axes):
    group = largest_problem_groups(200, 2, seed=5, keep=1)[0]
    count = int(np.prod(batch_axes, dtype=int))
    batch = batch_problems(group[:count] if count else group[:1], force_limit=100.0)
    problems = jax.tree.map(lambda x: x.reshape(batch_axes + x.shape[1:]), batch)
    narrow = with_slide_contacts(problems)
    sliding = np.asarray(problems.system.sliding & problems.system.active).reshape(-1, batch.system.sliding.shape[-1])
    contacts = np.asarray(narrow.slide_contacts)
    assert contacts.dtype == np.int32
    assert contacts.shape == batch_axes + (int(sliding.sum(axis=1).max()),)
    for mask, listed in zip(sliding, contacts.reshape(sliding.shape[0], -1)):
        assert set(np.flatnonzero(mask)) <= set(listed.tolist())
        assert not mask[listed[int(mask.sum()):]].any()  # the padding: contacts that do not slide
    # Narrowing twice changes nothing; the other fields are untouched.
    again = with_slide_contacts(narrow)
    np.testing.assert_array_equal(np.asarray(again.slide_contacts), contacts)
    np.testing.assert_array_equal(np.asarray(narrow.system.jacobian), np.asarray(problems.system.jacobian))


def test_no_sliding_contact_gives_no_slide_rows_and_finite_gradients():
    group = largest_problem_groups(400, 2, seed=9, keep=1)[0]
    sticking = [p for p in group if not np.any(p.sliding & p.active)][:3]
    assert sticking
    narrow = with_slide_contacts(batch_problems(sticking, force_limit=100.0))
    assert narrow.slide_contacts.shape == (len(sticking), 0)
    params = jax.vmap(_random_params)(narrow, jax.random.split(jax.random.key(0), len(sticking)))
    slides = jax.jit(jax.vmap(_slides))(params, narrow)
    np.testing.assert_array_equal(np.asarray(slides), 0.0)
    _, grad = jax.jit(jax.vmap(jax.value_and_grad(_loss)))(params, narrow)
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree.leaves(grad))


def test_traced_problems_are_a_one_line_error():
    problem = jax.tree.map(lambda x: x[0], batch_problems(largest_problem_groups(60, 2, seed=1, keep=1)[0][:1]))
    with pytest.raises(ValueError, match=r"^problems: .*concrete") as error:
        jax.jit(with_slide_contacts)(problem)
    assert "\n" not in str(error.value)


def test_search_batch_searches_the_narrowed_problems(monkeypatch):
    group = largest_problem_groups(200, 2, seed=5, keep=1)[0][:4]
    batch = batch_problems(group, force_limit=100.0)
    seen = []
    inner = search_module._search_batch_keys

    def spy(problems, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        seen.append(np.asarray(problems.slide_contacts))
        return inner(problems, *args, **kwargs)

    monkeypatch.setattr(search_module, "_search_batch_keys", spy)
    search_module.search_batch(batch, jax.random.key(0), restarts=2, retry_restarts=0)
    np.testing.assert_array_equal(seen[0], np.asarray(with_slide_contacts(batch).slide_contacts))
    assert seen[0].shape[1] < batch.system.sliding.shape[-1]
