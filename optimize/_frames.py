"""Parameters <-> actions: a smooth chart onto valid HFVC actions.

The actuated coordinates get an orthonormal frame ``Q = B Q_0 cay(A)`` (columns):

* ``B`` (:attr:`ActionProblem.basis`): the goal-compatible directions first
  (``r = n_compatible`` of them), the rest after;
* ``Q_0`` (:attr:`ActionParams.base`, block diagonal ``r + (n_a - r)``): where the
  chart is centred; a constant (never optimized, gradients stopped);
* ``cay(A) = (I - A)^{-1} (I + A)`` the Cayley map of the skew matrix
  ``A = mask * (X - X^T)``, ``X`` = :attr:`ActionParams.skew` unconstrained, ``mask``
  block diagonal, so ``cay(A)`` only rotates within each block.

``C``'s rows are ``n_av_min`` columns of ``Q``'s compatible block plus ``n_av -
n_av_min`` of the other block; ``D``'s rows are the remaining columns. So ``C`` and
``D`` have orthonormal rows, zero unactuated part, ``D ⟂ C``, ``C`` realizes the goal
whenever it is independent of ``Row(N)``, and ``b_C = C v*``.

Why Cayley: ``I - A`` is invertible for every real skew ``A`` (eigenvalues ``1 -
i w``), so the map and its derivatives are finite everywhere, unlike QR or
eigenvector-based maps whose gradients are NaN at degenerate inputs. It misses
rotations with eigenvalue -1, which restarts (other ``Q_0``) cover.

The force command is ``b_D = force_limit * tanh(u)`` (the box budget of
:func:`optimize.force.force_command`), or ``b_D = u`` without a budget.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxscore._types import Action

from .goal import ActionProblem

# b_D = limit * tanh(u) is inverted at |b_D| <= this fraction of the limit.
_TANH_CLIP = 0.999


class ActionParams(NamedTuple):
    """Unconstrained parameters of one action (a pytree; vmap stacks them)."""

    base: Float[Array, "n_a n_a"]
    """Block-diagonal rotation ``Q_0`` the chart is centred at (constant)."""
    skew: Float[Array, "n_a n_a"]
    """``X``; the rotation is ``cay(mask * (X - X^T))``."""
    force: Float[Array, " n_af"]
    """``u``; ``b_D = force_limit * tanh(u)`` (or ``u`` without a budget)."""


def block_mask(problem: ActionProblem) -> Array:
    """``(n_a, n_a)`` bool: True within the compatible block and within the other one."""
    n_a = problem.system.n_actuated
    inside = jnp.arange(n_a, dtype=jnp.int32) < problem.n_compatible
    return inside[:, None] == inside[None, :]


def column_order(problem: ActionProblem) -> Array:
    """Indices of ``Q``'s columns: the ``n_av`` of ``C`` first, then those of ``D``."""
    n_a = problem.system.n_actuated
    index = jnp.arange(n_a, dtype=jnp.int32)
    r, needed = problem.n_compatible, problem.n_goal_rows
    extra = problem.n_av - needed
    is_velocity = (index < needed) | ((index >= r) & (index < r + extra))
    return jnp.argsort(jnp.where(is_velocity, 0, n_a) + index)


def cayley(skew: Float[Array, "k k"]) -> Float[Array, "k k"]:
    """``(I - A)^{-1} (I + A)`` for skew ``A``: a rotation, smooth in ``A``."""
    eye = jnp.eye(skew.shape[0], dtype=skew.dtype)
    return jnp.linalg.solve(eye - skew, eye + skew)


def frame(params: ActionParams, problem: ActionProblem) -> Float[Array, "n_a n_a"]:
    """The orthonormal actuated frame ``Q = B Q_0 cay(A)``, columns in :func:`column_order`."""
    X = params.skew
    A = jnp.where(block_mask(problem), X - X.T, 0.0)
    Q = problem.basis @ jax.lax.stop_gradient(params.base) @ cayley(A)
    return Q[:, column_order(problem)]


def _force_command(u: Array, limit: Array) -> Array:
    finite = jnp.isfinite(limit)
    safe_limit = jnp.where(finite, limit, 1.0)
    return jnp.where(finite, safe_limit * jnp.tanh(u), u)


