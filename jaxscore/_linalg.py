"""NaN-safe small-matrix helpers shared by the nominal solve and the scores.

Rank decisions everywhere use one relative tolerance, the one ``jnp.linalg.pinv``
uses by default: singular values below ``10 * max(rows, cols) * eps(dtype)``
times the largest one count as zero. It scales with dtype (about 1.6e-14 for a
7x5 matrix in float64, 8e-6 in float32).

Why these and not singular vectors: gradients through singular vectors are NaN
at repeated singular values, while gradients of singular values alone and of
``jnp.linalg.pinv`` (custom JVP, Golub-Pereyra) stay finite. So every basis the
paper uses (``Row(N)``, ``Null(Lambda_bar)``) is represented by its projector.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float


def rank_rtol(dtype: jnp.dtype, rows: int, cols: int) -> float:
    """The relative rank tolerance for a ``rows x cols`` matrix of ``dtype``."""
    return 10.0 * max(rows, cols, 1) * float(jnp.finfo(dtype).eps)


def pinv(a: Float[Array, "m n"]) -> Float[Array, "n m"]:
    """Moore-Penrose pseudo-inverse with the project's rank tolerance."""
    m, n = a.shape
    if m == 0 or n == 0:
        return jnp.zeros((n, m), a.dtype)
    return jnp.linalg.pinv(a, rtol=rank_rtol(a.dtype, m, n))


def row_space_projector(a: Float[Array, "m n"]) -> Float[Array, "n n"]:
    """Orthogonal projector ``A^+ A`` onto the row space of ``a`` (``Row(A)^T Row(A)``)."""
    return pinv(a) @ a


def rank_from_projector(projector: Float[Array, "n n"]) -> Array:
    """Rank of a matrix from its row-space projector (its trace, rounded)."""
    return jnp.round(jnp.trace(projector)).astype(jnp.int32)


def singular_values(a: Float[Array, "m n"]) -> Float[Array, " k"]:
    """Singular values, descending; empty input gives an empty vector."""
    if 0 in a.shape:
        return jnp.zeros((0,), a.dtype)
    return jnp.linalg.svd(a, compute_uv=False)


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
