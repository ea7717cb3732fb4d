"""Contact systems from MuJoCo scenes through MJX.

A scene's active contacts become a :class:`jaxscore.ContactSystem`; everything is
differentiable in ``qpos`` (kinematics, collision and Jacobians are MJX's JAX
code) and batches with ``jax.vmap``. See docs/mjx.md for the conventions.

Conventions (and how they meet the core's, ``jaxscore._types``):

* Contacts are MJX's fixed-size contact buffer (one slot per geom pair and
  collision point, in MJX's order). A slot is *active* when
  ``dist < includemargin`` (MuJoCo's rule); inactive slots are the core's padding
  (``active = False``), so a batch of configurations shares one shape.
* MuJoCo's contact frame rows are ``[normal; tangent1; tangent2]`` with the normal
  pointing from geom1 to geom2. With geom1 on body ``A`` and geom2 on body ``B``
  at point ``p``, ``M = R (J_p(B, p) - J_p(A, p))`` (translational point
  Jacobians, :func:`mujoco.mjx.jac`): the construction of
  :func:`jaxscore.builders.contact_jacobian` with ``body_a = A``,
  ``body_b = B``, so ``(M v)_0 > 0`` separates and ``lambda_n > 0`` pushes ``A``
  and ``B`` apart. These rows equal MuJoCo's ``efc_J`` rows with
  ``<option cone="elliptic"/>``.
* Planar scenes (slide and hinge joints only, all hinges about one world axis,
  all slides perpendicular to it) give ``d = 2``: rows ``[n; n x e / |n x e|]``,
  ``e`` the out-of-plane unit vector (``"xz"``, MuJoCo's usual plane: ``e = -y``,
  so the tangent of an upward normal is ``+x``, as in ``jaxscore.builders``).
* Generalized velocities are MuJoCo's ``qvel`` (free joints: world-frame linear
  velocity of the body origin, then body-frame angular velocity; ball joints:
  body-frame angular velocity), so the paper's ``Omega`` (eq. 1) is MuJoCo's own
  ``qpos``/``qvel`` map (``mj_integratePos``) and never appears explicitly. The
  columns are permuted so the actuated dofs come last (``dof_order``).
* ``mu`` is the contact's first (tangential) friction coefficient; condim 1
  contacts are frictionless: ``mu = 0`` and always sliding. Torsional and
  rolling friction (condim 4, 6) are ignored.
* ``F = -qfrc_bias(qvel = 0) + qfrc_passive(qvel = 0) + qfrc_applied +
  xfrc_applied`` mapped to joint space: gravity, springs, gravity compensation
  (``gravcomp``; also when routed through actuators) and applied forces.
  Actuator forces are the robot's unknown ``f``, not part of ``F``.
* Sliding contacts slide along the tangential part of ``M_i v`` for a
  user-given ``slide_velocity`` ``v`` (``qvel`` order), else along the first
  tangent.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from . import _linalg
from ._mjx_spec import SceneSpec, mjx, scene_spec
from ._types import ContactSystem, _pytree_dataclass, _static

__all__ = [
    "SceneSystem",
    "active_only",
    "contact_system",
    "contact_system_at",
    "external_force",
    "from_mjcf",
    "load_model",
    "position_stage",
    "system_from_mjcf",
]


@_pytree_dataclass
class SceneSystem:
    """A :class:`ContactSystem` built from a MuJoCo scene, and where it came from.

    Batched results (``jax.vmap`` over ``qpos``) carry leading batch axes on every
    array field; ``dof_order`` is static.
    """

    system: ContactSystem
    """The contact system; column ``k`` of its Jacobians is MuJoCo dof ``dof_order[k]``."""
    geom: Int[Array, "l 2"]
    """Geom ids ``(geom1, geom2)`` of each contact slot; the normal points from geom1 to geom2."""
    position: Float[Array, "l 3"]
    """World contact point of each slot (midpoint between the geoms)."""
    distance: Float[Array, " l"]
    """Signed distance of each slot (negative: penetration); active when below the margin."""
    frame: Float[Array, "l 3 3"]
    """MuJoCo's contact frame rows ``[normal; tangent1; tangent2]``."""
    dof_order: tuple[int, ...] = _static()
    """System coordinate ``k`` is ``qvel[dof_order[k]]``: unactuated dofs in MuJoCo's
    order, then the actuated ones in the order they were given."""

    def to_system(self, x: ArrayLike) -> Array:
        """A ``qvel``-ordered vector (last axis) in system coordinate order."""
        return jnp.asarray(x)[..., np.asarray(self.dof_order)]

    def to_qvel(self, x: ArrayLike) -> Array:
        """A system-ordered vector (last axis) back in MuJoCo's ``qvel`` order."""
        return jnp.asarray(x)[..., np.argsort(np.asarray(self.dof_order))]


