"""The force-command QP: the least-norm ``b_D`` that keeps every contact engaged and
every sticking contact inside its friction cone (paper Sec. V-A, constraints 5-6).

For a fixed velocity command and force-controlled directions ``D``, the contact
forces the scores see are the least-norm solution of the force equalities
(eqs. 7, 8, 10; :func:`jaxscore.force_equalities`): ``x = A^+ [-F; b_D; 0]``. They
are affine in the force command, ``lambda = lambda_0 + G b_D``, and one
pseudo-inverse gives both ``lambda_0`` and ``G``. The QP is then::

    minimize    |b_D|^2
    subject to  lambda_n,i >= n_min                      active contacts       (eq. 5)
                friction cone (polyhedral, below)        active sticking ones  (eq. 6)
                |b_D|_inf <= f_max                       optional force budget
                b_D keeps the force equalities exact     (quasi-static equilibrium)

The last line matters when some force-controlled direction is one the contacts
leave free: there the command must balance the other forces exactly, so only the
commands ``b_D = b_p + Z w`` on an affine subspace are in equilibrium (see
:func:`force_response`); the QP is solved over ``w``. Where no command is in
equilibrium at all the status is ``NO_EQUILIBRIUM``.

Friction cone. Planar (``d = 2``): exactly ``|lambda_t| <= mu lambda_n``, two linear
rows. Spatial (``d = 3``): the pyramid with ``friction_facets`` facets inscribed in
the circular cone, ``cos(th_k) lambda_t1 + sin(th_k) lambda_t2 <= mu cos(pi/K)
lambda_n`` for ``th_k = 2 pi k / K``: its edges lie on the cone, so every force it
accepts is inside the true cone (conservative by a factor ``cos(pi/K)`` on ``mu``,
0.924 for ``K = 8``).

Solver. qpax (``qpax.solve_qp``, a primal-dual interior point method in JAX:
jit-, vmap-friendly). We call it twice per problem, both times on well-posed QPs:

1. phase 1, ``min t + W u + eps/2 (|b|^2 + t^2 + u^2)`` s.t. ``G b - h <= t`` on the
   guard rows, ``<= u`` on the budget rows, ``t, u >= 0`` (``W = 1e3``, an exact
   penalty: ``u = 0`` wherever the budget admits a command in equilibrium): always
   feasible, so the interior point method always converges; ``t`` is the smallest
   achievable violation. ``t > tol``: the constraints can't be met (status
   ``INFEASIBLE``) and this least-violation ``b_D``, within the budget, is returned;
2. the QP above; its solution is accepted only after checking the KKT conditions
   ourselves (qpax's own ``converged`` flag is unreliable here: it floors ``s`` and
   ``z`` at ``sqrt(eps)``, so its complementarity residual never gets below that).

So every solve runs its iteration limit: 60 for phase 1, 30 for phase 2 (see
``_QP_MAX_ITER`` below).

Derivatives come from our own ``jax.custom_jvp`` of the KKT conditions (OptNet's
differential, Amos & Kolter 2017) rather than ``qpax.solve_qp_primal``: that one is
reverse-mode only (``custom_vjp``, so no ``jax.jacfwd``) and hides the dual variables
and status we need. A JVP rule gives forward mode, and reverse mode by transposition.
jaxopt's BoxOSQP was not needed (qpax handles these problems; jaxopt is unmaintained).

Single-instance; batch with ``jax.vmap``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import qpax
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxscore import _linalg
from jaxscore._nominal import force_equalities
from jaxscore._types import Action, ContactSystem

SOLVED = 0
"""Status: ``b_D`` is the least-norm force command meeting every constraint."""
INFEASIBLE = 1
"""Status: no force command meets the constraints; ``b_D`` minimizes the largest
distance (in ``b_D`` space) to the constraints' half-spaces."""
NOT_CONVERGED = 2
"""Status: constraints can be met but the QP solve failed its optimality check;
``b_D`` is the phase-1 point (meets the constraints, not least-norm)."""
NO_EQUILIBRIUM = 3
"""Status: the force equalities (Newton eq. 8, force control eq. 10, sliding friction
eq. 7) have no exact solution at ``b_D``, so the contact forces are only a least-squares
fit; no force command makes the system quasi-static."""

STATUS_NAMES = ("solved", "infeasible", "not_converged", "no_equilibrium")

# Interior-point iterations per solve. qpax never reports convergence at our
# tolerance (it floors s and z at sqrt(eps)), so every solve runs all of them, and
# each site gets the count its problems need, measured on the benchmark's problems
# (benchmarks/bench_qp_iterations.py; docs/optimize.md, "Interior-point
# iterations per site"). Phase 1 and force_margin_bound's LP (a certificate) keep 60: where
# the guards can't be met phase 1's least-violation point sits on a flat optimum
# and still moves between 40 and 60 iterations.
_MAX_ITER = 60
# Phase 2 and OCHS's force QP (strictly convex, used only where the guards can be
# met), and the margin LP of margin_force_command: at 30 the QPs' commands and the
# LP's margin were within 2.3e-12 (relative) of 60 iterations' on every benchmark
# shape group (the LP's command too, but where the margin reaches its cap and its
# maximizers form a set).
_QP_MAX_ITER = 30
_LP_MAX_ITER = 30
# Phase-1 weight of |b|^2 + t^2 relative to t, in units where the constraint data is
# O(1): small enough that t is the smallest violation to ~1e-6 of the data scale.
_PHASE1_REGULARIZATION = 1e-6
# Phase 1's weight on the budget's violation against the guards' (both in units of
# the normalized rows): larger than any multiplier of the budget rows on the
# benchmark's problems, so the penalty is exact there (budget met whenever it can be).
_BUDGET_PENALTY = 1e3


