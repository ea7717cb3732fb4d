"""The closed forms of ``jaxscore._linalg`` against its LAPACK paths and numpy.

Vectors (singular value, pseudo-inverse) and ``2 x 2`` Grams (range projector,
pseudo-inverse) skip LAPACK; these tests hold them to the general paths (kept as
``_pinv_with_cutoff_svd`` and ``_psd_range_projector_and_pinv_eigh``) and to
numpy on random, rank-deficient, repeated-eigenvalue and near-cutoff inputs, with
finite gradients that match finite differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxscore import _linalg

RNG_SEED = 7


def _check_gradient(fn, x: jnp.ndarray, rtol: float = 1e-6, atol: float = 1e-8) -> None:  # noqa: ANN001
    """``jacfwd`` equals ``jacrev``, and both match central differences at every entry of ``x``."""
    forward, reverse = jax.jacfwd(fn)(x), jax.jacrev(fn)(x)
    np.testing.assert_allclose(forward, reverse, rtol=1e-10, atol=1e-12)
    h = 1e-6
    for index in np.ndindex(*x.shape):
        unit = jnp.zeros_like(x).at[index].set(1.0)
        np.testing.assert_allclose(forward[index], (fn(x + h * unit) - fn(x - h * unit)) / (2 * h), rtol=rtol, atol=atol)


def _random_grams(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """PSD ``2 x 2`` Grams of every kind: full rank, rank one (exactly and up to
    rounding), zero, multiples of the identity, and widely spread eigenvalues."""
    grams = []
    for index in range(count):
        kind = index % 6
        k = rng.normal(size=(2, 3)) * 10.0 ** rng.uniform(-3, 3)
        if kind == 1:  # rank one: dependent rows
            k[1] = rng.normal() * k[0]
        elif kind == 2:  # rank one up to rounding
            k[1] = rng.normal() * k[0] + 1e-17 * rng.normal(size=3)
        elif kind == 3:
            k = np.zeros((2, 3))
        elif kind == 4:  # repeated eigenvalue
            grams.append(np.eye(2) * 10.0 ** rng.uniform(-3, 3))
            continue
        elif kind == 5:  # eigenvalues 1e8 apart
            k[1] = k[0] * rng.normal() + 1e-4 * np.linalg.norm(k[0]) * rng.normal(size=3)
        grams.append(k @ k.T)
    return grams


def _cutoff(gram: np.ndarray) -> float:
    return _linalg.rank_rtol(jnp.float64, 2, 4) * max(float(np.trace(gram)), 1.0)


def _exact_pinv(gram: np.ndarray, rank: int) -> np.ndarray:
    """The reference ``G^+``: ``adj(G) / det G`` in extended precision (``np.longdouble``)
    at rank 2; at rank 1, ``u u^T / s_1`` from numpy's ``eigh`` (the large eigenpair is
    accurate to ``eps`` relative); 0 at rank 0."""
    if rank == 2:
        g = gram.astype(np.longdouble)
        adjugate = np.array([[g[1, 1], -g[0, 1]], [-g[1, 0], g[0, 0]]])
        return (adjugate / (g[0, 0] * g[1, 1] - g[0, 1] * g[1, 0])).astype(np.float64)
    if rank == 1:
        values, vectors = np.linalg.eigh(gram)
        return np.outer(vectors[:, 1], vectors[:, 1]) / values[1]
    return np.zeros((2, 2))


def test_2x2_range_projector_and_pinv_match_eigh_and_numpy():
    rng = np.random.default_rng(RNG_SEED)
    eps = float(jnp.finfo(jnp.float64).eps)
    for gram in _random_grams(rng, 600):
        cutoff = jnp.asarray(_cutoff(gram))
        projector, pinv = _linalg._psd_range_projector_and_pinv_2x2(jnp.asarray(gram), cutoff)
        eigh_projector, eigh_pinv = _linalg._psd_range_projector_and_pinv_eigh(jnp.asarray(gram), cutoff)
        np.testing.assert_allclose(projector, eigh_projector, atol=1e-9)
        # numpy's eigh with the same absolute cutoff on the eigenvalues
        values, vectors = np.linalg.eigh(gram)
        kept = values > float(cutoff)
        np.testing.assert_allclose(projector, (vectors * kept) @ vectors.T, atol=1e-9)
        assert np.allclose(projector @ projector, projector, atol=1e-12)  # a projector to rounding
        assert np.allclose(projector, projector.T, atol=0.0)
        # G^+ to eps * cond relative, as eigh's (both resolve the small eigenvalue to ~eps |G|)
        rank = int(np.sum(kept))
        exact = _exact_pinv(gram, rank)
        kept_values = values[kept]
        cond = float(kept_values.max() / kept_values.min()) if rank else 1.0
        size = max(float(np.abs(exact).max()), 1e-300)
        tolerance = 100 * eps * cond * size
        assert float(np.abs(np.asarray(pinv) - exact).max()) <= tolerance
        assert float(np.abs(np.asarray(eigh_pinv) - exact).max()) <= tolerance


def test_2x2_closed_form_reads_rounding_sized_eigenvalues_as_zero():
    k = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0 + 1e-15]])
    gram = jnp.asarray(k @ k.T)
    projector, _ = _linalg._psd_range_projector_and_pinv_2x2(gram, jnp.asarray(_cutoff(k @ k.T)))
    u = np.array([1.0, 2.0]) / np.sqrt(5.0)
    np.testing.assert_allclose(projector, np.outer(u, u), atol=1e-12)
    zero, _ = _linalg._psd_range_projector_and_pinv_2x2(jnp.zeros((2, 2)), jnp.asarray(1e-14))
    assert float(jnp.abs(zero).max()) == 0.0


@pytest.mark.parametrize("shape", [(1, 7), (7, 1), (1, 1)])
def test_vector_singular_value_and_pinv_match_lapack(shape):
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(200):
        a = rng.normal(size=shape) * 10.0 ** rng.uniform(-4, 4)
        sigma = _linalg.singular_values(jnp.asarray(a))
        np.testing.assert_allclose(sigma, np.linalg.svd(a, compute_uv=False), rtol=1e-13)
        cutoff = jnp.asarray(1e-12)
        np.testing.assert_allclose(
            _linalg.pinv_with_cutoff(jnp.asarray(a), cutoff), _linalg._pinv_with_cutoff_svd(jnp.asarray(a), cutoff), rtol=1e-12
        )
    tiny = jnp.full(shape, 1e-15)
    assert float(jnp.abs(_linalg.pinv_with_cutoff(tiny, jnp.asarray(1e-13))).max()) == 0.0
    assert float(_linalg.singular_values(jnp.zeros(shape))[0]) == 0.0


def test_vector_closed_forms_have_finite_gradients_matching_finite_differences():
    rng = np.random.default_rng(RNG_SEED)
    a = jnp.asarray(rng.normal(size=(1, 5)))
    weights = jnp.asarray(rng.normal(size=(5, 1)))

    def pinv_sum(x: jnp.ndarray) -> jnp.ndarray:
        return jnp.sum(_linalg.pinv_with_cutoff(x, jnp.asarray(1e-12)) * weights)

    def sigma(x: jnp.ndarray) -> jnp.ndarray:
        return _linalg.singular_values(x)[0]

    for fn in (pinv_sum, sigma):
        _check_gradient(fn, a)
    # At zero: finite (zero) gradients, not NaN.
    assert bool(jnp.all(jnp.isfinite(jax.grad(sigma)(jnp.zeros((1, 5))))))
    assert bool(jnp.all(jnp.isfinite(jax.grad(pinv_sum)(jnp.zeros((1, 5))))))


def test_2x2_range_projector_gradient_matches_finite_differences_and_vmap():
    rng = np.random.default_rng(RNG_SEED)
    k = rng.normal(size=(2, 3))
    gram = jnp.asarray(k @ k.T)
    weights = jnp.asarray(rng.normal(size=(2, 2)))
    cutoff = jnp.asarray(1e-12)

    def total(x: jnp.ndarray) -> jnp.ndarray:
        g = gram + (x + x.T) / 2
        return jnp.sum(_linalg.psd_pinv(g, cutoff) * weights) + jnp.sum(_linalg.psd_range_projector(g, cutoff) * weights)

    _check_gradient(total, jnp.zeros((2, 2)))
    # Rank one (a planar contact whose K K^T is singular): the gradient stays finite.
    singular = jnp.asarray(np.outer(k[0], k[0])[:2, :2])
    grad = jax.grad(lambda g: jnp.sum(_linalg.psd_range_projector(g, cutoff) * weights))(singular)
    assert bool(jnp.all(jnp.isfinite(grad)))
    grams = jnp.asarray(np.stack(_random_grams(rng, 12)))
    cutoffs = jnp.asarray([_cutoff(np.asarray(g)) for g in grams])
    batched = jax.vmap(_linalg.psd_range_projector)(grams, cutoffs)
    one_by_one = jnp.stack([_linalg.psd_range_projector(g, c) for g, c in zip(grams, cutoffs)])
    np.testing.assert_allclose(batched, one_by_one, atol=1e-14)


def test_1x1_gram_closed_form():
    projector, pinv = _linalg._psd_range_projector_and_pinv(jnp.asarray([[4.0]]), jnp.asarray(1e-12))
    assert float(projector[0, 0]) == 1.0 and float(pinv[0, 0]) == 0.25
    projector, pinv = _linalg._psd_range_projector_and_pinv(jnp.asarray([[1e-15]]), jnp.asarray(1e-12))
    assert float(projector[0, 0]) == 0.0 and float(pinv[0, 0]) == 0.0


def _random_grams_3x3(rng: np.random.Generator, count: int) -> np.ndarray:
    """Symmetric PSD ``3 x 3`` Grams: full rank, rank two and one (exactly and up to
    rounding), zero, repeated eigenvalues (exactly and to 1e-300), and eigenvalues
    12 orders apart."""
    grams = []
    for index in range(count):
        kind = index % 7
        k = rng.normal(size=(3, 5)) * 10.0 ** rng.uniform(-3, 3)
        if kind == 1:
            k[2] = k[0] * rng.normal() + k[1] * rng.normal()
        elif kind == 2:
            k[1], k[2] = k[0] * rng.normal(), k[0] * rng.normal()
        elif kind == 3:
            k[2] = k[0] * rng.normal() + 1e-17 * rng.normal(size=5)
        elif kind == 4:
            k = np.zeros((3, 5))
        gram = k @ k.T
        if kind == 5:
            gram = np.eye(3) * rng.uniform()
            gram[0, 1] = gram[1, 0] = 1e-300
        elif kind == 6:
            rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            gram = rotation @ np.diag([1.0, 1.0, 1e-12]) @ rotation.T
        grams.append(gram)
    return np.stack(grams)


def test_jacobi_eigh_3x3_matches_numpy():
    rng = np.random.default_rng(RNG_SEED)
    grams = _random_grams_3x3(rng, 700)
    values, vectors = (np.asarray(x) for x in jax.jit(jax.vmap(_linalg.jacobi_eigh_3x3))(jnp.asarray(grams)))
    size = np.maximum(np.abs(grams).max(axis=(1, 2)), 1e-300)
    eps = float(jnp.finfo(jnp.float64).eps)
    np.testing.assert_array_less(np.abs(np.sort(values, axis=1) - np.linalg.eigvalsh(grams)).max(axis=1), 20 * eps * size + 1e-300)
    rebuilt = np.einsum("bij,bj,bkj->bik", vectors, values, vectors)
    np.testing.assert_array_less(np.abs(rebuilt - grams).max(axis=(1, 2)), 20 * eps * size + 1e-300)
    np.testing.assert_allclose(np.einsum("bji,bjk->bik", vectors, vectors), np.broadcast_to(np.eye(3), grams.shape), atol=1e-14)


def test_3x3_range_projector_and_pinv_match_eigh():
    rng = np.random.default_rng(RNG_SEED + 1)
    grams = _random_grams_3x3(rng, 700)
    cutoffs = np.asarray([_linalg.rank_rtol(jnp.float64, 3, 6) * max(float(np.trace(g)), 1.0) for g in grams])
    closed = jax.jit(jax.vmap(_linalg._psd_range_projector_and_pinv_3x3))(jnp.asarray(grams), jnp.asarray(cutoffs))
    general = jax.jit(jax.vmap(_linalg._psd_range_projector_and_pinv_eigh))(jnp.asarray(grams), jnp.asarray(cutoffs))
    values = np.linalg.eigvalsh(grams)
    for index, (gram, cutoff) in enumerate(zip(grams, cutoffs)):
        kept = values[index][values[index] > cutoff]
        cond = float(kept.max() / kept.min()) if kept.size else 1.0
        np.testing.assert_allclose(closed[0][index], general[0][index], atol=1e-9)
        scale = max(float(np.abs(general[1][index]).max()), 1.0)
        np.testing.assert_allclose(closed[1][index], general[1][index], atol=100 * 2.2e-16 * cond * scale)
        projector = np.asarray(closed[0][index])
        assert np.allclose(projector @ projector, projector, atol=1e-12)


def test_3x3_range_projector_gradient_matches_finite_differences():
    rng = np.random.default_rng(RNG_SEED)
    k = rng.normal(size=(3, 2))  # rank two: the projector is not the identity
    weights = jnp.asarray(rng.normal(size=(3, 3)))
    cutoff = jnp.asarray(1e-12)

    def total(x: jnp.ndarray) -> jnp.ndarray:
        moved = jnp.asarray(k) + x  # K K^T stays rank two, so the projector moves smoothly
        g = moved @ moved.T
        return jnp.sum(_linalg.psd_range_projector(g, cutoff) * weights) + jnp.sum(_linalg.psd_pinv(g, cutoff) * weights)

    _check_gradient(total, jnp.zeros((3, 2)), rtol=1e-5, atol=1e-7)
    assert bool(jnp.all(jnp.isfinite(jax.grad(lambda g: jnp.sum(_linalg.psd_range_projector(g, cutoff)))(jnp.zeros((3, 3))))))


def test_jacobi_eigh_3x3_rejects_other_shapes():
    with pytest.raises(ValueError, match=r"gram: expected shape \(3, 3\), got \(2, 2\)"):
        _linalg.jacobi_eigh_3x3(jnp.eye(2))


def _tall_and_wide(rng: np.random.Generator) -> list[np.ndarray]:
    """Matrices past ``BATCHED_SVD_LIMIT`` rows or columns (through QR): full rank,
    rank two, zero, and their transposes."""
    found = []
    for rows, cols in [(33, 5), (40, 12), (50, 32)]:
        full = rng.normal(size=(rows, cols)) * 10.0 ** rng.uniform(-2, 2)
        low = rng.normal(size=(rows, 2)) @ rng.normal(size=(2, cols))
        for a in (full, low, np.zeros((rows, cols))):
            found += [a, a.T.copy()]
    return found


def test_pinv_past_the_batched_svd_limit_matches_numpy():
    """The GPUs' path through QR (called directly: this CPU takes the direct one) and
    the platform's path both give numpy's pseudo-inverse."""
    rng = np.random.default_rng(RNG_SEED)
    for a in _tall_and_wide(rng):
        rtol = _linalg.rank_rtol(jnp.float64, *a.shape)
        expected = np.linalg.pinv(a, rcond=rtol)
        scale = max(1.0, float(np.abs(expected).max()))
        np.testing.assert_allclose(_linalg._pinv_through_qr(jnp.asarray(a), rtol), expected, atol=1e-10 * scale)
        np.testing.assert_allclose(_linalg.pinv(jnp.asarray(a)), expected, atol=1e-10 * scale)
        cutoff = 1e-3 * max(1.0, float(np.linalg.norm(a, 2)))
        u, sigma, vt = np.linalg.svd(a, full_matrices=False)
        kept = sigma > cutoff
        expected = (vt[kept].T / sigma[kept]) @ u[:, kept].T
        through_qr = _linalg._pinv_from_svd(*_linalg._reduced_svd_through_qr(jnp.asarray(a)), jnp.asarray(cutoff))
        np.testing.assert_allclose(through_qr, expected, atol=1e-10 * scale)
        # jitted: platform_dependent traces every platform's branch there (one pytree for both)
        np.testing.assert_allclose(jax.jit(_linalg.pinv_with_cutoff)(jnp.asarray(a), jnp.asarray(cutoff)), expected, atol=1e-10 * scale)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="GPUs take the path through QR past the limit")
@pytest.mark.parametrize("shape", [(32, 12), (33, 12)])
def test_pinv_on_this_cpu_is_jax_pinv(shape):
    """Within the limit on every platform, and past it on CPUs, :func:`pinv` is
    ``jnp.linalg.pinv`` itself (bitwise)."""
    a = jnp.asarray(np.random.default_rng(RNG_SEED).normal(size=shape))
    np.testing.assert_array_equal(jax.jit(_linalg.pinv)(a), jax.jit(lambda x: jnp.linalg.pinv(x, rtol=_linalg.rank_rtol(a.dtype, *shape)))(a))


def test_pinv_through_qr_has_jax_pinvs_finite_derivative():
    rng = np.random.default_rng(RNG_SEED)
    full = jnp.asarray(rng.normal(size=(34, 3)))
    weights = jnp.asarray(rng.normal(size=(3, 34)))
    rtol = _linalg.rank_rtol(full.dtype, 34, 3)
    through_qr = jax.vmap(_linalg._pinv_through_qr, in_axes=(0, None))  # batched, as the lanes call it
    _check_gradient(lambda x: jnp.sum(weights * through_qr(x[None], rtol)[0]), full)
    _check_gradient(lambda x: jnp.sum(weights.T * through_qr(x[None], rtol)[0]), full.T)
    # Rank deficient: no finite difference (the rank jumps), but the same derivative
    # as jnp.linalg.pinv's (constant rank), and finite.
    low = jnp.asarray(rng.normal(size=(34, 2)) @ rng.normal(size=(2, 3)))
    ours = jax.jacfwd(lambda x: _linalg._pinv_through_qr(x, rtol))(low)
    assert np.all(np.isfinite(ours))
    np.testing.assert_allclose(ours, jax.jacfwd(lambda x: jnp.linalg.pinv(x, rtol=rtol))(low), atol=1e-9)
    np.testing.assert_allclose(jax.jacrev(lambda x: _linalg._pinv_through_qr(x, rtol))(low), ours, atol=1e-9)
    np.testing.assert_allclose(jax.jacfwd(_linalg.pinv)(low), ours, atol=1e-9)


@pytest.mark.parametrize("shape", [(36, 12), (40, 3), (12, 12), (20, 5)])
def test_singular_values_and_right_vectors_match_numpy(shape):
    rng = np.random.default_rng(RNG_SEED)
    rows, cols = shape
    for a in (rng.normal(size=shape), rng.normal(size=(rows, 2)) @ rng.normal(size=(2, cols)), np.zeros(shape)):
        # the platform's path and the GPUs' path through QR (called directly)
        for sigma, vt in (_linalg.singular_values_and_right_vectors(jnp.asarray(a)),
                          _linalg._values_and_right_vectors_through_qr(jnp.asarray(a))):
            assert sigma.shape == (cols,) and vt.shape == (cols, cols)
            np.testing.assert_allclose(sigma, np.linalg.svd(a, compute_uv=False), atol=1e-12 * max(1.0, np.abs(a).max()))
            np.testing.assert_allclose(vt @ vt.T, np.eye(cols), atol=1e-12)
            # |A v_i| = sigma_i for every right vector, whichever basis a repeated value gets
            np.testing.assert_allclose(np.linalg.norm(a @ np.asarray(vt).T, axis=0), sigma, atol=1e-10 * max(1.0, np.abs(a).max()))


def test_singular_values_and_right_vectors_rejects_wide_matrices():
    with pytest.raises(ValueError, match=r"a: expected a tall or square matrix .* got shape \(3, 5\)"):
        _linalg.singular_values_and_right_vectors(jnp.zeros((3, 5)))


def test_singular_values_and_right_vectors_under_vmap():
    """Batched (as the baselines call it), both paths give each matrix's own values."""
    rng = np.random.default_rng(RNG_SEED)
    batch = jnp.asarray(rng.normal(size=(5, 36, 12)))
    for fn in (_linalg.singular_values_and_right_vectors, _linalg._values_and_right_vectors_through_qr):
        sigmas, vts = jax.jit(jax.vmap(fn))(batch)
        assert sigmas.shape == (5, 12) and vts.shape == (5, 12, 12)
        for a, sigma, vt in zip(np.asarray(batch), np.asarray(sigmas), np.asarray(vts)):
            np.testing.assert_allclose(sigma, np.linalg.svd(a, compute_uv=False), atol=1e-12)
            np.testing.assert_allclose(np.linalg.norm(a @ vt.T, axis=0), sigma, atol=1e-10)


