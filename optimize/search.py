"""Batch action search: K restarts x B systems, best per system.

Restart 0 starts from the OCHS action (:func:`optimize.baselines.ochs`) when
``from_ochs`` is set, with the force command of largest engaging / sticking margin
for OCHS's velocity command (:func:`optimize.force.margin_force_command`, an LP)
where that margin is positive, else OCHS's own (each computed only where kept:
:func:`_ochs_start`); the others from random frames with
``b_D = 0``, each the best of ``SCREEN`` uniformly random ones by ``min(S_crash,
S_slide)`` (velocity scores: no solve needed); the feasibility phase finds their
forces. (A QP force command per random start, :func:`optimize.force.force_command`,
cost 0.75 ms per problem of four restarts on planar one-finger problems and 3 ms on
three-finger ones, and changed no result there: docs/optimize.md.) All restarts are
solved with ``jax.vmap`` of :func:`optimize.solve` and the best is kept: feasible (all
scores positive, goal realized) before infeasible, then the highest objective ``J`` (with the exact
``S_crash`` in place of its surrogate, so restarts are ranked by the scores they
report).

Candidates are ranked in two stages: every one by its quick scores
(:func:`optimize._solve.quick_finish`: the objective's own force solve, equal to the
core's up to rounding wherever an equilibrium exists), then the ``finalists`` best
(default :data:`FINALISTS`) by the core's exact scores (:func:`optimize._solve.finish`,
whose least-norm force solve and goal rank tests are most of a candidate's scoring),
and the best of those is returned: its scores and status are the core's.

When no restart reaches every score positive, the search still returns an action
(status ``scores_negative``, or ``forces_infeasible`` where the problem is certified:
:func:`optimize.goal.forces_infeasible`), ranked by ``infeasible_rank``:

* ``"weighted"`` (default): the highest weighted sum of the exact scores (the
  weights say what matters; with ``w_crash`` dominant, the highest ``S_crash``);
* ``"fewest_negative"``: the fewest non-positive scores, then the highest ``S_crash``.

(:func:`search_batch`'s lanes schedule returns a certified problem's OCHS start
without ranking its other starts: :func:`_certified_best`.)

With ``from_ochs`` the OCHS start itself is a candidate too (before any step), so
the search never returns less than OCHS by its own ranking: a solve that leaves a
start in the feasibility phase may lower ``S_crash`` on the way.

With ``rescore`` (default) one more candidate where no solve has every score
positive: of the solves whose velocity scores (``S_crash``, ``S_slide``) are
positive, the one nearest to working forces, with the margin LP's force command for
its velocity command (:func:`_rescore_priority`, :func:`_rescored`).

With ``ascent_steps > 0`` (opt-in) each random start whose velocity scores are not
all positive first climbs them (:func:`_ascended_frame`): a search for the rare
velocity commands with ``S_slide > 0`` that uniform starts seldom land on.

With ``retry_restarts > 0`` (default :data:`RETRY_RESTARTS`) a problem whose best
action fails on its velocity scores alone (every engaging and sticking score
positive, ``S_crash`` or some ``S_slide`` not: :func:`_needs_retry`) gets a second
round: ``retry_restarts`` more random starts, each ascended ``retry_ascent_steps``
on its velocity scores (Adam, rate :data:`RETRY_ASCENT_RATE`), solved; the better of the two rounds is kept
(:func:`_retried`). On the benchmark that criterion picks 8 of 1000 planar problems
and 1 of 1000 spatial ones, exactly those where a baseline met its guards and the
first round did not reach every score positive (docs/optimize.md, "Retry").
"""

from __future__ import annotations

import concurrent.futures
import functools
import sys
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array

from jaxscore._batch import sharded_map
from jaxscore._types import Action

from ._frames import ActionParams, _force_parameter, block_mask, cayley, params_from_action, params_to_action, random_params
from ._objective import Weights, crash_from_angles, crash_surrogate
from ._lanes import _gather, _scatter, _take, padded_size, solve_lanes
from ._solve import (
    PRUNE,
    RESULTS,
    Solution,
    Solver,
    _finite,
    _optax_promotion,
    all_positive_status,
    default_solver,
    finish,
    negative_groups,
    quick_finish,
    race_stage,
    run_stage,
    solution_of,
)
from .baselines import ochs_velocity_command, with_qp_forces
from ._velocity import slide_scores
from .force import ForceMargin, margin_force_command
from .goal import ActionProblem, finite_force_limit, forces_infeasible, with_slide_contacts


# A start's force command stays within this share of the budget: the tanh chart
# needs it strictly inside.
_START_BUDGET_SHARE = 0.99


def _inside_budget(b_D: Array, problem: ActionProblem) -> Array:
    """``b_D`` made finite and strictly inside the budget (the tanh chart needs it)."""
    max_force = _START_BUDGET_SHARE * finite_force_limit(problem)
    b_D = jnp.where(jnp.all(jnp.isfinite(b_D)), b_D, 0.0)
    return jnp.clip(b_D, -max_force, max_force)


# Adam's rate for the opt-in velocity ascent of the first round (radians of the
# Cayley chart per step, about); the second round's is RETRY_ASCENT_RATE.
_ASCENT_RATE = 0.05


def initial_params(
    problem: ActionProblem,
    key: Array,
    restarts: int,
    from_ochs: bool = True,
    ascent_steps: int = 0,
    ascent_rate: float = _ASCENT_RATE,
    lazy_forces: bool = True,
    margin_forces: bool = True,
) -> ActionParams:
    """``restarts`` starts (leaves stacked on axis 0): OCHS first if ``from_ochs``.

    The OCHS start (:func:`_ochs_start`) is OCHS's velocity command with the force
    command of :func:`_with_margin_force`: its engaging and sticking scores are positive
    wherever some force command within the budget makes them so for OCHS's velocity
    command (spatial: some command inside the friction pyramid). The others are
    random frames with ``b_D = 0`` (:func:`_screened_frame`). With ``ascent_steps``
    (static) > 0, each random start whose velocity scores are not all positive is
    moved that many steps up them (:func:`_ascended_where_needed`), Adam's rate
    ``ascent_rate``. ``lazy_forces``, ``margin_forces`` (static): :func:`_ochs_start`'s
    ``lazy`` and ``margin``.
    """
    keys = jax.random.split(key, restarts)
    starts = jax.vmap(lambda k: _screened_frame(problem, k, SCREEN))(keys)
    ochs_first = from_ochs and problem.n_av > 0
    if ascent_steps > 0 and restarts > ochs_first:  # not the OCHS start: it is replaced below
        rest = jax.tree.map(lambda x: x[int(ochs_first):], starts)
        rest = jax.vmap(lambda start: _ascended_where_needed(problem, start, ascent_steps, ascent_rate))(rest)
        starts = jax.tree.map(lambda x, r: x.at[int(ochs_first):].set(r), starts, rest)
    if ochs_first:
        first = _ochs_start(problem, keys[0], lazy_forces, margin_forces)
        starts = jax.tree.map(lambda s, f: s.at[0].set(f), starts, first)
    return starts


