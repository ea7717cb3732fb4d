"""Hybrid servoing baselines, written from the papers (fixed shapes: jit/vmap-able).

* **HS** -- Hou & Mason, "Robust execution of contact-rich motion plans by hybrid
  force-velocity control", ICRA 2019, Algorithms 1-2: ``n_av = rank([N; G]) -
  rank(N)``; ``B_c = Null([Null([N; G])^T; [I_nu 0]])``; projected gradient descent
  on unit columns ``c_i = B_c k_i`` minimizing
  ``sum_{i != j} (c_i^T c_j)^2 - sum_i |Null(N)^T c_i|^2`` (50 iterations, step 0.1,
  several random starts, lowest cost wins);
  ``R_a = [Null(C_a)^T; C_a]``; ``b_C = C v*``.
* **OCHS** -- Hou & Mason's orthogonal-complement hybrid servoing (ICRA 2021):
  ``U = Null(N)`` as orthonormal rows; ``U_bar`` orthonormal rows spanning the
  actuated part of ``U``; if ``rank([N; G]) - rank(N) = rows(U_bar)`` then
  ``C_bar = U_bar``, else ``K = ([0 U_bar] Null([N; G]))^T`` and ``C_bar`` = (first
  ``n_av`` columns of ``Null(K)``)^T ``U_bar``; ``b_C = C v*``.

Forces: both use :func:`optimize.force.force_command`, the least-norm ``b_D`` meeting
the guards (minimum normal force, polygonal friction cones, the same budget as the
optimizer). That is HS's QP (minimize ``|eta_af|^2``). OCHS's paper minimizes
``|[lambda; eta_a]|^2`` instead; :func:`ochs` does that with ``force_objective="all"``
(a qpax QP on the same constraint rows).

Deviations, on purpose: HS uses the exact gradient of its cost (the reference
MATLAB code drops a factor 2 on the pair term); HS's starts are uniform in
``[0, 1]`` in the actuated coordinates, projected into ``B_c``'s span (the paper
draws ``k`` uniform in ``[0, 1]`` in ``B_c``'s coordinates, but an SVD basis of a
subspace differs between LAPACK builds, and so did HS's result after its 50
iterations: by 1.4e-3 in the block's finger direction on two machines); HS's ``C`` rows are unit but not
orthonormalized, as in the paper. Ranks use :func:`optimize.goal.rank_tolerance`.

Null-space bases come from SVDs here (no gradients flow through the baselines).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxscore import _linalg
from jaxscore._nominal import force_equalities, natural_constraint
from jaxscore._types import Action

from . import force as _force
from .force import INFEASIBLE, ForceCommand, _qpax_solve, force_command, force_constraints
from .goal import ActionProblem, finite_force_limit, rank_tolerance

HS_ITERATIONS = 50
HS_STEP = 0.1
FRICTION_FACETS = 8
"""Facets of the friction pyramid in the baselines' force QPs (spatial contacts)."""


class Baseline(NamedTuple):
    """A baseline's action and whether its force QP met its guards (a pytree)."""

    action: Action
    guards_met: Bool[Array, ""]
    """The force command meets the guards (``force_command(...).feasible``)."""
    cost: Float[Array, ""]
    """HS: the best start's final cost; OCHS: 0."""


def _null_rows(matrix: Array, count: int) -> Array:
    """``count`` orthonormal rows spanning (part of) ``Null(matrix)``: the right singular
    vectors right after the numerical rank (MATLAB ``null``'s order)."""
    m, n = matrix.shape
    sigma, vt = _linalg.singular_values_and_right_vectors(jnp.concatenate([matrix, jnp.zeros((max(n - m, 0), n), matrix.dtype)]))
    tol = rank_tolerance(matrix.dtype) * jnp.maximum(sigma[0], 1.0)
    rank = jnp.sum(sigma > tol).astype(jnp.int32)
    start = jnp.minimum(rank, n - count)
    return jax.lax.dynamic_slice(vt, (start, jnp.zeros((), jnp.int32)), (count, n))


def _velocity_action(problem: ActionProblem, C_a: Array) -> Action:
    """Action from actuated velocity rows ``C_a``: ``D = Null(C_a)^T``, ``b_C = C v*``, ``b_D = 0``."""
    system = problem.system
    n_u = system.n - system.n_actuated
    n_af = problem.n_af
    dtype = C_a.dtype
    D_a = _null_rows(C_a, n_af) if n_af > 0 else jnp.zeros((0, system.n_actuated), dtype)
    C = jnp.concatenate([jnp.zeros((C_a.shape[0], n_u), dtype), C_a], axis=1)
    D = jnp.concatenate([jnp.zeros((n_af, n_u), dtype), D_a], axis=1)
    return Action(C=C, b_C=C @ problem.goal_velocity, D=D, b_D=jnp.zeros(n_af, dtype))