def load_model(path: str) -> tuple[mujoco.MjModel, Any]:
    """``(mujoco.MjModel, mjx.Model)`` from an MJCF file; ``ValueError`` if it can't be used."""
    if not os.path.isfile(path):
        raise ValueError(f"mjcf: no such file {path!r}")
    try:
        mj_model = mujoco.MjModel.from_xml_path(path)
    except Exception as error:  # mujoco raises a bare ValueError/Exception with a multi-line log
        raise ValueError(f"mjcf: cannot load {path!r}: {_first_line(error)}") from None
    try:
        model = mjx.put_model(mj_model)
    except (NotImplementedError, ValueError) as error:
        raise ValueError(f"mjcf: MJX cannot use {path!r}: {_first_line(error)}") from None
    return mj_model, model


def _first_line(error: BaseException) -> str:
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return lines[0] if lines else type(error).__name__


@contextlib.contextmanager
def _standard_promotion() -> Iterator[None]:
    """MJX's internals rely on JAX's default promotion rules (bool * float, implicit
    rank broadcasting); this keeps them working under a strict user configuration."""
    with jax.numpy_dtype_promotion("standard"), jax.numpy_rank_promotion("allow"):
        yield


def position_stage(model: Any, qpos: Float[Array, " nq"]) -> Any:
    """``mjx.Data`` at ``qpos`` with what contact systems need: kinematics, centre of
    mass quantities, tendons and collision (MJX's ``fwd_position`` minus the mass
    matrix and constraint rows). ``qvel`` is zero."""
    data = mjx.make_data(model)
    qpos = jnp.asarray(qpos)
    if qpos.shape != data.qpos.shape:
        raise ValueError(f"qpos: expected shape ({model.nq},), got {qpos.shape}")
    with _standard_promotion():
        data = data.replace(qpos=qpos.astype(data.qpos.dtype))
        data = mjx.kinematics(model, data)
        data = mjx.com_pos(model, data)
        data = mjx.tendon(model, data)
        data = mjx.collision(model, data)
    return data


def external_force(model: Any, data: Any) -> Float[Array, " nv"]:
    """Generalized external force ``F`` (eq. 8) in ``qvel`` order, at zero velocity.

    ``-qfrc_bias`` at ``qvel = 0`` is gravity alone (no Coriolis terms);
    ``qfrc_passive`` adds springs and gravity compensation, gravity compensation
    routed through actuators is added too (it is not the robot's command); applied
    forces (``qfrc_applied``, ``xfrc_applied`` through :func:`mujoco.mjx.xfrc_accumulate`)
    are external by definition.
    """
    with _standard_promotion():
        at_rest = data.replace(qvel=jnp.zeros_like(data.qvel))
        at_rest = mjx.com_vel(model, at_rest)
        bias = mjx.rne(model, at_rest).qfrc_bias
        passive = mjx.passive(model, at_rest)
        routed_to_actuators = jnp.asarray(model.jnt_actgravcomp[model.dof_jntid], data.qvel.dtype)
        gravcomp = passive.qfrc_gravcomp * routed_to_actuators
        applied = data.qfrc_applied + mjx.xfrc_accumulate(model, data)
    return -bias + passive.qfrc_passive + gravcomp + applied


