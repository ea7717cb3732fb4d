"""The fast batched path (jaxscore._fast) against the numpy reference and the exact path.

The fast path must (1) agree with the reference wherever it calls a system
fast-safe, (2) never call a rank-deficient system fast-safe, (3) give exactly the
exact path's results for chunks it rejects, (4) differentiate like the exact
path, finitely also at degenerate points.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import random_systems as rs
import reference
import test_reference

import jaxscore
from jaxscore import _fast

_fast_scores = jax.jit(jax.vmap(_fast.fast_scores))
_chunk_scores = jax.jit(_fast.chunk_scores)
_exact_scores = jax.jit(jax.vmap(jaxscore.scores))
SHAPES = test_reference.SHAPES
# Six of test_reference's ten shapes (300 of its systems): planar and spatial,
# physical and raw, n_av 0 to 3, n up to 12. The other four add compile time
# (about 20 s each on 2 cores), not cases.
CHECKED = (0, 2, 4, 6, 7, 9)
FIELDS = ("crash", "engage", "stick", "slide")


def _stacked(index):
    pairs = test_reference._group(index, SHAPES[index])  # the 500 systems of test_reference
    return pairs, rs.to_jaxscore(rs.stack([p[0] for p in pairs]), rs.stack([p[1] for p in pairs]))


@pytest.mark.parametrize("index", CHECKED, ids=[f"{SHAPES[i].kind}-d{SHAPES[i].d}-nav{SHAPES[i].n_av}-n{SHAPES[i].dims[0]}" for i in CHECKED])
def test_fast_path_matches_reference(index):
    pairs, (systems, actions) = _stacked(index)
    fast, safe = jax.tree.map(np.asarray, _fast_scores(systems, actions))
    assert safe.any(), "the fast path is never exercised on this shape"
    for k, (system, action) in enumerate(pairs):
        ref = reference.scores(system, action)
        s, a = reference._as_numpy(system, action)
        stacked = np.concatenate([a["C"], reference.natural_constraint_rows(s)], axis=0)
        matrix, _, _ = reference.force_equalities(s, a)
        rows_independent = np.linalg.matrix_rank(stacked) == stacked.shape[0]
        columns_independent = np.linalg.matrix_rank(matrix) == matrix.shape[1]
        # Safe needs independent rows of Lambda and independent columns of A.
        if safe[k]:
            assert rows_independent and columns_independent, f"system {k}: rank-deficient but called fast-safe"
        for field in FIELDS:
            if safe[k]:
                test_reference._close(getattr(fast, field)[k], np.asarray(getattr(ref, field)), f"fast {field}", k)
        for field in ("engage_mask", "stick_mask", "slide_mask"):
            np.testing.assert_array_equal(getattr(fast, field)[k], getattr(ref, field))


def test_chunks_match_reference_and_rejected_chunk_is_the_exact_path():
    pairs, (systems, actions) = _stacked(0)
    _, safe = _fast_scores(systems, actions)
    assert not bool(jnp.all(safe))
    got = _chunk_scores(systems, actions)
    want = _exact_scores(systems, actions)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(np.asarray(g, float), np.asarray(w, float), rtol=1e-13, atol=1e-13)
    # And chunk by chunk (4 systems each, as batch_scores runs them): the reference's values.
    by_chunk = jax.jit(lambda s, a: jax.lax.map(lambda c: _fast.chunk_scores(*c), (s, a)))
    split = jax.tree.map(lambda x: x.reshape(len(pairs) // 5, 5, *x.shape[1:]), (systems, actions))
    chunks = jax.tree.map(lambda x: np.asarray(x).reshape(len(pairs), *x.shape[2:]), by_chunk(*split))
    for k, (system, action) in enumerate(pairs):
        ref = reference.scores(system, action)
        for field in FIELDS:
            test_reference._close(getattr(chunks, field)[k], np.asarray(getattr(ref, field)), f"chunk {field}", k)


def _planar(count, dtype, seed=0, alpha_range=0.6):
    rng = np.random.default_rng(seed)
    alpha = jnp.asarray(rng.uniform(-alpha_range, alpha_range, count), dtype)
    p_x = jnp.asarray(rng.uniform(-0.4, 0.4, count), dtype)
    return jax.vmap(lambda a, p: jaxscore.builders.planar_block(alpha=a, p_x=p, dtype=dtype))(alpha, p_x)


@pytest.mark.parametrize(("dtype", "rtol"), [(jnp.float64, 1e-12), (jnp.float32, 2e-5)])
def test_planar_block_workload_is_fast_and_equal(dtype, rtol):
    """The benchmark's workload: every system fast-safe; values equal the exact path's."""
    systems, actions = _planar(500, dtype)
    fast, safe = _fast_scores(systems, actions)
    assert bool(jnp.all(safe))
    exact = _exact_scores(systems, actions)
    truth = _exact_scores(*jax.tree.map(lambda x: x.astype(jnp.float64) if x.dtype == dtype else x, (systems, actions)))
    for field in FIELDS:
        got, want = np.asarray(getattr(fast, field), float), np.asarray(getattr(exact, field), float)
        assert getattr(fast, field).dtype == dtype
        scale = np.maximum(1.0, np.abs(want))
        assert np.max(np.abs(got - want) / scale) <= rtol, field
        if dtype != jnp.float32:
            continue
        # float32: no worse than the exact float32 path, measured against float64.
        best = np.asarray(getattr(truth, field), float)
        fast_error = np.max(np.abs(got - best) / np.maximum(1.0, np.abs(best)))
        exact_error = np.max(np.abs(want - best) / np.maximum(1.0, np.abs(best)))
        assert fast_error <= max(2.0 * exact_error, 10 * float(jnp.finfo(dtype).eps)), field


def test_degenerate_planar_systems_are_rejected():
    # alpha = +-90 deg: the velocity command is parallel to the finger normal, S_crash = 0.
    alpha = jnp.asarray([np.pi / 2, -np.pi / 2, 0.0, 0.3])
    systems, actions = jax.vmap(lambda a: jaxscore.builders.planar_block(alpha=a, p_x=0.1))(alpha)
    _, safe = _fast_scores(systems, actions)
    np.testing.assert_array_equal(np.asarray(safe), [False, False, True, True])
    got = _chunk_scores(systems, actions)
    np.testing.assert_allclose(np.asarray(got.crash[:2]), 0.0, atol=1e-12)


def _total(alpha, mu, batched):
    systems, actions = jax.vmap(lambda a, m: jaxscore.builders.planar_block(alpha=a, p_x=0.1, mu_ground=m))(alpha, mu)
    out = batched(systems, actions)
    return jnp.sum(out.crash**2) + jnp.sum(out.engage * out.slide) + jnp.sum(out.stick**2)


def test_gradients_equal_the_exact_path():
    """On the fast branch (rejected chunks: the next test)."""
    alpha = jnp.linspace(-0.4, 0.4, 6)
    mu = jnp.linspace(0.2, 0.9, 6)
    grad = jax.jit(jax.grad(_total, argnums=(0, 1)), static_argnums=2)
    got = grad(alpha, mu, _fast.chunk_scores)
    want = grad(alpha, mu, jax.vmap(jaxscore.scores))
    for g, w in zip(got, want, strict=True):
        assert np.all(np.isfinite(np.asarray(g)))
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-8, atol=1e-10)
        assert float(jnp.max(jnp.abs(g))) > 1e-3


def test_fast_path_gradient_is_finite_on_rejected_systems():
    """Reverse mode through the fast path alone, on 50 systems most of which it rejects
    (redundant contacts, duplicates): finite. In a rejected chunk this branch gets zero
    cotangents, and 0 * inf would be NaN."""
    _, (systems, actions) = _stacked(0)

    def total(jacobian, command):
        system, action = dataclasses.replace(systems, jacobian=jacobian), dataclasses.replace(actions, C=command)
        fast, _ = jax.vmap(_fast.fast_scores)(system, action)
        return sum(jnp.sum(getattr(fast, f)) for f in FIELDS)

    grads = jax.jit(jax.grad(total, argnums=(0, 1)))(systems.jacobian, actions.C)
    for grad in grads:
        assert np.all(np.isfinite(np.asarray(grad)))