class ForceCommand(NamedTuple):
    """Result of :func:`force_command` (a pytree; ``jax.vmap`` stacks every field)."""

    b_D: Float[Array, " n_af"]
    """Force command; put it into the action with ``dataclasses.replace(action, b_D=...)``."""
    feasible: Bool[Array, ""]
    """Whether ``b_D`` meets every constraint (within tolerance) and equilibrium holds."""
    violation: Float[Array, ""]
    """Largest constraint violation at ``b_D``, in force units (0 when feasible)."""
    status: Int[Array, ""]
    """One of ``SOLVED``, ``INFEASIBLE``, ``NOT_CONVERGED``, ``NO_EQUILIBRIUM``."""
    contact_force: Float[Array, "l d"]
    """Least-norm contact forces ``lambda`` at ``b_D`` (what :func:`jaxscore.nominal` returns)."""


class ForceConstraints(NamedTuple):
    """The QP's data: ``lambda = lambda_0 + G b_D`` and rows ``rows @ b_D <= bound``."""

    response: "ForceResponse"
    """Contact forces as a function of ``b_D``, and the commands in equilibrium."""
    rows: Float[Array, "p n_af"]
    """Inequality rows (unused ones are zero with bound 1)."""
    bound: Float[Array, " p"]
    """Inequality right-hand sides, in force units."""
    used: Bool[Array, " p"]
    """Which rows are real constraints."""
    margin_weight: Float[Array, " p"]
    """How much of a row's slack one unit of score margin takes: 1 for a normal row
    (``lambda_n - n_min``), ``sqrt(1 + mu^2)`` for a cone facet (eq. 20's ``cos(arctan
    mu)``), 0 for a budget row (used by :func:`margin_force_command`)."""
    budget: Bool[Array, " p"]
    """Which rows are the budget's ``|b_D|_inf <= max_force`` (used ones only)."""


class ForceResponse(NamedTuple):
    """How the least-norm contact forces depend on the force command."""

    lambda_0: Float[Array, "l d"]
    """Contact forces at ``b_D = 0``."""
    gain: Float[Array, "l d n_af"]
    """``d lambda / d b_D``: ``lambda = lambda_0 + gain @ b_D``."""
    equilibrium_offset: Float[Array, " n_af"]
    """``b_p``: the least-norm command for which the force equalities hold exactly."""
    equilibrium_basis: Float[Array, "n_af n_af"]
    """``Z``: projector onto the commands that keep them holding; every equilibrium
    command is ``b_p + Z w`` (``Z = I`` when every command is in equilibrium)."""


def force_response(system: ContactSystem, action: Action) -> ForceResponse:
    """Contact forces as an affine function of ``b_D``, and the commands in equilibrium.

    One pseudo-inverse of the force equalities' matrix ``A`` (eqs. 7, 8, 10) gives
    both: the least-norm solution ``A^+ [-F; b_D; 0]`` is linear in the right-hand
    side, and its residual ``(I - A A^+)(r_0 + B b_D)`` is affine in ``b_D`` too.
    When the system is over-determined for some commands (e.g. a force-controlled
    direction the contacts leave free must balance exactly), only commands on an
    affine subspace have an exact equilibrium; the QP is solved on it.
    """
    l, d, n = system.jacobian.shape
    n_af = action.D.shape[0]
    dtype = system.jacobian.dtype
    matrix, rhs = force_equalities(system, action)
    matrix_pinv = _linalg.pinv(matrix)
    rhs_without_command = rhs.at[n : n + n_af].set(0.0)
    lambda_0 = (matrix_pinv @ rhs_without_command)[: l * d].reshape(l, d)
    gain = matrix_pinv[: l * d, n : n + n_af].reshape(l, d, n_af)

    # Residual r(b) = P (r_0 + B b), P = I - A A^+, B selects the force-control rows.
    outside = jnp.eye(matrix.shape[0], dtype=dtype) - matrix @ matrix_pinv
    residual_gain = outside[:, n : n + n_af]
    residual_0 = outside @ rhs_without_command
    # residual_gain is a projector's columns: its singular values are O(1) or rounding
    # noise, so rank is decided with an absolute cutoff (a relative one, as in pinv,
    # would invert pure noise when every command is in equilibrium).
    cutoff = float(jnp.finfo(dtype).eps) ** 0.5
    if n_af == 0:
        return ForceResponse(lambda_0, gain, jnp.zeros(0, dtype), jnp.zeros((0, 0), dtype))
    residual_gain_pinv = _linalg.pinv_with_cutoff(residual_gain, jnp.asarray(cutoff, dtype))
    offset = -residual_gain_pinv @ residual_0
    basis = jnp.eye(n_af, dtype=dtype) - residual_gain_pinv @ residual_gain
    return ForceResponse(lambda_0, gain, offset, basis)


