"""Static (trace-time) part of building contact systems from MuJoCo scenes.

Everything here depends only on the model's *static* description (names, joint
types, collision filtering), never on ``qpos``, so it runs once in Python while a
jitted function is traced and turns user-facing names into integer tables that
the traced code indexes with. User errors raise one-line ``ValueError``s.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from .builders._raw import MODES

# MJX prints "Failed to import warp" on stdout when the optional warp backend is
# missing; keep it out of anything (e.g. the CLI's JSON) that owns stdout.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver  # the driver's own pair filter, reused below

_DOFS_PER_JOINT = {
    int(mujoco.mjtJoint.mjJNT_FREE): 6,
    int(mujoco.mjtJoint.mjJNT_BALL): 3,
    int(mujoco.mjtJoint.mjJNT_SLIDE): 1,
    int(mujoco.mjtJoint.mjJNT_HINGE): 1,
}

# Out-of-plane unit vector ``e`` of the axis-aligned planes. ``e`` = (lower-indexed
# in-plane world axis) x (higher-indexed one), so that in-plane coordinates
# (first axis, second axis) are the builders' (x, y) and the planar tangent
# ``n x e`` is the builders' "normal turned clockwise" (jaxscore.builders.contact_frame).
PLANE_NORMALS = {
    "xy": np.array([0.0, 0.0, 1.0]),
    "xz": np.array([0.0, -1.0, 0.0]),
    "yz": np.array([1.0, 0.0, 0.0]),
}
_AXIS_PLANE = {2: "xy", 1: "xz", 0: "yz"}

UNSET = -1
"""Mode code of a geom no ``modes`` key names (0 stick, 1 slide)."""


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Integer tables resolved from names; hashable, so usable as static data."""

    dof_order: tuple[int, ...]
    """System coordinate ``k`` is MuJoCo dof ``dof_order[k]``; actuated ones last."""
    n_actuated: int
    geom_mode: tuple[int, ...]
    """Per geom: mode given by a geom-name key (``UNSET``, 0 stick, 1 slide)."""
    body_mode: tuple[int, ...]
    """Per geom: mode given by a key naming the geom's body."""
    default_sliding: bool
    plane_normal: tuple[float, float, float] | None
    """Out-of-plane unit vector ``e`` of a planar scene (``d = 2``), else ``None``."""


def _name(model: Any, obj: mujoco.mjtObj, index: int) -> str:
    return mjx.id2name(model, obj, index) or f"#{index}"


