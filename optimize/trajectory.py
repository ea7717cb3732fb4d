"""Joint refinement of the HFVC actions of a trajectory (issue #6, paper Sec. VI).

A *trajectory* is ``T`` action problems (:class:`optimize.goal.ActionProblem`, one
per time step: a contact system with its desired modes and its goal), leaves stacked
on axis 0. :func:`make_trajectory` builds one from lists or arrays and pads
contacts so steps with different contact counts share one shape.

Objective (to maximize) over the stacked chart parameters ``p_1..p_T``::

    J_traj = sum_t J_t(p_t) - w_smooth sum_t |P_C(t+1) - P_C(t)|_F^2
                            - w_force  sum_t |D(t+1)^T b_D(t+1) - D(t)^T b_D(t)|^2

``J_t`` is the action optimizer's objective (:func:`optimize._objective.objective`:
weighted scores, crash surrogate, log barriers). ``P_C = C^T C`` is the orthogonal
projector onto the velocity-controlled directions (``C`` has orthonormal rows in
the chart); since ``D`` spans the actuated complement of ``C``, ``P_D = P_a - P_C``
and the same distance measures the force-controlled directions.
``|P_A - P_B|_F^2 = 2 sum_i sin^2(theta_i)`` over the principal angles ``theta_i``
between the subspaces (equal dimensions), so it is the chordal distance, smooth in
``C`` (no eigenvectors, no arccos). The second term keeps the commanded actuator
force vector from jumping.

Bounded force barriers. The per-step log barrier ``-log(s)`` on the force scores
(``S_engage - n_min``, ``S_stick``) rewards ``s -> inf`` without bound, and near
jamming configurations the least-norm contact forces of an exact equilibrium grow
without bound as the action approaches a singular one (we saw 1e10 N on the block).
Here those arguments enter the barrier as ``s c / (s + c)`` (``c`` =
:attr:`TrajectoryWeights.force_saturation`): the same sign (feasibility unchanged),
``~ s`` for ``s << c``, bounded by ``c``. This is the only difference from
:func:`optimize._objective.objective`.

A step is *feasible* when every barrier argument is positive and its force
equalities hold (least-norm residual below ``1e-6 (1 + |F| + |b_D|)``): the residual
check keeps the loop out of ill-conditioned actions where the least-squares
"forces" of an equilibrium that does not exist grow without bound.

:func:`refine_actions` maximizes ``J_traj`` with ``optax.lbfgs`` in one jitted
``jax.lax.while_loop`` over all steps at once, starting from given parameters
(normally the per-step optima of :func:`solve_steps`), after a first pass of the
same loop on each step alone (``jax.vmap``) that polishes the warm start on this
objective (module docstring of :func:`refine_actions`). Steps that are infeasible at
the start are *frozen* (kept as given, their ``J_t`` left out, flagged in the
result): the barrier objective has no finite value there. Every accepted iteration
keeps all other steps feasible and lowers the loss, and the result is the start
whenever the exact objective (exact ``S_crash``) did not improve, so refinement never
lowers :func:`exact_objective`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, Int

from jaxscore._scores import crash_score
from jaxscore._types import Action, ContactSystem

from ._frames import ActionParams, params_from_action, params_to_action
from ._objective import ScoreTerms, Weights, feasible, objective_from_terms, score_terms
from ._solve import Solution, Solver, finish, make_solver, solve
from ._trajectory_terms import saturate_force_barriers, smooth_terms
from .goal import ActionProblem, make_problem

# Relative force-equality residual above which a step counts as infeasible.
RESIDUAL_TOLERANCE = 1e-6
# Loss of points the loop never accepts (finite, so line searches can compare).
_REJECTED_LOSS = 1e30


class TrajectoryWeights(NamedTuple):
    """Weights of the trajectory objective (a pytree of scalars; may be traced)."""

    step: Weights = Weights()
    """Per-step objective weights (:class:`optimize._objective.Weights`)."""
    smoothness: float = 1.0
    """``w_smooth`` on ``sum_t |P_C(t+1) - P_C(t)|_F^2``."""
    force_smoothness: float = 0.0
    """``w_force`` on ``sum_t |D(t+1)^T b_D(t+1) - D(t)^T b_D(t)|^2`` (per N^2)."""
    force_saturation: float = 100.0
    """``c`` (N): force barrier arguments enter as ``s c / (s + c)`` (module docstring)."""
    kink_smoothing: float = 1e-2
    """``delta``: the stick and slide scores' absolute values are smoothed to
    ``sqrt(x^2 + delta^2 s^2)`` (:mod:`optimize._trajectory_terms`), a lower bound
    within ``delta`` of the exact slide score (``delta (1 + |F|)`` N of the stick score)."""


# --------------------------------------------------------------------------- input


def pad_contacts(system: ContactSystem, n_contacts: int) -> ContactSystem:
    """``system`` with inactive contact slots appended up to ``n_contacts``.

    Padded slots have zero Jacobians, ``mu = 0``, sticking mode and ``active=False``,
    so they take no part in anything (the core's padding convention).
    """
    l, d, n = system.jacobian.shape
    extra = n_contacts - l
    if extra < 0:
        raise ValueError(f"n_contacts: expected at least the system's {l} contacts, got {n_contacts}")
    if extra == 0:
        return system
    dtype = system.jacobian.dtype

    def pad(x: Array, value: Any) -> Array:
        widths = [(0, extra)] + [(0, 0)] * (x.ndim - 1)
        return jnp.pad(x, widths, constant_values=value)

    return ContactSystem(
        jacobian=pad(system.jacobian, 0.0),
        sliding=pad(system.sliding, False),
        mu=pad(system.mu, 0.0),
        slide_direction=pad(system.slide_direction, 1.0).astype(dtype),
        external_force=system.external_force,
        active=pad(system.active, False),
        n_actuated=system.n_actuated,
    )


def _as_list(name: str, value: Any, length: int | None) -> list[Any]:
    if isinstance(value, ContactSystem):
        if value.jacobian.ndim != 4:
            raise ValueError(f"{name}: expected a list of systems or one with leaves stacked on axis 0 (jacobian (T, l, d, n)), got jacobian {tuple(value.jacobian.shape)}")
        count = value.jacobian.shape[0]
        return [jax.tree.map(lambda x: x[t], value) for t in range(count)]
    if isinstance(value, (list, tuple)):
        return list(value)
    array = np.asarray(value)
    if array.ndim == 0:
        raise ValueError(f"{name}: expected one entry per time step, got a scalar")
    return [array[t] for t in range(array.shape[0])]


def make_trajectory(
    systems: Sequence[ContactSystem] | ContactSystem,
    goal_matrices: Sequence[Any] | Array,
    goal_rhs: Sequence[Any] | Array,
    n_av: int | None = None,
    force_limit: Any = jnp.inf,
    min_normal_force: Any = 0.0,
) -> ActionProblem:
    """A trajectory: ``T`` action problems with leaves stacked on axis 0.

    Args:
      systems: ``T`` contact systems (a list, possibly with different contact counts,
        padded with inactive slots to the largest), or one system with leaves stacked
        on axis 0. All must have the same ``n`` and ``n_actuated``.
      goal_matrices: ``T`` goal matrices ``G_t`` (each ``(n_g, n)``; ``n_g`` equal).
      goal_rhs: ``T`` right-hand sides ``b_G,t`` (each ``(n_g,)``).
      n_av: velocity-controlled directions, the same at every step; default the
        first step's ``rank([N; G]) - rank(N)``.
      force_limit, min_normal_force: as in :func:`optimize.goal.make_problem` (scalars).

    Raises:
      ValueError: a length mismatch (one line naming the field), mismatched ``n``,
        ``n_actuated`` or goal shapes, or an ``n_av`` some step cannot use.

    Examples:
      >>> import jax.numpy as jnp, jaxscore
      >>> systems = [jaxscore.builders.planar_block(alpha=0.0, p_x=x)[0] for x in (0.0, 0.1)]
      >>> G = jnp.eye(3, 5)
      >>> trajectory = make_trajectory(systems, [G, G], [jnp.array([1.0, 0, 0])] * 2)
      >>> trajectory.goal_matrix.shape, trajectory.n_av
      ((2, 3, 5), 1)
    """
    system_list = _as_list("systems", systems, None)
    matrices = _as_list("goal_matrices", goal_matrices, None)
    rhs = _as_list("goal_rhs", goal_rhs, None)
    count = len(system_list)
    if count == 0:
        raise ValueError("systems: expected at least one time step, got none")
    for name, values in (("goal_matrices", matrices), ("goal_rhs", rhs)):
        if len(values) != count:
            raise ValueError(f"{name}: expected T = {count} entries (one per system), got {len(values)}")
    first = system_list[0]
    for t, system in enumerate(system_list):
        if system.n != first.n or system.n_actuated != first.n_actuated or system.d != first.d:
            raise ValueError(
                f"systems[{t}]: expected n = {first.n}, d = {first.d}, n_actuated = {first.n_actuated} like systems[0], "
                f"got n = {system.n}, d = {system.d}, n_actuated = {system.n_actuated}"
            )
    most = max(s.n_contacts for s in system_list)
    padded = [pad_contacts(s, most) for s in system_list]
    problems = []
    for t, (system, G, b_G) in enumerate(zip(padded, matrices, rhs)):
        try:
            problem = make_problem(system, G, b_G, n_av=n_av, force_limit=force_limit, min_normal_force=min_normal_force)
        except ValueError as error:
            raise ValueError(f"step {t}: {error}") from None
        if n_av is None:
            n_av = problem.n_av
        problems.append(problem)
    shapes = {p.goal_matrix.shape for p in problems}
    if len(shapes) != 1:
        raise ValueError(f"goal_matrices: expected the same shape (n_g, n) at every step, got {sorted(shapes)}")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *problems)


def num_steps(trajectory: ActionProblem) -> int:
    """``T``, the number of time steps of a stacked trajectory."""
    return int(trajectory.goal_rhs.shape[0])


# ----------------------------------------------------------------------- objective


def subspace_distance(C_a: Float[Array, "k n"], C_b: Float[Array, "k n"]) -> Float[Array, ""]:
    """``|C_a^T C_a - C_b^T C_b|_F^2`` for orthonormal rows: ``2 sum sin^2`` of the
    principal angles between the row spaces (chordal distance); 0 when equal."""
    difference = C_a.T @ C_a - C_b.T @ C_b
    return jnp.sum(difference * difference)


def _commanded_force(action: Action) -> Array:
    return action.D.T @ action.b_D


class StepEvaluation(NamedTuple):
    """One step's objective pieces (a pytree; stacked over steps)."""

    action: Action
    terms: ScoreTerms
    value: Float[Array, ""]
    """``J_t`` (finite; meaningful where ``feasible``)."""
    feasible: Bool[Array, ""]
    """Barrier arguments positive and force equalities satisfied."""
    residual: Float[Array, ""]
    """Relative residual of the force equalities."""


def evaluate_step(params: ActionParams, problem: ActionProblem, weights: Weights, saturation: Any = 100.0, delta: Any = 1e-2) -> StepEvaluation:
    """The action of ``params`` with its smooth score terms (:func:`optimize._trajectory_terms.smooth_terms`),
    ``J_t`` and feasibility."""
    action = params_to_action(params, problem)
    terms, residual = smooth_terms(action, problem, weights.temperature, delta, saturation)
    scale = 1.0 + jnp.linalg.norm(problem.system.external_force) + jnp.linalg.norm(action.b_D)
    relative = residual / jax.lax.stop_gradient(scale)
    ok = feasible(terms) & (relative <= RESIDUAL_TOLERANCE)
    return StepEvaluation(action, terms, objective_from_terms(terms, weights), ok, relative)


def evaluate_steps(params: ActionParams, trajectory: ActionProblem, weights: "TrajectoryWeights") -> StepEvaluation:
    """:func:`evaluate_step` at every step (stacked)."""
    return jax.vmap(evaluate_step, in_axes=(0, 0, None, None, None))(
        params, trajectory, weights.step, weights.force_saturation, weights.kink_smoothing
    )


def smoothness_terms(actions: Action) -> tuple[Array, Array]:
    """``(sum_t |P_C(t+1) - P_C(t)|_F^2, sum_t |D^T b_D (t+1) - D^T b_D (t)|^2)`` of stacked actions."""
    distances = jax.vmap(subspace_distance)(actions.C[1:], actions.C[:-1])
    forces = jax.vmap(_commanded_force)(actions)
    jumps = jnp.sum((forces[1:] - forces[:-1]) ** 2, axis=-1)
    return jnp.sum(distances), jnp.sum(jumps)


def _total(values: Array, actions: Action, include: Array, weights: TrajectoryWeights) -> Array:
    distance, jump = smoothness_terms(actions)
    scores = jnp.sum(jnp.where(include, values, 0.0))
    return scores - weights.smoothness * distance - weights.force_smoothness * jump


def trajectory_objective(
    params: ActionParams, trajectory: ActionProblem, weights: TrajectoryWeights = TrajectoryWeights()
) -> Float[Array, ""]:
    """``J_traj`` at stacked ``params``; ``-inf`` where some step is infeasible.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> pairs = [jaxscore.builders.planar_block(alpha=0.0, p_x=x, press_force=30.0) for x in (0.0, 0.1)]
      >>> trajectory = make_trajectory([s for s, _ in pairs], [jnp.eye(3, 5)] * 2, [jnp.array([1.0, 0, 0])] * 2)
      >>> params = jax.vmap(params_from_action)(trajectory, jax.tree.map(lambda *x: jnp.stack(x), *[a for _, a in pairs]))
      >>> bool(jnp.isfinite(trajectory_objective(params, trajectory)))
      True
    """
    evaluation = evaluate_steps(params, trajectory, weights)
    include = jnp.ones_like(evaluation.feasible)
    total = _total(evaluation.value, evaluation.action, include, weights)
    return jnp.where(jnp.all(evaluation.feasible), total, -jnp.inf)


def exact_step_objective(action: Action, problem: ActionProblem, weights: Weights, saturation: Any = 100.0) -> Float[Array, ""]:
    """``J_t`` with the exact ``S_crash`` (eq. 18) in place of the surrogate; ``-inf``
    where some exact barrier argument is non-positive."""
    terms = saturate_force_barriers(score_terms(action, problem, jnp.asarray(weights.temperature)), saturation)
    exact = crash_score(problem.system, action)
    terms = terms._replace(crash=exact, barrier_args=terms.barrier_args.at[0].set(exact))
    return jnp.where(feasible(terms), objective_from_terms(terms, weights), -jnp.inf)


def exact_objective(
    actions: Action, trajectory: ActionProblem, weights: TrajectoryWeights = TrajectoryWeights(), include: Array | None = None
) -> Float[Array, ""]:
    """``J_traj`` of stacked actions with exact scores (``-inf`` if an included step is infeasible).

    ``include`` (``(T,)`` bool, default all) selects the steps whose ``J_t`` counts.
    """
    values = jax.vmap(exact_step_objective, in_axes=(0, 0, None, None))(actions, trajectory, weights.step, weights.force_saturation)
    include = jnp.ones(values.shape, bool) if include is None else include
    ok = jnp.all(jnp.where(include, jnp.isfinite(values), True))
    safe = jnp.where(jnp.isfinite(values), values, 0.0)
    return jnp.where(ok, _total(safe, actions, include, weights), -jnp.inf)


# --------------------------------------------------------------------------- solve


def solve_steps(
    trajectory: ActionProblem, init_params: ActionParams, weights: Weights = Weights(), solver: Solver | None = None
) -> Solution:
    """Independent per-step optima (``jax.vmap`` of :func:`optimize.solve`): the warm start."""
    return jax.vmap(lambda problem, params: solve(problem, params, weights, solver))(trajectory, init_params)


class RefineState(NamedTuple):
    """Loop state of :func:`refine_actions` (fixed shapes)."""

    params: ActionParams
    opt_state: Any
    step: Int[Array, ""]
    value: Float[Array, ""]
    scale: Float[Array, ""]
    stall: Int[Array, ""]
    done: Bool[Array, ""]


class TrajectorySolution(NamedTuple):
    """Result of :func:`refine_actions` (a pytree; vmap stacks every field)."""

    params: ActionParams
    """Refined chart parameters, leaves ``(T, ...)``."""
    actions: Action
    """Refined actions, leaves ``(T, ...)``."""
    steps: Solution
    """Per-step exact scores, goal inclusion and status (:func:`optimize._solve.finish`)."""
    objective: Float[Array, ""]
    """:func:`exact_objective` of ``actions`` over the non-frozen steps."""
    initial_objective: Float[Array, ""]
    """The same at the start."""
    surrogate_objective: Float[Array, ""]
    """``J_traj`` (crash surrogate) at ``params`` over the non-frozen steps."""
    smoothness: Float[Array, ""]
    """``sum_t |P_C(t+1) - P_C(t)|_F^2`` (unweighted)."""
    frozen: Bool[Array, " T"]
    """Steps infeasible at the start, kept as given."""
    iterations: Int[Array, ""]
    converged: Bool[Array, ""]
    optimum: ActionParams
    """The loop's optimum of ``J_traj`` (smooth terms), before the exact-score
    safeguard (equals ``params`` where ``kept``)."""
    kept: Bool[Array, ""]
    """Whether the refined parameters were returned (False: the start, because the
    exact objective did not improve)."""


def _finite(tree: Any) -> Any:
    return jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), tree)