def _cone_directions(d: int, friction_facets: int, dtype: jnp.dtype) -> tuple[Array, float]:
    """Unit tangent directions of the cone's facets and the factor on ``mu``."""
    if d == 2:
        return jnp.array([[1.0], [-1.0]], dtype), 1.0
    if d == 3:
        if friction_facets < 3:
            raise ValueError(f"friction_facets: expected an int >= 3 for spatial contacts, got {friction_facets}")
        angles = 2.0 * np.pi * np.arange(friction_facets) / friction_facets
        directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        # Inscribed pyramid: facet k at distance mu lambda_n cos(pi/K) from the axis.
        return jnp.asarray(directions, dtype), float(np.cos(np.pi / friction_facets))
    raise ValueError(f"system.jacobian: expected d = 2 or 3 rows per contact, got d = {d}")


def _contact_rows(
    system: ContactSystem, lambda_0: Array, gain: Array, min_normal_force: ArrayLike, friction_facets: int, inscribed: bool
) -> tuple[list[Array], list[Array], list[Array], list[Array]]:
    """Rows ``rows @ x <= bound`` of eqs. (5)-(6) for contact forces ``lambda_0 + gain x``.

    Returns lists (normal rows, cone rows) of rows, bounds, which apply, and each
    row's margin weight (``lambda_n - n_min`` has weight 1; a cone facet's slack is
    ``sqrt(1 + mu^2)`` times the sticking score it bounds). ``inscribed``: the spatial
    pyramid inside the circular cone (conservative: what the QPs use); else the one
    around it (every force inside the cone meets it: a relaxation, for
    :func:`force_margin_bound`). Planar cones are exact either way.
    """
    l, d, _ = system.jacobian.shape
    dtype = system.jacobian.dtype
    n_x = gain.shape[-1]
    _check_shape(min_normal_force, ((), (l,)), f"() or ({l},) (one per contact)", "min_normal_force")
    min_normal = jnp.broadcast_to(jnp.asarray(min_normal_force, dtype), (l,))

    # eq. (5) with a margin: -lambda_n <= -n_min.
    normal_rows = -gain[:, 0, :]
    normal_bound = lambda_0[:, 0] - min_normal
    normal_used = system.active

    # eq. (6), polyhedral: dir . lambda_t - mu c lambda_n <= 0.
    directions, factor = _cone_directions(d, friction_facets, dtype)
    factor = factor if inscribed else 1.0
    k = directions.shape[0]
    mu = (factor * system.mu)[:, None, None]
    tangential_gain = jnp.einsum("kt,lta->lka", directions, gain[:, 1:, :])
    cone_rows = tangential_gain - mu * gain[:, None, 0, :]
    cone_value_0 = jnp.einsum("kt,lt->lk", directions, lambda_0[:, 1:]) - mu[:, :, 0] * lambda_0[:, None, 0]
    cone_bound = -cone_value_0
    sticking = jnp.logical_and(system.active, ~system.sliding)
    cone_used = jnp.broadcast_to(sticking[:, None], (l, k))

    rows = [normal_rows, cone_rows.reshape(l * k, n_x)]
    bounds = [normal_bound, cone_bound.reshape(l * k)]
    used = [normal_used, cone_used.reshape(l * k)]
    weights = [jnp.ones(l, dtype), jnp.repeat(jnp.sqrt(1.0 + system.mu**2), k)]
    return rows, bounds, used, weights


def _check_shape(value: ArrayLike, allowed: tuple[tuple[int, ...], ...], text: str, name: str) -> None:
    """One-line ``ValueError`` unless ``value``'s shape is one of ``allowed`` (static:
    works on tracers too)."""
    shape = tuple(jnp.shape(value))
    if shape not in allowed:
        raise ValueError(f"{name}: expected shape {text}, got {shape}")


def _check_action(system: ContactSystem, action: Action) -> None:
    """``C`` ``(n_av, n)``, ``b_C`` ``(n_av,)``, ``D`` ``(n_af, n)`` with ``n_av + n_af = n_a``."""
    n, n_a = system.n, system.n_actuated
    n_av = jnp.shape(action.C)[0] if jnp.ndim(action.C) == 2 else 0
    _check_shape(action.C, ((n_av, n),), f"(n_av, {n}) (n = {n} coordinates)", "action.C")
    if n_av > n_a:
        raise ValueError(f"action.C: expected at most n_a = {n_a} rows, got {n_av}")
    _check_shape(action.b_C, ((n_av,),), f"({n_av},) (one entry per row of C)", "action.b_C")
    _check_shape(action.D, ((n_a - n_av, n),), f"({n_a - n_av}, {n}) (n_af = n_a - n_av = {n_a} - {n_av} rows)", "action.D")


def force_constraints(
    system: ContactSystem,
    action: Action,
    min_normal_force: ArrayLike = 1.0,
    friction_facets: int = 8,
    max_force: ArrayLike | None = None,
) -> ForceConstraints:
    """The QP's constraints as rows ``rows @ b_D <= bound`` (see the module docstring)."""
    _check_action(system, action)
    n_af = action.D.shape[0]
    dtype = system.jacobian.dtype
    if max_force is not None:
        _check_shape(max_force, ((), (n_af,)), f"() or ({n_af},) (one per force-controlled direction)", "max_force")
    response = force_response(system, action)
    rows, bounds, used, weights = _contact_rows(
        system, response.lambda_0, response.gain, min_normal_force, friction_facets, inscribed=True
    )
    is_budget = [jnp.zeros(row.shape[0], bool) for row in rows]
    if max_force is not None:
        budget = jnp.broadcast_to(jnp.asarray(max_force, dtype), (n_af,))
        eye = jnp.eye(n_af, dtype=dtype)
        finite = jnp.isfinite(budget)  # an infinite budget is no constraint
        rows += [eye, -eye]
        bounds += [jnp.where(finite, budget, 1.0)] * 2
        used += [finite, finite]
        weights += [jnp.zeros(2 * n_af, dtype)]
        is_budget += [jnp.ones(2 * n_af, bool)]
    rows_all = jnp.concatenate(rows, axis=0)
    used_all = jnp.concatenate(used)
    return ForceConstraints(
        response=response,
        rows=jnp.where(used_all[:, None], rows_all, 0.0),
        bound=jnp.where(used_all, jnp.concatenate(bounds), 1.0),
        used=used_all,
        margin_weight=jnp.where(used_all, jnp.concatenate(weights), 0.0),
        budget=used_all & jnp.concatenate(is_budget),
    )


