"""The four robustness scores of Hou & Mason (IROS 2019), Sec. IV.

One function per score, each with its equation number. Single-instance; batch
with ``jax.vmap``. Every function is jit-, vmap- and autodiff-safe (no NaN at
repeated singular values, rank-deficient ``N``, ``sigma_min = 0`` or zero velocity).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import _linalg
from ._nominal import natural_constraint, natural_constraint_mask, nominal_forces, nominal_velocity, velocity_constraint
from ._types import Action, ContactSystem, Nominal, Scores


def crash_score(system: ContactSystem, action: Action) -> Float[Array, ""]:
    """Crashing-avoidance score ``S_crash = sigma_min([C; Row(N)])`` (eqs. 16-18).

    ``Row(N)`` is represented by its projector ``P = N^+ N``: ``[C; P]`` has the same
    Gram matrix ``C^T C + P`` as ``[C; Row(N)]``, hence the same singular values.
    The score is the ``m``-th singular value, ``m = n_av + rank(N)``, and 0 when
    ``m > n`` (more independent constraints than coordinates cannot all hold).
    With no constraint at all (``m = 0``) it is 0 too: nothing is commanded.
    """
    natural = natural_constraint(system)
    projector = _linalg.row_space_projector(natural)  # eq. (16): Row(N) v = 0
    m = action.C.shape[0] + _linalg.rank_from_projector(projector)
    sigma = _linalg.singular_values(jnp.concatenate([action.C, projector], axis=0))
    n = system.n
    index = jnp.clip(m - 1, 0, n - 1)
    return jnp.where(jnp.logical_and(m >= 1, m <= n), sigma[index], 0.0)


def engage_score(contact_force: Float[Array, "l d"]) -> Float[Array, " l"]:
    """Engaging score ``S_engage = A_z lambda``: each contact's normal force (eq. 19)."""
    return contact_force[:, 0]


def stick_score(contact_force: Float[Array, "l d"], mu: Float[Array, " l"]) -> Float[Array, " l"]:
    """Sticking score (eq. 20): ``(mu lambda_n - |lambda_t|) cos(arctan mu)``,
    the distance of the contact force to the friction cone's edge."""
    tangential = _linalg.safe_norm(contact_force[:, 1:])
    return (mu * contact_force[:, 0] - tangential) / jnp.sqrt(1.0 + mu * mu)


def local_velocity_command(system: ContactSystem, action: Action, contact: Array) -> tuple[Array, Array]:
    """``v_L*`` of contact ``contact`` (eqs. 26-28): the least-norm local velocity the
    velocity command and the other contacts' natural constraints impose on it.

    Returns ``(v_L*, scale)`` with ``scale = |M_i|_F |Lambda_bar^+ b_Lambda_bar|``, the
    size rounding errors in ``v_L*`` are relative to.

    ``Lambda_bar = [C; N without contact i]``; ``Null(Lambda_bar)`` enters only
    through its projector ``I - Lambda_bar^+ Lambda_bar``, which spans the same
    image under ``M_i`` as the basis of eq. (27).
    """
    n = system.n
    rows = natural_constraint_mask(system)
    others = rows.at[contact].set(False)
    natural = jnp.where(others[:, :, None], system.jacobian, 0.0).reshape(-1, n)
    stacked = jnp.concatenate([action.C, natural], axis=0)  # Lambda_bar
    rhs = jnp.concatenate([action.b_C, jnp.zeros(natural.shape[0], natural.dtype)])  # b_Lambda_bar
    stacked_pinv = _linalg.pinv(stacked)
    particular = stacked_pinv @ rhs  # Lambda_bar^+ b_Lambda_bar (eq. 26)
    null_projector = jnp.eye(n, dtype=stacked.dtype) - stacked_pinv @ stacked
    local_jacobian = system.jacobian[contact]  # M_i
    free = local_jacobian @ null_projector  # K: same column space as M_i Null(Lambda_bar) (eq. 27)
    commanded = local_jacobian @ particular
    range_projector = _linalg.psd_range_projector(free @ free.T, _gram_cutoff(free, jnp.sum(local_jacobian**2)))
    local = commanded - range_projector @ commanded  # eq. (28): (I - K K^+) M_i Lambda_bar^+ b
    scale = _linalg.safe_norm(local_jacobian.reshape(-1)) * _linalg.safe_norm(particular)
    return local, scale