def with_qp_forces(
    problem: ActionProblem, action: Action, friction_facets: int = FRICTION_FACETS, force_objective: str = "all"
) -> Baseline:
    """``action`` with a baseline's force command (module docstring): with
    ``force_objective="all"`` (OCHS's defaults) OCHS's QP, minimizing ``|[lambda; f_a]|^2``;
    with ``"command"`` (HS) the least-norm ``b_D`` meeting the guards
    (:func:`optimize.force.force_command`). Only ``action``'s ``C``, ``b_C``, ``D`` matter.

    Where the guards can't be met (``force_command``'s status ``INFEASIBLE``) both
    give the guards' least-violation command, and OCHS's QP is skipped by a
    ``lax.cond`` (one problem saves its solve; under ``jax.vmap`` both branches run).
    Its rows are the same guards, though over every ``b_D`` rather than those in
    equilibrium, so this is not a proof that it has no solution there; but its
    solution had been rejected (its fallback, that command, taken) on every such
    problem of the 1000 planar and 1000 spatial benchmark problems at OCHS's
    velocity command (twenty-eighth session), so the skip changed no result there."""
    if force_objective not in ("all", "command"):
        raise ValueError(f"force_objective: expected 'all' or 'command', got {force_objective!r}")
    n_af = problem.n_af
    C, D = action.C, action.D
    max_force = finite_force_limit(problem)
    command = _guard_command(problem, action, friction_facets)
    b_D = command.b_D
    if force_objective == "all" and n_af > 0:
        b_D = jax.lax.cond(
            command.status == INFEASIBLE,
            lambda: command.b_D,
            lambda: _all_forces_qp(problem, action, command.b_D, max_force, friction_facets),
        )
    action = Action(C=C, b_C=action.b_C, D=D, b_D=b_D)
    return Baseline(action=action, guards_met=command.feasible, cost=jnp.zeros((), C.dtype))


def _guard_command(problem: ActionProblem, action: Action, friction_facets: int) -> ForceCommand:
    """:func:`optimize.force.force_command` on the baselines' guards and budget."""
    return force_command(
        problem.system,
        action,
        min_normal_force=problem.min_normal_force,
        max_force=finite_force_limit(problem),
        friction_facets=friction_facets,
    )


def _all_forces_qp(problem: ActionProblem, action: Action, fallback: Array, max_force: Array, friction_facets: int) -> Array:
    """OCHS's force QP: minimize ``|lambda|^2 + |f_a|^2`` (least-norm solution, affine in
    ``b_D``) under the same guard rows as :func:`force_command`; ``fallback`` where the
    QP fails."""
    system = problem.system
    l, d, n = system.jacobian.shape
    n_af = problem.n_af
    matrix, rhs = force_equalities(system, action)
    matrix_pinv = _linalg.pinv(matrix)
    rhs0 = rhs.at[n : n + n_af].set(0.0)
    x0 = matrix_pinv @ rhs0  # [lambda; f_a] at b_D = 0
    gain = matrix_pinv[:, n : n + n_af]  # d x / d b_D
    Q = gain.T @ gain + 1e-9 * jnp.eye(n_af, dtype=gain.dtype)
    q = gain.T @ x0
    rows = force_constraints(system, action, problem.min_normal_force, max_force=max_force, friction_facets=friction_facets)
    norm = jnp.maximum(jnp.linalg.norm(rows.rows, axis=1), 1e-12)
    G = jnp.where(rows.used[:, None], rows.rows / norm[:, None], 0.0)
    h = jnp.where(rows.used, rows.bound / norm, 1.0)
    # The module's count, read when traced (benchmarks/bench_qp_iterations.py varies it).
    x, _ = _qpax_solve(Q, q, G, h, _force._QP_MAX_ITER)
    ok = jnp.all(jnp.isfinite(x)) & jnp.all(G @ jnp.where(jnp.isfinite(x), x, 0.0) <= h + 1e-6 * (1.0 + jnp.abs(h)))
    return jnp.where(ok, x, fallback)


def _null_projector(matrix: Array) -> Array:
    return jnp.eye(matrix.shape[1], dtype=matrix.dtype) - _linalg.row_space_projector(matrix)


