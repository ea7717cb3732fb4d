"""The optimizer's force solve: the action-independent part of eqs. (7), (8) done once.

The force equalities ``A x = b`` (:func:`jaxscore.force_equalities`,
``x = [lambda; f_a]``) stack Newton (eq. 8) and sliding friction (eq. 7), which
depend on the system only, over force control ``D f_a = b_D`` (eq. 10), the only
rows the action changes. With ``A_0 x = b_0`` the system-only rows,
``x_0 = A_0^+ b_0`` and ``P = I - A_0^+ A_0`` (the projector onto ``Null(A_0)``),
every solution is ``x_0 + P y``, and since ``x_0`` is orthogonal to ``Null(A_0)``,
``|x|^2 = |x_0|^2 + |P y|^2``. So the least-norm solution ``A^+ b`` the core uses
(Sec. IV: "minimizing the magnitude of f and lambda") is::

    x = x_0 + P M^+ (b_D - D_a x_0,a),    M = D_a P_a    (n_af x cols)

with ``D_a``, ``P_a``, ``x_0,a`` the actuated parts. ``x_0`` and ``P`` are computed
once per problem (:func:`static_forces`, kept in :class:`optimize.goal.ActionProblem`);
each evaluation then takes the pseudo-inverse of the ``n_af x cols`` matrix ``M``
instead of the whole ``A``, and that through ``M^+ = M^T (M M^T)^+``: an ``eigh`` of
the ``n_af x n_af`` Gram ``M M^T = D_a P_aa D_a^T`` (:func:`jaxscore._linalg.psd_pinv`)
instead of an SVD of ``M``. Against the whole ``A^+``: 15.4x faster, 8.3x with the
gradient (planar two-finger problems), 17.4x and 12.2x (spatial three-finger); against
the SVD of ``M``: 2.4x and 1.3x, 3.5x and 3.1x (``benchmarks/bench_objective.py``,
1000 problems vmapped, ``benchmarks/results/objective_cpu.txt``).

Equal to :func:`jaxscore.nominal`'s forces whenever ``A x = b`` is consistent (an
equilibrium exists); where it is not, both are least-squares compromises, of
different residuals. The optimizer's reported scores always come from
:func:`jaxscore.scores` itself.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxscore import _linalg
from jaxscore._nominal import force_equalities
from jaxscore._types import Action, ContactSystem


def static_forces(system: ContactSystem) -> tuple[Float[Array, " k"], Float[Array, "k k"], Float[Array, ""]]:
    """``(x_0, P, cutoff)`` of the system-only force equalities (Newton, sliding friction).

    ``k = l d + n_a``. ``cutoff`` is the absolute singular-value cutoff for ``M``: the
    core's rank tolerance for the whole ``A`` (at most ``n_a`` force-control rows more),
    times ``A``'s scale ``max(1, |A_0|_2)`` (the force-control rows have unit norm).
    A force-control row that ``A_0`` implies up to rounding then gives ``M ~ 0``,
    dropped, as ``A^+`` drops it. Gradients (``pinv``'s custom JVP) stay finite.
    """
    dtype = system.jacobian.dtype
    empty = jnp.zeros((0, system.n), dtype)
    no_action = Action(C=empty, b_C=jnp.zeros((0,), dtype), D=empty, b_D=jnp.zeros((0,), dtype))
    matrix, rhs = force_equalities(system, no_action)
    inverse = _linalg.pinv(matrix)
    rows, columns = matrix.shape
    norm = jax.lax.stop_gradient(_linalg.singular_values(matrix)[0])
    cutoff = _linalg.rank_rtol(dtype, rows + system.n_actuated, columns) * jnp.maximum(1.0, norm)
    return inverse @ rhs, jnp.eye(columns, dtype=dtype) - inverse @ matrix, cutoff


def least_norm_contact_forces(
    system: ContactSystem,
    action: Action,
    particular: Float[Array, " k"],
    null_projector: Float[Array, "k k"],
    cutoff: Float[Array, ""],
) -> Float[Array, "l d"]:
    """Contact forces ``lambda`` of the least-norm solution of eqs. (7), (8), (10).

    ``particular``, ``null_projector`` and ``cutoff`` are :func:`static_forces` of ``system``.
    """
    l, d, n = system.jacobian.shape
    contacts = l * d
    n_u = n - system.n_actuated
    direction = action.D[:, n_u:]  # D_a
    rhs = action.b_D - direction @ particular[contacts:]
    # M^+ = M^T (M M^T)^+ with M M^T = D_a P_aa D_a^T (P is a projector), and P M^T =
    # P_{:,a} D_a^T: one n_af x n_af eigh instead of an SVD of the n_af x k matrix M.
    gram = direction @ null_projector[contacts:, contacts:] @ direction.T
    y = direction.T @ (_linalg.psd_pinv(gram, _gram_cutoff(cutoff, gram.shape[0], particular.shape[0])) @ rhs)
    return (particular[:contacts] + null_projector[:contacts, contacts:] @ y).reshape(l, d)


def _gram_cutoff(cutoff: Array, n_af: int, k: int) -> Array:
    """Eigenvalue cutoff for ``M M^T``: ``cutoff^2``, or its rounding floor if larger.

    ``|M| <= 1`` (``D_a`` has orthonormal rows, ``P`` is a projector), so the
    eigenvalues of ``M M^T`` carry rounding of about ``k eps``; below the floor
    ``rank_rtol`` a direction is dropped, as ``M^+`` drops singular values below
    ``cutoff``. So ``M``'s singular values are resolved down to about ``sqrt(rank_rtol)``
    (1e-7 in float64) instead of ``cutoff`` (about 1e-13): a force direction that
    equilibrium all but fixes, which ``A^+`` would answer with forces of ``1e7`` times
    the command or more, is dropped here.
    """
    return jnp.maximum(cutoff * cutoff, _linalg.rank_rtol(cutoff.dtype, n_af, k))