# ---------------------------------------------------------------------------------
# A differentiable inequality-constrained QP: min 1/2 x'Qx + q'x  s.t.  Gx <= h.


def _qpax_solve(Q: Array, q: Array, G: Array, h: Array, max_iter: int = _MAX_ITER) -> tuple[Array, Array]:
    """qpax's interior point solve of ``max_iter`` iterations; returns ``(x, z)``
    (possibly non-finite on failure)."""
    dtype = Q.dtype
    # XLA's GPU compiler (JAX 0.11.2's CUDA build) failed to emit the Triton fusion
    # that qpax's remove_inf_constraints forms when it fused the margin LP's h (a
    # concatenation with a scalar) into it, for 2 to 32 problems under vmap
    # (benchmarks/gpu_margin_lp_sizes.py). The barrier keeps the operands' producers
    # out of qpax's fusions; it changes no value.
    Q, q, G, h = jax.lax.optimization_barrier((Q, q, G, h))
    # qpax mixes Python ints/bools with arrays and relies on implicit rank promotion;
    # the project's strict settings would reject it, so relax them inside the call.
    with jax.numpy_dtype_promotion("standard"), jax.numpy_rank_promotion("allow"):
        x, _, z, _, _, _ = qpax.solve_qp(
            Q,
            q,
            jnp.zeros((0, q.shape[0]), dtype),
            jnp.zeros((0,), dtype),
            G,
            h,
            solver_tol=float(jnp.finfo(dtype).eps) ** 0.75,
            max_iter=max_iter,
        )
    return x.astype(dtype), z.astype(dtype)


@functools.partial(jax.custom_jvp, nondiff_argnums=(4,))
def _qp(Q: Array, q: Array, G: Array, h: Array, max_iter: int = _MAX_ITER) -> tuple[Array, Array]:
    """``(x, z)``: primal and inequality-dual solution of the QP above (``max_iter``
    static)."""
    return _qpax_solve(Q, q, G, h, max_iter)


@_qp.defjvp
def _qp_jvp(max_iter: int, primals: tuple, tangents: tuple) -> tuple:
    """Differentiate the KKT conditions ``Qx + q + G'z = 0``, ``z_i (h - Gx)_i = 0``.

    Linearized: ``Q dx + G' dz = -(dQ x + dq + dG' z)`` and
    ``-z_i G_i dx + s_i dz_i = -z_i (dh_i - dG_i x)`` with slack ``s = h - Gx``.
    ``s`` and ``z`` are floored at ``sqrt(eps)`` (as qpax does), which keeps the
    system nonsingular at weakly active constraints; each complementarity row is
    scaled by ``1 / (s_i + z_i)`` so active and inactive rows are both O(1).
    """
    Q, q, G, h = primals
    dQ, dq, dG, dh = tangents
    x, z = _qpax_solve(Q, q, G, h, max_iter)
    dtype = Q.dtype
    finite = jnp.logical_and(jnp.all(jnp.isfinite(x)), jnp.all(jnp.isfinite(z)))
    x_safe = jnp.where(finite, x, 0.0)
    z_safe = jnp.where(finite, z, 0.0)
    floor = jnp.sqrt(jnp.finfo(dtype).eps)
    slack = jnp.maximum(h - G @ x_safe, floor)
    dual = jnp.maximum(z_safe, floor)
    weight = 1.0 / (slack + dual)
    n, p = q.shape[0], h.shape[0]
    kkt = jnp.concatenate(
        [
            jnp.concatenate([0.5 * (Q + Q.T), G.T], axis=1),
            jnp.concatenate([-(weight * dual)[:, None] * G, jnp.diag(weight * slack)], axis=1),
        ],
        axis=0,
    )
    rhs = jnp.concatenate([-(dQ @ x_safe + dq + dG.T @ z_safe), -(weight * dual) * (dh - dG @ x_safe)])
    step = jnp.linalg.solve(kkt, rhs)
    step = jnp.where(finite, step, 0.0)
    return (x, z), (step[:n], step[n : n + p])