def _contact_modes(spec: SceneSpec, geom: Int[Array, "l 2"], frictionless: np.ndarray) -> Bool[Array, " l"]:
    """Per-slot ``sliding`` from the per-geom mode tables (geom keys beat body keys).

    The two geoms of a contact never disagree at one level (checked statically in
    ``resolve_modes``), so the larger code of the pair is the one given, if any.
    """
    geom_code = jnp.max(jnp.asarray(spec.geom_mode)[geom], axis=1)
    body_code = jnp.max(jnp.asarray(spec.body_mode)[geom], axis=1)
    default = jnp.asarray(int(spec.default_sliding))
    code = jnp.where(geom_code >= 0, geom_code, jnp.where(body_code >= 0, body_code, default))
    return jnp.logical_or(code == 1, jnp.asarray(frictionless))


def _frame_rows(frame: Float[Array, "l 3 3"], plane_normal: tuple[float, float, float] | None) -> Array:
    """``R`` per slot: MuJoCo's frame (spatial) or ``[n; n x e / |n x e|]`` (planar)."""
    if plane_normal is None:
        return frame
    normal = frame[:, 0]
    tangent = jnp.cross(normal, jnp.asarray(plane_normal, frame.dtype)[None, :])
    # A normal along e (out of the plane) has no in-plane tangent: row 0 (no NaN).
    length = _linalg.safe_norm(tangent)
    tangent = _linalg.safe_divide(tangent, length[:, None])
    return jnp.stack([normal, tangent], axis=1)


def _checked_slide_velocity(slide_velocity: ArrayLike, nv: int) -> Array:
    velocity = jnp.asarray(slide_velocity)
    if velocity.shape != (nv,):
        raise ValueError(f"slide_velocity: expected shape ({nv},) in qvel order, got {velocity.shape}")
    return velocity


def _slide_direction(
    jacobian: Float[Array, "l d nv"], slide_velocity: ArrayLike | None, nv: int
) -> Float[Array, "l d-1"]:
    """Unit tangential direction of ``M_i v``; the first tangent where ``v`` gives
    (numerically) no tangential motion or no ``v`` is given."""
    l, d, _ = jacobian.shape
    first_tangent = jnp.zeros((l, d - 1), jacobian.dtype).at[:, 0].set(1.0)
    if slide_velocity is None:
        return first_tangent
    velocity = _checked_slide_velocity(slide_velocity, nv).astype(jacobian.dtype)
    tangential = jnp.einsum("ltn,n->lt", jacobian[:, 1:], velocity)
    speed = _linalg.safe_norm(tangential)
    scale = _linalg.safe_norm(jacobian.reshape(l, -1)) * _linalg.safe_norm(velocity)
    moving = speed > jnp.sqrt(jnp.finfo(jacobian.dtype).eps) * scale
    direction = _linalg.safe_divide(tangential, jnp.where(moving, speed, 0.0)[:, None])
    return jnp.where(moving[:, None], direction, first_tangent)


def _build(model: Any, data: Any, spec: SceneSpec, slide_velocity: ArrayLike | None) -> SceneSystem:
    contact = data._impl.contact  # mjx 3.17: ``data.contact`` is deprecated
    dim = np.asarray(contact.dim)
    if dim.shape[0] == 0:
        raise ValueError("scene: MJX has no contact slots (no pair of geoms can collide)")
    nv = int(model.nv)
    with _standard_promotion():
        geom = jnp.asarray(contact.geom)
        bodies = jnp.asarray(model.geom_bodyid)[geom]  # static numpy field: index inside jit

        def point_jacobian(point: Array, body: Array) -> Array:
            return mjx.jac(model, data, point, body)[0].T  # (3, nv) translational

        relative = jax.vmap(point_jacobian)(contact.pos, bodies[:, 1]) - jax.vmap(point_jacobian)(
            contact.pos, bodies[:, 0]
        )
    rows = _frame_rows(contact.frame, spec.plane_normal)
    jacobian = jnp.einsum("lik,lkn->lin", rows, relative)  # eq. (1)-(2): M = R (J_B - J_A), qvel order
    frictionless = dim == 1
    mu = jnp.where(jnp.asarray(frictionless), jnp.zeros_like(contact.friction[:, 0]), contact.friction[:, 0])
    order = np.asarray(spec.dof_order)
    system = ContactSystem(
        jacobian=jacobian[:, :, order],
        sliding=_contact_modes(spec, geom, frictionless),
        mu=mu,
        slide_direction=_slide_direction(jacobian, slide_velocity, nv),
        external_force=external_force(model, data)[order],
        active=contact.dist < contact.includemargin,
        n_actuated=spec.n_actuated,
    )
    return SceneSystem(
        system=system,
        geom=geom,
        position=contact.pos,
        distance=contact.dist,
        frame=contact.frame,
        dof_order=spec.dof_order,
    )


