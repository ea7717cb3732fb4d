"""The optimizer's ``Lambda^+``: one small pseudo-inverse per evaluation instead of an SVD of ``Lambda``.

The sliding score (eqs. 26-33, :func:`jaxscore.local_velocity_commands`) needs
``Lambda^+`` of ``Lambda = [C; N]`` (eq. 11). In the search only ``C`` changes, so
with ``N^+`` and ``P = N^+ N`` computed once per problem
(:attr:`optimize.goal.ActionProblem.natural_pinv`) and ``E = C (I - P)``, the
component of the command off ``Row(N)``::

    Lambda^+ = [E^+, (I - E^+ C) N^+]        (columns: C's rows, then N's)
    Lambda Lambda^+ = diag(I, N N^+)

whenever ``E`` has full row rank, which holds exactly where ``S_crash > 0`` (``E E^T
= C (I - P) C^T`` has eigenvalues ``1 - cos^2`` of the principal angles between
``Row(C)`` and ``Row(N)``). The four Penrose conditions follow from ``N (I - P) =
0`` and ``C E^+ = I`` (docs/optimize.md, "Sliding score"). ``E`` is ``n_av x n``
(``n_av <= 3`` here), so its SVD is far cheaper than that of the ``(n_av + l d) x
n`` ``Lambda``: the sliding score took 12.5 vs 28.6 us (29.0 vs 39.0 with its
gradient) on planar two-finger problems and 13.1 vs 32.7 us (25.5 vs 46.7) on
spatial one-finger ones (``benchmarks/bench_objective.py``, 1000 problems vmapped,
``benchmarks/results/objective_cpu.txt``).

The leverages ``h_i`` of the normal rows come from ``N N^+`` alone, not from
``Lambda Lambda^+`` read off this ``Lambda^+`` (which carries errors of about ``eps
cond(Lambda)^2``): with the latter, on one of 1800 random spatial actions near
``S_crash = 0`` (3e-5), a normal row was misjudged independent and the score came
out 0.83, against 0.36 from the core and the literal per-contact eq. (28); with
``N N^+`` it agrees with both.

Where ``E`` is rank-deficient (``S_crash = 0``) the formula is not ``Lambda^+``; it
stays finite with finite gradients (``pinv_with_cutoff``), which is all the
feasibility phase needs there: such points are infeasible through ``S_crash``
already, and the reported scores come from :func:`jaxscore.scores`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from jaxscore import _linalg
from jaxscore._nominal import natural_constraint
from jaxscore._scores import local_velocity_commands, slide_score_from_local
from jaxscore._types import Action, ContactSystem


def stacked_pinv(
    C: Float[Array, "n_av n"], natural_pinv: Float[Array, "n ld"], natural_projector: Float[Array, "n n"], cutoff: Array
) -> Float[Array, "n n_av+ld"]:
    """``Lambda^+ = [E^+, (I - E^+ C) N^+]`` with ``E = C (I - P)`` (module docstring).

    ``cutoff``: absolute singular-value cutoff for ``E`` (its singular values are the
    sines of the principal angles between ``Row(C)`` and ``Row(N)``).
    """
    n = C.shape[1]
    eye = jnp.eye(n, dtype=C.dtype)
    off_natural = C @ (eye - natural_projector)  # E
    off_pinv = _linalg.pinv_with_cutoff(off_natural, cutoff)  # E^+, (n, n_av)
    return jnp.concatenate([off_pinv, (eye - off_pinv @ C) @ natural_pinv], axis=1)


def slide_scores(
    system: ContactSystem,
    action: Action,
    natural_pinv: Float[Array, "n ld"],
    natural_projector: Float[Array, "n n"],
    contacts: Int[Array, " k"] | None = None,
) -> Float[Array, " l"]:
    """:func:`jaxscore.slide_score` (eq. 33, every contact, unmasked) from ``N^+``.

    Equal to it wherever ``S_crash > 0`` (float64); see the module docstring.
    ``contacts`` (optional, :attr:`optimize.ActionProblem.slide_contacts`): compute
    only these contacts' scores; the others are 0 (meaningless: the caller masks
    every contact that does not slide).
    """
    l, d, n = system.jacobian.shape
    natural = natural_constraint(system)
    normal_rows = d * (jnp.arange(l) if contacts is None else contacts)
    leverage = jnp.sum(natural[normal_rows] * natural_pinv[:, normal_rows].T, axis=1)  # (N N^+)_ii
    m = action.C.shape[0] + natural.shape[0]
    # The core's relative rank tolerance for Lambda, against the scale of N (>= 1).
    scale = jax.lax.stop_gradient(jnp.maximum(1.0, _linalg.safe_norm(natural.reshape(-1))))
    cutoff = _linalg.rank_rtol(natural.dtype, m, n) * scale
    inverse = stacked_pinv(action.C, natural_pinv, natural_projector, cutoff)
    local, local_scale = local_velocity_commands(system, action, inverse, leverage, contacts)
    mu = system.mu if contacts is None else system.mu[contacts]
    scores = jax.vmap(slide_score_from_local)(local, local_scale, mu)
    if contacts is None:
        return scores
    # A contact listed twice (padding) gets the same value twice.
    return jnp.zeros(l, scores.dtype).at[contacts].set(scores)