def _normalize(rows: Array, bound: Array, used: Array) -> tuple[Array, Array, Array]:
    """Unit-norm rows and O(1) bounds: ``(rows', bound', scale)`` with ``x' = x / scale``.

    Why: the interior point method's floors and tolerances are absolute, so the data
    must be O(1) for them to mean the same on a 0.5 kg block and a 50 kg one.
    """
    dtype = rows.dtype
    norms = _linalg.safe_norm(rows)
    # Rows at rounding level (a budget row of a direction the equilibrium fixes,
    # ``e_k Z`` with ``Z`` a projector) are zero rows: scaled to unit norm, their
    # bound would dwarf every real one.
    tiny = jnp.finfo(dtype).eps ** 0.5 * jnp.maximum(jnp.max(norms), 1.0)
    has_row = jnp.logical_and(used, norms > tiny)
    unit_rows = jnp.where(has_row[:, None], rows / jnp.where(has_row, norms, 1.0)[:, None], 0.0)
    unit_bound = jnp.where(has_row, bound / jnp.where(has_row, norms, 1.0), bound)
    scale = jnp.maximum(jnp.max(jnp.where(used, jnp.abs(unit_bound), 0.0)), jnp.finfo(dtype).tiny ** 0.25)
    scaled_bound = jnp.where(used, unit_bound / scale, 1.0)
    return unit_rows, scaled_bound, scale


def _in_equilibrium(system: ContactSystem, action: Action, b_D: Array) -> Array:
    """Whether the force equalities (eqs. 7, 8, 10) hold exactly at ``b_D``: only then
    are the least-norm contact forces the system's, not a least-squares fit."""
    eps = float(jnp.finfo(system.jacobian.dtype).eps)
    matrix, rhs = force_equalities(system, Action(C=action.C, b_C=action.b_C, D=action.D, b_D=b_D))
    solution = _linalg.pinv(matrix) @ rhs
    residual = _linalg.safe_norm(matrix @ solution - rhs)
    return residual <= eps**0.5 * jnp.maximum(_linalg.safe_norm(rhs), 1.0)


