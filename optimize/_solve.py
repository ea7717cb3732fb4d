"""The action solver: an optax loop over :class:`ActionParams`, one jitted call per solve.

Optax style: :func:`make_solver` closes over the hyperparameters and returns a
:class:`Solver` of pure ``init(params, problem, weights) -> SolveState`` and
``step(state, problem, weights) -> SolveState``; :func:`solve` runs ``step`` in a
``jax.lax.while_loop``. Shapes never change between steps, so a step compiles once.

Two phases in one loop:

0. *feasibility*: minimize :func:`feasibility_penalty` until every barrier argument is
   positive (every step is accepted);
1. *barrier*: minimize ``-J`` (:mod:`optimize._objective`). A step that would make a
   score non-positive (or anything non-finite) is rejected and the step scale halved,
   so scores stay positive along the path once positive.

The optimizer state is re-initialized when the phase changes (L-BFGS memory belongs
to one function). Gradients are sanitized (non-finite entries set to 0) before they
reach the optimizer, so no NaN ever enters its state.

Methods: ``"lbfgs"`` (``optax.lbfgs``, with its zoom line search or, with
``linesearch_steps=0`` as in :func:`default_solver`, whole steps kept only if they
lower the loss) and ``"adam"`` (``optax.adam`` with a cosine-decayed learning rate);
docs/optimize.md compares them. jaxopt is not used.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, Int

from jaxscore._scores import scores as exact_scores
from jaxscore._types import Action, Scores

from ._frames import ActionParams, params_to_action
from ._objective import (
    ScoreTerms,
    Weights,
    crash_from_angles,
    feasibility_penalty,
    feasible,
    objective_from_terms,
    score_terms,
    terms_at,
)
from .goal import ActionProblem, forces_infeasible, goal_inclusion, rank_tolerance


class RESULTS:
    """Status codes of :func:`solve` (lineax style); ``MESSAGES[code]`` explains each."""

    successful = 0
    """All scores positive, goal realized, converged."""
    max_steps_reached = 1
    """All scores positive and goal realized, but not converged within ``max_steps``."""
    scores_negative = 2
    """No action with every score positive was found; the best one is returned and
    :attr:`Solution.negative` names the scores that stay non-positive."""
    goal_infeasible = 3
    """``G v = b_G`` contradicts ``N v = 0``: no motion satisfies both."""
    goal_unrealizable = 4
    """The goal is consistent, but no actuated velocity command can realize it."""
    forces_infeasible = 5
    """No action has every score positive, provably: no force command, for any
    velocity command, keeps every active contact's normal force above ``n_min`` and
    every sticking contact inside its friction cone
    (:func:`optimize.goal.forces_infeasible`). The desired contact modes cannot all be
    kept; the best action is returned and :attr:`Solution.negative` names its
    non-positive scores."""


def all_positive_status(status: Array) -> Array:
    """Whether ``status`` says every score is positive and the goal realized
    (``successful`` or ``max_steps_reached``)."""
    return (status == RESULTS.successful) | (status == RESULTS.max_steps_reached)


MESSAGES = {
    RESULTS.successful: "successful",
    RESULTS.max_steps_reached: "max_steps_reached: scores positive and goal realized, not converged",
    RESULTS.scores_negative: "scores_negative: no action with every score positive was found",
    RESULTS.goal_infeasible: "goal_infeasible: G v = b_G contradicts the contact constraints N v = 0",
    RESULTS.goal_unrealizable: "goal_unrealizable: no velocity command on the actuated coordinates realizes the goal",
    RESULTS.forces_infeasible: (
        "forces_infeasible: no action keeps every contact engaged (normal force above the minimum) "
        "and every sticking contact inside its friction cone"
    ),
}

# Loss of points the barrier phase never accepts (finite, so line searches can compare).
_REJECTED_LOSS = 1e30


class SolveState(NamedTuple):
    """Loop state (a pytree of arrays; fixed shapes)."""

    params: ActionParams
    opt_state: Any
    """optax's state over :func:`_free`'s ``(v, force)`` (``base`` is constant)."""
    step: Int[Array, ""]
    phase: Int[Array, ""]
    """0 feasibility, 1 barrier."""
    value: Float[Array, ""]
    """Loss (of the current phase) at ``params``."""
    grad: ActionParams
    """Its gradient (sanitized), so a step evaluates the loss once, at its candidate."""
    velocity_ok: Bool[Array, ""]
    """The velocity scores (crash, slide) are positive at ``params``."""
    refresh: Bool[Array, ""]
    """The phase just changed: the next step only re-evaluates ``value`` and ``grad``."""
    scale: Float[Array, ""]
    """Step multiplier, halved on each rejected step."""
    stall: Int[Array, ""]
    """Consecutive steps with relative loss change below ``rtol``."""
    anchor: Float[Array, ""]
    """Feasibility penalty at the start of the current ``feasibility_window``."""
    best_params: ActionParams
    best_phase: Int[Array, ""]
    best_value: Float[Array, ""]
    done: Bool[Array, ""]


class Solver(NamedTuple):
    """A pure ``(init, step)`` pair with its hyperparameters closed over (optax style)."""

    init: Callable[[ActionParams, ActionProblem, Weights], SolveState]
    step: Callable[[SolveState, ActionProblem, Weights], SolveState]
    max_steps: int
    optimizer: optax.GradientTransformationExtraArgs
    """The optax transformation ``step`` applies to the free coordinates ``(v, force)`` of :func:`_free`
    (``SolveState.opt_state`` is its state)."""


class Solution(NamedTuple):
    """Result of :func:`solve` (a pytree; vmap stacks every field)."""

    action: Action
    """The best action found."""
    params: ActionParams
    """Its parameters."""
    scores: Scores
    """Exact scores of ``action`` (:func:`jaxscore.scores`)."""
    objective: Float[Array, ""]
    """``J`` at ``action`` (``-inf`` when some score is non-positive)."""
    status: Int[Array, ""]
    """A :class:`RESULTS` code."""
    negative: Bool[Array, " k"]
    """Barrier arguments still non-positive: ``[crash, engage - n_min (l), stick (l), slide (l)]``
    (:func:`negative_groups` splits it)."""
    goal_included: Bool[Array, ""]
    """Goal inclusion holds for ``action`` (rank test and residual)."""
    goal_rank_gap: Int[Array, ""]
    """``rank([N; C; G]) - rank([N; C])``."""
    goal_residual: Float[Array, ""]
    """Relative residual of the goal at the commanded motion."""
    at_force_limit: Bool[Array, " n_af"]
    """Force directions whose command sits at the budget (within 0.1%)."""
    at_min_normal_force: Bool[Array, " l"]
    """Contacts whose normal force sits at ``min_normal_force`` (within 0.1% of the force scale)."""
    steps: Int[Array, ""]
    converged: Bool[Array, ""]


def _barrier_loss(terms: ScoreTerms, weights: Weights) -> Array:
    """``-J`` where feasible, the finite rejection sentinel elsewhere."""
    return jnp.where(feasible(terms), -objective_from_terms(terms, weights), _REJECTED_LOSS)


def _phase_loss(terms: ScoreTerms, weights: Weights, phase: Array) -> Array:
    return jnp.where(phase == 1, _barrier_loss(terms, weights), feasibility_penalty(terms))


def _velocity_ok(terms: ScoreTerms) -> Array:
    """Whether the velocity scores (crash, slide) are positive (force scores ignored)."""
    n_l = terms.engage.shape[0]
    args = jnp.concatenate([terms.barrier_args[:1], terms.barrier_args[1 + 2 * n_l :]])
    mask = jnp.concatenate([terms.barrier_mask[:1], terms.barrier_mask[1 + 2 * n_l :]])
    return jnp.all(jnp.where(mask, args > 0, True))


def _optax_promotion() -> Any:
    # optax.lbfgs mixes int32 counters with int64/float arrays, which fails under
    # jax_numpy_dtype_promotion='strict'; its internals get standard promotion.
    return jax.numpy_dtype_promotion("standard")


def _strong(tree: Any) -> Any:
    # optax's L-BFGS init has weakly typed scalars that its update returns strongly
    # typed; fixing them here keeps the loop state's types (and jitted steps) stable.
    return jax.tree.map(lambda x: jax.lax.convert_element_type(x, jnp.asarray(x).dtype), tree)


def _finite(tree: Any) -> Any:
    return jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), tree)


def _select(condition: Array, on_true: Any, on_false: Any) -> Any:
    return jax.tree.map(lambda a, b: jnp.where(condition, a, b), on_true, on_false)


def _free(params: ActionParams) -> tuple[Array, Array]:
    """The coordinates the optimizer moves: ``skew``'s strict upper triangle and ``force``.

    ``base``, the chart's constant centre, stays out (its gradient is zero). Of
    ``skew`` = ``X`` only ``A = X - X^T`` reaches the action (:func:`optimize._frames.frame`),
    so the optimizer moves ``v_ij = (X_ij - X_ji) / sqrt(2)``, ``i < j``, and
    :func:`_with_free` rebuilds the antisymmetric ``X = (V - V^T) / sqrt(2)``, which
    keeps ``A``. That map is an isometry from antisymmetric ``X`` onto ``v``, and the
    loss's gradient in ``X`` is antisymmetric, so the same formula maps gradients, and
    L-BFGS's iterates are those it took over all of ``X`` (which stays antisymmetric
    from 0), with half the memory: its inner products are most of a lane's step
    (docs/benchmark_log.md, "L-BFGS on the strict upper triangle").
    """
    rows, cols = np.triu_indices(params.skew.shape[-1], 1)
    return (params.skew[rows, cols] - params.skew[cols, rows]) / np.sqrt(2.0), params.force


def _with_free(params: ActionParams, free: tuple[Array, Array]) -> ActionParams:
    """``params`` with the coordinates of :func:`_free` replaced by ``free``."""
    n = params.skew.shape[-1]
    rows, cols = np.triu_indices(n, 1)
    upper = jnp.zeros((n, n), free[0].dtype).at[rows, cols].set(free[0])
    return params._replace(skew=(upper - upper.T) / np.sqrt(2.0), force=free[1])


@functools.lru_cache(maxsize=None)
def make_solver(
    method: str = "lbfgs",
    max_steps: int = 100,
    learning_rate: float = 0.05,
    rtol: float = 1e-8,
    patience: int = 5,
    memory_size: int = 10,
    linesearch_steps: int = 20,
    feasibility_steps: int | None = None,
    feasibility_rtol: float = 0.0,
    frozen_feasibility_rtol: float = 0.0,
    feasibility_window: int = 10,
) -> Solver:
    """A :class:`Solver`.

    Args:
      method: ``"lbfgs"`` or ``"adam"``.
      max_steps: step budget of one solve (static).
      learning_rate: Adam's peak learning rate (cosine-decayed over ``max_steps``);
        L-BFGS picks its own steps by line search.
      rtol: converged after ``patience`` consecutive accepted barrier-phase steps whose
        loss changes by less than ``rtol * (1 + |loss|)``.
      patience: see ``rtol``.
      memory_size: L-BFGS memory.
      linesearch_steps: most loss evaluations of one L-BFGS zoom line search. Under
        ``vmap`` every lane waits for the slowest search, so this caps a step's cost.
        ``0``: no line search; the L-BFGS step is taken whole and accepted only if it
        lowers the loss, else retried at half the scale on the next step (a
        backtracking search spread over steps, one evaluation each).
      feasibility_steps: a solve still in the feasibility phase after this many
        steps stops there (status ``scores_negative``, or ``forces_infeasible``); ``None``: ``max_steps``.
        Starts that reach every score positive do so early (on the benchmark's
        problems, within 40 steps for all but a few in a thousand), while the others
        would spend every remaining step on a penalty that no longer reaches zero.
      feasibility_rtol: a solve in the feasibility phase also stops when its penalty
        fell by less than this fraction over the last ``feasibility_window`` steps
        (``0``: only when it did not fall at all, every step of the window rejected),
        from the second window on.
      frozen_feasibility_rtol: the same bar while the velocity command is frozen
        (velocity scores positive: only the forces move, as from an OCHS start).
      feasibility_window: see ``feasibility_rtol``.

    Equal arguments give the same (cached) :class:`Solver`, so jitted functions that
    take it as a static argument compile once.
    """
    feasibility_steps = max_steps if feasibility_steps is None else feasibility_steps
    for name, value, least in (
        ("max_steps", max_steps, 0), ("feasibility_steps", feasibility_steps, 0), ("linesearch_steps", linesearch_steps, 0), ("memory_size", memory_size, 1), ("patience", patience, 1),
        ("feasibility_window", feasibility_window, 1),
    ):
        if int(value) != value or value < least:
            raise ValueError(f"{name}: expected an integer >= {least}, got {value!r}")
    if not learning_rate > 0:
        raise ValueError(f"learning_rate: expected a positive number, got {learning_rate!r}")
    monotone = method == "lbfgs" and linesearch_steps == 0
    if monotone:
        optimizer = optax.lbfgs(learning_rate=1.0, memory_size=memory_size, linesearch=None)
    elif method == "lbfgs":
        linesearch = optax.scale_by_zoom_linesearch(max_linesearch_steps=linesearch_steps, initial_guess_strategy="one")
        optimizer = optax.lbfgs(memory_size=memory_size, linesearch=linesearch)
    elif method == "adam":
        schedule = optax.cosine_decay_schedule(learning_rate, max(max_steps, 1), alpha=1e-3)
        optimizer = optax.with_extra_args_support(optax.adam(schedule))
    else:
        raise ValueError(f"method: expected 'lbfgs' or 'adam', got {method!r}")

    def loss(params: ActionParams, problem: ActionProblem, weights: Weights, phase: Array) -> Array:
        return _phase_loss(terms_at(params, problem, weights), weights, phase)

    def evaluate(params: ActionParams, problem: ActionProblem, weights: Weights, phase: Array) -> tuple[Array, Any]:
        terms = terms_at(params, problem, weights)
        # barrier_loss is returned too: the value the barrier phase starts from on entry.
        value = _phase_loss(terms, weights, phase)
        return value, (feasible(terms), _velocity_ok(terms), _barrier_loss(terms, weights))

    value_and_grad = jax.value_and_grad(evaluate, has_aux=True)

    def init(params: ActionParams, problem: ActionProblem, weights: Weights) -> SolveState:
        zero = jnp.zeros((), jnp.int32)
        # The phase needs only the forward scores; the one gradient is then the phase's.
        phase = feasible(terms_at(params, problem, weights)).astype(jnp.int32)
        (value, (_, velocity_ok, _)), grad = value_and_grad(params, problem, weights, phase)
        with _optax_promotion():
            opt_state = _strong(optimizer.init(_free(params)))
        return SolveState(
            params=params,
            opt_state=opt_state,
            step=zero,
            phase=phase,
            value=value,
            grad=_finite(grad)._replace(base=jnp.zeros_like(params.base)),
            velocity_ok=velocity_ok,
            refresh=jnp.zeros((), bool),
            scale=jnp.ones((), value.dtype),
            stall=zero,
            anchor=value,
            best_params=params,
            best_phase=phase,
            best_value=value,
            done=jnp.zeros((), bool),
        )

    def step(state: SolveState, problem: ActionProblem, weights: Weights) -> SolveState:
        phase = state.phase

        def value_fn(free: tuple[Array, Array]) -> Array:
            return loss(_with_free(state.params, free), problem, weights, phase)

        # Feasibility phase with the velocity scores (crash, slide) already positive:
        # fix the forces first and keep the velocity command (e.g. an OCHS start).
        freeze = (phase == 0) & state.velocity_ok
        grad = state.grad._replace(skew=jnp.where(freeze, 0.0, state.grad.skew))
        free_grad = _free(grad)
        with _optax_promotion():
            updates, opt_state = optimizer.update(
                free_grad, state.opt_state, _free(state.params), value=state.value, grad=free_grad, value_fn=value_fn
            )
        # A refresh step (right after entering the barrier phase) only re-evaluates the
        # loss and gradient of the new phase at the current point.
        updates = jax.tree.map(lambda u: jnp.where(state.refresh, 0.0, state.scale * u), _finite(updates))
        opt_state = _select(state.refresh, state.opt_state, opt_state)
        candidate = _with_free(state.params, optax.apply_updates(_free(state.params), updates))

        # The one loss evaluation of the step (an L-BFGS line search adds its own).
        (candidate_value, (now_feasible, velocity_ok, barrier_loss)), candidate_grad = value_and_grad(
            candidate, problem, weights, phase
        )
        candidate_grad = _finite(candidate_grad)._replace(base=jnp.zeros_like(state.params.base))
        accept = jnp.isfinite(candidate_value) & ((phase == 0) | now_feasible)
        if monotone:  # no line search: only descent steps (a refresh step moves nothing)
            accept = accept & ((candidate_value <= state.value) | state.refresh)
        params = _select(accept, candidate, state.params)
        opt_state = _select(accept, opt_state, state.opt_state)
        scale = jnp.where(accept, jnp.minimum(1.0, 2.0 * state.scale), 0.5 * state.scale)

        change = jnp.abs(candidate_value - state.value)
        small = accept & (phase == 1) & ~state.refresh & (change <= rtol * (1.0 + jnp.abs(state.value)))
        stall = jnp.where(small, state.stall + 1, jnp.where(accept, 0, state.stall))

        enter = (phase == 0) & accept & now_feasible
        new_phase = jnp.where(enter, 1, phase)
        value = jnp.where(accept, candidate_value, state.value)
        value = jnp.where(enter, barrier_loss, value)
        with _optax_promotion():
            fresh = optimizer.init(_free(params))
        opt_state = _select(enter, fresh, opt_state)

        better = (new_phase > state.best_phase) | ((new_phase == state.best_phase) & (value < state.best_value))
        better = better & accept
        # Feasibility phase: stop after its step budget, or when the penalty stalls
        # (fell by less than feasibility_rtol over a window, from the second window
        # on). While the velocity command is frozen the bar is frozen_feasibility_rtol:
        # fixing the forces of a start whose velocity scores are positive (an OCHS
        # start) can be slow but is worth finishing, as it keeps that start's S_crash.
        boundary = (state.step + 1) % feasibility_window == 0
        window_end = boundary & (state.step + 1 > feasibility_window)
        bar = jnp.where(freeze, frozen_feasibility_rtol, feasibility_rtol)
        stalled = window_end & (state.anchor - value <= bar * state.anchor)
        hopeless = (new_phase == 0) & ((state.step + 1 >= feasibility_steps) | stalled)
        done = (stall >= patience) | (scale < 1e-8) | hopeless
        return SolveState(
            params=params,
            opt_state=opt_state,
            step=state.step + 1,
            phase=new_phase,
            value=value,
            grad=_select(accept, candidate_grad, state.grad),
            velocity_ok=jnp.where(accept, velocity_ok, state.velocity_ok),
            refresh=enter,
            scale=scale,
            stall=jnp.where(enter, 0, stall),
            anchor=jnp.where(boundary, value, state.anchor),
            best_params=_select(better, params, state.best_params),
            best_phase=jnp.where(better, new_phase, state.best_phase),
            best_value=jnp.where(better, value, state.best_value),
            done=done & ~enter,
        )

    return Solver(init=init, step=step, max_steps=int(max_steps), optimizer=optimizer)


# The default stopping rules (docs/optimize.md, "Stopping"): a feasibility phase
# that fell by less than 0.1 % over 10 steps stops (1e-5 while only its forces
# move), and so does one still infeasible after 40 steps; the barrier phase has
# converged when the loss changes by less than 1e-6 (relative) over 5 steps.
_DEFAULT_STOPPING = dict(
    linesearch_steps=0, rtol=1e-6, feasibility_steps=40, feasibility_rtol=1e-3, frozen_feasibility_rtol=1e-5, feasibility_window=10
)


def default_solver() -> Solver:
    """The solver :func:`solve` uses when none is given: L-BFGS, 100 steps, no line search.

    ``make_solver("lbfgs", 100, linesearch_steps=0, rtol=1e-6, feasibility_steps=40,
    feasibility_rtol=1e-3, frozen_feasibility_rtol=1e-5)``.
    A whole L-BFGS step is accepted only if it lowers the loss, else retried at half
    the scale on the next step: one ``value_and_grad`` per step. Under ``vmap`` a zoom
    line search costs every lane what the slowest lane's costs; without it a step
    costs one evaluation. A start whose feasibility penalty stalls (less than 0.1 %
    lower over 10 steps; 1e-5 while only its forces move), or is still infeasible
    after 40 steps, stops there, and the barrier phase stops at a relative change of
    1e-6: on the benchmark's problems these stop most solves within 40 steps, which
    :func:`optimize.search_batch`'s lane schedule turns into time (docs/optimize.md).
    """
    return make_solver("lbfgs", max_steps=100, **_DEFAULT_STOPPING)


def fast_solver() -> Solver:
    """A cheaper option: :func:`default_solver` with 40 steps.

    Fewer problems reach every score positive within 40 steps and fewer solves
    converge (docs/benchmark_log.md, "Earlier runs", the solver settings' tables).
    """
    return make_solver("lbfgs", max_steps=40, **_DEFAULT_STOPPING)


def _raise_if_failed(status: np.ndarray) -> None:
    codes = np.atleast_1d(np.asarray(status))
    failed = [int(c) for c in codes if int(c) not in (RESULTS.successful, RESULTS.max_steps_reached)]
    if failed:
        raise RuntimeError(f"optimize.solve failed: {MESSAGES[failed[0]]}")


class NegativeGroups(NamedTuple):
    """:attr:`Solution.negative` split by score (the layout :func:`finish` writes)."""

    crash: Bool[Array, "..."]
    engage: Bool[Array, "... l"]
    stick: Bool[Array, "... l"]
    slide: Bool[Array, "... l"]


def negative_groups(negative: Bool[Array, "... k"], contacts: int) -> NegativeGroups:
    """Split ``negative`` (``[crash, engage - n_min (l), stick (l), slide (l)]``, leading
    axes kept) into its four groups; ``contacts`` is ``l``."""
    return NegativeGroups(
        crash=negative[..., 0],
        engage=negative[..., 1 : 1 + contacts],
        stick=negative[..., 1 + contacts : 1 + 2 * contacts],
        slide=negative[..., 1 + 2 * contacts :],
    )


def finish(params: ActionParams, problem: ActionProblem, weights: Weights, steps: Array, converged: Array) -> Solution:
    """Exact scores (:func:`jaxscore.scores`), goal check, active constraints and status of ``params``."""
    action = params_to_action(params, problem)
    terms = score_terms(action, problem, jnp.asarray(weights.temperature))  # terms_at, the chart built once
    exact = exact_scores(problem.system, action)
    goal = goal_inclusion(problem.system, action, problem.goal_matrix, problem.goal_rhs)
    return _solution(params, action, terms, exact, goal, problem, weights, steps, converged)


def quick_finish(params: ActionParams, problem: ActionProblem, weights: Weights, steps: Array, converged: Array) -> Solution:
    """:func:`finish` from the objective's own scores: for ranking candidates only.

    The engaging, sticking and sliding scores are the objective's
    (:func:`optimize._objective.score_terms`: the problem's precomputed force solve
    and ``N^+``), ``S_crash`` is :func:`optimize._objective.crash_from_angles`, and
    the goal counts as realized (the chart realizes it by construction). They equal
    the core's up to rounding wherever an equilibrium exists and ``S_crash > 0``, at
    about a fifth of :func:`finish`'s cost, most of which is the core's least-norm
    force solve (an SVD of the whole force system) and the goal's rank tests. The
    search ranks its candidates by these and then calls :func:`finish` on the best
    few (``finalists``, :func:`optimize.search.best_of`), so every returned action's
    scores and status are the core's.
    """
    action = params_to_action(params, problem)
    terms = score_terms(action, problem, jnp.asarray(weights.temperature))
    dtype = terms.engage.dtype
    quick = Scores(
        crash=crash_from_angles(action.C, problem.natural_projector).astype(dtype),
        engage=terms.engage,
        stick=terms.stick,
        slide=terms.slide,
        engage_mask=terms.engage_mask,
        stick_mask=terms.stick_mask,
        slide_mask=terms.slide_mask,
    )
    goal = (jnp.ones((), bool), jnp.zeros((), jnp.int32), jnp.zeros((), dtype))
    return _solution(params, action, terms, quick, goal, problem, weights, steps, converged)


def _solution(
    params: ActionParams,
    action: Action,
    terms: ScoreTerms,
    exact: Scores,
    goal: tuple[Array, Array, Array],
    problem: ActionProblem,
    weights: Weights,
    steps: Array,
    converged: Array,
) -> Solution:
    """The :class:`Solution` of ``params`` from its scores ``exact`` and goal check ``goal``."""
    system = problem.system
    # The status follows the reported exact scores: the surrogate crash is a lower
    # bound, and the objective's force solve may differ from the core's by rounding
    # (a score of 0 can come out +1e-17 in one and -1e-17 in the other).
    args = jnp.concatenate([exact.crash[None], exact.engage - problem.min_normal_force, exact.stick, exact.slide])
    negative = terms.barrier_mask & (args <= 0)
    all_positive = ~jnp.any(negative)
    included, rank_gap, residual = goal
    dtype = args.dtype
    goal_bad = problem.goal_residual > rank_tolerance(dtype)
    status = jnp.where(converged, RESULTS.successful, RESULTS.max_steps_reached)
    status = jnp.where(all_positive & included, status, RESULTS.scores_negative)
    # Not all positive, and provably none can be: say why (the certificate is the
    # problem's, optimize.goal.forces_infeasible).
    status = jnp.where((status == RESULTS.scores_negative) & forces_infeasible(problem), RESULTS.forces_infeasible, status)
    status = jnp.where(problem.goal_realizable, status, RESULTS.goal_unrealizable)
    status = jnp.where(goal_bad, RESULTS.goal_infeasible, status).astype(jnp.int32)
    limit = problem.force_limit
    at_limit = jnp.isfinite(limit) & (jnp.abs(action.b_D) >= 0.999 * jnp.where(jnp.isfinite(limit), limit, 1.0))
    at_min = system.active & (exact.engage - problem.min_normal_force <= 1e-3 * terms.force_scale)
    value = jnp.where(all_positive, objective_from_terms(terms, weights), -jnp.inf)
    return Solution(
        action=action,
        params=params,
        scores=exact,
        objective=value,
        status=status,
        negative=negative,
        goal_included=included,
        goal_rank_gap=rank_gap,
        goal_residual=residual,
        at_force_limit=at_limit,
        at_min_normal_force=at_min,
        steps=steps,
        converged=converged,
    )


def run_stage(solver: Solver, problem: ActionProblem, params: ActionParams, weights: Weights) -> SolveState:
    """``solver.step`` in a ``jax.lax.while_loop`` from ``params`` until done or ``max_steps``."""

    def cond(state: SolveState) -> Array:
        return (state.step < solver.max_steps) & ~state.done

    def body(state: SolveState) -> SolveState:
        return solver.step(state, problem, weights)

    return jax.lax.while_loop(cond, body, solver.init(params, problem, weights))


PRUNE = 0.1
"""The search's default ``prune`` (:func:`behind_best`): a restart whose loss is more
than a tenth (of ``1 + |best|``) behind the best restart's is stopped. On the
benchmark's problems the results did not move between 0.1 and 0.01 (docs/optimize.md,
"Pruned restarts"); the larger stops fewer."""

PRUNE_EVERY = 5
"""Steps between pruning decisions (:func:`race_stage`; the lane pool's segment)."""


def behind_best(values: Any, best: Any, prune: float) -> Any:
    """Which feasible solves are clearly behind the best one (numpy or jax arrays).

    ``values``: each solve's best barrier-phase loss (``inf`` while infeasible);
    ``best``: the lowest such loss among the same problem's solves. Behind means
    worse by more than ``prune * (1 + |best|)``; the best solve itself never is, so
    a problem keeps a feasible solve once it has one.
    """
    return (values < float("inf")) & (values > best + prune * (1.0 + abs(best)))


def _finished(states: SolveState, solver: Solver) -> Array:
    """Whether each solve of ``states`` has stopped (converged, stalled or out of steps)."""
    return states.done | (states.step >= solver.max_steps)


def _feasible_values(states: SolveState) -> Array:
    """The best barrier-phase loss of each solve, ``inf`` where still infeasible: what
    :func:`behind_best` compares (here and in the lane pool, ``optimize._lanes``)."""
    return jnp.where(states.best_phase == 1, states.best_value, jnp.inf)


def race_stage(solver: Solver, problem: ActionProblem, starts: ActionParams, weights: Weights, prune: float) -> SolveState:
    """:func:`run_stage` of every start (leaves stacked on axis 0), in one loop that
    stops the solves clearly behind (:func:`behind_best`) every :data:`PRUNE_EVERY`
    steps.

    With every score positive, restarts mostly climb different local optima, and a
    solve far below another one's loss seldom overtakes it; stopping it lets the loop
    end when the leaders converge instead of when the slowest does. A stopped solve
    keeps its best point and is reported as not converged (``done`` false). Apart
    from that, each solve takes the steps :func:`run_stage` gives it.
    """
    states = jax.vmap(lambda start: solver.init(start, problem, weights))(starts)
    finished = functools.partial(_finished, solver=solver)
    pruned = jnp.zeros(states.done.shape, bool)

    def cond(carry: tuple[SolveState, Array, Array]) -> Array:
        return jnp.any(~finished(carry[0]))

    def body(carry: tuple[SolveState, Array, Array]) -> tuple[SolveState, Array, Array]:
        current, pruned, count = carry
        running = ~finished(current)
        stepped = jax.vmap(lambda st: solver.step(st, problem, weights))(current)
        current = jax.vmap(_select)(running, stepped, current)
        count = count + 1
        values = _feasible_values(current)
        stop = (count % PRUNE_EVERY == 0) & ~finished(current) & behind_best(values, jnp.min(values), prune)
        return current._replace(done=current.done | stop), pruned | stop, count

    states, pruned, _ = jax.lax.while_loop(cond, body, (states, pruned, jnp.zeros((), jnp.int32)))
    return states._replace(done=states.done & ~pruned)


def solution_of(state: SolveState, problem: ActionProblem, weights: Weights, quick: bool = False) -> Solution:
    """The :class:`Solution` of a final loop state: :func:`finish` of its best point
    (:func:`quick_finish` with ``quick``, static: a candidate for the search's ranking)."""
    converged = state.done & (state.best_phase == 1)
    return (quick_finish if quick else finish)(state.best_params, problem, weights, state.step, converged)


def solve(
    problem: ActionProblem,
    init_params: ActionParams,
    weights: Weights = Weights(),
    solver: Solver | None = None,
    throw: bool = False,
) -> Solution:
    """Maximize the objective from ``init_params``: one pure, jittable, vmappable call.

    Args:
      problem: the action problem (:func:`optimize.goal.make_problem`).
      init_params: start (:func:`optimize._frames.random_params` or
        :func:`optimize._frames.params_from_action`).
      weights: objective weights.
      solver: a :func:`make_solver` result (default :func:`default_solver`).
      throw: raise (at run time, also under ``jit``) when the status is a failure
        (not ``successful`` or ``max_steps_reached``).

    Returns:
      A :class:`Solution` with the best action found and its exact scores.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> from optimize.goal import make_problem
      >>> from optimize._frames import random_params
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]), force_limit=50.0)
      >>> solution = solve(problem, random_params(problem, jax.random.key(0), jnp.array([10.0])))
      >>> int(solution.status) == RESULTS.successful, bool(solution.goal_included)
      (True, True)
    """
    solver = default_solver() if solver is None else solver
    solution = solution_of(run_stage(solver, problem, init_params, weights), problem, weights)
    if throw:
        jax.debug.callback(_raise_if_failed, solution.status)
    return solution
