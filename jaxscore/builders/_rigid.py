"""Contact Jacobians from rigid bodies and point fingers, planar and spatial.

Generalized coordinates are blocks, one per body, objects first and fingers
(actuated) last:

* planar rigid body: ``(v_x, v_y, omega)``, 3 coordinates, velocity of the body's
  reference point ``center`` in the world frame;
* spatial rigid body: ``(v (3), omega (3))``, 6 coordinates, both in the world frame
  at ``center`` (so the paper's ``Omega`` of eq. 1 is the identity);
* point finger: its world velocity, 2 (planar) or 3 (spatial) coordinates.

A contact between body ``a`` and body ``b`` (``None`` is the fixed world) at world
point ``p`` with unit normal ``normal`` pointing into ``b`` (the direction in which
the contact pushes ``b``) has ``M = R (J_b(p) - J_a(p))`` with ``R`` the rows
``[normal; tangents]`` and ``J(p)`` the translational point Jacobian. So
``(M v)_0 > 0`` means separating and ``lambda_n > 0`` pushes the bodies apart,
as the core convention requires (same construction as MuJoCo's contact frames).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


class Body(NamedTuple):
    """Where a body's coordinates sit in the generalized vector.

    Attributes:
      offset: index of its first coordinate.
      kind: ``"rigid"`` or ``"point"``.
      center: reference point, ``(2,)`` or ``(3,)`` (unused for points).
    """

    offset: int
    kind: str
    center: ArrayLike = (0.0, 0.0, 0.0)


def _skew(r: Float[Array, " 3"]) -> Float[Array, "3 3"]:
    return jnp.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]], dtype=r.dtype)


def point_jacobian(point: Float[Array, " k"], body: Body | None, n: int) -> Float[Array, "k n"]:
    """Translational Jacobian ``(k, n)`` of the material point of ``body`` at ``point``."""
    point = jnp.asarray(point)
    k = point.shape[0]
    out = jnp.zeros((k, n), point.dtype)
    if body is None:
        return out
    if body.kind == "point":
        return out.at[:, body.offset : body.offset + k].set(jnp.eye(k, dtype=point.dtype))
    if body.kind != "rigid":
        raise ValueError(f"body.kind: expected 'rigid' or 'point', got {body.kind!r}")
    r = point - jnp.asarray(body.center, point.dtype)[:k]
    if k == 2:  # v_p = v + omega * (-r_y, r_x)
        block = jnp.array([[1.0, 0.0, -r[1]], [0.0, 1.0, r[0]]], dtype=point.dtype)
        return out.at[:, body.offset : body.offset + 3].set(block)
    block = jnp.concatenate([jnp.eye(3, dtype=point.dtype), -_skew(r)], axis=1)  # v + omega x r
    return out.at[:, body.offset : body.offset + 6].set(block)


def contact_frame(normal: Float[Array, " k"]) -> Float[Array, "k k"]:
    """Rows ``[normal; tangents]`` of a contact frame.

    Planar: ``t = (n_y, -n_x)`` (the normal turned clockwise). Spatial:
    ``t1 = normalize(n x h)`` with helper ``h = e_z`` unless the normal is within
    ~25 degrees of it (then ``e_x``), ``t2 = n x t1``.
    """
    normal = jnp.asarray(normal)
    normal = normal / jnp.linalg.norm(normal)
    if normal.shape[0] == 2:
        return jnp.stack([normal, jnp.stack([normal[1], -normal[0]])])
    helper = jnp.where(jnp.abs(normal[2]) < 0.9, jnp.array([0.0, 0.0, 1.0], normal.dtype), jnp.array([1.0, 0.0, 0.0], normal.dtype))
    t1 = jnp.cross(normal, helper)
    t1 = t1 / jnp.linalg.norm(t1)
    return jnp.stack([normal, t1, jnp.cross(normal, t1)])


def contact_jacobian(
    point: ArrayLike, normal: ArrayLike, body_a: Body | None, body_b: Body | None, n: int, frame: ArrayLike | None = None
) -> Float[Array, "k n"]:
    """Local contact Jacobian ``M = R (J_b(p) - J_a(p))`` (eq. 1); see the module docstring.

    Args:
      point: contact point, world frame, ``(2,)`` or ``(3,)``.
      normal: unit normal pointing into ``body_b``.
      body_a, body_b: the two bodies (``None`` = world).
      n: number of generalized coordinates.
      frame: optional ``(k, k)`` rows ``[normal; tangents]`` overriding :func:`contact_frame`.
    """
    point = jnp.asarray(point)
    normal = jnp.asarray(normal, point.dtype)
    rows = contact_frame(normal) if frame is None else jnp.asarray(frame, point.dtype)
    return rows @ (point_jacobian(point, body_b, n) - point_jacobian(point, body_a, n))


def slide_direction_for(relative_velocity: ArrayLike, normal: ArrayLike) -> Float[Array, " k-1"]:
    """Unit slide direction, in tangent coordinates, of a sliding velocity of ``b``
    relative to ``a`` given in the world frame."""
    rows = contact_frame(jnp.asarray(normal))
    tangential = rows[1:] @ jnp.asarray(relative_velocity, rows.dtype)
    return tangential / jnp.linalg.norm(tangential)
