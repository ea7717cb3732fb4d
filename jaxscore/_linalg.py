"""NaN-safe small-matrix helpers shared by the nominal solve and the scores.

Rank decisions everywhere use one relative tolerance, the one ``jnp.linalg.pinv``
uses by default: singular values below ``10 * max(rows, cols) * eps(dtype)``
times the largest one count as zero. It scales with dtype (about 1.6e-14 for a
7x5 matrix in float64, 8e-6 in float32).

Why these and not singular vectors: gradients through singular vectors are NaN
at repeated singular values, while gradients of singular values alone and of
``jnp.linalg.pinv`` (custom JVP, Golub-Pereyra) stay finite. So every basis the
paper uses (``Row(N)``, ``Null(Lambda_bar)``) is represented by its projector.

Closed forms for the smallest shapes: the singular value and pseudo-inverse of a
vector (one velocity command, ``n_av = 1``) and the eigen-decisions of a ``2 x 2``
Gram (a planar contact's ``K K^T``, a two-direction force Gram) are plain
arithmetic, and a ``3 x 3`` Gram (a spatial contact's) goes through a fixed number
of Jacobi sweeps (:func:`jacobi_eigh_3x3`), not LAPACK. On a CPU each batched LAPACK
call is a loop over the batch with its own overhead per matrix, and the optimizer's
objective makes several per evaluation: with these, its lane solves ran 1.1-1.4x
as fast (docs/optimize.md, "Closed forms"; ``benchmarks/bench_lanes_ab.py
--compare closed``). They agree with the LAPACK paths to rounding
(``tests/test_linalg.py``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


def rank_rtol(dtype: jnp.dtype, rows: int, cols: int) -> float:
    """The relative rank tolerance for a ``rows x cols`` matrix of ``dtype``."""
    return 10.0 * max(rows, cols, 1) * float(jnp.finfo(dtype).eps)


# XLA's CUDA SVD is cuSOLVER's batched Jacobi (one launch for the whole batch) only
# for matrices of at most 32 rows and columns; a larger one is factored matrix by
# matrix. On an H100, 800 SVDs of 33 x 12 took 428 ms against 1.3 ms for 32 x 12
# (``benchmarks/gpu_linalg_sizes.py``; docs/benchmark_log.md, "GPU, planar
# (twenty-fourth session)").
# A tall matrix's SVD is that of its QR factor ``R`` (``A = Q R``, ``Q`` with
# orthonormal columns), which is square: on GPUs the shapes past the limit (with
# the other side within it) go through QR. Elsewhere LAPACK takes any shape, and a
# QR first was slower on this CPU (``pinv`` of 800 32 x 33: 135 ms against 114 ms),
# so ``jax.lax.platform_dependent`` keeps the direct path there.
BATCHED_SVD_LIMIT = 32


def _on_gpus_through_qr(a: Array, direct, through_qr):  # noqa: ANN001, ANN202
    """``through_qr(a)`` on CUDA and ROCm GPUs when one side of ``a`` is past
    :data:`BATCHED_SVD_LIMIT` and the other within it; ``direct(a)`` otherwise."""
    if not max(a.shape) > BATCHED_SVD_LIMIT >= min(a.shape):  # a static shape decision
        return direct(a)
    return jax.lax.platform_dependent(a, default=direct, cuda=through_qr, rocm=through_qr)


def _reduced_svd(a: Array) -> tuple[Array, Array, Array]:
    """``jnp.linalg.svd(a, full_matrices=False)``, through QR on GPUs past
    :data:`BATCHED_SVD_LIMIT`. Only for forward passes: derivatives through QR are
    not finite at rank deficiency."""
    def direct(a: Array) -> tuple[Array, Array, Array]:
        return tuple(jnp.linalg.svd(a, full_matrices=False))  # a tuple, as through QR (one pytree for both branches)

    return _on_gpus_through_qr(a, direct, _reduced_svd_through_qr)


def _reduced_svd_through_qr(a: Array) -> tuple[Array, Array, Array]:
    if a.shape[0] < a.shape[1]:
        u, sigma, vt = _reduced_svd_through_qr(a.T)
        return vt.T, sigma, u.T
    q, r = jnp.linalg.qr(a, mode="reduced")
    u, sigma, vt = jnp.linalg.svd(r, full_matrices=False)
    return q @ u, sigma, vt


def singular_values_and_right_vectors(a: Float[Array, "m n"]) -> tuple[Float[Array, " n"], Float[Array, "n n"]]:
    """``jnp.linalg.svd(a, full_matrices=True)[1:]`` of a tall or square ``a``
    (``m >= n``): every singular value and all ``n`` right singular vectors. On GPUs,
    past :data:`BATCHED_SVD_LIMIT` rows, it factors ``a``'s QR ``R`` instead (the same
    values and right vectors); no derivative is taken through it."""
    m, n = a.shape
    if m < n:
        raise ValueError(f"a: expected a tall or square matrix (rows >= columns), got shape {a.shape}")
    direct = _values_and_right_vectors
    return _on_gpus_through_qr(a, direct, _values_and_right_vectors_through_qr)


def _values_and_right_vectors(a: Array) -> tuple[Array, Array]:
    _, sigma, vt = jnp.linalg.svd(a, full_matrices=True)
    return sigma, vt


def _values_and_right_vectors_through_qr(a: Array) -> tuple[Array, Array]:
    return _values_and_right_vectors(jnp.linalg.qr(a, mode="r"))


def _pinv_from_svd(u: Array, sigma: Array, vt: Array, cutoff: Array) -> Array:
    kept = sigma > cutoff
    inverse = jnp.where(kept, 1.0 / jnp.where(kept, sigma, 1.0), 0.0)
    return (vt.T * inverse[None, :]) @ u.T


def pinv(a: Float[Array, "m n"]) -> Float[Array, "n m"]:
    """Moore-Penrose pseudo-inverse with the project's rank tolerance."""
    m, n = a.shape
    if m == 0 or n == 0:
        return jnp.zeros((n, m), a.dtype)
    rtol = rank_rtol(a.dtype, m, n)
    direct = functools.partial(jnp.linalg.pinv, rtol=rtol)
    return _on_gpus_through_qr(a, direct, functools.partial(_pinv_through_qr, rtol=rtol))


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _pinv_through_qr(a: Array, rtol: float) -> Array:
    """:func:`pinv` on GPUs past :data:`BATCHED_SVD_LIMIT`: ``A^+ = R^+ Q^T`` for
    ``A = Q R`` (``Q^T Q = I``; the Penrose conditions hold). ``R``'s singular values
    are ``A``'s, so the cutoff is the same; the derivative is ``jnp.linalg.pinv``'s
    (Golub-Pereyra), not one through QR."""
    u, sigma, vt = _reduced_svd_through_qr(a)
    return _pinv_from_svd(u, sigma, vt, rtol * sigma[0])