# Jitted here (it composes with an outer jit/vmap/grad): run eagerly, the interior
# point loops and pinvs dispatch op by op and a single call takes tens of seconds.
@functools.partial(jax.jit, static_argnames=("friction_facets",))
def force_command(
    system: ContactSystem,
    action: Action,
    min_normal_force: ArrayLike = 1.0,
    friction_facets: int = 8,
    max_force: ArrayLike | None = None,
) -> ForceCommand:
    """The least-norm force command keeping contacts engaged and sticking (Sec. V-A).

    Solves the QP of the module docstring for ``b_D``; the velocity command
    (``C``, ``b_C``) and the force directions ``D`` of ``action`` are kept, its
    ``b_D`` is ignored. Differentiable (forward and reverse mode) in every array of
    ``system``, ``action``, ``min_normal_force`` and ``max_force``; gradients are
    those of the solution's active set (exact away from active-set changes).

    Args:
      system: one contact system (batch with ``jax.vmap``).
      action: one HFVC action; only ``C``, ``b_C``, ``D`` matter.
      min_normal_force: the smallest normal force ``n_min`` every active contact
        must carry, in force units; a scalar or one per contact ``(l,)``.
      friction_facets: facets of the inscribed friction pyramid of spatial
        contacts (ignored when planar: the planar cone is exact). Static.
      max_force: optional budget ``|b_D|_inf <= max_force`` (scalar or ``(n_af,)``;
        ``inf`` entries impose nothing, so one compiled function serves both).

    Returns:
      A :class:`ForceCommand`. Where the constraints can't be met, ``feasible`` is
      ``False``, ``status`` is ``INFEASIBLE`` and ``b_D`` is the command closest to
      meeting the guards (smallest largest distance to a constraint's half-space, in
      ``b_D`` space) within the budget (unless no command in equilibrium is);
      ``violation`` says by how much, in contact-force units. Phase 2 (the
      least-norm QP) is then skipped by a ``lax.cond``, which saves its solve for
      one problem; under ``jax.vmap`` both branches run, as before.

    Examples:
      >>> import dataclasses, jaxscore
      >>> from optimize.force import force_command, SOLVED
      >>> system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> command = force_command(system, action, min_normal_force=1.0)
      >>> int(command.status) == SOLVED, bool(command.feasible)
      (True, True)
      >>> # Pressing down: the finger's friction must carry the ground's 0.3 (mg + b_D),
      >>> # so b_D = 0.3 mg / (0.8 - 0.3) = 5.886 N.
      >>> round(float(command.b_D[0]), 3)
      5.886
      >>> scores = jaxscore.scores(system, dataclasses.replace(action, b_D=command.b_D))
    """
    l, d, n = system.jacobian.shape
    n_af = action.D.shape[0]
    dtype = system.jacobian.dtype
    eps = float(jnp.finfo(dtype).eps)
    constraints = force_constraints(system, action, min_normal_force, friction_facets, max_force)
    rows, bound, used = constraints.rows, constraints.bound, constraints.used

    response = constraints.response

    def contact_force_at(b_D: Array) -> Array:
        return response.lambda_0 + response.gain @ b_D

    def violation_at(b_D: Array) -> Array:
        return jnp.maximum(jnp.max(jnp.where(used, rows @ b_D - bound, 0.0)), 0.0)

    # Solve over equilibrium commands b = b_p + Z w; |w|^2 = |b - b_p|^2 + |(I - Z) w|^2
    # and b_p is orthogonal to range(Z), so min |w|^2 gives min |b|^2 with (I - Z) w = 0.
    offset, basis = response.equilibrium_offset, response.equilibrium_basis
    unit_rows, scaled_bound, scale = _normalize(rows @ basis, bound - rows @ offset, used)
    tol = 10.0 * eps**0.5  # relative to `scale`, in the normalized problem

    if n_af == 0:
        b_D = jnp.zeros((0,), dtype)
        phase1_violation = violation_at(b_D) / scale
        solved = phase1_violation <= tol
        status = jnp.where(solved, SOLVED, INFEASIBLE)
    else:
        p = unit_rows.shape[0]
        # Phase 1 over (b', t, u): least largest guard violation t >= 0 and budget
        # violation u >= 0, u weighted _BUDGET_PENALTY (always feasible). The budget
        # is a hard limit: an exact penalty, so u = 0 wherever the budget admits an
        # equilibrium command (t alone on every row let the least-violation command
        # of infeasible guards exceed the budget, by up to 1.9x on the benchmark).
        reg = _PHASE1_REGULARIZATION
        is_budget = constraints.budget[:, None]
        phase1_Q = reg * jnp.eye(n_af + 2, dtype=dtype)
        phase1_q = jnp.zeros(n_af + 2, dtype).at[n_af].set(1.0).at[n_af + 1].set(_BUDGET_PENALTY)
        phase1_G = jnp.concatenate(
            [
                jnp.concatenate([unit_rows, jnp.where(is_budget, 0.0, -1.0), jnp.where(is_budget, -1.0, 0.0)], axis=1),
                jnp.zeros((2, n_af + 2), dtype).at[0, n_af].set(-1.0).at[1, n_af + 1].set(-1.0),
            ],
            axis=0,
        )
        phase1_h = jnp.concatenate([scaled_bound, jnp.zeros(2, dtype)])
        phase1_x, _ = _qp(phase1_Q, phase1_q, phase1_G, phase1_h)
        phase1_finite = jnp.all(jnp.isfinite(phase1_x))
        phase1_b = jnp.where(phase1_finite, phase1_x[:n_af], 0.0)
        phase1_violation = jnp.where(
            phase1_finite, jnp.maximum(jnp.max(unit_rows @ phase1_b - scaled_bound), 0.0), jnp.inf
        )
        can_meet = phase1_violation <= tol

        def least_norm_command() -> tuple[Array, Array]:
            # Phase 2: the least-norm command, accepted only if its KKT conditions hold.
            x, z = _qp(jnp.eye(n_af, dtype=dtype), jnp.zeros(n_af, dtype), unit_rows, scaled_bound, _QP_MAX_ITER)
            finite = jnp.logical_and(jnp.all(jnp.isfinite(x)), jnp.all(jnp.isfinite(z)))
            x = jnp.where(finite, x, 0.0)
            z = jnp.where(finite, z, 0.0)
            slack = scaled_bound - unit_rows @ x
            optimal = jnp.all(
                jnp.stack(
                    [
                        finite,
                        jnp.max(jnp.abs(x + unit_rows.T @ z)) <= tol * jnp.maximum(1.0, jnp.max(jnp.abs(x))),
                        jnp.min(slack) >= -tol,
                        jnp.min(z) >= -tol,
                        jnp.max(jnp.abs(z * slack)) <= tol * jnp.maximum(1.0, jnp.max(jnp.abs(z))),
                    ]
                )
            )
            return x, optimal

        def phase1_only() -> tuple[Array, Array]:
            return jnp.zeros(n_af, dtype), jnp.zeros((), bool)

        # Where phase 1 can't meet the constraints its point is the answer whatever
        # phase 2 gives (`solved` needs both), so phase 2 runs only where it can.
        x, optimal = jax.lax.cond(can_meet, least_norm_command, phase1_only)
        solved = jnp.logical_and(can_meet, optimal)
        b_D = offset + basis @ (scale * jnp.where(solved, x, phase1_b))
        status = jnp.where(solved, SOLVED, jnp.where(can_meet, NOT_CONVERGED, INFEASIBLE))

    in_equilibrium = _in_equilibrium(system, action, b_D)
    status = jnp.where(in_equilibrium, status, NO_EQUILIBRIUM).astype(jnp.int32)
    violation = violation_at(b_D)
    feasible = jnp.logical_and(in_equilibrium, violation <= tol * scale)
    feasible = jnp.logical_and(feasible, status != INFEASIBLE)
    return ForceCommand(
        b_D=b_D,
        feasible=feasible,
        violation=violation,
        status=status,
        contact_force=contact_force_at(b_D),
    )


def _margin_at(rows: Array, bound: Array, used: Array, weight: Array, cap: Array, x: Array) -> Array:
    """``min`` over the scored rows of ``(bound - rows @ x) / weight``, at most ``cap``."""
    slack = bound - rows @ x
    scored = used & (weight > 0)
    per_row = jnp.where(scored, slack / jnp.where(scored, weight, 1.0), jnp.inf)
    return jnp.minimum(jnp.min(per_row), cap)