def contact_system(
    model: Any,
    data: Any,
    actuated: Sequence[int | str],
    modes: Mapping[str, str] | None = None,
    default_mode: str = "stick",
    *,
    plane: Any = "auto",
    slide_velocity: ArrayLike | None = None,
) -> SceneSystem:
    """The contact system of an ``mjx.Data`` after :func:`mujoco.mjx.forward`.

    ``data`` needs kinematics, centre-of-mass quantities and collision (MJX's
    ``fwd_position`` or :func:`position_stage`); its ``qvel`` is ignored.

    Args:
      model: an ``mjx.Model`` (close over it in ``jax.jit``; its numpy fields are static).
      data: one ``mjx.Data`` (batch with ``jax.vmap``).
      actuated: joint names (all their dofs) or dof indices (ints or digit strings)
        of the robot, in the order the system's last coordinates should take.
      modes: ``{"geom or body name": "stick" | "slide"}`` for the contacts of that
        geom or of that body's geoms; geom names beat body names.
      default_mode: the mode of every other contact.
      plane: ``"auto"`` (planar ``d = 2`` when all motion stays in one axis-aligned
        plane, else spatial), ``None`` (spatial ``d = 3``), ``"xy" | "xz" | "yz"``
        or an out-of-plane 3-vector ``e``.
      slide_velocity: optional ``(nv,)`` velocity in ``qvel`` order the sliding
        contacts slide along (see the module docstring).

    Returns:
      A :class:`SceneSystem` with one contact per MJX contact slot.

    Raises:
      ValueError: a name not in the model, a dof index out of range, a mode other
        than "stick"/"slide", or a scene where no geoms can collide.

    Examples:
      >>> import mujoco, jaxscore.mjx
      >>> from jaxscore.mjx import mjx
      >>> xml = '''<mujoco><worldbody><geom name="floor" type="plane" size="1 1 .1"/>
      ...   <body name="ball" pos="0 0 .1"><freejoint/><geom type="sphere" size=".1" margin=".01"/>
      ...   </body></worldbody></mujoco>'''
      >>> model = mjx.put_model(mujoco.MjModel.from_xml_string(xml))
      >>> data = mjx.forward(model, mjx.make_data(model))
      >>> scene = jaxscore.mjx.contact_system(model, data, actuated=[], modes={"floor": "slide"})
      >>> scene.system.jacobian.shape, bool(scene.system.active[0])
      ((1, 3, 6), True)
    """
    spec = scene_spec(model, actuated, modes, default_mode, plane)
    return _build(model, data, spec, slide_velocity)


def contact_system_at(
    model: Any,
    qpos: Float[Array, " nq"],
    actuated: Sequence[int | str],
    modes: Mapping[str, str] | None = None,
    default_mode: str = "stick",
    *,
    plane: Any = "auto",
    slide_velocity: ArrayLike | None = None,
) -> SceneSystem:
    """:func:`contact_system` at a configuration ``qpos`` (runs :func:`position_stage`).

    Differentiable in ``qpos`` and ``slide_velocity``; ``jax.vmap`` over ``qpos``
    builds a batch of systems in one call.

    Examples:
      >>> import jax, mujoco, jaxscore.mjx
      >>> from jaxscore.mjx import mjx
      >>> mj_model = mujoco.MjModel.from_xml_path("examples/planar_block.xml")
      >>> model = mjx.put_model(mj_model)
      >>> build = jax.jit(lambda q: jaxscore.mjx.contact_system_at(
      ...     model, q, ["finger_x", "finger_z"], {"floor": "slide"}).system)
      >>> qpos = jax.numpy.zeros((4, 5)).at[:, 3].set(jax.numpy.linspace(-0.4, 0.4, 4))
      >>> jax.vmap(build)(qpos).jacobian.shape  # 4 configurations, 3 slots, d = 2, n = 5
      (4, 3, 2, 5)
    """
    spec = scene_spec(model, actuated, modes, default_mode, plane)
    if slide_velocity is not None:  # fail before the (slow when eager) MJX stages
        _checked_slide_velocity(slide_velocity, int(model.nv))
    return _build(model, position_stage(model, qpos), spec, slide_velocity)