@_pinv_through_qr.defjvp
def _pinv_through_qr_jvp(rtol: float, primals: tuple[Array], tangents: tuple[Array]) -> tuple[Array, Array]:
    (a,), (a_dot,) = primals, tangents
    p = _pinv_through_qr(a, rtol)
    return p, _pinv_tangent(a, a_dot, p)


@jax.custom_jvp
def pinv_with_cutoff(a: Float[Array, "m n"], cutoff: Float[Array, ""]) -> Float[Array, "n m"]:
    """Pseudo-inverse keeping singular values above the *absolute* ``cutoff``.

    ``jnp.linalg.pinv`` only takes a cutoff relative to the largest singular value,
    which reads a matrix that is zero up to rounding (a rank decision made against a
    larger matrix's scale) as full rank. Same derivative as ``jnp.linalg.pinv``
    (Golub & Pereyra 1973, constant rank): finite at repeated singular values.
    """
    return _pinv_with_cutoff(a, cutoff)


def _pinv_with_cutoff(a: Array, cutoff: Array) -> Array:
    m, n = a.shape
    if m == 0 or n == 0:
        return jnp.zeros((n, m), a.dtype)
    if min(m, n) == 1:  # a vector: sigma = |a|, a^+ = a^T / |a|^2 (no LAPACK call; see module docstring)
        squared = jnp.sum(a * a)
        kept = squared > cutoff * cutoff
        return jnp.where(kept, a.T / jnp.where(kept, squared, 1.0), 0.0)
    return _pinv_with_cutoff_svd(a, cutoff)


def _pinv_with_cutoff_svd(a: Array, cutoff: Array) -> Array:
    return _pinv_from_svd(*_reduced_svd(a), cutoff)


@pinv_with_cutoff.defjvp
def _pinv_with_cutoff_jvp(primals: tuple[Array, Array], tangents: tuple[Array, Array]) -> tuple[Array, Array]:
    a, cutoff = primals
    a_dot, _ = tangents  # the cutoff is a rank decision: no derivative
    p = pinv_with_cutoff(a, cutoff)
    return p, _pinv_tangent(a, a_dot, p)