def _names(model: Any, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [_name(model, obj, i) for i in range(count)]


def _id(model: Any, obj: mujoco.mjtObj, name: str) -> int:
    return int(mjx.name2id(model, obj, name))


def _short_list(names: Sequence[str], limit: int = 12) -> str:
    shown = ", ".join(names[:limit])
    return shown + (", ..." if len(names) > limit else "")


def resolve_actuated(model: Any, actuated: Sequence[int | str]) -> tuple[tuple[int, ...], int]:
    """Dof permutation putting ``actuated`` (joint names or dof indices) last.

    Unactuated dofs keep MuJoCo's order; actuated ones follow in the order given
    (a joint name expands to all its dofs, in MuJoCo's order).
    """
    if isinstance(actuated, (str, int)):
        raise ValueError(f"actuated: expected a list of joint names or dof indices, got {actuated!r}")
    nv = int(model.nv)
    chosen: list[int] = []
    for item in actuated:
        if isinstance(item, (int, np.integer)) or (isinstance(item, str) and item.strip().lstrip("-").isdigit()):
            index = int(item)
            if not 0 <= index < nv:
                raise ValueError(f"actuated: dof index {index} out of range [0, {nv})")
            dofs = [index]
        elif isinstance(item, str):
            joint = _id(model, mujoco.mjtObj.mjOBJ_JOINT, item)
            if joint < 0:
                joints = _names(model, mujoco.mjtObj.mjOBJ_JOINT, int(model.njnt))
                raise ValueError(f"actuated: no joint named {item!r} (joints: {_short_list(joints)})")
            start = int(model.jnt_dofadr[joint])
            dofs = list(range(start, start + _DOFS_PER_JOINT[int(model.jnt_type[joint])]))
        else:
            raise ValueError(f"actuated: expected joint names or dof indices, got {item!r}")
        for dof in dofs:
            if dof in chosen:
                raise ValueError(f"actuated: dof {dof} given twice ({item!r})")
            chosen.append(dof)
    passive = [dof for dof in range(nv) if dof not in chosen]
    return tuple(passive + chosen), len(chosen)


def _mode_code(key: str, mode: str) -> int:
    if mode not in MODES:
        raise ValueError(f"modes[{key!r}]: expected 'stick' or 'slide', got {mode!r}")
    return MODES.index(mode)


def candidate_pairs(model: Any) -> list[tuple[int, int]]:
    """Geom pairs MJX's collision driver checks (same filtering rules)."""
    return [(int(g1), int(g2)) for g1, g2, _ in collision_driver.geom_pairs(model)]


def resolve_modes(
    model: Any, modes: Mapping[str, str] | None, default_mode: str
) -> tuple[tuple[int, ...], tuple[int, ...], bool]:
    """Per-geom mode codes from ``modes`` keyed by geom or body names.

    A key naming a geom applies to every contact of that geom; one naming a body to
    every contact of the body's geoms ("world" names the static geoms). Geom keys
    take precedence over body keys. Two keys of the same kind that disagree on one
    candidate contact are an error (static check over MJX's geom pairs).
    """
    if default_mode not in MODES:
        raise ValueError(f"default_mode: expected 'stick' or 'slide', got {default_mode!r}")
    modes = dict(modes or {})
    ngeom = int(model.ngeom)
    geom_mode = np.full(ngeom, UNSET, np.int64)
    body_mode = np.full(ngeom, UNSET, np.int64)
    geom_bodyid = np.asarray(model.geom_bodyid)
    for key, mode in modes.items():
        if not isinstance(key, str):
            raise ValueError(f"modes: keys must be geom or body names, got {key!r}")
        code = _mode_code(key, mode)
        geom = _id(model, mujoco.mjtObj.mjOBJ_GEOM, key)
        body = _id(model, mujoco.mjtObj.mjOBJ_BODY, key)
        if geom < 0 and body < 0:
            raise ValueError(f"modes: no geom or body named {key!r}")
        if geom >= 0:
            geom_mode[geom] = code
        if body >= 0:
            body_mode[geom_bodyid == body] = code

    pairs = candidate_pairs(model)
    if not pairs:
        raise ValueError("scene: no pair of geoms can collide (check contype/conaffinity)")
    for level, table in (("geom", geom_mode), ("body", body_mode)):
        for g1, g2 in pairs:
            a, b = int(table[g1]), int(table[g2])
            if a != UNSET and b != UNSET and a != b:
                n1 = _name(model, mujoco.mjtObj.mjOBJ_GEOM, g1)
                n2 = _name(model, mujoco.mjtObj.mjOBJ_GEOM, g2)
                raise ValueError(
                    f"modes: {level} keys give the contact {n1!r}-{n2!r} both 'stick' and 'slide'; name one of its geoms"
                )
    return tuple(int(x) for x in geom_mode), tuple(int(x) for x in body_mode), default_mode == "slide"


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def _rotate(quat: np.ndarray, vector: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, quat)
    return out.reshape(3, 3) @ vector


def _world_joint_axes(model: Any) -> np.ndarray:
    """Joint axes in the world frame with every joint at zero displacement.

    Enough to decide planarity: if all hinges turn about one axis ``e``, moving
    them rotates their subtrees about ``e``, which keeps every axis's angle to ``e``.
    """
    try:
        body_quat = np.asarray(model.body_quat, dtype=np.float64)
        jnt_axis = np.asarray(model.jnt_axis, dtype=np.float64)
    except Exception as error:  # a traced model: its float fields aren't concrete
        raise ValueError("plane='auto' needs a concrete model (close over it, don't trace it) or an explicit plane") from error
    parent = np.asarray(model.body_parentid)
    world_quat = np.zeros((int(model.nbody), 4))
    world_quat[0] = (1.0, 0.0, 0.0, 0.0)
    for body in range(1, int(model.nbody)):  # MuJoCo orders parents before children
        world_quat[body] = _quat_multiply(world_quat[parent[body]], body_quat[body])
    bodies = np.asarray(model.jnt_bodyid)
    return np.array([_rotate(world_quat[bodies[j]], jnt_axis[j]) for j in range(int(model.njnt))]).reshape(-1, 3)


def resolve_plane(model: Any, plane: Any) -> tuple[float, float, float] | None:
    """Out-of-plane unit vector for ``plane`` = ``None`` (spatial), ``"auto"``,
    ``"xy" | "xz" | "yz"`` or a 3-vector."""
    if plane is None:
        return None
    if isinstance(plane, str):
        if plane in PLANE_NORMALS:
            return tuple(float(x) for x in PLANE_NORMALS[plane])
        if plane != "auto":
            raise ValueError(f"plane: expected None, 'auto', 'xy', 'xz', 'yz' or a 3-vector, got {plane!r}")
        return _detect_plane(model)
    vector = np.asarray(plane, dtype=np.float64)
    if vector.shape != (3,) or not np.linalg.norm(vector) > 0:
        raise ValueError(f"plane: expected a nonzero 3-vector, got shape {vector.shape}")
    return tuple(float(x) for x in vector / np.linalg.norm(vector))


def _detect_plane(model: Any, tol: float = 1e-9) -> tuple[float, float, float] | None:
    """An axis-aligned plane that all motion stays in, if exactly one exists."""
    types = np.asarray(model.jnt_type)
    if int(model.njnt) == 0 or np.any((types == mujoco.mjtJoint.mjJNT_FREE) | (types == mujoco.mjtJoint.mjJNT_BALL)):
        return None
    axes = _world_joint_axes(model)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    hinge = types == mujoco.mjtJoint.mjJNT_HINGE
    found = []
    for k in range(3):
        along = np.abs(axes[:, k])
        if np.all(along[~hinge] < tol) and np.all(along[hinge] > 1 - tol):
            found.append(k)
    if len(found) != 1:
        return None  # spatial, or ambiguous (e.g. slides along one axis only)
    return tuple(float(x) for x in PLANE_NORMALS[_AXIS_PLANE[found[0]]])


def scene_spec(
    model: Any,
    actuated: Sequence[int | str],
    modes: Mapping[str, str] | None = None,
    default_mode: str = "stick",
    plane: Any = "auto",
) -> SceneSpec:
    """All static tables of a scene; raises ``ValueError`` on bad names."""
    dof_order, n_actuated = resolve_actuated(model, actuated)
    geom_mode, body_mode, default_sliding = resolve_modes(model, modes, default_mode)
    return SceneSpec(
        dof_order=dof_order,
        n_actuated=n_actuated,
        geom_mode=geom_mode,
        body_mode=body_mode,
        default_sliding=default_sliding,
        plane_normal=resolve_plane(model, plane),
    )
