"""The action objective: weighted scores, a smooth ``S_crash`` surrogate, log barriers.

``J = w_crash S~_crash + w_engage sum S_engage + w_stick sum S_stick + w_slide sum S_slide
      - kappa sum_k -log(s_k)``

over the applicable scores (masks of :func:`jaxscore.scores`), with barrier arguments
``s_k``: ``S~_crash``, ``S_engage - min_normal_force``, ``S_stick``, ``S_slide``. The
engage/stick/slide scores are the core's exact ones (eqs. 19, 20, 33); only
``S_crash`` gets a surrogate.

Crash surrogate. With orthonormal rows in ``C`` (the chart guarantees it) and
``P = N^+ N`` the projector onto ``Row(N)``, the Gram matrix of ``[C; Row(N)]`` is
``I + [[0, X], [X^T, 0]]``, ``X = C Row(N)^T``, whose eigenvalues are ``1 +- sigma_i(X)``
(and 1). Hence, exactly (eq. 18; 0 when ``n_av + rank N > n`` as then ``sigma_max = 1``)::

    S_crash^2 = 1 - sigma_max(C P)

The surrogate replaces ``sigma_max`` by the soft-max ``t log sum_i exp(sigma_i / t)``
(``t`` = temperature), which is in ``[sigma_max, sigma_max + t log n_av]``, and maps
``x = 1 - softmax`` to the ``sigma`` scale by the odd, increasing
``g(x) = x / (x^2 + t^2)^(1/4)``, ``g(x) <= sqrt(x)``. So::

    S~_crash <= S_crash,   S_crash - S~_crash -> 0 as t -> 0,
    S~_crash <= 0 wherever S_crash = 0.

Singular values come from ``svd(compute_uv=False)``, whose derivative
(``diag(U^T dX V)``) is finite even at repeated or zero singular values; no
eigenvectors are differentiated.

Barrier. ``-log(s)`` where ``s > 0`` (double ``where``: NaN-free gradients);
infeasible points are flagged (``feasible``) and the solver never accepts them once
feasible. Before that, a feasibility phase minimizes :func:`feasibility_penalty`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxscore import _linalg
from jaxscore._nominal import natural_constraint
from jaxscore._scores import contact_scores, crash_score
from jaxscore._types import Action, ContactSystem

from ._equilibrium import least_norm_contact_forces
from ._frames import ActionParams, params_to_action
from ._velocity import slide_scores
from .goal import ActionProblem
from .goal import force_scale as goal_force_scale

# Feasibility-phase target: every barrier argument at least this (scaled) margin.
FEASIBILITY_MARGIN = 1e-2


class Weights(NamedTuple):
    """Objective weights and smoothing (a pytree of scalars; may be traced)."""

    crash: float = 1.0
    """``w_crash``, on the surrogate ``S~_crash``."""
    engage: float = 0.0
    """``w_engage``, on the sum of normal forces (force units)."""
    stick: float = 0.0
    """``w_stick``, on the sum of sticking scores (force units)."""
    slide: float = 0.0
    """``w_slide``, on the sum of sliding scores."""
    barrier: float = 1e-3
    """``kappa``, the log-barrier weight."""
    temperature: float = 1e-3
    """``t`` of the crash surrogate (gap at most about ``t log n_av`` in ``S_crash^2``)."""
    force_margin: float = float("inf")
    """``c`` (force units), the margin the barrier aims at for the force arguments
    (``S_engage - n_min``, ``S_stick``): each enters as ``-log(s) + s / c``, lowest at
    ``s = c``. ``-log(s)`` alone (``c = inf``, the default) keeps rewarding larger
    forces, so the optimizer drives the force command to its budget."""


class ScoreTerms(NamedTuple):
    """Everything the objective uses at one action (a pytree)."""

    crash: Float[Array, ""]
    """``S~_crash`` (surrogate)."""
    engage: Float[Array, " l"]
    stick: Float[Array, " l"]
    slide: Float[Array, " l"]
    engage_mask: Bool[Array, " l"]
    stick_mask: Bool[Array, " l"]
    slide_mask: Bool[Array, " l"]
    barrier_args: Float[Array, " k"]
    """``[S~_crash, S_engage - n_min (l), S_stick (l), S_slide (l)]``."""
    barrier_mask: Bool[Array, " k"]
    """Which barrier arguments apply."""
    force_scale: Float[Array, ""]
    """Force unit used to make the feasibility penalty dimensionless."""


def soft_max(values: Float[Array, " k"], temperature: Array) -> Float[Array, ""]:
    """``t log sum exp(values / t)``: in ``[max, max + t log k]``, smooth."""
    return temperature * jax.nn.logsumexp(values / temperature)


def crash_surrogate(
    system: ContactSystem, C: Float[Array, "n_av n"], temperature: Array, natural_projector: Array | None = None
) -> Float[Array, ""]:
    """Smooth lower bound of ``S_crash = sigma_min([C; Row(N)])`` for orthonormal ``C`` rows.

    See the module docstring. With ``n_av = 0`` there is nothing to smooth and the
    exact score is returned. ``natural_projector``: ``N^+ N`` if already known
    (:attr:`optimize.goal.ActionProblem.natural_projector`), else computed.

    Examples:
      >>> import jaxscore
      >>> system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> exact = float(jaxscore.crash_score(system, action))
      >>> bool(abs(float(crash_surrogate(system, action.C, 1e-4)) - exact) < 1e-3)
      True
    """
    if C.shape[0] == 0:
        empty = C[:0]
        return crash_score(system, Action(C=empty, b_C=jnp.zeros(0, C.dtype), D=empty, b_D=jnp.zeros(0, C.dtype)))
    projector = _linalg.row_space_projector(natural_constraint(system)) if natural_projector is None else natural_projector
    cosines = _linalg.singular_values(C @ projector)  # cos of principal angles to Row(N)
    squared = 1.0 - soft_max(cosines, temperature)  # <= S_crash^2
    return squared / jnp.sqrt(jnp.sqrt(squared * squared + temperature * temperature))


def crash_from_angles(C: Float[Array, "n_av n"], natural_projector: Float[Array, "n n"]) -> Float[Array, ""]:
    """The exact ``S_crash`` of orthonormal ``C`` rows from the principal angles to
    ``Row(N)``: ``sqrt(1 - sigma_max(C P))`` (module docstring, eq. 18), 0 where
    ``n_av + rank N > n``.

    For the search's screening and velocity ascent, which score many frames of one
    problem: with ``P`` precomputed this is one ``n_av x n`` product and its
    singular values, where :func:`jaxscore.crash_score` takes an SVD of ``N`` (for
    ``P``) and of the ``(n_av + l d) x n`` matrix ``[C; P]`` per evaluation. The
    two agree to rounding, within about ``eps / S_crash`` of each other (``1 -
    sigma_max`` is formed to ``eps``); the reported scores stay the core's. Zero
    ``S_crash`` gives a zero gradient (double ``where``), not ``inf``.

    Examples:
      >>> import jaxscore
      >>> from jaxscore import _linalg
      >>> from jaxscore._nominal import natural_constraint
      >>> system, action = jaxscore.builders.planar_block(alpha=0.3, p_x=0.0)
      >>> projector = _linalg.row_space_projector(natural_constraint(system))
      >>> exact = float(jaxscore.crash_score(system, action))
      >>> bool(abs(float(crash_from_angles(action.C, projector)) - exact) < 1e-12)
      True
    """
    n = natural_projector.shape[0]
    m = C.shape[0] + _linalg.rank_from_projector(natural_projector)
    if C.shape[0] == 0:  # sigma_m of [P] alone: 1 where rank N >= 1
        return jnp.where((m >= 1) & (m <= n), 1.0, 0.0).astype(natural_projector.dtype)
    cosines = _linalg.singular_values(C @ natural_projector)  # cos of principal angles
    squared = 1.0 - cosines[0]  # S_crash^2
    positive = (squared > 0) & (m <= n)
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def score_terms(action: Action, problem: ActionProblem, temperature: Array) -> ScoreTerms:
    """Scores and barrier arguments of an action (exact except ``S~_crash``).

    The forces are the least-norm ones of :mod:`optimize._equilibrium`, equal to the
    core's wherever an equilibrium exists; the sliding scores come from the
    problem's ``N^+`` (:mod:`optimize._velocity`), equal to the core's wherever
    ``S_crash > 0``.
    """
    system = problem.system
    # Least-norm forces from the problem's precomputed equilibrium (optimize._equilibrium).
    contact_force = least_norm_contact_forces(
        system, action, problem.force_particular, problem.force_null_projector, problem.force_cutoff
    )
    # The core's masked contact scores, the sliding ones from the problem's N^+ (optimize._velocity).
    unmasked_slide = slide_scores(system, action, problem.natural_pinv, problem.natural_projector, problem.slide_contacts)
    exact = contact_scores(system, action, contact_force, unmasked_slide)
    crash = crash_surrogate(system, action.C, temperature, problem.natural_projector)
    engage, stick, slide = exact.engage, exact.stick, exact.slide
    args = jnp.concatenate([crash[None], engage - problem.min_normal_force, stick, slide])
    mask = jnp.concatenate([jnp.ones(1, bool), exact.engage_mask, exact.stick_mask, exact.slide_mask])
    force_scale = jax.lax.stop_gradient(goal_force_scale(problem))
    return ScoreTerms(
        crash, engage, stick, slide, exact.engage_mask, exact.stick_mask, exact.slide_mask, args, mask, force_scale
    )


def feasible(terms: ScoreTerms) -> Array:
    """Whether every applicable barrier argument is positive."""
    return jnp.all(jnp.where(terms.barrier_mask, terms.barrier_args > 0, True))


def log_barrier(terms: ScoreTerms, force_margin: float | Array = float("inf")) -> Float[Array, ""]:
    """``sum_k -log(s_k)`` over applicable positive arguments (0 elsewhere; NaN-free).

    With a finite ``force_margin`` ``c`` the force arguments add ``s / c`` (see
    :attr:`Weights.force_margin`).
    """
    positive = jnp.logical_and(terms.barrier_mask, terms.barrier_args > 0)
    safe = jnp.where(positive, terms.barrier_args, 1.0)
    n_l = terms.engage.shape[0]
    index = jnp.arange(safe.shape[0])
    is_force = (index >= 1) & (index < 1 + 2 * n_l)  # [crash, engage - n_min (l), stick (l), slide (l)]
    c = jnp.asarray(force_margin, safe.dtype)
    finite = jnp.isfinite(c)
    linear = jnp.where(is_force & finite, safe / jnp.where(finite, c, 1.0), 0.0)
    return jnp.sum(jnp.where(positive, -jnp.log(safe) + linear, 0.0))


def weighted_scores(terms: ScoreTerms, weights: Weights) -> Float[Array, ""]:
    """``w_crash S~_crash + sum w_engage S_engage + sum w_stick S_stick + sum w_slide S_slide``."""
    return (
        weights.crash * terms.crash
        + weights.engage * jnp.sum(terms.engage)
        + weights.stick * jnp.sum(terms.stick)
        + weights.slide * jnp.sum(terms.slide)
    )


def objective_from_terms(terms: ScoreTerms, weights: Weights) -> Float[Array, ""]:
    """``J`` (to maximize); meaningful where :func:`feasible`."""
    return weighted_scores(terms, weights) - weights.barrier * log_barrier(terms, weights.force_margin)


def feasibility_penalty(terms: ScoreTerms) -> Float[Array, ""]:
    """``sum_k max(0, margin - s_k / scale_k)^2``: zero once every score clears the margin.

    Force scores are divided by ``1 + |F| + n_min`` so all terms are dimensionless.
    """
    n_l = terms.engage.shape[0]
    scale = jnp.concatenate([jnp.ones(1, terms.force_scale.dtype), jnp.full(2 * n_l, terms.force_scale), jnp.ones(n_l, terms.force_scale.dtype)])
    shortfall = jnp.maximum(FEASIBILITY_MARGIN - terms.barrier_args / scale, 0.0)
    return jnp.sum(jnp.where(terms.barrier_mask, shortfall * shortfall, 0.0))


def terms_at(params: ActionParams, problem: ActionProblem, weights: Weights) -> ScoreTerms:
    """:func:`score_terms` of the action of ``params``."""
    return score_terms(params_to_action(params, problem), problem, jnp.asarray(weights.temperature))


def objective(params: ActionParams, problem: ActionProblem, weights: Weights = Weights()) -> Float[Array, ""]:
    """The objective ``J`` (to maximize) at ``params``; ``-inf`` where some score is <= 0.

    Differentiable (NaN-free) everywhere; the gradient at infeasible points is that
    of the weighted scores alone.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> from optimize.goal import make_problem
      >>> from optimize._frames import random_params
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]))
      >>> params = random_params(problem, jax.random.key(0))
      >>> bool(jnp.isfinite(jax.grad(objective)(params, problem).skew).all())
      True
    """
    terms = terms_at(params, problem, weights)
    return jnp.where(feasible(terms), objective_from_terms(terms, weights), -jnp.inf)