def _ochs_start(problem: ActionProblem, key: Array, lazy: bool = True, margin: bool = True) -> ActionParams:
    """OCHS's velocity command with the margin LP's force command where that margin is
    positive (:func:`_with_margin_force`), else with OCHS's own (its force QP).

    With ``lazy`` (static), each force command is computed only where it is used, by
    a ``lax.cond``: a problem certified infeasible
    (:func:`optimize.goal.forces_infeasible`) skips the margin LP, whose margin its
    certificate bounds from above by a negative number, and one that takes the
    margin LP's command skips OCHS's QP. That is for one problem's search: under
    ``vmap`` both branches run anyway, so ``search_batch``'s starts pass
    ``lazy=False`` and compute both (docs/optimize.md, "The OCHS start"). With
    ``margin=False`` (static) the start keeps OCHS's own force command: the batch
    adds the margin LP's afterwards, for the problems not certified only
    (:func:`_batch_starts`).
    """
    velocity = ochs_velocity_command(problem)
    frame = params_from_action(problem, velocity, key)  # b_D = 0
    chart = params_to_action(frame, problem)  # the frame's C and D; neither force command depends on b_D

    def ochs_force() -> Array:
        b_D = _inside_budget(with_qp_forces(problem, velocity).action.b_D, problem)  # ochs(problem)'s forces
        # The generalized force D^T b_D in the frame's D (whose rows may differ from
        # OCHS's by sign or order), as params_from_action carries it over.
        return _force_parameter(chart.D @ (velocity.D.T @ b_D), problem.force_limit)

    if not margin:
        return frame._replace(force=ochs_force())
    if not lazy:
        take, margin_force = _margin_force(problem, chart)
        return frame._replace(force=jnp.where(take, margin_force, ochs_force()))
    no = jnp.zeros((), bool)
    take, margin_force = jax.lax.cond(
        forces_infeasible(problem), lambda: (no, frame.force), lambda: _margin_force(problem, chart)
    )
    return frame._replace(force=jax.lax.cond(take, lambda: margin_force, ochs_force))


SCREEN = 8
"""Random frames screened per random start (1: none). Measured on two planar shape
groups (425 problems): 8 made the batch 15-18 % faster (fewer feasibility steps) and
every score positive on one more problem; 32 was slower than none."""


def _screened_frame(problem: ActionProblem, key: Array, screen: int) -> ActionParams:
    """The best of ``screen`` random frames by ``min(S_crash, S_slide)`` (``b_D = 0``).

    Both scores depend on the velocity command alone, and cost one evaluation each
    (no solve): a start whose velocity command already has them positive leaves the
    feasibility phase only the forces to fix. Each restart screens its own frames,
    so the restarts stay as spread out as unscreened ones.
    """
    if screen <= 1:
        return random_params(problem, key)
    candidates = jax.vmap(lambda k: random_params(problem, k))(jax.random.split(key, screen))
    margins = jax.vmap(lambda p: _velocity_margin(problem, p))(candidates)
    best = jnp.argmax(jnp.where(jnp.isnan(margins), -jnp.inf, margins))
    return jax.tree.map(lambda x: x[best], candidates)


def _velocity_margin(problem: ActionProblem, params: ActionParams) -> Array:
    """``min(S_crash, min S_slide)`` of the action of ``params``: its velocity scores,
    which no force command changes (``S_crash`` alone without sliding contacts)."""
    system = problem.system
    action = params_to_action(params, problem)
    sliding = system.sliding & system.active
    slide = jnp.min(
        jnp.where(sliding, slide_scores(system, action, problem.natural_pinv, problem.natural_projector, problem.slide_contacts), jnp.inf)
    )
    return jnp.minimum(crash_from_angles(action.C, problem.natural_projector), slide)


def _ascended_chart(problem: ActionProblem, start: ActionParams, steps: int, rate: float = _ASCENT_RATE) -> ActionParams:
    """``start`` moved ``steps`` Adam steps up :func:`_velocity_margin` (its subgradient),
    the chart re-centred there (``base <- base cay(A)``, ``skew = 0``); the force
    parameter unchanged."""
    optimizer = optax.adam(rate)

    def margin(skew: Array) -> Array:
        return _velocity_margin(problem, start._replace(skew=skew))

    def step(carry: tuple[Array, Any], _: None) -> tuple[tuple[Array, Any], None]:
        skew, state = carry
        grad = jax.grad(margin)(skew)
        with _optax_promotion():
            updates, state = optimizer.update(-_finite(grad), state)
        return (skew + updates, state), None

    with _optax_promotion():
        state = optimizer.init(start.skew)
    (skew, _), _ = jax.lax.scan(step, (start.skew, state), None, length=steps)
    skew = jnp.where(jnp.all(jnp.isfinite(skew)), skew, start.skew)
    rotation = cayley(jnp.where(block_mask(problem), skew - skew.T, 0.0))
    return start._replace(base=start.base @ rotation, skew=jnp.zeros_like(skew))


def _ascended_frame(problem: ActionProblem, start: ActionParams, steps: int, rate: float = _ASCENT_RATE) -> ActionParams:
    """:func:`_ascended_chart` of ``start``, with the margin LP's force command for its
    velocity command where that LP's margin is positive, whatever the velocity
    scores (:func:`_with_margin_force`).

    On planar benchmark problems where the region of ``S_slide > 0`` is a small part of
    the chart (2 of 502 uniform samples), 200 such steps reached it from a third of
    random frames (docs/optimize.md, "Velocity ascent"); the feasibility phase, which
    moves forces and velocity together, mostly does not.
    """
    return _with_margin_force(problem, _ascended_chart(problem, start, steps, rate))


def _check_count(name: str, value: int, minimum: int = 0) -> None:
    """One-line ``ValueError`` unless ``value`` is an integer >= ``minimum`` (``name`` the argument)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value!r}")


def _check_counts(restarts: int, ascent_steps: int, retry_restarts: int, retry_ascent_steps: int) -> None:
    _check_count("restarts", restarts, minimum=1)
    _check_count("ascent_steps", ascent_steps)
    _check_count("retry_restarts", retry_restarts)
    _check_count("retry_ascent_steps", retry_ascent_steps)


def _check_prune(prune: float | None) -> None:
    """One-line ``ValueError`` unless ``prune`` is ``None`` or a real number >= 0."""
    if prune is not None and (isinstance(prune, bool) or not isinstance(prune, (int, float, np.floating, np.integer)) or not prune >= 0):
        raise ValueError(f"prune: expected a number >= 0 or None, got {prune!r}")


def _needs_ascent(problem: ActionProblem, start: ActionParams) -> Array:
    """Whether a start's velocity scores are not all positive (the ascent's criterion)."""
    return ~(_velocity_margin(problem, start) > 0)


def _ascended_where_needed(problem: ActionProblem, start: ActionParams, steps: int, rate: float = _ASCENT_RATE) -> ActionParams:
    """:func:`_ascended_frame` of ``start`` where :func:`_needs_ascent`, else ``start``."""
    ascended = _ascended_frame(problem, start, steps, rate)
    needed = _needs_ascent(problem, start)
    return jax.tree.map(lambda a, b: jnp.where(needed, a, b), ascended, start)


def _with_margin_force(problem: ActionProblem, params: ActionParams) -> ActionParams:
    """``params`` with the force command of largest engaging / sticking margin for its
    velocity command (:func:`optimize.force.margin_force_command`), where that margin
    is positive; else unchanged. OCHS's own command meets its guards on its own force
    model, often exactly on a cone's edge (a score of 0 here)."""
    take, force = _margin_force(problem, params_to_action(params, problem))
    return params._replace(force=jnp.where(take, force, params.force))


def _start_margin_command(problem: ActionProblem, action: Action) -> ForceMargin:
    """:func:`optimize.force.margin_force_command` for ``action``'s velocity command,
    within the starts' share of the budget."""
    limit = problem.force_limit
    inside = jnp.where(jnp.isfinite(limit), _START_BUDGET_SHARE * limit, jnp.inf)
    return margin_force_command(problem.system, action, problem.min_normal_force, max_force=inside)