def hs(problem: ActionProblem, key: Array, starts: int = 3, friction_facets: int = FRICTION_FACETS, iterations: int = HS_ITERATIONS) -> Baseline:
    """HS (ICRA 2019) with ``starts`` random starts (HS3: ``starts=3``) of ``iterations``
    projected gradient steps each (the paper's 50 by default).

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> from optimize.goal import make_problem
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]))
      >>> out = hs(problem, jax.random.key(0))  # 50 steps: the finger's x direction to ~3e-3
      >>> [round(abs(float(x)), 2) for x in out.action.C[0, 3:]]
      [1.0, 0.0]
    """
    system = problem.system
    n_a, n_av = system.n_actuated, problem.n_av
    dtype = problem.basis.dtype
    in_space = jnp.arange(n_a, dtype=jnp.int32) < problem.n_compatible
    basis = problem.basis  # actuated coordinates; c_i = [0; basis k_i]
    n_u = system.n - n_a
    null_N = _null_projector(natural_constraint(system))[n_u:, n_u:]  # Null(N) Null(N)^T, actuated block

    def cost(k: Array) -> Array:
        c = basis @ k  # (n_a, n_av), unit columns
        gram = c.T @ c
        off = gram - jnp.diag(jnp.diagonal(gram))
        return jnp.sum(off * off) - jnp.sum(c * (null_N @ c))

    def normalize(k: Array) -> Array:
        k = jnp.where(in_space[:, None], k, 0.0)
        return k / jnp.maximum(jnp.linalg.norm(k, axis=0, keepdims=True), 1e-30)

    def descend(key: Array) -> tuple[Array, Array]:
        # Uniform in [0, 1] in the actuated coordinates, then into the basis: the same
        # start whatever basis the SVD returns (it differs between LAPACK builds).
        k = normalize(basis.T @ jax.random.uniform(key, (n_a, n_av), dtype))

        def body(_: int, k: Array) -> Array:
            return normalize(k - HS_STEP * jax.grad(cost)(k))

        k = jax.lax.fori_loop(0, iterations, body, k)
        return k, cost(k)

    ks, costs = jax.vmap(descend)(jax.random.split(key, starts))
    best = jnp.argmin(costs)
    C_a = (basis @ ks[best]).T
    out = with_qp_forces(problem, _velocity_action(problem, C_a), friction_facets, force_objective="command")
    return out._replace(cost=costs[best])


def ochs(problem: ActionProblem, friction_facets: int = FRICTION_FACETS, force_objective: str = "all") -> Baseline:
    """OCHS (ICRA 2021).

    Args:
      problem: the action problem (``problem.n_av`` velocity rows).
      friction_facets: friction pyramid facets for the force QP.
      force_objective: ``"all"`` (the paper: minimize ``|[lambda; f_a]|^2``) or
        ``"command"`` (minimize ``|b_D|^2``, :func:`optimize.force.force_command`).

    Examples:
      >>> import jax.numpy as jnp, jaxscore
      >>> from optimize.goal import make_problem
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]))
      >>> [round(abs(float(x)), 3) for x in ochs(problem).action.C[0, 3:]]
      [1.0, 0.0]
    """
    return with_qp_forces(problem, ochs_velocity_command(problem), friction_facets, force_objective)


def ochs_velocity_command(problem: ActionProblem) -> Action:
    """OCHS's velocity command (``C``, ``b_C``, and ``D = Null(C_a)^T``), ``b_D = 0``:
    :func:`ochs` without its force QP (:func:`with_qp_forces` adds it)."""
    return _velocity_action(problem, _ochs_rows(problem))


def _ochs_rows(problem: ActionProblem) -> Array:
    """OCHS's actuated velocity rows ``C_a`` (``n_av x n_a``; module docstring)."""
    system = problem.system
    n, n_a, n_av = system.n, system.n_actuated, problem.n_av
    n_u = n - n_a
    dtype = problem.basis.dtype
    natural = natural_constraint(system)
    tol = rank_tolerance(dtype)

    # U = Null(N) (rows), masked to its dimension; its actuated part spans Row(U_a).
    sigma_n, vt_n = _linalg.singular_values_and_right_vectors(jnp.concatenate([natural, jnp.zeros((n, n), dtype)]))
    rank_n = jnp.sum(sigma_n > tol * jnp.maximum(sigma_n[0], 1.0)).astype(jnp.int32)
    U = jnp.where((jnp.arange(n, dtype=jnp.int32) >= rank_n)[:, None], vt_n, 0.0)
    sigma_a, vt_a = _linalg.singular_values_and_right_vectors(jnp.concatenate([U[:, n_u:], jnp.zeros((max(n_a - n, 0), n_a), dtype)]))
    q = jnp.sum(sigma_a > tol).astype(jnp.int32)  # rows(U_bar)
    U_bar = jnp.where((jnp.arange(n_a, dtype=jnp.int32) < q)[:, None], vt_a, 0.0)  # (n_a, n_a), rows >= q zero

    # Otherwise: C_bar = Null(K)^T U_bar with K = ([0 U_bar] Null([N; G]))^T.
    stacked = jnp.concatenate([natural, problem.goal_matrix], axis=0)
    null_stacked = _null_projector(stacked)  # its columns span Null([N; G])
    K = (U_bar @ null_stacked[n_u:, :]).T  # (n, n_a); columns >= q are zero
    padding = jnp.diag(jnp.where(jnp.arange(n_a, dtype=jnp.int32) >= q, 1.0, 0.0).astype(dtype))
    W = _null_rows(jnp.concatenate([K, padding]), n_av) if n_av > 0 else jnp.zeros((0, n_a), dtype)
    C_general = W @ U_bar
    C_all = U_bar[:n_av]
    return jnp.where(problem.n_goal_rows == q, C_all, C_general)
