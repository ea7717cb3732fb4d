"""The action-search problem: a contact system, its goal ``G v = b_G``, and the
goal-compatible space velocity commands live in.

Goal inclusion (the plan's motion is the only one the command allows): every ``v``
with ``N v = 0`` and ``C v = b_C`` must satisfy ``G v = b_G``. That holds iff

* ``rank([N; C]) = rank([N; C; G])`` (``G``'s rows lie in ``Row([N; C])``), and
* the stacked system ``N v = 0, C v = b_C, G v = b_G`` is consistent.

We search ``C`` inside the *goal-compatible space* of the ICRA 2019 hybrid servoing
paper: actuated directions orthogonal to ``Null([N; G])`` (its basis ``B_c``). Any
``C`` there with ``b_C = C v*`` (``v*`` a solution of ``N v = 0, G v = b_G``) is
consistent with the goal; with ``n_av_min = rank([N; G]) - rank(N)`` rows that are
independent of ``Row(N)`` (exactly when ``S_crash > 0``) it realizes it.

Extra velocity-controlled rows (``n_av > n_av_min``) are taken from the actuated
directions orthogonal to the compatible space; they command ``C v*`` too, so the goal
still holds. :class:`ActionProblem` stores one orthonormal basis of the actuated
coordinates with the compatible directions first (``basis[:, :n_compatible]``).

Rank decisions use one tolerance, :func:`rank_tolerance`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxscore import _linalg
from jaxscore._nominal import natural_constraint
from jaxscore._types import Action, ContactSystem, _pytree_dataclass, _static
from jaxscore._validate import _check_finite, array_names, validate_system
from ._equilibrium import static_forces
from .force import force_margin_bound

FORCE_BOUND_TOLERANCE = 1e-5
"""Relative margin below which :func:`forces_infeasible` trusts the bound's sign:
``force_margin_bound < -FORCE_BOUND_TOLERANCE * (1 + |F| + n_min)``. The LP's value
agrees with scipy's ``linprog`` to about 1e-12 of that scale near 0
(``tests/test_force_bound.py``); the benchmark's certified problems lie below -1e-4."""


def rank_tolerance(dtype: Any) -> float:
    """Absolute tolerance on singular values of projector blocks (entries in [0, 1]).

    Projectors come out of ``pinv`` with errors of a few hundred ulps, so we use
    ``sqrt(eps)`` (1.5e-8 in float64, 3.5e-4 in float32) rather than the core's
    ``rank_rtol``: a direction whose cosine with ``Null([N; G])`` is below this is
    treated as compatible.
    """
    return float(np.sqrt(np.finfo(dtype).eps))