def _pinv_tangent(a: Array, a_dot: Array, p: Array) -> Array:
    """The pseudo-inverse's derivative at constant rank (Golub & Pereyra 1973)."""
    # dP = -P dA P + P P^T dA^T (I - A P) + (I - P A) dA^T P^T P
    left = jnp.eye(a.shape[1], dtype=a.dtype) - p @ a
    right = jnp.eye(a.shape[0], dtype=a.dtype) - a @ p
    return -p @ a_dot @ p + p @ (p.T @ (a_dot.T @ right)) + left @ (a_dot.T @ (p.T @ p))


def row_space_projector(a: Float[Array, "m n"]) -> Float[Array, "n n"]:
    """Orthogonal projector ``A^+ A`` onto the row space of ``a`` (``Row(A)^T Row(A)``)."""
    return pinv(a) @ a


@jax.custom_jvp
def psd_range_projector(gram: Float[Array, "k k"], cutoff: Float[Array, ""]) -> Float[Array, "k k"]:
    """Projector onto the span of the eigenvectors of a symmetric PSD ``G`` whose
    eigenvalues exceed the absolute ``cutoff``.

    Used for ``K K^+`` through ``G = K K^T``: an absolute cutoff (a scale of the
    problem, not ``G``'s own largest eigenvalue) keeps rounding-level ``K`` (a null
    space that is empty up to rounding) from being read as a full-rank one.
    Custom JVP: ``dP = (I - P) dG G^+ + G^+ dG (I - P)`` (constant rank), so the
    gradient never goes through eigenvectors and stays finite at repeated eigenvalues.
    """
    projector, _ = _psd_range_projector_and_pinv(gram, cutoff)
    return projector


def _psd_range_projector_and_pinv(gram: Array, cutoff: Array) -> tuple[Array, Array]:
    """``(P, G^+)`` of :func:`psd_range_projector` and :func:`psd_pinv` (no derivative of its own)."""
    k = gram.shape[0]
    if k == 1:  # its own eigenvalue, eigenvector 1
        return _projector_and_pinv_from_eigh(gram[0], jnp.ones_like(gram), cutoff)
    if k == 2:
        return _psd_range_projector_and_pinv_2x2(gram, cutoff)
    if k == 3:
        return _psd_range_projector_and_pinv_3x3(gram, cutoff)
    return _psd_range_projector_and_pinv_eigh(gram, cutoff)


def _psd_range_projector_and_pinv_2x2(gram: Array, cutoff: Array) -> tuple[Array, Array]:
    """Closed form for ``k = 2`` (module docstring): ``G = [[a, b], [b, c]]`` has
    eigenvalues ``s_1 = (a + c) / 2 + |((a - c) / 2, b)|`` and ``s_2 = (a c - b^2) / s_1``,
    each to an absolute error of about ``eps |G|``, as ``eigh``'s. Rank 2: ``P = I``,
    ``G^+ = adj(G) / det G``. Rank 1: ``P = u u^T / |u|^2`` with ``u`` the larger
    column of ``G - s_2 I`` (rank one: both columns are multiples of ``s_1``'s
    eigenvector), so ``P`` is a projector to rounding even where ``s_1`` and ``s_2``
    are close, and ``G^+ = P / s_1``."""
    a, b, c = gram[0, 0], 0.5 * (gram[0, 1] + gram[1, 0]), gram[1, 1]
    large = 0.5 * (a + c) + safe_norm(jnp.stack([0.5 * (a - c), b]))
    determinant = a * c - b * b
    small = safe_divide(determinant, large)
    rank = (large > cutoff).astype(jnp.int32) + (small > cutoff).astype(jnp.int32)
    eye = jnp.eye(2, dtype=gram.dtype)
    first, second = jnp.stack([a - small, b]), jnp.stack([b, c - small])
    column = jnp.where(jnp.sum(first * first) >= jnp.sum(second * second), first, second)
    rank_one = safe_divide(column[:, None] * column[None, :], jnp.sum(column * column))
    adjugate = jnp.stack([jnp.stack([c, -b]), jnp.stack([-b, a])])
    projector = jnp.where(rank == 2, eye, jnp.where(rank == 1, rank_one, jnp.zeros_like(eye)))
    pseudo_inverse = jnp.where(
        rank == 2, safe_divide(adjugate, determinant), jnp.where(rank == 1, safe_divide(rank_one, large), jnp.zeros_like(eye))
    )
    return projector, pseudo_inverse


JACOBI_SWEEPS = 5
"""Cyclic Jacobi sweeps of :func:`jacobi_eigh_3x3`; the off-diagonal part falls
quadratically, to rounding within 4 sweeps on every matrix of ``tests/test_linalg.py``
and of 3000 random, rank-deficient and repeated-eigenvalue Grams (one sweep spare)."""