def _margin_force(problem: ActionProblem, action: Action) -> tuple[Array, Array]:
    """Whether the margin LP's command for ``action``'s velocity command has a positive
    margin (and is usable), and its force parameter (that of ``b_D = 0`` where not)."""
    return _usable_margin_force(problem, _start_margin_command(problem, action))


def _usable_margin_force(problem: ActionProblem, best: ForceMargin) -> tuple[Array, Array]:
    """:func:`_margin_force` of an LP already solved (:func:`_start_margin_command`)."""
    take = (best.margin > 0) & best.in_equilibrium & jnp.all(jnp.isfinite(best.b_D))
    return take, _force_parameter(jnp.where(take, best.b_D, 0.0), problem.force_limit)


def _rescore_priority(problem: ActionProblem, solutions: Solution) -> Array:
    """Which solve of a problem to re-score with the margin LP's force command
    (:func:`_rescored`): the highest value; ``-inf`` where none should be.

    Only where no solve of the problem has every score positive, and only solves
    that ended with ``S_crash`` and every ``S_slide`` positive (those depend on the
    velocity command alone: the LP cannot change them). Among those, the one whose
    smallest engaging / sticking margin is largest, the nearest to forces that work.
    """
    scores = solutions.scores
    slide = jnp.min(jnp.where(scores.slide_mask, scores.slide, jnp.inf), axis=-1)
    engage = jnp.min(jnp.where(scores.engage_mask, scores.engage - problem.min_normal_force, jnp.inf), axis=-1)
    stick = jnp.min(jnp.where(scores.stick_mask, scores.stick, jnp.inf), axis=-1)
    solved = jnp.any(all_positive_status(solutions.status))
    wanted = (solutions.status == RESULTS.scores_negative) & (scores.crash > 0) & (slide > 0) & ~solved
    margin = jnp.minimum(engage, stick)
    return jnp.where(wanted & ~jnp.isnan(margin), margin, -jnp.inf)


def _rescored(problem: ActionProblem, solution: Solution, weights: Weights) -> Solution:
    """``solution`` with the force command of :func:`_with_margin_force` for its
    velocity command: one more candidate for :func:`best_of`.

    The feasibility phase moves frames and forces together within its step limit and
    can stop with an engaging or sticking score negative where the LP finds forces
    that make them all positive for that same velocity command (planar benchmark
    problem 549: docs/optimize.md). A re-scored solve is an action like any other
    (exact scores, goal check, status; ``max_steps_reached`` where every score is
    positive, since its solve did not converge there): it wins only by the ranking.
    """
    params = _with_margin_force(problem, solution.params)
    return quick_finish(params, problem, weights, solution.steps, solution.converged)


def _rescore_one(problem: ActionProblem, solutions: Solution, weights: Weights) -> Solution:
    """:func:`_rescored` of the solve of highest :func:`_rescore_priority` (axis 0 of length 1).

    A ``lax.cond``: one problem's search pays the LP only where a solve is chosen
    (under ``vmap`` the cond becomes a select and every problem pays it; the lanes
    schedule chooses on the host instead, :func:`_rescored_lanes`).
    """
    priority = _rescore_priority(problem, solutions)
    chosen = jnp.argmax(priority)
    solution = _take(solutions, chosen)
    again = jax.lax.cond(priority[chosen] > -jnp.inf, lambda: _rescored(problem, solution, weights), lambda: solution)
    return jax.tree.map(lambda x: x[None], again)


INFEASIBLE_RANKS = ("weighted", "fewest_negative")


def _weighted_exact(solution: Solution, weights: Weights) -> Array:
    """``w_crash S_crash + sum w_engage S_engage + ...`` of the exact scores (masked)."""
    scores = solution.scores

    def total(values: Array, mask: Array) -> Array:
        return jnp.sum(jnp.where(mask, values, 0.0), axis=-1)

    return (
        weights.crash * scores.crash
        + weights.engage * total(scores.engage, scores.engage_mask)
        + weights.stick * total(scores.stick, scores.stick_mask)
        + weights.slide * total(scores.slide, scores.slide_mask)
    )


def _merit(solution: Solution, problem: ActionProblem, weights: Weights, infeasible_rank: str) -> Array:
    ok = all_positive_status(solution.status)
    surrogate = jax.vmap(lambda C: crash_surrogate(problem.system, C, jnp.asarray(weights.temperature), problem.natural_projector))(solution.action.C)
    exact_objective = solution.objective + weights.crash * (solution.scores.crash - surrogate)
    finite = jnp.where(jnp.isfinite(exact_objective), exact_objective, -1e9)
    if infeasible_rank == "weighted":
        fallback = -1e12 + _weighted_exact(solution, weights)
    else:
        count = jnp.sum(solution.negative, axis=-1).astype(finite.dtype)
        # Offsets small enough not to be absorbed in float64.
        fallback = -1e12 - 1e3 * count + solution.scores.crash
    # Failures rank below every success.
    return jnp.where(ok, finite, fallback)


def _best_by_merit(solutions: Solution, problem: ActionProblem, weights: Weights, infeasible_rank: str) -> Solution:
    """The candidate (axis 0) of highest :func:`_merit`, the first of equals."""
    return _take(solutions, jnp.argmax(_merit(solutions, problem, weights, infeasible_rank)))


FINALISTS = 2
"""Default ``finalists`` of :func:`search`, :func:`search_batch` and :func:`best_of`:
the candidates (of 6 with four restarts) scored exactly, after ranking all of them
by their quick scores. Two, so that a score at 0 that rounds to the other sign in the
core (``+-1e-17``) cannot alone cost the best candidate its place."""


RETRY_RESTARTS = 16
"""Default ``retry_restarts``: random starts of the second round (:func:`_retried`)."""
RETRY_ASCENT_STEPS = 100
"""Default ``retry_ascent_steps``: velocity-ascent steps of each second-round start."""
RETRY_ASCENT_RATE = 0.1
"""Adam's rate of the second round's ascent.

Chosen on the benchmark's problems where the first round fails on velocity alone
(docs/optimize.md, "Retry"), as successes of 6 seeds each of the second round alone
on planar 142, 464, 732, 876: 16 starts of 100 steps at 0.1: 5, 5, 6, 5 (spatial 391:
4 of 4); 16 of 200 at 0.05 (the first round's rate): 0, 4, 4, 4 of 4, at twice the
ascent's cost; 8 of 100 at 0.1: 3, 5, 6, 3; 16 of 60 at 0.15: 4, 6, 6, 5. On 125, 681,
697 and 750 none did (``optimize_misses.py`` found no all-positive action there
either)."""


def _needs_retry(problem: ActionProblem, best: Solution) -> Array:
    """Whether ``best`` fails on its velocity scores alone: status ``scores_negative``,
    every engaging and sticking barrier argument positive, ``S_crash`` or some
    ``S_slide`` not. Forces exist for the contacts; the velocity command is what the
    first round did not find, and the ascent climbs exactly those scores."""
    negative = negative_groups(best.negative, problem.system.active.shape[-1])
    force = jnp.any(negative.engage) | jnp.any(negative.stick)
    velocity = negative.crash | jnp.any(negative.slide)
    return (best.status == RESULTS.scores_negative) & velocity & ~force


def _retry_starts(problem: ActionProblem, key: Array, restarts: int, ascent_steps: int) -> ActionParams:
    """The second round's starts: ``restarts`` random ones from ``fold_in(key, 1)``
    (the first round's key is ``key``), each ascended where its velocity scores are
    not all positive."""
    return initial_params(problem, jax.random.fold_in(key, 1), restarts, from_ochs=False, ascent_steps=ascent_steps, ascent_rate=RETRY_ASCENT_RATE)