@_pytree_dataclass
class ActionProblem:
    """One action search: system, goal, and the precomputed goal-compatible basis.

    Build with :func:`make_problem`; batch by stacking leaves (``jax.vmap`` over
    :func:`make_problem` with a fixed ``n_av``). ``n_av`` is static.
    """

    system: ContactSystem
    """The contact system with its desired modes."""
    goal_matrix: Float[Array, "n_g n"]
    """``G`` of the goal ``G v = b_G``."""
    goal_rhs: Float[Array, " n_g"]
    """``b_G``."""
    basis: Float[Array, "n_a n_a"]
    """Orthonormal basis of the actuated coordinates (columns); the first
    ``n_compatible`` span the goal-compatible space ``B_c``."""
    n_compatible: Int[Array, ""]
    """Dimension of the goal-compatible space."""
    n_goal_rows: Int[Array, ""]
    """``n_av_min = rank([N; G]) - rank(N)``: velocity rows the goal needs."""
    goal_velocity: Float[Array, " n"]
    """``v* = [N; G]^+ [0; b_G]``, least-norm solution of ``N v = 0, G v = b_G``."""
    goal_residual: Float[Array, ""]
    """``|[N; G] v* - [0; b_G]| / (1 + |b_G|)``; nonzero: the goal contradicts ``N v = 0``."""
    goal_realizable: Bool[Array, ""]
    """Whether compatible actuated directions plus ``Row(N)`` span ``Row([N; G])``,
    i.e. some velocity command realizes the goal."""
    force_limit: Float[Array, ""]
    """Force budget ``|b_D|_inf <= force_limit`` (``inf``: none)."""
    min_normal_force: Float[Array, ""]
    """Every active contact must carry ``lambda_n >= min_normal_force`` (engage barrier)."""
    natural_pinv: Float[Array, "n ld"]
    """``N^+`` (for the optimizer's ``Lambda^+``, :mod:`optimize._velocity`)."""
    natural_projector: Float[Array, "n n"]
    """``P = N^+ N``, the projector onto ``Row(N)`` (crash surrogate, ``Lambda^+``)."""
    force_particular: Float[Array, " k"]
    """``x_0 = A_0^+ b_0`` of the system-only force equalities, ``k = l d + n_a``
    (:func:`optimize._equilibrium.static_forces`)."""
    force_null_projector: Float[Array, "k k"]
    """``I - A_0^+ A_0``, the projector onto their null space."""
    force_cutoff: Float[Array, ""]
    """Singular-value cutoff of the per-action force solve (absolute)."""
    force_margin_bound: Float[Array, ""]
    """Upper bound of every action's smallest margin ``min(lambda_n,i - n_min,
    S_stick,i)`` (:func:`optimize.force.force_margin_bound`); below
    ``-FORCE_BOUND_TOLERANCE`` times the force scale, no action keeps every contact
    engaged and sticking (:func:`forces_infeasible`)."""
    slide_contacts: Int[Array, " k"]
    """The contacts whose sliding scores the optimizer computes (``k <= l``; a contact
    may repeat). :func:`make_problem` lists every contact (``arange(l)``);
    :func:`with_slide_contacts` narrows a batch to its active sliding ones, which must
    all be listed: on planar and spatial benchmark groups the solver loss's gradient
    took 0.79-0.91x as long with 2 of 6-12 contacts (docs/optimize.md, "Sliding
    contacts only")."""
    n_av: int = _static()
    """Number of velocity-controlled directions (static)."""

    @property
    def n_af(self) -> int:
        return self.system.n_actuated - self.n_av


def force_scale(problem: ActionProblem) -> Array:
    """``1 + |F| + n_min``: the force unit of the objective and of the margin LPs
    (leading axes of a batch of problems are kept)."""
    return 1.0 + _linalg.safe_norm(problem.system.external_force) + problem.min_normal_force


def finite_force_limit(problem: ActionProblem) -> Array:
    """``force_limit`` with "no budget" (``inf``) read as ``1e12``: a finite bound
    for the QPs' box rows and the starts' clip."""
    limit = problem.force_limit
    return jnp.where(jnp.isfinite(limit), limit, 1e12)


def forces_infeasible(problem: ActionProblem) -> Bool[Array, ""]:
    """Whether no action keeps every active contact's ``lambda_n`` above ``n_min`` and
    every sticking contact inside its cone: the certificate of
    :attr:`ActionProblem.force_margin_bound` (status ``forces_infeasible``)."""
    return problem.force_margin_bound < -FORCE_BOUND_TOLERANCE * force_scale(problem)


def _rank(matrix: Array) -> Array:
    return _linalg.rank_from_projector(_linalg.row_space_projector(matrix))


def goal_velocity(system: ContactSystem, G: Array, b_G: Array) -> tuple[Array, Array, Array]:
    """``v* = [N; G]^+ [0; b_G]``, the projector onto ``Null([N; G])``, and the
    relative residual of ``N v* = 0, G v* = b_G`` (nonzero: the goal contradicts N)."""
    natural = natural_constraint(system)
    dtype = natural.dtype
    stacked = jnp.concatenate([natural, G], axis=0)  # [N; G]
    stacked_pinv = _linalg.pinv(stacked)
    rhs = jnp.concatenate([jnp.zeros(natural.shape[0], dtype), b_G])
    velocity = stacked_pinv @ rhs
    residual = _linalg.safe_norm(stacked @ velocity - rhs) / (1.0 + _linalg.safe_norm(b_G))
    null_projector = jnp.eye(system.n, dtype=dtype) - stacked_pinv @ stacked
    return velocity, null_projector, residual