def _select(condition: Array, on_true: Any, on_false: Any) -> Any:
    return jax.tree.map(lambda a, b: jnp.where(condition, a, b), on_true, on_false)


def _refine_loop(
    trajectory: ActionProblem,
    init_params: ActionParams,
    weights: TrajectoryWeights,
    max_steps: Any,
    rtol: float,
    patience: int,
    memory_size: int,
) -> tuple[RefineState, StepEvaluation, Array]:
    """The L-BFGS loop on ``-J_traj``: final state, start evaluation, start loss."""
    optimizer = optax.lbfgs(memory_size=memory_size)
    start = evaluate_steps(init_params, trajectory, weights)
    include = start.feasible
    frozen = ~include

    def loss(params: ActionParams) -> Array:
        evaluation = evaluate_steps(params, trajectory, weights)
        # Frozen steps keep their parameters (zero gradient below), so only the
        # smoothness terms see them.
        total = _total(evaluation.value, evaluation.action, include, weights)
        ok = jnp.all(jnp.where(include, evaluation.feasible, True))
        return jnp.where(ok & jnp.isfinite(total), -total, _REJECTED_LOSS)

    def freeze(tree: ActionParams) -> ActionParams:
        mask = lambda g: jnp.where(frozen.reshape((-1,) + (1,) * (g.ndim - 1)), 0.0, g)  # noqa: E731
        return ActionParams(base=jnp.zeros_like(tree.base), skew=mask(tree.skew), force=mask(tree.force))

    with jax.numpy_dtype_promotion("standard"):  # optax.lbfgs mixes int32 and int64
        opt_state = optimizer.init(init_params)
    value = loss(init_params)
    state = RefineState(
        params=init_params,
        opt_state=opt_state,
        step=jnp.zeros((), jnp.int32),
        value=value,
        scale=jnp.ones((), value.dtype),
        stall=jnp.zeros((), jnp.int32),
        done=value >= _REJECTED_LOSS,
    )

    def body(state: RefineState) -> RefineState:
        value, grad = jax.value_and_grad(loss)(state.params)
        grad = freeze(_finite(grad))
        with jax.numpy_dtype_promotion("standard"):
            updates, opt_state = optimizer.update(
                grad, state.opt_state, state.params, value=value, grad=grad, value_fn=loss
            )
        updates = freeze(jax.tree.map(lambda u: state.scale * u, _finite(updates)))
        candidate = optax.apply_updates(state.params, updates)._replace(base=state.params.base)
        candidate_value = loss(candidate)
        accept = (candidate_value < _REJECTED_LOSS) & (candidate_value <= state.value)
        change = jnp.abs(candidate_value - state.value)
        small = accept & (change <= rtol * (1.0 + jnp.abs(state.value)))
        stall = jnp.where(small, state.stall + 1, jnp.where(accept, 0, state.stall))
        scale = jnp.where(accept, jnp.minimum(1.0, 2.0 * state.scale), 0.5 * state.scale)
        return RefineState(
            params=_select(accept, candidate, state.params),
            opt_state=_select(accept, opt_state, state.opt_state),
            step=state.step + 1,
            value=jnp.where(accept, candidate_value, state.value),
            scale=scale,
            stall=stall,
            done=(stall >= patience) | (scale < 1e-8),
        )

    state = jax.lax.while_loop(lambda s: (s.step < max_steps) & ~s.done, body, state)
    return state, start, value