def _better(problem: ActionProblem, first: Solution, second: Solution, weights: Weights, infeasible_rank: str) -> Solution:
    """The better of two solutions by the search's ranking (``first`` on ties)."""
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), first, second)
    return _best_by_merit(both, problem, weights, infeasible_rank)


def _retried(
    problem: ActionProblem,
    key: Array,
    best: Solution,
    weights: Weights,
    solver: Solver,
    infeasible_rank: str,
    rescore: bool,
    restarts: int,
    ascent_steps: int,
    finalists: int = FINALISTS,
    prune: float | None = None,
) -> Solution:
    """``best``, or where :func:`_needs_retry` the better of it and a second round's best.

    A ``lax.cond``: one problem's search pays the second round only where it is
    needed (under ``vmap`` the cond becomes a select and every problem pays it;
    :func:`search_batch` chooses on the host instead, :func:`_retried_batch`).
    """

    def second_round() -> Solution:
        starts = _retry_starts(problem, key, restarts, ascent_steps)
        solutions = _quick_solves(problem, starts, weights, solver, prune)
        again = best_of(problem, starts, solutions, weights, False, infeasible_rank, rescore=rescore, finalists=finalists)
        return _better(problem, best, again, weights, infeasible_rank)

    return jax.lax.cond(_needs_retry(problem, best), second_round, lambda: best)


def _unsolved(problem: ActionProblem, starts: ActionParams, weights: Weights) -> Solution:
    """The starts themselves as candidates (no step; :func:`quick_finish` of each)."""
    zero, no = jnp.zeros((), jnp.int32), jnp.zeros((), bool)
    return jax.vmap(lambda p: quick_finish(p, problem, weights, zero, no))(starts)


def _quick_solve(problem: ActionProblem, start: ActionParams, weights: Weights, solver: Solver) -> Solution:
    """:func:`optimize.solve` of ``start`` as a candidate: its final point's :func:`quick_finish`."""
    return solution_of(run_stage(solver, problem, start, weights), problem, weights, quick=True)


def _quick_solves(problem: ActionProblem, starts: ActionParams, weights: Weights, solver: Solver, prune: float | None) -> Solution:
    """:func:`_quick_solve` of every start; with ``prune``, raced (:func:`optimize._solve.race_stage`)."""
    if prune is None:
        return jax.vmap(lambda p: _quick_solve(problem, p, weights, solver))(starts)
    states = race_stage(solver, problem, starts, weights, prune)
    return jax.vmap(lambda state: solution_of(state, problem, weights, quick=True))(states)


def _solutions(
    problem: ActionProblem, starts: ActionParams, weights: Weights, solver: Solver, skip_forces_infeasible: bool, prune: float | None = None
) -> Solution:
    """The solve of every start (candidates: :func:`quick_finish`); with
    ``skip_forces_infeasible``, where the problem's forces are certified
    infeasible, the starts unsolved instead (a ``lax.cond``:
    under ``vmap`` it becomes a select and every problem pays the solves).

    Why: no solve can make every score positive there, and the ranking of such
    candidates (``infeasible_rank``) gains little from the solves, which push a
    feasibility penalty that cannot reach 0. On the benchmark 741 of 1000 planar and 802 of
    1000 spatial problems are certified (docs/optimize.md, "Certified infeasible forces")."""

    def solved() -> Solution:
        return _quick_solves(problem, starts, weights, solver, prune)

    if not skip_forces_infeasible:
        return solved()
    return jax.lax.cond(forces_infeasible(problem), lambda: _unsolved(problem, starts, weights), solved)


def search(
    problem: ActionProblem,
    key: Array,
    restarts: int = 8,
    weights: Weights = Weights(),
    solver: Solver | None = None,
    from_ochs: bool = True,
    infeasible_rank: str = "weighted",
    rescore: bool = True,
    ascent_steps: int = 0,
    retry_restarts: int = RETRY_RESTARTS,
    retry_ascent_steps: int = RETRY_ASCENT_STEPS,
    skip_forces_infeasible: bool = True,
    finalists: int = FINALISTS,
    prune: float | None = PRUNE,
) -> Solution:
    """Best of ``restarts`` solves of one problem (jittable, vmappable; ``restarts`` static).

    ``infeasible_rank`` (static) orders the candidates when none has every score
    positive: ``"weighted"`` or ``"fewest_negative"`` (module docstring).
    ``rescore`` (static): add the candidate of :func:`_rescore_one` (module docstring).
    ``ascent_steps`` (static, default 0: off): move each random start this many steps
    up its velocity scores before its solve (:func:`_ascended_frame`): more problems
    end with every score positive, at a cost (docs/optimize.md, "Velocity ascent").
    ``retry_restarts``, ``retry_ascent_steps`` (static; ``retry_restarts=0``: off): the
    second round of a problem that fails on its velocity scores alone (:func:`_retried`).
    Under ``vmap`` every problem pays that round: use :func:`search_batch` for batches.
    ``skip_forces_infeasible`` (static, default on): where the problem's forces are
    certified infeasible (:func:`optimize.goal.forces_infeasible`: no action can have
    every score positive), skip the solves and rank the starts themselves
    (:func:`_solutions`); status ``forces_infeasible`` either way.
    ``finalists`` (static, default :data:`FINALISTS`; ``0``: all): how many of the
    candidates, ranked by their quick scores (:func:`optimize._solve.quick_finish`),
    are scored exactly (:func:`optimize._solve.finish`) to pick the one returned
    (:func:`best_of`).
    ``prune`` (static, default :data:`PRUNE`; ``None``: off): every
    :data:`optimize._solve.PRUNE_EVERY` steps, stop the solves whose every score is
    positive but whose loss is behind the best restart's by more than ``prune * (1 +
    |best|)`` (:func:`optimize._solve.race_stage`), so the restarts stop when the
    leaders converge (docs/optimize.md, "Pruned restarts").
    A problem narrowed by :func:`optimize.with_slide_contacts` first (outside
    ``jit``) scores only its sliding contacts' sliding scores, as :func:`search_batch`
    does: the same results up to rounding, each step cheaper.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> from optimize.goal import make_problem
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]), force_limit=50.0)
      >>> best = jax.jit(search, static_argnames="restarts")(problem, jax.random.key(0), restarts=2)
      >>> int(best.status)
      0
    """
    if infeasible_rank not in INFEASIBLE_RANKS:
        raise ValueError(f"infeasible_rank: expected one of {INFEASIBLE_RANKS}, got {infeasible_rank!r}")
    _check_counts(restarts, ascent_steps, retry_restarts, retry_ascent_steps)
    _check_count("finalists", finalists)
    solver = default_solver() if solver is None else solver
    starts = initial_params(problem, key, restarts, from_ochs, ascent_steps)
    _check_prune(prune)
    solutions = _solutions(problem, starts, weights, solver, skip_forces_infeasible, prune)
    best = best_of(problem, starts, solutions, weights, from_ochs, infeasible_rank, rescore=rescore, finalists=finalists)
    if retry_restarts > 0 and problem.n_av > 0:
        best = _retried(
            problem, key, best, weights, solver, infeasible_rank, rescore, retry_restarts, retry_ascent_steps, finalists, prune
        )
    return best