def _max_margin(
    rows: Array, bound: Array, used: Array, weight: Array, cap: Array, proximal_steps: int = 0, max_iter: int = _MAX_ITER
) -> tuple[Array, Array]:
    """``x`` maximizing :func:`_margin_at`: the LP ``max t`` s.t. ``rows x + weight t <= bound``,
    ``t <= cap``, by qpax with a tiny ``|x|^2 + t^2`` regularization (``t`` optimal to
    about 1e-6 of the data scale where the solution is O(1) in those units). Each row
    is scaled to unit norm and the data by one scale (as :func:`force_command` does),
    which changes neither the feasible set nor the maximizer.

    The regularization lowers ``t`` by about ``reg |x*|^2``. ``proximal_steps`` more
    solves, each regularized about the previous solution (``|x - x_k|^2``: proximal
    point iterations), remove that bias (measured: 3e-4 of a spatial problem's
    margin of -0.054 with none; the certificate needs it, :func:`force_margin_bound`).
    Returns ``(x, solved)``; a non-finite solution comes back as 0, ``solved`` false."""
    dtype = rows.dtype
    n_x = rows.shape[1]
    augmented = jnp.concatenate([rows, weight[:, None]], axis=1)
    augmented = jnp.concatenate([augmented, jnp.zeros((1, n_x + 1), dtype).at[0, n_x].set(1.0)], axis=0)
    # bound with cap appended, by a select rather than a concatenation: XLA's GPU
    # compiler (JAX 0.11.2's CUDA build) failed to emit the Triton fusion holding a
    # concatenation of a vector with a scalar under vmap over 5 to 32 problems
    # (benchmarks/gpu_margin_lp_sizes.py); same values.
    right = jnp.where(jnp.arange(bound.shape[0] + 1) < bound.shape[0], jnp.pad(bound, (0, 1)), cap)
    unit_rows, scaled_bound, scale = _normalize(augmented, right, jnp.concatenate([used, jnp.ones(1, bool)]))
    reg = _PHASE1_REGULARIZATION
    linear = jnp.zeros(n_x + 1, dtype).at[n_x].set(-1.0)
    x = jnp.zeros(n_x + 1, dtype)
    solved = jnp.ones((), bool)
    for _ in range(1 + proximal_steps):
        # min reg/2 |x - x_k|^2 - t  (x_k = 0 first)
        x_next, _ = _qp(reg * jnp.eye(n_x + 1, dtype=dtype), linear - reg * x, unit_rows, scaled_bound, max_iter)
        finite = jnp.all(jnp.isfinite(x_next))
        solved = solved & finite
        x = jnp.where(finite, x_next, x)
    return scale * jnp.where(solved, x, 0.0)[:n_x], solved


def _default_margin_cap(system: ContactSystem, min_normal_force: ArrayLike) -> Array:
    """``1 + |F| + max n_min``: the objective's force scale, the margin LPs' cap on ``t``."""
    l = system.jacobian.shape[0]
    dtype = system.jacobian.dtype
    min_normal = jnp.max(jnp.broadcast_to(jnp.asarray(min_normal_force, dtype), (l,)))
    return 1.0 + _linalg.safe_norm(system.external_force) + min_normal


class ForceMargin(NamedTuple):
    """Result of :func:`margin_force_command` (a pytree; ``jax.vmap`` stacks every field)."""

    b_D: Float[Array, " n_af"]
    """Force command maximizing the smallest force-score margin (within the budget)."""
    margin: Float[Array, ""]
    """``min(lambda_n,i - n_min, stick_i)`` at ``b_D`` over the constrained contacts,
    stick measured on the pyramid (a lower bound of eq. 20's), capped at ``max_margin``.
    Positive: every engaging and sticking score is positive at ``b_D``."""
    in_equilibrium: Bool[Array, ""]
    """Whether the force equalities hold exactly at ``b_D``."""
    contact_force: Float[Array, "l d"]
    """Least-norm contact forces ``lambda`` at ``b_D``."""


@functools.partial(jax.jit, static_argnames=("friction_facets",))
def margin_force_command(
    system: ContactSystem,
    action: Action,
    min_normal_force: ArrayLike = 0.0,
    friction_facets: int = 8,
    max_force: ArrayLike | None = None,
    max_margin: ArrayLike | None = None,
) -> ForceMargin:
    """The force command with the largest smallest engaging / sticking margin.

    For fixed ``C``, ``b_C`` and ``D`` the contact forces are affine in ``b_D`` (see
    :func:`force_response`), each engaging score ``lambda_n,i - n_min`` is linear in
    it and each sticking score (eq. 20, on the inscribed pyramid: conservative) is
    concave. So the best force command for "every score positive" is the linear
    program::

        maximize    t
        subject to  lambda_n,i - n_min >= t                   active contacts
                    (mu c lambda_n,i - u_k . lambda_t,i) / sqrt(1 + mu^2) >= t
                                                              active sticking ones
                    |b_D|_inf <= f_max,  t <= max_margin,  equilibrium (as force_command)

    solved by qpax with a tiny ``|b_D|^2 + t^2`` regularization (``t`` is optimal to
    about 1e-6 of the data scale). :func:`force_command` is the least-norm command
    *meeting* ``n_min`` and the cones, which puts it on their boundary (a margin of
    0); this one puts it as far inside as the budget allows, which is what the
    optimizer's starts need.

    Args:
      system: one contact system (batch with ``jax.vmap``).
      action: one HFVC action; only ``C``, ``b_C``, ``D`` matter.
      min_normal_force: ``n_min``, scalar or per contact ``(l,)``.
      friction_facets: facets of the spatial pyramid (static; planar cones are exact).
      max_force: optional budget ``|b_D|_inf <= max_force`` (``inf`` entries: none).
      max_margin: cap on ``t``, so the program stays bounded without a budget
        (default ``1 + |F| + max n_min``, the objective's force scale).

    Returns:
      A :class:`ForceMargin`.

    Examples:
      >>> import jaxscore
      >>> from optimize.force import margin_force_command
      >>> system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> best = margin_force_command(system, action, min_normal_force=1.0, max_force=50.0)
      >>> bool(best.margin > 0), bool(best.in_equilibrium)
      (True, True)
    """
    n_af = action.D.shape[0]
    dtype = system.jacobian.dtype
    constraints = force_constraints(system, action, min_normal_force, friction_facets, max_force)
    rows, bound, used = constraints.rows, constraints.bound, constraints.used
    response = constraints.response
    weight = constraints.margin_weight
    if max_margin is None:
        max_margin = _default_margin_cap(system, min_normal_force)
    cap = jnp.asarray(max_margin, dtype)

    offset, basis = response.equilibrium_offset, response.equilibrium_basis
    if n_af == 0:
        b_D = jnp.zeros((0,), dtype)
    else:
        b_D = offset + basis @ _max_margin(rows @ basis, bound - rows @ offset, used, weight, cap, max_iter=_LP_MAX_ITER)[0]
        if max_force is not None:  # interior point rounding: never past the budget
            budget = jnp.broadcast_to(jnp.asarray(max_force, dtype), (n_af,))
            b_D = jnp.clip(b_D, -budget, budget)

    return ForceMargin(
        b_D=b_D,
        margin=_margin_at(rows, bound, used, weight, cap, b_D),
        in_equilibrium=_in_equilibrium(system, action, b_D),
        contact_force=response.lambda_0 + response.gain @ b_D,
    )