def _gram_cutoff(free: Array, scale_squared: Array) -> Array:
    """Absolute eigenvalue cutoff for ``K K^T``: the rank tolerance times the squared
    size ``K`` would have if its null-space part were a full projector."""
    d, columns = free.shape
    return _linalg.rank_rtol(free.dtype, d, columns) * scale_squared


def slide_score_from_local(local_velocity: Float[Array, " d"], scale: Float[Array, ""], mu: Array) -> Array:
    """Sliding score ``psi = cos(arctan mu) - |v_n*| / |v*|`` (eq. 33) of one contact.

    When ``|v*| <= sqrt(eps) * scale`` (the command imposes nothing on the
    contact, or commands zero velocity) the score is its lowest value,
    ``cos(arctan mu) - 1``: nothing keeps the contact sliding.
    """
    cos_cone = 1.0 / jnp.sqrt(1.0 + mu * mu)
    magnitude = _linalg.safe_norm(local_velocity)
    threshold = jnp.sqrt(jnp.finfo(local_velocity.dtype).eps) * scale
    imposed = magnitude > threshold
    ratio = _linalg.safe_divide(jnp.abs(local_velocity[0]), jnp.where(imposed, magnitude, 0.0), 1.0)
    return cos_cone - ratio


def _check_shape(name: str, value: Array | None, shape: tuple[int, ...], meaning: str) -> None:
    """A precomputed optional argument must have its static shape (checked at trace time)."""
    if value is not None and tuple(value.shape) != shape:
        raise ValueError(f"{name}: expected shape {shape} {meaning}, got {tuple(value.shape)}")