def goal_space(system: ContactSystem, G: Array, b_G: Array) -> dict[str, Array]:
    """Jittable core of :func:`make_problem`: basis, ranks, ``v*`` and residuals."""
    n, n_a = system.n, system.n_actuated
    n_u = n - n_a
    dtype = system.jacobian.dtype
    natural = natural_constraint(system)
    velocity, null_projector, residual = goal_velocity(system, G, b_G)  # onto Null([N; G])
    rank_stacked = n - _linalg.rank_from_projector(null_projector)
    natural_pinv = _linalg.pinv(natural)
    natural_projector = natural_pinv @ natural  # row_space_projector(natural), sharing the pinv
    rank_natural = _linalg.rank_from_projector(natural_projector)
    if n_a == 0:
        basis = jnp.zeros((0, 0), dtype)
        n_compatible = jnp.zeros((), jnp.int32)
    else:
        # c = [0; c_a] is orthogonal to Null([N; G]) iff P_null[:, n_u:] c_a = 0: the
        # compatible space is that block's null space (its small singular directions).
        _, sigma, vt = jnp.linalg.svd(null_projector[:, n_u:], full_matrices=True)
        basis = vt[::-1].T  # ascending singular values: compatible directions first
        n_compatible = jnp.sum(sigma <= rank_tolerance(dtype)).astype(jnp.int32)
    compatible_rows = jnp.where(
        (jnp.arange(n_a, dtype=jnp.int32) < n_compatible)[:, None], basis.T, 0.0
    )
    compatible_rows = jnp.concatenate([jnp.zeros((n_a, n_u), dtype), compatible_rows], axis=1)
    realizable = _rank(jnp.concatenate([natural, compatible_rows], axis=0)) >= rank_stacked
    force_particular, force_null_projector, force_cutoff = static_forces(system)
    return dict(
        natural_pinv=natural_pinv,
        natural_projector=natural_projector,
        force_particular=force_particular,
        force_null_projector=force_null_projector,
        force_cutoff=force_cutoff,
        basis=basis,
        n_compatible=n_compatible,
        n_goal_rows=(rank_stacked - rank_natural).astype(jnp.int32),
        goal_velocity=velocity,
        goal_residual=residual,
        goal_realizable=realizable,
    )


_goal_space_jit = jax.jit(goal_space)


def _is_concrete(x: Any) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _check_inputs(system: ContactSystem, G: Array, b_G: Array, n_av: Any, force_limit: Array, min_normal_force: Array) -> None:
    """One-line ``ValueError`` for bad inputs of :func:`make_problem`: ``n_av`` not an
    integer, a non-scalar budget or minimum normal force; and, on concrete inputs, the
    system (:func:`jaxscore.validate_system`), non-finite goal entries, a budget not
    ``> 0`` (``inf``: none) and a minimum normal force not finite and ``>= 0``."""
    if n_av is not None and (isinstance(n_av, bool) or not isinstance(n_av, (int, np.integer))):
        raise ValueError(f"n_av: expected an integer, got {n_av!r}")
    for name, value in (("force_limit", force_limit), ("min_normal_force", min_normal_force)):
        if value.shape != ():
            raise ValueError(f"{name}: expected a scalar, got shape {tuple(value.shape)}")
    if all(_is_concrete(leaf) for leaf in jax.tree.leaves(system)):
        validate_system(system)
    if _is_concrete(G) and _is_concrete(b_G):
        for field, values in (("G", G), ("b_G", b_G)):
            _check_finite(np.asarray(values), 0, field, array_names("goal"))  # goal.G[0, 0]: ...
    if _is_concrete(force_limit) and not float(force_limit) > 0:
        raise ValueError(f"force_limit: expected a number > 0 (inf: no budget), got {float(force_limit)}")
    if _is_concrete(min_normal_force) and not (np.isfinite(float(min_normal_force)) and float(min_normal_force) >= 0):
        raise ValueError(f"min_normal_force: expected a finite number >= 0, got {float(min_normal_force)}")


