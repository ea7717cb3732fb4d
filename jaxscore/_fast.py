"""Fast scores for well-conditioned systems, with an exact fallback per chunk.

:func:`jaxscore.scores` decomposes four matrices per system with LAPACK SVDs
(``A`` of the forces, ``N``, ``[C; P]``, ``Lambda``) plus a ``d x d`` eigh per
contact; on a CPU each small LAPACK call costs microseconds of overhead, one
matrix at a time. Most systems users score are *generic*: every active row of
``Lambda = [C; N]`` is independent of the others, and so is every active column
of the force equalities ``A``. For those, one Gram-Schmidt factorization of
``Lambda^T`` and one of ``A`` give every quantity the scores need, written as
plain array arithmetic that XLA vectorizes across the batch:

* ``Lambda'^T = [N^T, C^T] = Q R`` (``N``'s rows first): ``Row(N)`` is spanned by
  ``Q``'s first ``l d`` columns (projector ``P = Q_N Q_N^T``, eq. 16),
  ``Lambda^+ = Q R^{-T}`` (the nominal velocity, eq. 11), ``I - Q Q^T`` the
  projector onto ``Null(Lambda)``;
* S_crash (eq. 18) from ``R``: with one velocity command ``c`` (``n_av = 1``),
  ``[c; Row(N)]`` has singular values 1 and the two roots of
  ``s^2 - (1 + |c|^2) s + rho^2`` (``rho = |c - P c|``, ``R``'s last diagonal entry),
  so ``S_crash = rho / sqrt(s_max)``; other ``n_av`` take singular values of
  ``[C; Q_N^T]``;
* S_slide (eqs. 26-33): with independent rows, removing contact i's normal row
  from ``Lambda`` frees the direction ``g_i = Lambda^+ e_i``, so
  ``Null(Lambda_bar) = Null(Lambda) + span(g_i)`` and the particular solution stays
  ``Lambda^+ b``; ``K K^+`` from the ``d x d`` Gram ``K K^T`` (closed form for d = 2);
* forces (eqs. 7, 8, 10): least squares of the full-column-rank ``A`` by ``A = Q R``.

Gram-Schmidt twice (CGS2) keeps ``Q`` orthogonal to rounding, so every quantity
is backward stable, with errors ``~ eps cond``. A system is *fast-safe* when the
``R`` factors are well conditioned (``|R|_F |R^{-1}|_F <= cond_limit``, far from
the rank tolerance, so the exact path would make the same rank decisions) and
no slide quantity lies near one of the exact path's thresholds (the ``K K^T``
eigenvalue cutoff, the ``|v*| ~ 0`` test). :func:`chunk_scores` evaluates a
chunk on the fast path and, unless every system of the chunk is fast-safe,
throws it away and runs :func:`jaxscore.scores` on the chunk instead
(``jax.lax.cond``: only one branch runs, both differentiate). Degenerate systems
(redundant contacts, rank-deficient ``N``, ``S_crash = 0``) therefore get exactly
the exact path's results.

No LAPACK call, no division by a possibly-zero number: values and gradients of
the fast path are finite for every input, also the ones it rejects (needed: the
rejected branch still gets zero cotangents in reverse mode).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from . import _linalg
from ._nominal import force_equalities, natural_constraint_mask
from ._scores import scores, slide_score_from_local, stick_score
from ._types import Action, ContactSystem, Scores

_EIGENVALUE_MARGIN = 2.0
"""``K K^T`` eigenvalues within this factor of a cutoff are not fast-safe: rounding
moves them by ``~ d eps |G|``, at most a tenth of the cutoff ``10 (n + 1) eps |G|``."""

_VELOCITY_MARGIN = 10.0
"""``|v*|`` within this factor of the exact path's ``sqrt(eps) scale`` is not fast-safe
(its rounding, ``~ eps cond scale``, is far smaller)."""


def cond_limit(dtype: jnp.dtype) -> float:
    """Largest ``|R|_F |R^{-1}|_F`` the fast path accepts: ``eps^(-1/3)``.

    About 1.6e5 in float64 (results within ``eps cond ~ 4e-11`` relative of the
    exact path's, which has errors of that order itself; the rank tolerance,
    ~1e-14, is nine orders away) and 200 in float32 (rank tolerance ~1e-5:
    still three orders away).
    """
    return float(jnp.finfo(dtype).eps) ** (-1.0 / 3.0)


def gram_schmidt(columns: Float[Array, "m k"], active: Bool[Array, " k"]) -> tuple[Array, Array, Array, Array]:
    """``columns = Q R`` by classical Gram-Schmidt with reorthogonalization (CGS2).

    Inactive columns must be zero; they get ``q_j = 0`` and ``R_jj = 1`` (so
    ``R`` stays invertible and their entries of ``R^{-1} Q^T b`` are 0). An active
    column dependent on the previous ones gets ``q_j = 0`` too, and is reported.

    Returns:
      ``(Q (m, k), R (k, k) upper triangular, R^{-1}, cond)`` with ``cond`` the estimate
      ``|R_a|_F |R_a^{-1}|_F`` of the active part (``inf`` when a column is dependent).
    """
    m, k = columns.shape
    dtype = columns.dtype
    basis: list[Array] = []
    r_columns: list[Array] = []
    dependent = jnp.zeros((), bool)
    for j in range(k):
        a = jnp.where(active[j], columns[:, j], 0.0)
        if basis:
            q = jnp.stack(basis, axis=1)  # (m, j)
            h = q.T @ a
            a = a - q @ h
            h2 = q.T @ a  # second pass: orthogonal to rounding, not to eps * cond
            a = a - q @ h2
            h = h + h2
        else:
            h = jnp.zeros((0,), dtype)
        norm = _linalg.safe_norm(a)
        # Less than sqrt(eps) of the column left: cond > 1/sqrt(eps) > cond_limit,
        # so not fast-safe anyway; calling it dependent keeps 1/R_jj (and so R^{-1}
        # and its gradient) bounded instead of rounding-sized.
        floor = jnp.sqrt(jnp.finfo(dtype).eps) * _linalg.safe_norm(columns[:, j])
        usable = jnp.logical_and(active[j], norm > floor)
        basis.append(jnp.where(usable, a / jnp.where(usable, norm, 1.0), 0.0))
        dependent = jnp.logical_or(dependent, jnp.logical_and(active[j], ~usable))
        diagonal = jnp.where(usable, norm, 1.0)
        r_columns.append(jnp.concatenate([h, diagonal[None], jnp.zeros((k - j - 1,), dtype)]))
    q = jnp.stack(basis, axis=1)
    r = jnp.stack(r_columns, axis=1)
    r_inverse = upper_triangular_inverse(r)
    unit = (~active).astype(dtype)  # the R_jj = 1 of inactive columns, in both norms
    size = jnp.sqrt(jnp.maximum(jnp.sum(r * r) - jnp.sum(unit), 0.0))
    inverse_size = jnp.sqrt(jnp.maximum(jnp.sum(r_inverse * r_inverse) - jnp.sum(unit), 0.0))
    cond = jnp.where(dependent, jnp.inf, size * inverse_size)
    return q, r, r_inverse, cond


def upper_triangular_inverse(r: Float[Array, "k k"]) -> Float[Array, "k k"]:
    """``R^{-1}`` by back substitution, row by row (``R`` with a nonzero diagonal)."""
    k = r.shape[0]
    rows: list[Array] = [jnp.zeros((k,), r.dtype)] * k
    eye = jnp.eye(k, dtype=r.dtype)
    for i in reversed(range(k)):
        row = eye[i]
        for j in range(i + 1, k):
            row = row - r[i, j] * rows[j]
        rows[i] = row / r[i, i]
    return jnp.stack(rows, axis=0)


def _range_projector_2x2(free: Array, cutoff: Array) -> tuple[Array, Array]:
    """Projector onto the range of ``K`` (2 x k) from ``G = K K^T`` with eigenvalues > ``cutoff``; the eigenvalues.

    Closed form: ``s_1 = (tr + sqrt((g11 - g22)^2 + 4 g12^2)) / 2`` and
    ``s_2 = det / s_1`` with ``det G`` the sum of the squared 2 x 2 minors of ``K``
    (Cauchy-Binet), so a rounding-sized ``s_2`` is computed to its own relative
    accuracy rather than to ``eps s_1``. Rank 1: ``(G - s_2 I) / (s_1 - s_2)``.
    """
    gram = free @ free.T
    g11, g12, g22 = gram[0, 0], gram[0, 1], gram[1, 1]
    spread = _linalg.safe_norm(jnp.stack([g11 - g22, 2.0 * g12]))
    large = (g11 + g22 + spread) / 2.0
    minors = free[0][:, None] * free[1][None, :] - free[0][None, :] * free[1][:, None]
    small = _linalg.safe_divide(jnp.sum(jnp.triu(minors, 1) ** 2), large)
    eye = jnp.eye(2, dtype=gram.dtype)
    top = _linalg.safe_divide(gram - small * eye, large - small)
    rank = (large > cutoff).astype(jnp.int32) + (small > cutoff).astype(jnp.int32)
    projector = jnp.where(rank == 2, eye, jnp.where(rank == 1, top, jnp.zeros_like(eye)))
    return projector, jnp.stack([large, small])


def _range_projector(free: Array, cutoff: Array) -> tuple[Array, Array]:
    """``K K^+`` and the eigenvalues of ``K K^T`` (rank decisions only: no derivative)."""
    if free.shape[0] == 2:
        return _range_projector_2x2(free, cutoff)
    gram = free @ free.T
    # For d = 3 the Jacobi eigenvalues psd_range_projector decides on (the same
    # computation, which XLA shares), not a second, LAPACK factorization.
    values = _linalg.jacobi_eigh_3x3(gram)[0] if gram.shape[0] == 3 else jnp.linalg.eigvalsh(gram)
    return _linalg.psd_range_projector(gram, cutoff), jax.lax.stop_gradient(values)


def _near(value: Array, low: Array, high: Array, margin: float) -> Array:
    """Whether ``value`` lies in ``[low / margin, high * margin]``."""
    return jnp.logical_and(value > low / margin, value < high * margin)


def fast_scores(system: ContactSystem, action: Action) -> tuple[Scores, Bool[Array, ""]]:
    """:func:`jaxscore.scores` of a generic system, and whether the system is fast-safe.

    Single-instance. Where the flag is False the scores are finite but meaningless.
    """
    l, d, n = system.jacobian.shape
    n_av = action.C.shape[0]
    dtype = system.jacobian.dtype
    limit = cond_limit(dtype)
    jacobian = system.jacobian

    # --- Lambda'^T = [N^T, C^T] = Q R (eq. 11 with N's rows first) ---------------------
    rows = natural_constraint_mask(system).reshape(-1)  # (l d,)
    natural = jnp.where(rows[:, None], jacobian.reshape(l * d, n), 0.0)
    stacked_t = jnp.concatenate([natural, action.C], axis=0).T  # (n, l d + n_av)
    active_rows = jnp.concatenate([rows, jnp.ones((n_av,), bool)])
    q, r, r_inverse, cond_velocity = gram_schmidt(stacked_t, active_rows)
    stacked_pinv = q @ r_inverse.T  # Lambda'^+ (n, l d + n_av); inactive columns 0
    velocity = stacked_pinv[:, l * d :] @ action.b_C  # Lambda^+ b_Lambda (eq. 11)
    null_projector = jnp.eye(n, dtype=dtype) - q @ q.T  # I - Lambda^+ Lambda

    # --- S_crash (eqs. 16-18) --------------------------------------------------------
    rank_natural = jnp.sum(rows)
    q_natural = q[:, : l * d]
    if n_av == 0:
        crash = jnp.where(rank_natural >= 1, 1.0, 0.0).astype(dtype)
    elif n_av == 1:
        w_squared = jnp.sum(r[: l * d, l * d] ** 2)  # |P c|^2
        rho = r[l * d, l * d]  # |c - P c|
        a = w_squared + rho * rho  # |c|^2
        # safe_norm: sqrt((a - 1)^2 + 4 |P c|^2) has a NaN gradient where both vanish.
        s_max = ((a + 1.0) + _linalg.safe_norm(jnp.concatenate([(a - 1.0)[None], 2.0 * r[: l * d, l * d]]))) / 2.0
        crash = rho / jnp.sqrt(s_max)
    else:
        m = n_av + rank_natural
        sigma = _linalg.singular_values(jnp.concatenate([action.C, q_natural.T], axis=0))
        crash = sigma[jnp.clip(m - 1, 0, sigma.shape[0] - 1)]

    # --- S_slide (eqs. 26-33) ----------------------------------------------------------
    direction = stacked_pinv[:, d * jnp.arange(l)].T  # g_i = Lambda^+ e_i, (l, n)
    commanded = jnp.einsum("ldn,n->ld", jacobian, velocity)  # M_i Lambda^+ b
    free_direction = jnp.einsum("ldn,ln->ld", jacobian, direction)  # M_i g_i
    free_null = jnp.einsum("ldn,nk->ldk", jacobian, null_projector)  # M_i (I - Lambda^+ Lambda)
    free = jnp.concatenate([free_null, free_direction[:, :, None]], axis=2)  # K, (l, d, n + 1)
    jacobian_squared = jnp.sum(jacobian**2, axis=(1, 2))
    # The cutoff of local_velocity_commands (float64) and, below it, that of the
    # per-contact local_velocity_command (float32): both are kept away from.
    cutoff = _linalg.rank_rtol(dtype, d, n + 1) * (jacobian_squared + jnp.sum(free_direction**2, axis=1))
    cutoff_literal = _linalg.rank_rtol(dtype, d, n) * jacobian_squared
    range_projector, eigenvalues = jax.vmap(_range_projector)(free, cutoff)
    local = commanded - jnp.einsum("lij,lj->li", range_projector, commanded)  # eq. (28)
    scale = _linalg.safe_norm(jacobian.reshape(l, d * n)) * _linalg.safe_norm(velocity)
    slide = jax.vmap(slide_score_from_local)(local, scale, system.mu)
    slide_mask = jnp.logical_and(system.active, system.sliding)
    threshold = jnp.sqrt(jnp.finfo(dtype).eps) * scale
    near_threshold = jnp.logical_or(
        jnp.any(_near(eigenvalues, cutoff_literal[:, None], cutoff[:, None], _EIGENVALUE_MARGIN), axis=1),
        _near(_linalg.safe_norm(local), threshold, threshold, _VELOCITY_MARGIN),
    )

    # --- forces: least squares of A x = b, A of full column rank (eqs. 7, 8, 10) ------
    matrix, rhs = force_equalities(system, action)
    active_columns = jnp.concatenate([jnp.repeat(system.active, d), jnp.ones((system.n_actuated,), bool)])
    q_force, _, r_force_inverse, cond_force = gram_schmidt(matrix, active_columns)
    solution = r_force_inverse @ (q_force.T @ rhs)
    contact_force = solution[: l * d].reshape(l, d)

    stick_mask = jnp.logical_and(system.active, ~system.sliding)
    result = Scores(
        crash=crash,
        engage=jnp.where(system.active, contact_force[:, 0], 0.0),
        stick=jnp.where(stick_mask, stick_score(contact_force, system.mu), 0.0),
        slide=jnp.where(slide_mask, slide, 0.0),
        engage_mask=system.active,
        stick_mask=stick_mask,
        slide_mask=slide_mask,
    )
    safe = jnp.logical_and(cond_velocity <= limit, cond_force <= limit)
    safe = jnp.logical_and(safe, ~jnp.any(jnp.logical_and(slide_mask, near_threshold)))
    return result, safe


def chunk_scores(systems: ContactSystem, actions: Action) -> Scores:
    """:func:`jaxscore.scores` of a batch (leading axis): fast path unless a system is not fast-safe.

    Equal to ``jax.vmap(jaxscore.scores)`` to rounding (``~ eps * cond_limit``
    relative on the fast path; exactly it otherwise).
    """
    fast, safe = jax.vmap(fast_scores)(systems, actions)
    return jax.lax.cond(jnp.all(safe), lambda: fast, lambda: jax.vmap(scores)(systems, actions))