def active_only(scene: SceneSystem) -> SceneSystem:
    """The active slots of one concrete (not traced, not batched) scene system.

    Raises:
      ValueError: no slot is active.
    """
    active = np.asarray(scene.system.active)
    if active.ndim != 1:
        raise ValueError(f"active_only: expected one scene system, got active of shape {active.shape}")
    keep = np.flatnonzero(active)
    if keep.size == 0:
        raise ValueError(
            "scene: no active contact at this qpos (every contact has dist >= margin); "
            "add a geom margin or a small penetration"
        )
    system = scene.system
    return SceneSystem(
        system=ContactSystem(
            jacobian=system.jacobian[keep],
            sliding=system.sliding[keep],
            mu=system.mu[keep],
            slide_direction=system.slide_direction[keep],
            external_force=system.external_force,
            active=system.active[keep],
            n_actuated=system.n_actuated,
        ),
        geom=scene.geom[keep],
        position=scene.position[keep],
        distance=scene.distance[keep],
        frame=scene.frame[keep],
        dof_order=scene.dof_order,
    )


def from_mjcf(
    path: str,
    actuated: Sequence[int | str],
    modes: Mapping[str, str] | None = None,
    default_mode: str = "stick",
    qpos: Sequence[float] | None = None,
    *,
    plane: Any = "auto",
    slide_velocity: ArrayLike | None = None,
) -> SceneSystem:
    """The :class:`SceneSystem` of the active contacts of an MJCF file at ``qpos``
    (default the model's ``qpos0``); see :func:`contact_system`."""
    mj_model, model = load_model(path)
    if qpos is None:
        qpos = mj_model.qpos0
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.shape != (mj_model.nq,):
        raise ValueError(f"qpos: expected {mj_model.nq} values, got {qpos.size}")
    spec = scene_spec(model, actuated, modes, default_mode, plane)
    if slide_velocity is not None:
        _checked_slide_velocity(slide_velocity, int(model.nv))
    build = jax.jit(lambda q, v: _build(model, position_stage(model, q), spec, v))
    velocity = None if slide_velocity is None else jnp.asarray(slide_velocity)
    return active_only(build(jnp.asarray(qpos, mjx.make_data(model).qpos.dtype), velocity))


def system_from_mjcf(
    path: str,
    actuated: list[str],
    modes: dict[str, str],
    default_mode: str = "stick",
    qpos: list[float] | None = None,
) -> ContactSystem:
    """The :class:`ContactSystem` of an MJCF scene's active contacts (for the CLI).

    Args:
      path: MJCF file.
      actuated: joint names or dof indices (digit strings) of the robot.
      modes: ``{"geom or body name": "stick" | "slide"}``.
      default_mode: mode of the other contacts.
      qpos: configuration (default the model's ``qpos0``).

    Returns:
      The system with only the active contacts, in MJX's contact order, actuated
      dofs last (in the order given). Use :func:`from_mjcf` for the dof order and
      the contacts' geoms.

    Raises:
      ValueError: one line, for a missing file, a bad name or index, or no active contact.

    Examples:
      >>> import jaxscore.mjx
      >>> system = jaxscore.mjx.system_from_mjcf(
      ...     "examples/planar_block.xml", ["finger_x", "finger_z"], {"floor": "slide"})
      >>> system.jacobian.shape, system.n_actuated
      ((3, 2, 5), 2)
    """
    return from_mjcf(path, actuated, modes, default_mode, qpos).system