def jacobi_eigh_3x3(gram: Float[Array, "3 3"]) -> tuple[Float[Array, " 3"], Float[Array, "3 3"]]:
    """Eigenvalues and eigenvectors (columns) of a symmetric ``3 x 3`` matrix by cyclic Jacobi.

    Plain arithmetic on the six distinct entries and nine eigenvector entries
    (:data:`JACOBI_SWEEPS` sweeps of the three rotations, Numerical Recipes' update),
    so XLA fuses it across a batch where ``eigh`` is one LAPACK call per matrix.
    Jacobi's eigenvalues carry an absolute error of about ``eps |G|``, as ``eigh``'s,
    and its eigenvectors are orthonormal to rounding (products of rotations), also
    at repeated eigenvalues. Not differentiated (callers' custom JVPs use only the
    resulting projector and pseudo-inverse). Unsorted.
    """
    if gram.shape != (3, 3):
        raise ValueError(f"gram: expected shape (3, 3), got {gram.shape}")
    a = [[gram[0, 0], gram[0, 1], gram[0, 2]], [gram[0, 1], gram[1, 1], gram[1, 2]], [gram[0, 2], gram[1, 2], gram[2, 2]]]
    one, zero = jnp.ones_like(gram[0, 0]), jnp.zeros_like(gram[0, 0])
    v = [[one, zero, zero], [zero, one, zero], [zero, zero, one]]
    for _ in range(JACOBI_SWEEPS):
        for p, q, r in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
            apq = a[p][q]
            rotate = apq != 0
            theta = jnp.where(rotate, (a[q][q] - a[p][p]) / (2.0 * jnp.where(rotate, apq, 1.0)), 0.0)
            sign = jnp.where(theta >= 0, 1.0, -1.0)
            t = jnp.where(rotate, sign / (jnp.abs(theta) + jnp.hypot(theta, 1.0)), 0.0)  # tan of the angle, |t| <= 1
            c = 1.0 / jnp.sqrt(t * t + 1.0)
            s = t * c
            arp, arq = a[r][p], a[r][q]
            a[p][p], a[q][q] = a[p][p] - t * apq, a[q][q] + t * apq
            a[p][q] = a[q][p] = zero
            a[r][p] = a[p][r] = c * arp - s * arq
            a[r][q] = a[q][r] = s * arp + c * arq
            for row in v:
                vp, vq = row[p], row[q]
                row[p], row[q] = c * vp - s * vq, s * vp + c * vq
    eigenvalues = jnp.stack([a[0][0], a[1][1], a[2][2]])
    eigenvectors = jnp.stack([jnp.stack(row) for row in v])
    return eigenvalues, eigenvectors


def _psd_range_projector_and_pinv_3x3(gram: Array, cutoff: Array) -> tuple[Array, Array]:
    """:func:`jacobi_eigh_3x3` in place of LAPACK's ``eigh`` (a spatial contact's ``K K^T``)."""
    eigenvalues, eigenvectors = jacobi_eigh_3x3(gram)
    return _projector_and_pinv_from_eigh(eigenvalues, eigenvectors, cutoff)


def _psd_range_projector_and_pinv_eigh(gram: Array, cutoff: Array) -> tuple[Array, Array]:
    eigenvalues, eigenvectors = jnp.linalg.eigh(gram)
    return _projector_and_pinv_from_eigh(eigenvalues, eigenvectors, cutoff)


def _projector_and_pinv_from_eigh(eigenvalues: Array, eigenvectors: Array, cutoff: Array) -> tuple[Array, Array]:
    kept = eigenvalues > cutoff
    weights = jnp.where(kept, 1.0, 0.0)
    inverse = jnp.where(kept, 1.0 / jnp.where(kept, eigenvalues, 1.0), 0.0)
    projector = (eigenvectors * weights[None, :]) @ eigenvectors.T
    pseudo_inverse = (eigenvectors * inverse[None, :]) @ eigenvectors.T
    return projector, pseudo_inverse


@psd_range_projector.defjvp
def _psd_range_projector_jvp(primals: tuple[Array, Array], tangents: tuple[Array, Array]) -> tuple[Array, Array]:
    gram, cutoff = primals
    gram_dot, _ = tangents  # the cutoff is a rank decision: no derivative
    gram_dot = (gram_dot + gram_dot.T) / 2
    projector, pseudo_inverse = _psd_range_projector_and_pinv(jax.lax.stop_gradient(gram), jax.lax.stop_gradient(cutoff))
    complement = jnp.eye(gram.shape[0], dtype=gram.dtype) - projector
    half = complement @ gram_dot @ pseudo_inverse
    return projector, half + half.T