def make_problem(
    system: ContactSystem,
    G: ArrayLike,
    b_G: ArrayLike,
    n_av: int | None = None,
    force_limit: ArrayLike = jnp.inf,
    min_normal_force: ArrayLike = 0.0,
) -> ActionProblem:
    """An :class:`ActionProblem` for ``system`` and goal ``G v = b_G``.

    Args:
      system: one contact system (its modes are the desired ones).
      G: ``(n_g, n)`` goal matrix, e.g. rows selecting the object's velocity.
      b_G: ``(n_g,)`` goal right-hand side.
      n_av: velocity-controlled directions; default ``rank([N; G]) - rank(N)``, the
        fewest that realize the goal. Required (an int) under ``jax.vmap``.
      force_limit: force budget ``|b_D|_inf <= force_limit``; default none.
      min_normal_force: smallest normal force every active contact must carry.

    Raises:
      ValueError: wrong goal shapes, ``n_av`` not an integer, a budget or minimum
        normal force that is not a scalar; and, checked when the inputs are concrete:
        a bad system (:func:`jaxscore.validate_system`), non-finite goal entries, a
        budget not ``> 0``, a minimum normal force not finite and ``>= 0``, ``n_av``
        outside what the goal allows. An inconsistent goal is *not* an error here:
        the solver reports it as ``RESULTS.goal_infeasible``.

    Examples:
      >>> import jax.numpy as jnp, jaxscore
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> G = jnp.array([[1.0, 0, 0, 0, 0]])  # the block's v_x ...
      >>> problem = make_problem(system, G, jnp.array([1.0]))  # ... is 1 m/s
      >>> problem.n_av, int(problem.n_goal_rows)
      (1, 1)
    """
    n, n_a = system.n, system.n_actuated
    dtype = system.jacobian.dtype
    G = jnp.asarray(G, dtype)
    b_G = jnp.asarray(b_G, dtype)
    if G.ndim == 1 and G.shape[0] == n:
        G = G[None, :]
    if G.ndim != 2 or G.shape[1] != n:
        raise ValueError(f"goal.G: expected shape (n_g, {n}) (n = {n} coordinates), got {tuple(G.shape)}")
    if b_G.shape != (G.shape[0],):
        raise ValueError(f"goal.b_G: expected shape ({G.shape[0]},) (one entry per row of G), got {tuple(b_G.shape)}")
    force_limit = jnp.asarray(force_limit, dtype)
    min_normal_force = jnp.asarray(min_normal_force, dtype)
    _check_inputs(system, G, b_G, n_av, force_limit, min_normal_force)
    space = (_goal_space_jit if _is_concrete(system.jacobian) else goal_space)(system, G, b_G)
    concrete = all(_is_concrete(v) for v in space.values())
    defaulted = n_av is None
    if defaulted:
        if not concrete:
            raise ValueError("n_av: must be given (an int) when make_problem runs under jit/vmap")
        n_av = int(space["n_goal_rows"])
    n_av = int(n_av)
    if defaulted and n_av > n_a:
        raise ValueError(
            f"n_av: the goal needs rank([N; G]) - rank(N) = {n_av} velocity-controlled directions, "
            f"more than the system's n_a = {n_a} actuated coordinates"
        )
    if not 0 <= n_av <= n_a:
        raise ValueError(f"n_av: expected 0 <= n_av <= n_a = {n_a}, got {n_av}")
    if concrete:
        needed, compatible = int(space["n_goal_rows"]), int(space["n_compatible"])
        goal_ok = float(space["goal_residual"]) <= rank_tolerance(dtype)
        if goal_ok and n_av < needed:
            raise ValueError(
                f"n_av: the goal needs at least rank([N; G]) - rank(N) = {needed} velocity-controlled directions, got {n_av}"
            )
        most = needed + n_a - compatible
        if goal_ok and n_av > most:
            raise ValueError(
                f"n_av: too large; at most {most} = n_av_min {needed} + n_a {n_a} - compatible {compatible} "
                f"velocity-controlled directions keep the goal, got {n_av}"
            )
    # A certificate: only its sign is used, so no derivative flows into it.
    bound = force_margin_bound(
        *jax.lax.stop_gradient((system, space["force_particular"], space["force_null_projector"], min_normal_force))
    )
    return ActionProblem(
        system=system,
        goal_matrix=G,
        goal_rhs=b_G,
        force_limit=force_limit,
        min_normal_force=min_normal_force,
        force_margin_bound=bound,
        slide_contacts=jnp.arange(system.jacobian.shape[0], dtype=jnp.int32),
        n_av=n_av,
        **space,
    )