class InnerOptimum(NamedTuple):
    """Result of :func:`inner_optimum` (a pytree)."""

    params: ActionParams
    value: Float[Array, ""]
    """``J_traj`` (smooth terms) at ``params``."""
    gradient_norm: Float[Array, ""]
    """``|dJ_traj/dp|`` at ``params`` (stationarity check of the envelope theorem)."""
    iterations: Int[Array, ""]
    converged: Bool[Array, ""]


def inner_optimum(
    trajectory: ActionProblem,
    init_params: ActionParams,
    weights: TrajectoryWeights = TrajectoryWeights(),
    max_steps: Any = 200,
    rtol: float = 1e-12,
    patience: int = 5,
    memory_size: int = 10,
) -> InnerOptimum:
    """The joint L-BFGS optimum of the smooth ``J_traj`` from ``init_params``: no
    per-step pass, no exact-score safeguard. It is the ``V(theta) = max_p J_traj``
    whose gradient :func:`optimize._trajectory_plan.plan_gradient` computes."""
    state, start, _ = _refine_loop(trajectory, init_params, weights, max_steps, rtol, patience, memory_size)
    include = start.feasible

    def value(params: ActionParams) -> Array:
        evaluation = evaluate_steps(params, trajectory, weights)
        return _total(evaluation.value, evaluation.action, include, weights)

    gradient = jax.grad(value)(state.params)
    norm = jnp.sqrt(sum(jnp.sum(g * g) for g in (gradient.skew, gradient.force)))
    return InnerOptimum(state.params, -state.value, norm, state.step, state.stall >= patience)