def local_velocity_commands(
    system: ContactSystem,
    action: Action,
    stacked_pinv: Array | None = None,
    normal_leverage: Array | None = None,
    contacts: Array | None = None,
) -> tuple[Array, Array]:
    """``v_L*`` of eq. (28) for every contact at once, from one factorization of ``Lambda``.

    Same quantity as :func:`local_velocity_command` (eq. 28 as written, one
    ``Lambda_bar^+`` per contact), rearranged so all contacts share ``Lambda^+``.
    Removing contact i's normal row ``e_i`` from ``Lambda`` frees its right-hand
    side ``t``: the least-squares solutions of ``Lambda_bar`` are those of
    ``Lambda v = b + t e_i`` with ``t`` chosen by least squares. With leverage
    ``h_i = (Lambda Lambda^+)_ii`` and full residual ``r = b - Lambda Lambda^+ b``:

    * ``h_i = 1`` (the row is independent of the others): ``t`` is free, and the set
      is ``Lambda^+ b + span(g_i) + Null(Lambda)``, ``g_i = Lambda^+ e_i``;
    * ``h_i < 1`` (the row is implied by the others): ``t* = -r_i / (1 - h_i)``, and
      the set is ``Lambda^+ b + t* g_i + Null(Lambda)``.

    So ``v* = (I - K K^+) M_i p_i`` with ``p_i`` the particular point and
    ``K = M_i [I - Lambda^+ Lambda, g_i (only if h_i = 1)]``, which spans the same
    image as ``M_i Null(Lambda_bar)`` (eq. 27). It applies to sliding contacts (one
    normal row removed); entries of other contacts are computed but meaningless.

    Returns ``(v* (l, d), scale (l,))`` with ``scale = |M_i|_F |p_i|`` (see
    :func:`slide_score_from_local`); ``k`` rows with ``contacts``.

    ``stacked_pinv`` (``Lambda^+``, ``(n, n_av + l d)``) and ``normal_leverage``
    (``h_i``, ``(l,)``) may be given when the caller has them from a cheaper
    factorization (the optimizer: :mod:`optimize._velocity`); by default both come
    from one SVD of ``Lambda``.

    ``contacts`` (``(k,)`` int, optional): compute only these contacts' rows, in this
    order (``(k, d)`` and ``(k,)``; ``normal_leverage`` then ``(k,)``, theirs). Each
    contact's row depends only on ``Lambda^+`` and its own Jacobian, so they are the
    rows of all contacts at ``k / l`` of the per-contact cost (the optimizer asks for
    the sliding contacts only: :attr:`optimize.ActionProblem.slide_contacts`).
    """
    l, d, n = system.jacobian.shape
    n_av = action.C.shape[0]
    _check_shape("stacked_pinv", stacked_pinv, (n, n_av + l * d), "(n, n_av + l d): Lambda^+")
    # Contact i's normal is row n_av + d i of Lambda.
    if contacts is None:
        k, jacobian, normal_rows = l, system.jacobian, n_av + d * jnp.arange(l)
    else:
        k, jacobian, normal_rows = contacts.shape[0], system.jacobian[contacts], n_av + d * contacts
    _check_shape("normal_leverage", normal_leverage, (k,), "(l,): one per contact" if contacts is None else "(k,): one per entry of contacts")
    stacked, rhs = velocity_constraint(system, action)
    stacked_pinv = _linalg.pinv(stacked) if stacked_pinv is None else stacked_pinv
    particular = stacked_pinv @ rhs
    residual = rhs - stacked @ particular
    null_projector = jnp.eye(n, dtype=stacked.dtype) - stacked_pinv @ stacked
    direction = stacked_pinv[:, normal_rows].T  # g_i = Lambda^+ e_i, (k, n)
    # h_i = (Lambda Lambda^+)_ii
    leverage = jnp.sum(stacked[normal_rows, :] * direction, axis=1) if normal_leverage is None else normal_leverage
    implied = 1.0 - leverage  # |(I - Lambda Lambda^+) e_i|^2
    independent = implied <= jnp.sqrt(jnp.finfo(stacked.dtype).eps)
    shift = jnp.where(independent, 0.0, _linalg.safe_divide(-residual[normal_rows], jnp.where(independent, 0.0, implied)))
    point = particular[None, :] + shift[:, None] * direction  # p_i, (k, n)
    commanded = jnp.einsum("ldn,ln->ld", jacobian, point)
    free_direction = jnp.where(independent[:, None], jnp.einsum("ldn,ln->ld", jacobian, direction), 0.0)
    free = jnp.concatenate([jacobian @ null_projector, free_direction[:, :, None]], axis=2)  # K, (l, d, n+1)

    # (I - K K^+) through the d x d Gram K K^T: same range, and a d x d eigh is
    # several times cheaper than an SVD of K on CPU.
    gram = jnp.einsum("lij,lkj->lik", free, free)
    scale_squared = jnp.sum(jacobian**2, axis=(1, 2)) + jnp.sum(free_direction**2, axis=1)
    cutoff = jax.vmap(_gram_cutoff)(free, scale_squared)
    range_projector = jax.vmap(_linalg.psd_range_projector)(gram, cutoff)
    local = commanded - jnp.einsum("lij,lj->li", range_projector, commanded)  # eq. (28)
    scale = _linalg.safe_norm(jacobian.reshape(k, d * n)) * _linalg.safe_norm(point)
    return local, scale


