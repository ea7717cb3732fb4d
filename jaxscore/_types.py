"""Pytree data model: contact systems, HFVC actions, nominal solutions, scores.

Conventions (the paper's Sec. III; shared by every module):

* ``n`` generalized velocity coordinates; the last ``n_actuated`` belong to the
  robot, the first ``n - n_actuated`` to the objects.
* ``l`` point contacts, each with a local Jacobian ``M_i`` of shape ``(d, n)``:
  row 0 is the contact normal, rows ``1..d-1`` the tangents (``d = 2`` planar,
  ``d = 3`` spatial). ``v_L = M_i v`` (eq. 2); the contact's generalized force
  is ``M_i^T lambda_i`` with ``lambda_i = [lambda_n, lambda_t...]`` and
  ``lambda_n > 0`` pushing the two bodies apart.
* Modes are data (``sliding``), so one compiled function serves systems whose
  modes differ. Padded contacts are switched off with ``active``.
* Anything a score does not apply to is masked; the mask travels with the value.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float


def _pytree_dataclass(cls: Any) -> Any:
    """Frozen dataclass registered as a pytree; fields with ``static=True`` metadata are aux data."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    data_fields = [f.name for f in dataclasses.fields(cls) if not f.metadata.get("static", False)]
    meta_fields = [f.name for f in dataclasses.fields(cls) if f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data_fields, meta_fields=meta_fields)


def _static(**kwargs: Any) -> Any:
    return dataclasses.field(metadata={"static": True}, **kwargs)


@_pytree_dataclass
class ContactSystem:
    """A quasi-static system of rigid bodies with point contacts at one time step.

    Batch by stacking leaves along leading axes and ``jax.vmap``; ``n_actuated`` is
    static (part of the tree structure), so it must be equal across a batch.
    """

    jacobian: Float[Array, "l d n"]
    """Local contact Jacobians ``M_i`` (eq. 1), normal row first, then tangents."""
    sliding: Bool[Array, " l"]
    """Desired mode per contact: ``True`` sliding, ``False`` sticking (eq. 3)."""
    mu: Float[Array, " l"]
    """Friction coefficient per contact, ``>= 0``."""
    slide_direction: Float[Array, "l d-1"]
    """Unit direction of the sliding velocity in tangent coordinates (friction opposes
    it, eq. 7); ignored for sticking contacts."""
    external_force: Float[Array, " n"]
    """Generalized external force ``F`` (eq. 8), e.g. gravity."""
    active: Bool[Array, " l"]
    """Which contact slots are real; ``False`` slots (padding) take no part at all."""
    n_actuated: int = _static()
    """Number of actuated coordinates ``n_a`` (the last ones); static."""

    @property
    def n(self) -> int:
        return self.jacobian.shape[-1]

    @property
    def n_contacts(self) -> int:
        return self.jacobian.shape[-3]

    @property
    def d(self) -> int:
        return self.jacobian.shape[-2]


@_pytree_dataclass
class Action:
    """A hybrid force-velocity control action (eqs. 9-10).

    ``C`` and ``D`` act on actuated coordinates only (their first ``n - n_a`` columns
    are zero); ``n_av + n_af = n_a``. Either may have zero rows.
    """

    C: Float[Array, "n_av n"]
    """Velocity-controlled directions, ``C v = b_C`` (eq. 9)."""
    b_C: Float[Array, " n_av"]
    """Velocity command."""
    D: Float[Array, "n_af n"]
    """Force-controlled directions, ``D f = b_D`` (eq. 10)."""
    b_D: Float[Array, " n_af"]
    """Force command (generalized force the robot applies, same sign as ``f``)."""


@_pytree_dataclass
class Nominal:
    """Nominal velocity and least-norm forces of a system under an action (Sec. IV intro)."""

    velocity: Float[Array, " n"]
    """``v = Lambda^+ b_Lambda`` with ``Lambda = [C; N]`` (eq. 11)."""
    force: Float[Array, " n"]
    """Robot generalized force ``f = [0; f_a]`` (eq. 8)."""
    contact_force: Float[Array, "l d"]
    """Contact forces ``lambda_i = [lambda_n, lambda_t...]``; zero for inactive contacts."""
    residual: Float[Array, ""]
    """2-norm of the residual of Newton (eq. 8), force control (eq. 10) and sliding
    friction (eq. 7) at the least-norm solution. Nonzero: no quasi-static equilibrium."""


@_pytree_dataclass
class Scores:
    """The four robustness scores (eqs. 18, 19, 20, 33); every applicable one should be > 0.

    Entries that don't apply hold 0 and are ``False`` in their mask.
    """

    crash: Float[Array, ""]
    """Crashing-avoidance score ``sigma_min([C; Row(N)])`` (eq. 18)."""
    engage: Float[Array, " l"]
    """Engaging score ``lambda_n`` per contact (eq. 19)."""
    stick: Float[Array, " l"]
    """Sticking score per contact (eq. 20); applies to active sticking contacts."""
    slide: Float[Array, " l"]
    """Sliding score per contact (eq. 33); applies to active sliding contacts."""
    engage_mask: Bool[Array, " l"]
    """Where ``engage`` applies (active contacts)."""
    stick_mask: Bool[Array, " l"]
    """Where ``stick`` applies."""
    slide_mask: Bool[Array, " l"]
    """Where ``slide`` applies."""