@jax.custom_jvp
def psd_pinv(gram: Float[Array, "k k"], cutoff: Float[Array, ""]) -> Float[Array, "k k"]:
    """Pseudo-inverse of a symmetric PSD ``G`` keeping eigenvalues above the absolute ``cutoff``.

    For ``M^+ = M^T (M M^T)^+`` through the small Gram ``G = M M^T``: a ``k x k``
    ``eigh`` is several times cheaper than an SVD of a wide ``M`` on CPU, at the
    price of resolving ``M``'s singular values only down to about
    ``sqrt(cutoff)`` (the eigenvalues of ``G`` carry rounding of about ``eps |G|``).
    Custom JVP (constant rank, ``P = G G^+``): ``d(G^+) = -G^+ dG G^+ + (I - P) dG
    G^+2 + G^+2 dG (I - P)``, finite at repeated eigenvalues (no eigenvector
    derivatives).
    """
    _, pseudo_inverse = _psd_range_projector_and_pinv(gram, cutoff)
    return pseudo_inverse


@psd_pinv.defjvp
def _psd_pinv_jvp(primals: tuple[Array, Array], tangents: tuple[Array, Array]) -> tuple[Array, Array]:
    gram, cutoff = primals
    gram_dot, _ = tangents  # the cutoff is a rank decision: no derivative
    gram_dot = (gram_dot + gram_dot.T) / 2
    projector, pseudo_inverse = _psd_range_projector_and_pinv(gram, cutoff)
    complement = jnp.eye(gram.shape[0], dtype=gram.dtype) - projector
    half = complement @ gram_dot @ (pseudo_inverse @ pseudo_inverse)
    return pseudo_inverse, -pseudo_inverse @ gram_dot @ pseudo_inverse + half + half.T


def rank_from_projector(projector: Float[Array, "n n"]) -> Array:
    """Rank of a matrix from its row-space projector (its trace, rounded)."""
    return jnp.round(jnp.trace(projector)).astype(jnp.int32)


def singular_values(a: Float[Array, "m n"]) -> Float[Array, " k"]:
    """Singular values, descending; empty input gives an empty vector."""
    if 0 in a.shape:
        return jnp.zeros((0,), a.dtype)
    if min(a.shape) == 1:  # a vector: its norm (no LAPACK call; see module docstring)
        return safe_norm(a.reshape(-1))[None]
    return _singular_values_svd(a)


def _singular_values_svd(a: Array) -> Array:
    direct = functools.partial(jnp.linalg.svd, compute_uv=False)
    return _on_gpus_through_qr(a, direct, _singular_values_through_qr)


@jax.custom_jvp
def _singular_values_through_qr(a: Array) -> Array:
    """:func:`singular_values` on GPUs past :data:`BATCHED_SVD_LIMIT`: those of ``a``'s
    QR factor ``R`` (of ``a^T``'s when ``a`` is wide). The derivative is
    ``jnp.linalg.svd``'s, ``d sigma_i = u_i^T da v_i``, not one through QR (which is
    not finite at rank deficiency)."""
    tall = a if a.shape[0] >= a.shape[1] else a.T
    return jnp.linalg.svd(jnp.linalg.qr(tall, mode="r"), compute_uv=False)


@_singular_values_through_qr.defjvp
def _singular_values_through_qr_jvp(primals: tuple[Array], tangents: tuple[Array]) -> tuple[Array, Array]:
    (a,), (a_dot,) = primals, tangents
    u, sigma, vt = _reduced_svd_through_qr(a)
    return sigma, jnp.einsum("mi,mn,in->i", u, a_dot, vt)


def safe_norm(x: Float[Array, "... k"], axis: int = -1) -> Float[Array, "..."]:
    """Euclidean norm whose gradient at 0 is 0 instead of NaN (double ``where``)."""
    squared = jnp.sum(x * x, axis=axis)
    positive = squared > 0
    safe_squared = jnp.where(positive, squared, 1.0)
    return jnp.where(positive, jnp.sqrt(safe_squared), 0.0)


def safe_divide(numerator: Array, denominator: Array, fallback: float | Array = 0.0) -> Array:
    """``numerator / denominator`` where ``denominator != 0``, else ``fallback``; NaN-free gradients."""
    nonzero = denominator != 0
    safe_denominator = jnp.where(nonzero, denominator, 1.0)
    return jnp.where(nonzero, numerator / safe_denominator, fallback)