def slide_score(system: ContactSystem, action: Action) -> Float[Array, " l"]:
    """Sliding score (eq. 33) for every contact (meaningful for sliding ones; masked in :func:`scores`).

    float64 uses the shared factorization (:func:`local_velocity_commands`). Lower
    precisions use the literal per-contact eq. (28): the leverage test ``1 - h_i``
    and the shift ``r_i / (1 - h_i)`` lose about ``eps * cond(Lambda)^2``, which in
    float32 misreads rows of moderately conditioned systems (cond ~ 1e2) as
    independent; the literal form only loses ``eps * cond(Lambda_bar)``.
    """
    if jnp.finfo(system.jacobian.dtype).bits < 64:
        return slide_score_literal(system, action)
    local, scale = local_velocity_commands(system, action)
    return jax.vmap(slide_score_from_local)(local, scale, system.mu)


def slide_score_literal(system: ContactSystem, action: Action) -> Float[Array, " l"]:
    """Eq. (33) with ``v_L*`` from eq. (28) as written (one ``Lambda_bar^+`` per contact).

    Slower twin of :func:`slide_score`, kept as the readable statement of the paper.
    """

    def one(contact: Array) -> Array:
        local, scale = local_velocity_command(system, action, contact)
        return slide_score_from_local(local, scale, system.mu[contact])

    return jax.vmap(one)(jnp.arange(system.n_contacts))


def contact_scores(system: ContactSystem, action: Action, contact_force: Array, slide: Array | None = None) -> Scores:
    """The per-contact scores (eqs. 19, 20, 33), masked, from given contact forces.

    ``crash`` is left 0: callers that need it (:func:`scores`, or the optimizer with
    its smooth surrogate) fill it in, so its SVDs are not paid twice. ``slide``: the
    unmasked sliding scores ``(l,)`` if the caller computed them already (default
    :func:`slide_score`).
    """
    _check_shape("slide", slide, (system.n_contacts,), "(l,): one per contact")
    slide = slide_score(system, action) if slide is None else slide
    active = system.active
    stick_mask = jnp.logical_and(active, ~system.sliding)
    slide_mask = jnp.logical_and(active, system.sliding)
    return Scores(
        crash=jnp.zeros((), contact_force.dtype),
        engage=jnp.where(active, engage_score(contact_force), 0.0),
        stick=jnp.where(stick_mask, stick_score(contact_force, system.mu), 0.0),
        slide=jnp.where(slide_mask, slide, 0.0),
        engage_mask=active,
        stick_mask=stick_mask,
        slide_mask=slide_mask,
    )


def _scores_from_forces(system: ContactSystem, action: Action, contact_force: Array) -> Scores:
    return dataclasses.replace(contact_scores(system, action, contact_force), crash=crash_score(system, action))


def scores(system: ContactSystem, action: Action) -> Scores:
    """All four robustness scores of an action on a system (paper Sec. IV-E).

    Args:
      system: one contact system (batch with ``jax.vmap``).
      action: one HFVC action for it.

    Returns:
      :class:`Scores`; masked-out entries hold 0.

    Examples:
      >>> import jaxscore
      >>> system, action = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> s = jaxscore.scores(system, action)
      >>> round(float(s.crash), 4)  # sqrt(1 - 1/sqrt(2)) for the unit block
      0.5412
    """
    contact_force, _, _ = nominal_forces(system, action)
    return _scores_from_forces(system, action, contact_force)


def evaluate(system: ContactSystem, action: Action) -> tuple[Nominal, Scores]:
    """:func:`jaxscore.nominal` and :func:`scores` together, solving for the forces once.

    Examples:
      >>> import jaxscore
      >>> nominal, s = jaxscore.evaluate(*jaxscore.builders.planar_block(0.0, 0.0))
      >>> bool(nominal.residual < 1e-5) and bool(s.engage[2] > 0)
      True
    """
    contact_force, force, residual = nominal_forces(system, action)
    nominal = Nominal(
        velocity=nominal_velocity(system, action), force=force, contact_force=contact_force, residual=residual
    )
    return nominal, _scores_from_forces(system, action, contact_force)