# Proximal re-solves of the bound's LP (_max_margin): its regularization's bias is
# what decides a certificate near 0.
_BOUND_PROXIMAL_STEPS = 2


@functools.partial(jax.jit, static_argnames=("friction_facets",))
def force_margin_bound(
    system: ContactSystem,
    particular: Float[Array, " k"],
    null_projector: Float[Array, "k k"],
    min_normal_force: ArrayLike = 0.0,
    friction_facets: int = 16,
    max_margin: ArrayLike | None = None,
) -> Float[Array, ""]:
    """An upper bound of ``min(lambda_n,i - n_min, S_stick,i)`` over every action.

    Whatever the action, its least-norm forces are ``x_0 + P_{:,a} y`` for some
    ``y`` in the actuated space (:mod:`optimize._equilibrium`: ``x_0``, ``P`` are
    ``particular``, ``null_projector`` of the system-only equalities, eqs. 7-8). So
    the largest smallest engaging / sticking margin any action can have is at most
    that of the linear program::

        maximize    t          over y and t
        subject to  lambda_n,i - n_min >= t                   active contacts  (eq. 19)
                    (mu lambda_n,i - u_k . lambda_t,i) / sqrt(1 + mu^2) >= t
                                                              active sticking ones
                    t <= max_margin,   lambda = lambda_0 + P_{lambda,a} y

    with the friction pyramid *around* the circular cone (each facet touches it, so
    every force inside the cone meets it: eq. 20's score is at most the facet's
    slack) and no budget: a relaxation, whose optimum bounds the true one from above.
    Planar cones are exact. A negative value is a certificate: no velocity command
    and force command keeps every contact engaged by ``n_min`` and every sticking
    contact strictly inside its cone; the desired contact modes cannot all be kept
    (``optimize.RESULTS.forces_infeasible``). Where the solve fails it returns
    ``max_margin`` (no certificate). Solved by qpax like
    :func:`margin_force_command` (``t`` to about 1e-6 of the data scale; checked
    against scipy's ``linprog`` in ``tests/test_force_bound.py``). It holds where the
    force equalities are consistent: the core's least-squares forces of an action
    without equilibrium need not lie on that affine set.

    Args:
      system: one contact system with its desired modes (batch with ``jax.vmap``).
      particular, null_projector: :func:`optimize._equilibrium.static_forces` of it.
      min_normal_force: ``n_min``, scalar or per contact ``(l,)``.
      friction_facets: facets of the spatial pyramid (static).
      max_margin: cap on ``t`` (default ``1 + |F| + max n_min``).

    Examples:
      >>> import jaxscore
      >>> from optimize._equilibrium import static_forces
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> x_0, projector, _ = static_forces(system)
      >>> bool(force_margin_bound(system, x_0, projector, 1.0) > 0)
      True
    """
    l, d, _ = system.jacobian.shape
    dtype = system.jacobian.dtype
    contacts = l * d
    k = contacts + system.n_actuated
    _check_shape(particular, ((k,),), f"({k},) (l d + n_a)", "particular")
    _check_shape(null_projector, ((k, k),), f"({k}, {k}) (l d + n_a)", "null_projector")
    lambda_0 = particular[:contacts].reshape(l, d)
    gain = null_projector[:contacts, contacts:].reshape(l, d, -1)  # lambda = lambda_0 + gain y
    rows, bounds, used, weights = _contact_rows(system, lambda_0, gain, min_normal_force, friction_facets, inscribed=False)
    rows, bound, used, weight = (jnp.concatenate(v, axis=0) for v in (rows, bounds, used, weights))
    rows = jnp.where(used[:, None], rows, 0.0)
    bound = jnp.where(used, bound, 1.0)
    weight = jnp.where(used, weight, 0.0)
    cap = jnp.asarray(_default_margin_cap(system, min_normal_force) if max_margin is None else max_margin, dtype)
    if gain.shape[-1] == 0:  # nothing actuated: the forces are lambda_0
        return _margin_at(rows, bound, used, weight, cap, jnp.zeros((0,), dtype))
    y, solved = _max_margin(rows, bound, used, weight, cap, proximal_steps=_BOUND_PROXIMAL_STEPS)
    # A failed solve bounds nothing: report the cap (no certificate).
    return jnp.where(solved, _margin_at(rows, bound, used, weight, cap, y), cap)