def best_of(
    problem: ActionProblem,
    starts: ActionParams,
    solutions: Solution,
    weights: Weights,
    from_ochs: bool,
    infeasible_rank: str,
    rescored: Solution | None = None,
    rescore: bool = True,
    finalists: int = FINALISTS,
) -> Solution:
    """The best of the solves of ``starts``, of one re-scored with the margin LP's
    force command (``rescored``, stacked on axis 0; default :func:`_rescore_one`) and,
    with ``from_ochs``, of the OCHS start itself. ``rescore=False``: no re-scored one.

    The candidates (``solutions`` and ``rescored`` may be :func:`quick_finish`
    ones) are ranked by :func:`_merit`; the ``finalists`` best (static; ``0``: all)
    are scored exactly (:func:`finish`), in candidate order, and the best of those by
    the same ranking is returned, so its scores and status are always the core's."""
    extra = [_rescore_one(problem, solutions, weights) if rescored is None else rescored] if rescore else []
    if from_ochs and problem.n_av > 0:
        first = jax.tree.map(lambda x: x[0], starts)
        zero = jnp.zeros((), jnp.int32)
        extra.append(jax.tree.map(lambda x: x[None], quick_finish(first, problem, weights, zero, jnp.zeros((), bool))))
    candidates = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), solutions, *extra)
    return _best_finalist(candidates, problem, weights, infeasible_rank, finalists)


def _best_finalist(candidates: Solution, problem: ActionProblem, weights: Weights, infeasible_rank: str, finalists: int) -> Solution:
    """:func:`_best_by_merit` of the ``finalists`` best ``candidates`` (axis 0) by
    :func:`_merit`, each first scored exactly by :func:`finish`."""
    if 0 < finalists < candidates.status.shape[0]:
        merit = _merit(candidates, problem, weights, infeasible_rank)
        # top_k breaks ties to the lower index; sorted back to candidate order, the
        # first of equals still wins below, as with every candidate scored exactly.
        _, index = jax.lax.top_k(jnp.where(jnp.isnan(merit), -jnp.inf, merit), finalists)
        candidates = _take(candidates, jnp.sort(index))
    exact = jax.vmap(lambda c: finish(c.params, problem, weights, c.steps, c.converged))(candidates)
    return _best_by_merit(exact, problem, weights, infeasible_rank)


@functools.partial(
    jax.jit,
    static_argnames=(
        "restarts", "solver", "from_ochs", "infeasible_rank", "rescore", "ascent_steps", "skip_forces_infeasible", "finalists", "prune"
    ),
)
def _search_chunk(
    problems: ActionProblem,
    keys: Array,
    weights: Weights,
    restarts: int,
    solver: Solver,
    from_ochs: bool,
    infeasible_rank: str,
    rescore: bool,
    ascent_steps: int = 0,
    skip_forces_infeasible: bool = True,
    finalists: int = FINALISTS,
    prune: float | None = PRUNE,
) -> Solution:
    def one(problem: ActionProblem, key: Array) -> Solution:
        # No second round here: under vmap every problem would pay it; search_batch
        # retries the few that need it afterwards (_retried_batch).
        return search(
            problem, key, restarts, weights, solver, from_ochs, infeasible_rank, rescore, ascent_steps,
            retry_restarts=0, skip_forces_infeasible=skip_forces_infeasible, finalists=finalists, prune=prune,
        )

    return jax.vmap(one)(problems, keys)


@functools.lru_cache(maxsize=None)
def _search_one(
    restarts: int,
    weights: Weights,
    solver: Solver,
    from_ochs: bool,
    infeasible_rank: str,
    rescore: bool,
    ascent_steps: int = 0,
    skip_forces_infeasible: bool = True,
    finalists: int = FINALISTS,
    prune: float | None = PRUNE,
) -> Any:
    # One callable per configuration: sharded_map caches its compiled program per callable.
    return lambda problem, key: search(
        problem, key, restarts, weights, solver, from_ochs, infeasible_rank, rescore, ascent_steps,
        retry_restarts=0, skip_forces_infeasible=skip_forces_infeasible, finalists=finalists, prune=prune,
    )


@functools.partial(jax.jit, static_argnames=("restarts", "from_ochs"))
def _batch_frames(problems: ActionProblem, keys: Array, restarts: int, from_ochs: bool) -> ActionParams:
    """:func:`initial_params` of every problem, the OCHS start with OCHS's own force
    command (``(count, restarts)`` leading axes)."""
    # Not lazy: under vmap a lax.cond runs both branches anyway (_ochs_start).
    return jax.vmap(lambda p, k: initial_params(p, k, restarts, from_ochs, lazy_forces=False, margin_forces=False))(problems, keys)


@jax.jit
def _batch_margin_forces(problems: ActionProblem, firsts: ActionParams) -> ActionParams:
    """:func:`_with_margin_force` of ``firsts`` (OCHS starts, one per problem)."""
    return jax.vmap(_with_margin_force)(problems, firsts)


@jax.jit
def _first_starts(starts: ActionParams, index: Array) -> ActionParams:
    return jax.tree.map(lambda x: x[index, 0], starts)


@jax.jit
def _with_first_starts(starts: ActionParams, index: Array, firsts: ActionParams) -> ActionParams:
    return jax.tree.map(lambda x, f: x.at[index, 0].set(f), starts, firsts)


def _batch_starts(problems: ActionProblem, keys: Array, restarts: int, from_ochs: bool) -> ActionParams:
    """:func:`initial_params` of every problem (``(count, restarts)`` leading axes), as
    ``search``'s lazy starts: the OCHS start's margin LP solved for the problems not
    certified infeasible only (chosen on the host, one call padded to few sizes). A
    certified problem's LP has a negative margin (its certificate bounds it), so its
    start keeps OCHS's forces either way; the LP was 0.30 of the 1.44 ms per
    problem of a planar group's starts, and most problems are certified."""
    starts = _batch_frames(problems, keys, restarts, from_ochs)
    if not (from_ochs and problems.n_av > 0):
        return starts
    wanted = np.flatnonzero(~np.asarray(_batch_forces_infeasible(problems)))
    if not wanted.size:
        return starts
    index = jnp.asarray(_padded_rows(wanted))
    firsts = _batch_margin_forces(_gather(problems, index), _first_starts(starts, index))
    return _with_first_starts(starts, index, firsts)


@jax.jit
def _lane_solutions(problems: ActionProblem, lane_problem: Array, states: Any, weights: Weights) -> Solution:
    return jax.vmap(lambda index, state: solution_of(state, _take(problems, index), weights, quick=True))(lane_problem, states)


@functools.partial(jax.jit, static_argnames="restarts")
def _lane_priorities(problems: ActionProblem, solutions: Solution, restarts: int) -> Array:
    """:func:`_rescore_priority` of every lane, ``(count * restarts,)``."""
    count = jax.tree.leaves(problems)[0].shape[0]
    # Not reshape(count, -1): some leaves are empty (C with n_av = 0).
    per_problem = jax.tree.map(lambda x: x.reshape((count, restarts) + x.shape[1:]), solutions)
    return jax.vmap(_rescore_priority)(problems, per_problem).reshape(-1)


@jax.jit
def _rescore_lanes(problems: ActionProblem, lane_problem: Array, solutions: Solution, weights: Weights) -> Solution:
    def one(index: Array, solution: Solution) -> Solution:
        return _rescored(_take(problems, index), solution, weights)

    return jax.vmap(one)(lane_problem, solutions)


@jax.jit
def _lane_needs_ascent(problems: ActionProblem, starts: ActionParams) -> Array:
    """:func:`_needs_ascent` of every start, ``(count, restarts)``."""
    return jax.vmap(lambda p, ss: jax.vmap(lambda st: _needs_ascent(p, st))(ss))(problems, starts)


@functools.partial(jax.jit, static_argnames="steps")
def _ascend_lanes(problems: ActionProblem, lane_problem: Array, lanes: ActionParams, steps: int) -> ActionParams:
    return jax.vmap(lambda index, start: _ascended_frame(_take(problems, index), start, steps))(lane_problem, lanes)