def refine_actions(
    trajectory: ActionProblem,
    init_params: ActionParams,
    weights: TrajectoryWeights = TrajectoryWeights(),
    max_steps: int = 100,
    rtol: float = 1e-10,
    patience: int = 5,
    memory_size: int = 10,
    per_step_steps: Any = None,
    polish: bool = True,
    joint: bool = True,
) -> TrajectorySolution:
    """Maximize ``J_traj`` over all steps at once (jittable, vmappable; ``max_steps``
    may be traced, so changing it does not recompile).

    Args:
      trajectory: stacked problems (:func:`make_trajectory`).
      init_params: stacked start, normally ``solve_steps(...).params``.
      weights: :class:`TrajectoryWeights`.
      max_steps: L-BFGS iterations.
      rtol, patience: converged after ``patience`` accepted iterations whose loss
        changes by less than ``rtol (1 + |loss|)``.
      memory_size: L-BFGS memory.
      per_step_steps: iterations of a first, independent per-step pass (the same
        loop on each step alone, ``jax.vmap``-ed; default ``max_steps``; 0 skips it).
        The warm start usually comes from :func:`optimize.solve`, whose objective
        lacks the force saturation and residual check, so each step is first
        polished on this objective alone with its own line search; with zero
        smoothness weights that pass already is the independent per-step optimum and
        the joint loop can only confirm it.
      polish: static switch for that pass (False: not even compiled; for warm starts
        that already optimize this objective, as in :func:`refine_plan`'s iterations).
      joint: static switch for the joint loop (False: only the per-step pass, the
        independent per-step optima; ``iterations`` is then the pass's largest count).

    Returns:
      A :class:`TrajectorySolution`; its ``objective >= initial_objective``.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> pairs = [jaxscore.builders.planar_block(alpha=0.1, p_x=x, press_force=30.0) for x in (0.0, 0.1)]
      >>> trajectory = make_trajectory([s for s, _ in pairs], [jnp.eye(3, 5)] * 2, [jnp.array([1.0, 0, 0])] * 2, force_limit=50.0)
      >>> start = jax.vmap(params_from_action)(trajectory, jax.tree.map(lambda *x: jnp.stack(x), *[a for _, a in pairs]))
      >>> result = refine_actions(trajectory, start, max_steps=20)
      >>> bool(result.objective >= result.initial_objective)
      True
    """
    per_step_steps = max_steps if per_step_steps is None else per_step_steps

    def alone(problem: ActionProblem, params: ActionParams) -> tuple[ActionParams, Array, Array]:
        one = lambda tree: jax.tree.map(lambda x: x[None], tree)  # noqa: E731
        state, _, _ = _refine_loop(one(problem), one(params), weights, per_step_steps, rtol, patience, memory_size)
        return jax.tree.map(lambda x: x[0], state.params), state.step, state.stall >= patience

    if polish:
        polished, pass_steps, pass_converged = jax.vmap(alone)(trajectory, init_params)
    else:
        polished = init_params
    start = evaluate_steps(init_params, trajectory, weights)
    include = start.feasible
    frozen = ~include
    # A step infeasible at the start stays frozen (the per-step pass cannot move it).
    if joint:
        state, _, _ = _refine_loop(trajectory, polished, weights, max_steps, rtol, patience, memory_size)
    else:  # the per-step pass alone (static: the joint loop is not even compiled)
        evaluation = evaluate_steps(polished, trajectory, weights)
        ok = jnp.all(jnp.where(include, evaluation.feasible, True))
        total = _total(evaluation.value, evaluation.action, include, weights)
        converged = jnp.all(pass_converged) if polish else jnp.ones((), bool)
        state = RefineState(
            params=polished,
            opt_state=None,
            step=jnp.max(pass_steps).astype(jnp.int32) if polish else jnp.zeros((), jnp.int32),
            value=jnp.where(ok, -total, _REJECTED_LOSS),
            scale=jnp.ones((), total.dtype),
            stall=jnp.where(converged, patience, 0).astype(jnp.int32),
            done=jnp.ones((), bool),
        )
    value = evaluate_steps(init_params, trajectory, weights)
    value = -_total(value.value, value.action, include, weights)

    initial_actions = start.action
    refined_actions = jax.vmap(params_to_action)(state.params, trajectory)
    before = exact_objective(initial_actions, trajectory, weights, include)
    after = exact_objective(refined_actions, trajectory, weights, include)
    # Keep the start unless the exact objective improved (the surrogate is a bound).
    keep = after >= before
    params = _select(keep, state.params, init_params)
    actions = jax.vmap(params_to_action)(params, trajectory)
    steps = jax.vmap(lambda p, problem: finish(p, problem, weights.step, state.step, state.stall >= patience))(params, trajectory)
    distance, _ = smoothness_terms(actions)
    return TrajectorySolution(
        params=params,
        actions=actions,
        steps=steps,
        objective=jnp.maximum(after, before),
        initial_objective=before,
        surrogate_objective=-jnp.where(keep, state.value, value),
        smoothness=distance,
        frozen=frozen,
        iterations=state.step,
        converged=state.stall >= patience,
        optimum=state.params,
        kept=keep,
    )


def default_step_solver(max_steps: int = 100) -> Solver:
    """The per-step solver used for warm starts (``optimize._solve.make_solver``)."""
    return make_solver(max_steps=max_steps)


def refine_actions_batch(
    trajectories: ActionProblem,
    init_params: ActionParams,
    weights: TrajectoryWeights = TrajectoryWeights(),
    max_steps: Any = 100,
    per_step_steps: Any = None,
    **options: Any,
) -> TrajectorySolution:
    """:func:`refine_actions` for ``B`` trajectories in one call (``jax.vmap``; issue
    #6 item 5): ``trajectories`` and ``init_params`` have leaves ``(B, T, ...)``
    (different plans, or one plan ``jax.tree.map``-broadcast with different starts,
    e.g. seeds of :func:`optimize._frames.random_params`); every result field gets
    a leading ``B``. ``options`` go to :func:`refine_actions` (static ones included).
    """
    per_step_steps = max_steps if per_step_steps is None else per_step_steps
    return jax.vmap(lambda trajectory, params: refine_actions(
        trajectory, params, weights, max_steps=max_steps, per_step_steps=per_step_steps, **options
    ))(trajectories, init_params)