def _force_parameter(b_D: Array, limit: Array) -> Array:
    finite = jnp.isfinite(limit)
    safe_limit = jnp.where(finite, limit, 1.0)
    ratio = jnp.clip(b_D / safe_limit, -_TANH_CLIP, _TANH_CLIP)
    return jnp.where(finite, jnp.arctanh(ratio), b_D)


def params_to_action(params: ActionParams, problem: ActionProblem) -> Action:
    """The action of ``params`` (see the module docstring). Smooth, NaN-free.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> from optimize.goal import make_problem
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]))
      >>> action = params_to_action(random_params(problem, jax.random.key(0)), problem)
      >>> action.C.shape, action.D.shape
      ((1, 5), (1, 5))
    """
    system = problem.system
    n_u = system.n - system.n_actuated
    Q = frame(params, problem)
    zeros = jnp.zeros((n_u, system.n_actuated), Q.dtype)
    rows = jnp.concatenate([zeros, Q], axis=0).T  # (n_a, n): one direction per row
    C, D = rows[: problem.n_av], rows[problem.n_av :]
    return Action(
        C=C,
        b_C=C @ problem.goal_velocity,
        D=D,
        b_D=_force_command(params.force, problem.force_limit),
    )


def _block_rotation(matrix: Array, problem: ActionProblem) -> Array:
    """QR of ``matrix`` masked to the blocks, columns signed so ``R``'s diagonal is >= 0:
    a block-diagonal rotation whose leading columns of each block span those of ``matrix``."""
    masked = jnp.where(block_mask(problem), matrix, 0.0)
    q, r = jnp.linalg.qr(masked)
    signs = jnp.where(jnp.diagonal(r) < 0, -1.0, 1.0)
    return q * signs[None, :]


def random_params(problem: ActionProblem, key: Array, b_D: Array | None = None) -> ActionParams:
    """Parameters at a uniformly random frame (Haar within each block), ``skew = 0``.

    ``b_D`` (default 0) sets the initial force command.
    """
    n_a = problem.system.n_actuated
    dtype = problem.basis.dtype
    # A Gaussian matrix in the actuated coordinates, then into the basis: the same
    # frame Q whatever basis the SVD returned for the problem (LAPACK builds differ).
    base = _block_rotation(problem.basis.T @ jax.random.normal(key, (n_a, n_a), dtype), problem)
    return _with_force(base, problem, b_D)


def _with_force(base: Array, problem: ActionProblem, b_D: Array | None) -> ActionParams:
    n_a, dtype = problem.system.n_actuated, problem.basis.dtype
    if b_D is None:
        b_D = jnp.zeros(problem.n_af, dtype)
    return ActionParams(
        base=base,
        skew=jnp.zeros((n_a, n_a), dtype),
        force=_force_parameter(jnp.asarray(b_D, dtype), problem.force_limit),
    )


def params_from_action(problem: ActionProblem, action: Action, key: Array | None = None) -> ActionParams:
    """Parameters whose action has ``action``'s velocity directions and force command.

    Exact (``C`` reproduced, with its sign) when ``C``'s rows are orthonormal, lie in
    the chart (goal rows in the compatible space, extra rows outside it) and are in
    :func:`column_order`'s order; otherwise the nearest chart point by a masked QR.
    ``D`` is always rebuilt as the complement of ``C``; the force command is carried
    over as a generalized force, ``b_D' = D' D^T b_D`` (exact when ``D'`` spans
    ``D``'s rows, whatever their sign or order). ``key`` completes the frame (default
    ``jax.random.key(0)``).
    """
    n_a = problem.system.n_actuated
    n_u = problem.system.n - n_a
    dtype = problem.basis.dtype
    key = jax.random.key(0) if key is None else key
    filler = jax.random.normal(key, (n_a, n_a), dtype)
    order = column_order(problem)
    target = filler.at[:, order[: problem.n_av]].set(action.C[:, n_u:].T.astype(dtype))
    base = _block_rotation(problem.basis.T @ target, problem)
    rebuilt_D = params_to_action(_with_force(base, problem, None), problem).D
    # The rebuilt D may differ from action.D by sign or order: keep the commanded
    # generalized force D^T b_D, not the coefficients.
    b_D = rebuilt_D @ (action.D.T.astype(dtype) @ action.b_D.astype(dtype))
    return _with_force(base, problem, b_D)