def test_singular_values_through_qr_match_numpy_with_svds_derivative():
    """The GPUs' path for :func:`singular_values` past the limit (called directly): numpy's
    values on tall, wide, rank-two and zero matrices, and under vmap; its derivative
    matches finite differences and ``jnp.linalg.svd``'s, and is finite at rank two."""
    rng = np.random.default_rng(RNG_SEED)
    for a in _tall_and_wide(rng):
        expected = np.linalg.svd(a, compute_uv=False)
        np.testing.assert_allclose(_linalg._singular_values_through_qr(jnp.asarray(a)), expected, atol=1e-12 * max(1.0, expected[0]))
        np.testing.assert_allclose(jax.jit(_linalg.singular_values)(jnp.asarray(a)), expected, atol=1e-12 * max(1.0, expected[0]))
    batch = jnp.asarray(rng.normal(size=(4, 34, 3)))
    np.testing.assert_allclose(jax.vmap(_linalg._singular_values_through_qr)(batch), jax.vmap(lambda x: jnp.linalg.svd(x, compute_uv=False))(batch), atol=1e-12)
    full = jnp.asarray(rng.normal(size=(34, 3)))
    weights = jnp.asarray([1.0, -2.0, 0.5])
    _check_gradient(lambda x: jnp.sum(weights * _linalg._singular_values_through_qr(x)), full)
    _check_gradient(lambda x: jnp.sum(weights * _linalg._singular_values_through_qr(x)), full.T)
    low = jnp.asarray(rng.normal(size=(34, 2)) @ rng.normal(size=(2, 3)))
    ours = jax.jacfwd(_linalg._singular_values_through_qr)(low)
    assert np.all(np.isfinite(ours))
    np.testing.assert_allclose(ours[:2], jax.jacfwd(lambda x: jnp.linalg.svd(x, compute_uv=False))(low)[:2], atol=1e-9)
    np.testing.assert_allclose(jax.jacrev(_linalg._singular_values_through_qr)(low), ours, atol=1e-9)
    # jitted, both platforms' branches are traced and differentiated
    gradient = jax.jit(jax.grad(lambda x: jnp.sum(weights * _linalg.singular_values(x))))(full)
    np.testing.assert_allclose(gradient, jax.grad(lambda x: jnp.sum(weights * jnp.linalg.svd(x, compute_uv=False)))(full), atol=1e-12)