def with_slide_contacts(problems: ActionProblem) -> ActionProblem:
    """``problems`` (one, or a batch: any leading axes) with :attr:`ActionProblem.slide_contacts`
    narrowed to each problem's active sliding contacts, padded to the batch's largest
    count with a contact that does not slide (``k = 0`` when none slides). The
    optimizer's results are those of the unnarrowed problems up to rounding (each
    contact's sliding score depends on its own rows only: :func:`jaxscore.local_velocity_commands`).

    Host-side (numpy on the concrete masks); :func:`optimize.search_batch` applies it.

    Raises:
      ValueError: ``problems`` are traced (under ``jit``/``vmap``): the count ``k``
        is a shape, so it must be known here.

    Examples:
      >>> import jax.numpy as jnp, jaxscore
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]))
      >>> problem.slide_contacts.tolist(), with_slide_contacts(problem).slide_contacts.tolist()
      ([0, 1, 2], [0, 1])
    """
    system = problems.system
    if not (_is_concrete(system.sliding) and _is_concrete(system.active)):
        raise ValueError("problems: with_slide_contacts needs concrete problems (not under jit/vmap): the sliding count is a shape")
    sliding = np.asarray(system.sliding, bool) & np.asarray(system.active, bool)
    l = sliding.shape[-1]
    flat = sliding.reshape(-1, l)
    k = int(flat.sum(axis=1).max()) if flat.size else 0
    rows = np.zeros((flat.shape[0], k), np.int32)
    for index, mask in enumerate(flat):
        listed = np.flatnonzero(mask)
        filler = np.flatnonzero(~mask)[:1]  # exists whenever padding is needed (fewer than k <= l slide)
        rows[index] = np.concatenate([listed, np.repeat(filler, k - listed.size)])
    contacts = jnp.asarray(rows.reshape(sliding.shape[:-1] + (k,)))
    return dataclasses.replace(problems, slide_contacts=contacts)


def goal_inclusion(system: ContactSystem, action: Action, G: Array, b_G: Array) -> tuple[Array, Array, Array]:
    """Check goal inclusion of an action (module docstring).

    Returns:
      ``(included, rank_gap, residual)``: ``rank([N; C; G]) - rank([N; C])`` (0 when
      ``G``'s rows lie in ``Row([N; C])``), and the relative residual
      ``|G v - b_G| / (1 + |b_G|)`` at ``v = [N; C]^+ [0; b_C]`` together with that of
      ``[N; C] v = [0; b_C]`` itself. ``included`` is both within tolerance.
    """
    natural = natural_constraint(system)
    dtype = natural.dtype
    constraint = jnp.concatenate([natural, action.C], axis=0)
    rhs = jnp.concatenate([jnp.zeros(natural.shape[0], dtype), action.b_C])
    rank_gap = _rank(jnp.concatenate([constraint, G], axis=0)) - _rank(constraint)
    velocity = _linalg.pinv(constraint) @ rhs
    scale = 1.0 + _linalg.safe_norm(b_G) + _linalg.safe_norm(action.b_C)
    residual = (_linalg.safe_norm(G @ velocity - b_G) + _linalg.safe_norm(constraint @ velocity - rhs)) / scale
    included = jnp.logical_and(rank_gap == 0, residual <= rank_tolerance(dtype))
    return included, rank_gap, residual