def _ascended_lanes(problems: ActionProblem, starts: ActionParams, from_ochs: bool, steps: int) -> ActionParams:
    """``initial_params``' ascent for a batch (starts ``(count, restarts)``), paying it
    only for the random starts that need it: chosen on the host, ascended in one call
    (padded to few sizes), written back."""
    restarts = jax.tree.leaves(starts)[0].shape[1]
    needs = np.array(_lane_needs_ascent(problems, starts))
    if from_ochs and problems.n_av > 0:
        needs[:, 0] = False  # the OCHS start
    wanted = np.flatnonzero(needs.reshape(-1))
    if not wanted.size:
        return starts
    rows = _padded_rows(wanted)
    flat = _as_lanes(starts)
    index = jnp.asarray(rows)
    ascended = _ascend_lanes(problems, jnp.asarray(rows // restarts, jnp.int32), _gather(flat, index), steps)
    return _as_problems(_scatter(flat, index, ascended), restarts)


@jax.jit
def _as_lanes(tree: Any) -> Any:
    """Leaves ``(count, restarts, ...)`` as ``(count * restarts, ...)`` (one dispatch)."""
    return jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), tree)


@functools.partial(jax.jit, static_argnames="restarts")
def _as_problems(tree: Any, restarts: int) -> Any:
    """The inverse of :func:`_as_lanes`."""
    return jax.tree.map(lambda x: x.reshape((x.shape[0] // restarts, restarts) + x.shape[1:]), tree)


@jax.jit
def _with_restart_axis(tree: Any) -> Any:
    return jax.tree.map(lambda x: x[:, None], tree)


_padded_size = padded_size  # the ladder of every host-chosen lane count (optimize._lanes)


def _padded_rows(wanted: np.ndarray) -> np.ndarray:
    """``wanted`` (non-empty) padded to :func:`_padded_size` by repeating its first entry."""
    return np.concatenate([wanted, np.full(_padded_size(wanted.size) - wanted.size, wanted[0])])


def _rescored_lanes(problems: ActionProblem, restarts: int, solutions: Solution, weights: Weights) -> Solution:
    """:func:`_rescore_one` of every problem (``(count, 1)`` leading axes), with one
    LP per problem that needs it rather than one per problem: its lane is chosen on
    the host, the chosen lanes re-scored in one call (padded to few sizes) and the
    others' first lane kept as it is (the same candidate again)."""
    count = jax.tree.leaves(problems)[0].shape[0]
    priority = np.asarray(_lane_priorities(problems, solutions, restarts)).reshape(count, restarts)
    # The first of equals, as jnp.argmax: lane 0 where none is wanted (all -inf).
    chosen = np.argmax(priority, axis=1)
    wanted = np.flatnonzero(priority[np.arange(count), chosen] > -np.inf)
    candidates = _gather(solutions, jnp.asarray(np.arange(count) * restarts + chosen))
    if wanted.size:
        index = jnp.asarray(_padded_rows(wanted), jnp.int32)
        rescored = _rescore_lanes(problems, index, _gather(candidates, index), weights)
        candidates = _scatter(candidates, index, rescored)
    return _with_restart_axis(candidates)


@functools.partial(jax.jit, static_argnames=("from_ochs", "infeasible_rank", "finalists"))
def _best_of_lanes(
    problems: ActionProblem,
    starts: ActionParams,
    solutions: Solution,
    rescored: Solution | None,
    weights: Weights,
    from_ochs: bool,
    infeasible_rank: str,
    finalists: int = FINALISTS,
) -> Solution:
    count, restarts = jax.tree.leaves(starts)[0].shape[:2]
    per_problem = jax.tree.map(lambda x: x.reshape((count, restarts) + x.shape[1:]), solutions)

    def one(problem: ActionProblem, problem_starts: ActionParams, solves: Solution, again: Solution) -> Solution:
        return best_of(
            problem, problem_starts, solves, weights, from_ochs, infeasible_rank, again, rescore=again is not None, finalists=finalists
        )

    return jax.vmap(one)(problems, starts, per_problem, rescored)


def _search_lanes(
    problems: ActionProblem,
    starts: ActionParams,
    weights: Weights,
    solver: Solver,
    from_ochs: bool,
    infeasible_rank: str,
    rescore: bool,
    size: int,
    progress: bool,
    skip_forces_infeasible: bool = True,
    finalists: int = FINALISTS,
    prune: float | None = None,
) -> Solution:
    """Best per problem of ``starts`` (``(count, restarts)``) by the ``"lanes"`` schedule,
    ``size * restarts`` lanes stepped at once. With ``skip_forces_infeasible`` the
    lanes of problems whose forces are certified infeasible are never stepped
    (chosen on the host: they cost nothing but their start's scoring)."""
    count, restarts = jax.tree.leaves(starts)[0].shape[:2]
    lanes = _as_lanes(starts)
    lane_problem = jnp.asarray(np.repeat(np.arange(count, dtype=np.int32), restarts))
    skip = np.repeat(np.asarray(_batch_forces_infeasible(problems)), restarts) if skip_forces_infeasible else None
    states = solve_lanes(
        problems, lane_problem, lanes, weights, solver, width=size * restarts, progress=progress, skip=skip, prune=prune
    )
    solutions = _lane_solutions(problems, lane_problem, states, weights)
    rescored = _rescored_lanes(problems, restarts, solutions, weights) if rescore else None
    return _best_of_lanes(problems, starts, solutions, rescored, weights, from_ochs, infeasible_rank, finalists)


@jax.jit
def _batch_forces_infeasible(problems: ActionProblem) -> Array:
    return jax.vmap(forces_infeasible)(problems)


@jax.jit
def _batch_needs_retry(problems: ActionProblem, best: Solution) -> Array:
    return jax.vmap(_needs_retry)(problems, best)


@functools.partial(jax.jit, static_argnames=("restarts", "ascent_steps"))
def _batch_retry_starts(problems: ActionProblem, keys: Array, restarts: int, ascent_steps: int) -> ActionParams:
    return jax.vmap(lambda p, k: _retry_starts(p, k, restarts, ascent_steps))(problems, keys)


@functools.partial(jax.jit, static_argnames="infeasible_rank")
def _batch_better(problems: ActionProblem, first: Solution, second: Solution, weights: Weights, infeasible_rank: str) -> Solution:
    return jax.vmap(lambda p, a, b: _better(p, a, b, weights, infeasible_rank))(problems, first, second)


def _retried_batch(
    problems: ActionProblem,
    keys: Array,
    best: Solution,
    weights: Weights,
    solver: Solver,
    infeasible_rank: str,
    rescore: bool,
    restarts: int,
    ascent_steps: int,
    size: int,
    finalists: int = FINALISTS,
    prune: float | None = None,
) -> Solution:
    """:func:`_retried` of every problem (``keys`` their search keys), paying the second
    round only for those that need it: chosen on the host, solved as one lane pool
    (padded to few sizes), the better of the two rounds written back."""
    wanted = np.flatnonzero(np.asarray(_batch_needs_retry(problems, best)))
    if not wanted.size:
        return best
    index = jnp.asarray(_padded_rows(wanted))
    subset = _gather(problems, index)
    starts = _batch_retry_starts(subset, keys[index], restarts, ascent_steps)
    # No problem here is certified (its forces work): nothing to skip.
    again = _search_lanes(
        subset, starts, weights, solver, False, infeasible_rank, rescore, min(size, int(index.size)), False, False, finalists, prune
    )
    better = _batch_better(subset, _gather(best, index), again, weights, infeasible_rank)
    return _scatter(best, index, better)


SCHEDULES = ("lanes", "chunks")


def search_batch(
    problems: ActionProblem,
    key: Array,
    restarts: int = 8,
    weights: Weights = Weights(),
    solver: Solver | None = None,
    from_ochs: bool = True,
    infeasible_rank: str = "weighted",
    chunk_size: int = 256,
    progress: bool | None = None,
    mesh: Any = None,
    schedule: str = "lanes",
    rescore: bool = True,
    ascent_steps: int = 0,
    retry_restarts: int = RETRY_RESTARTS,
    retry_ascent_steps: int = RETRY_ASCENT_STEPS,
    skip_forces_infeasible: bool = True,
    devices: Sequence[jax.Device] | None = None,
    finalists: int = FINALISTS,
    prune: float | None = PRUNE,
) -> Solution:
    """:func:`search` over a batch of problems (leaves stacked on axis 0).

    Two schedules, with the same results (each restart takes the same steps; with
    ``prune`` and ``skip_forces_infeasible`` see below):

    * ``"lanes"`` (default): every ``(problem, restart)`` pair is a lane of
      :func:`optimize._lanes.solve_lanes`, ``chunk_size * restarts`` of them stepped
      at once; a finished lane's slot goes to the next one waiting, so the batch
      doesn't wait for its slowest solve. The starts (OCHS with its margin LP, random
      frames) and the final exact scoring are one compiled call each over the whole
      batch.
    * ``"chunks"``: chunks of ``chunk_size`` problems through one compiled
      ``jit(vmap(search))`` each (the last chunk padded by repeating a problem, so it
      reuses the compilation); with ``mesh`` (a ``jax.sharding.Mesh`` with a
      ``"batch"`` axis, e.g. ``jaxscore._batch.default_mesh()``) each chunk is
      sharded over its devices with :func:`jaxscore.sharded_map`. ``mesh`` implies
      this schedule.

    ``rescore=False`` leaves out the re-scored candidate (module docstring): its LPs
    cost 5-15 % of a planar batch and 1-11 % of a spatial one
    (``benchmarks/bench_search_options.py``, docs/optimize.md).

    ``ascent_steps``: as in :func:`search` (default 0: off).

    ``retry_restarts``, ``retry_ascent_steps``: as in :func:`search`; the problems
    that need the second round are chosen on the host after the first, and only
    those are solved again, in one lane pool (:func:`_retried_batch`; both
    schedules, ``mesh`` or not).

    ``skip_forces_infeasible``: as in :func:`search`; the chunks schedule pays the
    certified problems' solves under ``vmap`` and discards them. The lanes schedule
    splits them off on the host (with ``from_ochs``): each returns its OCHS start
    alone, scored exactly (:func:`_certified_best`), where :func:`search` and the
    chunks schedule rank all its starts. That is the same action wherever the
    OCHS start ranks first: on the planar benchmark (weight on ``S_crash``) every
    returned ``S_crash`` and ``S_slide`` stayed within 1.2e-11. With weights on
    other scores a screened random frame can rank higher there. A certified problem
    costs its OCHS start and one exact scoring.

    ``finalists``: as in :func:`search`; the lanes schedule ranks every lane by its
    quick scores and scores exactly only each problem's ``finalists`` best candidates.

    ``prune``: as in :func:`search`. The lanes schedule decides it on the host
    after each segment of the pool (:func:`optimize._lanes.solve_lanes`), against the
    best of the problem's lanes so far; the chunks schedule within each problem's
    search. A lane that starts later than its problem's others (the pool full) is
    compared at other step counts, so the two schedules can stop different
    restarts; with ``prune=None`` their results are the same.

    ``progress`` shows a tqdm bar on stderr (default: when more than ``chunk_size``
    problems).

    ``devices`` (``"lanes"`` schedule, no ``mesh``): split the problems over these
    devices, one lane pool and one host thread each, run at the same time
    (:func:`_search_on_devices`). On a CPU, XLA runs a device's batched linear algebra
    on one thread, so ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (set
    before JAX starts) and ``devices=jax.local_devices()`` put both cores of a 2-core
    machine to work. Each problem keeps its key, so its starts are the same; a pool of
    another width rounds differently, so a few results can move by rounding (Batches
    in docs/optimize.md). Every device compiles its own programs. ``chunk_size`` is
    per device; ``progress`` shows the first device's bar. Default: one pool, on
    JAX's default device.

    Returns:
      The per-problem best :class:`Solution`, leaves stacked on axis 0 (on the first
      of ``devices``, when given).
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule: expected one of {SCHEDULES}, got {schedule!r}")
    if infeasible_rank not in INFEASIBLE_RANKS:
        raise ValueError(f"infeasible_rank: expected one of {INFEASIBLE_RANKS}, got {infeasible_rank!r}")
    _check_counts(restarts, ascent_steps, retry_restarts, retry_ascent_steps)
    _check_count("finalists", finalists)
    _check_prune(prune)
    solver = default_solver() if solver is None else solver
    count = int(jax.tree.leaves(problems)[0].shape[0])
    if count == 0:
        raise ValueError("problems: expected a batch of at least one problem (leading axis 0), got 0")
    # Each step then scores the batch's sliding contacts only (same results up to rounding).
    problems = with_slide_contacts(problems)
    keys = jax.random.split(key, count)
    if progress is None:
        progress = count > max(1, min(chunk_size, count))
    options = dict(
        restarts=restarts, weights=weights, solver=solver, from_ochs=from_ochs, infeasible_rank=infeasible_rank,
        chunk_size=chunk_size, mesh=mesh, schedule=schedule, rescore=rescore, ascent_steps=ascent_steps,
        retry_restarts=retry_restarts, retry_ascent_steps=retry_ascent_steps, skip_forces_infeasible=skip_forces_infeasible,
        finalists=finalists, prune=prune,
    )
    if devices is None:
        return _search_batch_keys(problems, keys, progress=progress, **options)
    devices = _checked_devices(devices, schedule, mesh)
    return _search_on_devices(problems, keys, devices, progress, options)


def _checked_devices(devices: Any, schedule: str, mesh: Any) -> list:
    """``devices`` as a list of distinct ``jax.Device``; one-line ``ValueError`` otherwise."""
    if mesh is not None or schedule != "lanes":
        raise ValueError("devices: only with schedule='lanes' and no mesh (mesh= shards the chunks schedule)")
    try:
        devices = list(devices)
    except TypeError:
        raise ValueError(f"devices: expected a sequence of jax devices, got {type(devices).__name__}") from None
    if not devices or not all(isinstance(device, jax.Device) for device in devices):
        raise ValueError(f"devices: expected a non-empty sequence of jax devices (jax.local_devices()), got {devices!r}")
    if len(set(devices)) != len(devices):
        raise ValueError(f"devices: expected distinct devices, got {devices!r}")
    return devices


def _device_shares(problems: ActionProblem, parts: int) -> list[np.ndarray]:
    """The batch's problem indices split into ``parts`` sorted shares, dealt in turn:
    the uncertified problems first (their lanes take the steps), then the certified
    ones, so every share gets as many of each as it can."""
    certified = np.asarray(_batch_forces_infeasible(problems))
    order = np.concatenate([np.flatnonzero(~certified), np.flatnonzero(certified)])
    return [np.sort(order[part::parts]) for part in range(parts)]


def _search_on_devices(problems: ActionProblem, keys: Array, devices: list, progress: bool, options: dict) -> Solution:
    """:func:`search_batch`'s ``devices``: each device's share of the problems (and
    their keys) searched by :func:`_search_batch_keys` in its own host thread, under
    ``jax.default_device`` (thread-local), the results put back in the batch's order on
    the first device. The threads overlap because a thread waiting for its device
    releases the GIL; an exception in any of them is raised here."""
    shares = [share for share in _device_shares(problems, len(devices)) if share.size]
    devices = devices[: len(shares)]
    # Gathered where the batch lies, so only each share travels to its device.
    subsets = [(_gather(problems, index), keys[index]) for index in map(jnp.asarray, shares)]

    def one(part: int) -> Solution:
        with jax.default_device(devices[part]):
            subset = jax.device_put(subsets[part], devices[part])
            return _search_batch_keys(*subset, progress=progress and part == 0, **options)

    with concurrent.futures.ThreadPoolExecutor(max_workers=len(shares)) as pool:
        results = list(pool.map(one, range(len(shares))))
    return _in_batch_order(jax.device_put(results, devices[0]), shares)


def _search_batch_keys(
    problems: ActionProblem,
    keys: Array,
    restarts: int,
    weights: Weights,
    solver: Solver,
    from_ochs: bool,
    infeasible_rank: str,
    chunk_size: int,
    progress: bool,
    mesh: Any,
    schedule: str,
    rescore: bool,
    ascent_steps: int,
    retry_restarts: int,
    retry_ascent_steps: int,
    skip_forces_infeasible: bool,
    finalists: int = FINALISTS,
    prune: float | None = None,
) -> Solution:
    """The body of :func:`search_batch` (arguments checked), each problem's key given."""
    count = int(jax.tree.leaves(problems)[0].shape[0])
    size = max(1, min(chunk_size, count))
    if schedule == "lanes" and mesh is None:
        best = _first_round_lanes(
            problems, keys, restarts, weights, solver, from_ochs, infeasible_rank, rescore, size, progress, ascent_steps,
            skip_forces_infeasible, finalists, prune,
        )
    else:
        best = _search_chunks(
            problems, keys, weights, restarts, solver, from_ochs, infeasible_rank, rescore, ascent_steps, size, progress,
            mesh, skip_forces_infeasible, finalists, prune,
        )
    if retry_restarts > 0 and problems.n_av > 0:
        best = _retried_batch(
            problems, keys, best, weights, solver, infeasible_rank, rescore, retry_restarts, retry_ascent_steps, size, finalists,
            prune,
        )
    return best


def _first_round_lanes(
    problems: ActionProblem,
    keys: Array,
    restarts: int,
    weights: Weights,
    solver: Solver,
    from_ochs: bool,
    infeasible_rank: str,
    rescore: bool,
    size: int,
    progress: bool,
    ascent_steps: int,
    skip_forces_infeasible: bool,
    finalists: int,
    prune: float | None,
) -> Solution:
    """The ``"lanes"`` schedule's first round. With ``skip_forces_infeasible`` and an
    OCHS start, the problems certified infeasible are split off on the host and get
    :func:`_certified_best` (their OCHS start alone, scored once); the others get their
    starts, lanes and best-of as a batch of their own."""
    certified = None
    if skip_forces_infeasible and from_ochs and problems.n_av > 0:
        certified = np.asarray(_batch_forces_infeasible(problems))
    if certified is None or not certified.any():
        starts = _batch_starts(problems, keys, restarts, from_ochs)
        if ascent_steps > 0:
            starts = _ascended_lanes(problems, starts, from_ochs, ascent_steps)
        return _search_lanes(
            problems, starts, weights, solver, from_ochs, infeasible_rank, rescore, size, progress, skip_forces_infeasible,
            finalists, prune,
        )
    certified_rows, solved_rows = np.flatnonzero(certified), np.flatnonzero(~certified)
    index = jnp.asarray(certified_rows)
    parts = [_certified_best(_gather(problems, index), keys[index], weights, restarts)]
    if solved_rows.size:
        index = jnp.asarray(solved_rows)
        subset, subset_keys = _gather(problems, index), keys[index]
        starts = _batch_starts(subset, subset_keys, restarts, from_ochs)
        if ascent_steps > 0:
            starts = _ascended_lanes(subset, starts, from_ochs, ascent_steps)
        # None of these is certified: nothing for the lanes to skip.
        parts.append(
            _search_lanes(
                subset, starts, weights, solver, from_ochs, infeasible_rank, rescore, size, progress, False, finalists, prune
            )
        )
    return _in_batch_order(parts, [certified_rows, solved_rows][: len(parts)])


@functools.partial(jax.jit, static_argnames="restarts")
def _certified_best(problems: ActionProblem, keys: Array, weights: Weights, restarts: int) -> Solution:
    """What :func:`search_batch` returns for problems certified infeasible
    (:func:`optimize.goal.forces_infeasible`): the OCHS start, with OCHS's own force
    command, scored exactly (status ``forces_infeasible``).

    Why: such a problem's solves are skipped (no action can have every score
    positive), so its candidates are its starts. Ranking the screened random frames
    with them cost most of a certified problem's time (their screening, their
    scoring, two finalists scored exactly); on the planar benchmark (weight on
    ``S_crash``) splitting them off moved no returned ``S_crash`` or ``S_slide`` by
    more than 1.2e-11 (docs/optimize.md, "Certified infeasible forces"). With other
    weights a random frame could rank higher; :func:`search` (one problem) still
    ranks them all."""

    def one(problem: ActionProblem, key: Array) -> Solution:
        # The key initial_params gives the OCHS start, so its frame is the one the full batch starts from.
        start = _ochs_start(problem, jax.random.split(key, restarts)[0], lazy=False, margin=False)
        return finish(start, problem, weights, jnp.zeros((), jnp.int32), jnp.zeros((), bool))

    return jax.vmap(one)(problems, keys)


def _in_batch_order(parts: list, rows: list[np.ndarray]) -> Any:
    """``parts`` (results of the batch's ``rows``, one array of rows each) as one
    result in the batch's order."""
    order = np.argsort(np.concatenate(rows))  # where each problem of the batch lies in the concatenation
    return _gather(_concatenated(parts), jnp.asarray(order))


@jax.jit
def _concatenated(parts: list) -> Any:
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *parts)


def _search_chunks(
    problems: ActionProblem,
    keys: Array,
    weights: Weights,
    restarts: int,
    solver: Solver,
    from_ochs: bool,
    infeasible_rank: str,
    rescore: bool,
    ascent_steps: int,
    size: int,
    progress: bool,
    mesh: Any,
    skip_forces_infeasible: bool = True,
    finalists: int = FINALISTS,
    prune: float | None = PRUNE,
) -> Solution:
    """The ``"chunks"`` schedule of :func:`search_batch` (first round only)."""
    count = int(jax.tree.leaves(problems)[0].shape[0])
    chunks = range(0, count, size)
    if progress:
        from tqdm import tqdm

        chunks = tqdm(chunks, file=sys.stderr, desc="optimize", unit="chunk")
    outputs = []
    for start in chunks:
        index = np.minimum(np.arange(start, start + size), count - 1)
        chunk = _gather(problems, jnp.asarray(index))
        if mesh is None:
            result = _search_chunk(
                chunk, keys[index], weights, restarts, solver, from_ochs, infeasible_rank, rescore, ascent_steps,
                skip_forces_infeasible, finalists, prune,
            )
        else:
            one = _search_one(
                restarts, weights, solver, from_ochs, infeasible_rank, rescore, ascent_steps, skip_forces_infeasible, finalists, prune
            )
            result = sharded_map(one, chunk, keys[index], mesh=mesh)
        take = min(size, count - start)
        outputs.append(jax.tree.map(lambda x: x[:take], result))
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *outputs)
