"""Seedable random contact systems and HFVC actions, numpy only (tests and benchmarks).

Two kinds of systems, both planar (``d = 2``) and spatial (``d = 3``):

* **physical**: rigid bodies and point fingers with random contact points and
  normals, Jacobians built as ``M = R (J_b(p) - J_a(p))`` (eq. 1; ``R`` the rows
  ``[normal; tangents]`` of a contact frame with a random tangent basis), with
  single contacts against the world, finger-body contacts, body-body contacts,
  *face* contacts (several coplanar points sharing one normal and one mode: a
  rank-deficient ``N``) and exact *duplicates* of a contact;
* **raw**: Gaussian random Jacobians.

Both use mixed modes, random unit slide directions (independent per slot, also
within a face: the scores take them as given), random ``mu``, random
external forces, and inactive padding slots filled with garbage (so ignoring
them is tested). Actions: ``C`` and ``D`` are complementary orthonormal row sets
of a random rotation of the actuated coordinates (so ``D ⟂ C`` and ``n_av + n_af
= n_a``), with random ``b_C`` and ``b_D``.

Shapes are fixed per :class:`Shape`, so a group of systems can be stacked
(:func:`stack`) and evaluated with one ``jit(vmap(...))``. Nothing here imports
jax at module level; :func:`to_jaxscore` converts (importing jaxscore lazily).

Examples:
  >>> import numpy as np
  >>> shape = Shape(kind="physical", d=2, n_bodies=1, n_fingers=1, n_contacts=4, n_av=1)
  >>> pairs = random_group(np.random.default_rng(0), shape, count=3)
  >>> systems, actions = stack([p[0] for p in pairs]), stack([p[1] for p in pairs])
  >>> systems.jacobian.shape, actions.C.shape
  ((3, 4, 2, 5), (3, 1, 5))
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class System:
    """numpy mirror of ``jaxscore.ContactSystem`` (same field names and shapes)."""

    jacobian: np.ndarray  # (l, d, n) local Jacobians, normal row first
    sliding: np.ndarray  # (l,) bool, True = sliding
    mu: np.ndarray  # (l,)
    slide_direction: np.ndarray  # (l, d-1) unit, tangent coordinates
    external_force: np.ndarray  # (n,)
    active: np.ndarray  # (l,) bool
    n_actuated: int


@dataclasses.dataclass(frozen=True)
class Action:
    """numpy mirror of ``jaxscore.Action``."""

    C: np.ndarray  # (n_av, n), zero unactuated columns
    b_C: np.ndarray  # (n_av,)
    D: np.ndarray  # (n_af, n), zero unactuated columns
    b_D: np.ndarray  # (n_af,)


@dataclasses.dataclass(frozen=True)
class Shape:
    """The shape of a group of systems (everything that changes compiled shapes).

    ``kind="physical"``: ``n = n_bodies * (3 | 6) + n_fingers * d`` and
    ``n_actuated = n_fingers * d``. ``kind="raw"``: ``n`` and ``n_actuated`` given.
    ``n_contacts`` slots, of which some may be inactive padding.
    """

    kind: str
    d: int
    n_contacts: int
    n_av: int
    n_bodies: int = 1
    n_fingers: int = 1
    n: int = 0
    n_actuated: int = 0

    @property
    def dims(self) -> tuple[int, int]:
        """``(n, n_actuated)``."""
        if self.kind == "raw":
            return self.n, self.n_actuated
        body = 3 if self.d == 2 else 6
        return self.n_bodies * body + self.n_fingers * self.d, self.n_fingers * self.d


# --- rigid-body kinematics, written independently of jaxscore.builders ---------------


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def random_frame(rng: np.random.Generator, normal: np.ndarray) -> np.ndarray:
    """Rows ``[normal; tangents]``, an orthonormal frame with a random tangent basis
    (planar: the tangent's sign is random)."""
    normal = unit(normal)
    if normal.shape[0] == 2:
        tangent = np.array([normal[1], -normal[0]]) * rng.choice([-1.0, 1.0])
        return np.stack([normal, tangent])
    q, _ = np.linalg.qr(np.column_stack([normal, rng.normal(size=(3, 2))]))
    q = q * np.sign(q[:, 0] @ normal)  # first column = +normal
    frame = q.T
    frame[0] = normal
    return frame


def point_jacobian(point: np.ndarray, body: tuple[int, str, np.ndarray] | None, n: int) -> np.ndarray:
    """Translational Jacobian ``(k, n)`` of the point of ``body = (offset, kind, center)``."""
    k = point.shape[0]
    out = np.zeros((k, n))
    if body is None:
        return out
    offset, kind, center = body
    if kind == "point":
        out[:, offset : offset + k] = np.eye(k)
        return out
    r = point - center
    if k == 2:  # v_p = v + omega (-r_y, r_x)
        out[:, offset : offset + 3] = [[1.0, 0.0, -r[1]], [0.0, 1.0, r[0]]]
    else:  # v_p = v + omega x r = v - [r]_x omega
        skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        out[:, offset : offset + 3] = np.eye(3)
        out[:, offset + 3 : offset + 6] = -skew
    return out


def contact_jacobian(point, frame, body_a, body_b, n) -> np.ndarray:
    """``M = R (J_b(p) - J_a(p))`` with ``R = frame`` (normal row points into ``b``)."""
    return frame @ (point_jacobian(point, body_b, n) - point_jacobian(point, body_a, n))


# --- systems ---------------------------------------------------------------------------


def _random_unit(rng: np.random.Generator, k: int) -> np.ndarray:
    return unit(rng.normal(size=k))


def random_action(rng: np.random.Generator, n: int, n_actuated: int, n_av: int) -> Action:
    """``C``, ``D``: complementary rows of a random orthogonal ``n_a x n_a`` matrix."""
    n_u = n - n_actuated
    q, _ = np.linalg.qr(rng.normal(size=(n_actuated, n_actuated)))
    full = np.zeros((n_actuated, n))
    full[:, n_u:] = q.T
    return Action(
        C=full[:n_av],
        b_C=rng.normal(size=n_av),
        D=full[n_av:],
        b_D=rng.normal(size=n_actuated - n_av) * 3.0,
    )


def _finish(rng, shape: Shape, jacobians: list[np.ndarray], sliding: list[bool]) -> System:
    """Pad to ``shape.n_contacts`` with garbage inactive slots, shuffle slots, add the rest."""
    n, n_actuated = shape.dims
    d, l = shape.d, shape.n_contacts
    count = len(jacobians)
    jacobian = np.concatenate([np.stack(jacobians), rng.normal(size=(l - count, d, n))]) if count < l else np.stack(jacobians)
    sliding_all = np.concatenate([np.array(sliding, bool), rng.random(l - count) < 0.5])
    active = np.arange(l) < count
    order = rng.permutation(l)
    directions = rng.normal(size=(l, d - 1))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return System(
        jacobian=jacobian[order],
        sliding=sliding_all[order],
        mu=rng.uniform(0.1, 1.2, size=l),
        slide_direction=directions,
        external_force=rng.normal(size=n) * 5.0,
        active=active[order],
        n_actuated=n_actuated,
    )


def random_raw_system(rng: np.random.Generator, shape: Shape) -> System:
    """Gaussian Jacobians; a random number (>= 1) of active contacts."""
    n, _ = shape.dims
    count = int(rng.integers(1, shape.n_contacts + 1))
    jacobians = list(rng.normal(size=(count, shape.d, n)))
    return _finish(rng, shape, jacobians, list(rng.random(count) < 0.5))


def random_physical_system(rng: np.random.Generator, shape: Shape) -> System:
    """Rigid bodies and point fingers with random world, finger, body-body, face and
    duplicated contacts filling a random number (>= 1) of the slots."""
    d = shape.d
    n, n_actuated = shape.dims
    body_size = 3 if d == 2 else 6
    bodies = [(k * body_size, "rigid", rng.normal(size=d)) for k in range(shape.n_bodies)]
    fingers = [(shape.n_bodies * body_size + k * d, "point", np.zeros(d)) for k in range(shape.n_fingers)]
    target = int(rng.integers(max(1, shape.n_contacts // 2), shape.n_contacts + 1))
    jacobians: list[np.ndarray] = []
    sliding: list[bool] = []

    def near(body) -> np.ndarray:
        return body[2] + rng.normal(size=d)

    while len(jacobians) < target:
        room = target - len(jacobians)
        kind = rng.choice(["world", "finger", "pair", "face", "duplicate"], p=[0.3, 0.3, 0.1, 0.2, 0.1])
        body = bodies[int(rng.integers(len(bodies)))]
        mode = bool(rng.random() < 0.5)
        if kind == "world":
            p = near(body)
            jacobians.append(contact_jacobian(p, random_frame(rng, rng.normal(size=d)), None, body, n))
            sliding.append(mode)
        elif kind == "finger":
            finger = fingers[int(rng.integers(len(fingers)))]
            p = near(body)
            jacobians.append(contact_jacobian(p, random_frame(rng, rng.normal(size=d)), finger, body, n))
            sliding.append(mode)
        elif kind == "pair" and len(bodies) > 1:
            a, b = rng.choice(len(bodies), size=2, replace=False)
            p = near(bodies[int(b)])
            jacobians.append(contact_jacobian(p, random_frame(rng, rng.normal(size=d)), bodies[int(a)], bodies[int(b)], n))
            sliding.append(mode)
        elif kind == "face" and room >= 2:
            # A face-to-face contact with the world as coplanar points: one normal, one
            # frame, one mode. Planar: 2-3 collinear points; spatial: 3-4 coplanar points.
            normal = _random_unit(rng, d)
            frame = random_frame(rng, normal)
            low = 2 if d == 2 else 3
            k = int(rng.integers(low, low + 2))
            k = min(k, room)
            if k < low:
                continue
            base = near(body)
            for _ in range(k):
                offset = frame[1:].T @ rng.normal(size=d - 1)  # in the face plane
                jacobians.append(contact_jacobian(base + offset, frame, None, body, n))
                sliding.append(mode)
        elif kind == "duplicate" and jacobians:
            j = int(rng.integers(len(jacobians)))
            jacobians.append(jacobians[j].copy())
            sliding.append(sliding[j])
    system = _finish(rng, shape, jacobians, sliding)
    # Gravity-like external force on the bodies only (fingers feel none).
    force = np.zeros(n)
    force[: n - n_actuated] = rng.normal(size=n - n_actuated) * 5.0
    return dataclasses.replace(system, external_force=force)


def random_pair(rng: np.random.Generator, shape: Shape) -> tuple[System, Action]:
    """One random ``(system, action)`` of the given shape."""
    n, n_actuated = shape.dims
    make = random_raw_system if shape.kind == "raw" else random_physical_system
    return make(rng, shape), random_action(rng, n, n_actuated, shape.n_av)


def random_group(rng: np.random.Generator, shape: Shape, count: int, accept=None) -> list[tuple[System, Action]]:
    """``count`` random pairs of one shape; ``accept(system, action) -> bool`` filters
    (e.g. on ``reference.rank_margins``)."""
    pairs = []
    while len(pairs) < count:
        pair = random_pair(rng, shape)
        if accept is None or accept(*pair):
            pairs.append(pair)
    return pairs


def default_shapes() -> list[Shape]:
    """A spread of shapes, planar and spatial, physical and raw, ``n`` from 3 to 12."""
    return [
        Shape("physical", d=2, n_contacts=4, n_av=1, n_bodies=1, n_fingers=1),  # n = 5
        Shape("physical", d=2, n_contacts=6, n_av=2, n_bodies=1, n_fingers=2),  # n = 7
        Shape("physical", d=2, n_contacts=6, n_av=0, n_bodies=2, n_fingers=1),  # n = 8, pure force
        Shape("physical", d=2, n_contacts=8, n_av=3, n_bodies=2, n_fingers=3),  # n = 12
        Shape("physical", d=3, n_contacts=6, n_av=2, n_bodies=1, n_fingers=1),  # n = 9
        Shape("physical", d=3, n_contacts=8, n_av=3, n_bodies=1, n_fingers=2),  # n = 12
        Shape("physical", d=3, n_contacts=5, n_av=3, n_bodies=1, n_fingers=1),  # n = 9, pure velocity
        Shape("raw", d=2, n_contacts=3, n_av=1, n=4, n_actuated=2),
        Shape("raw", d=3, n_contacts=4, n_av=2, n=10, n_actuated=4),
        Shape("raw", d=2, n_contacts=5, n_av=2, n=12, n_actuated=5),
    ]


def stack(items: list[Any]) -> Any:
    """Stack a list of equal-shape :class:`System` or :class:`Action` along axis 0."""
    first = items[0]
    fields = {}
    for field in dataclasses.fields(first):
        values = [getattr(item, field.name) for item in items]
        if field.name == "n_actuated":
            assert len(set(values)) == 1, "n_actuated differs within a stack"
            fields[field.name] = values[0]
        else:
            fields[field.name] = np.stack(values)
    return type(first)(**fields)


def to_jaxscore(system: System, action: Action, dtype: Any = None):
    """Convert (possibly stacked) numpy pairs to ``jaxscore.ContactSystem``/``Action``."""
    import jax.numpy as jnp

    import jaxscore

    dtype = jnp.float64 if dtype is None else dtype
    as_float = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    jax_system = jaxscore.ContactSystem(
        jacobian=as_float(system.jacobian),
        sliding=jnp.asarray(system.sliding, bool),
        mu=as_float(system.mu),
        slide_direction=as_float(system.slide_direction),
        external_force=as_float(system.external_force),
        active=jnp.asarray(system.active, bool),
        n_actuated=int(system.n_actuated),
    )
    jax_action = jaxscore.Action(C=as_float(action.C), b_C=as_float(action.b_C), D=as_float(action.D), b_D=as_float(action.b_D))
    return jax_system, jax_action


def largest_problem_groups(count: int, d: int, seed: int, keep: int) -> list[list]:
    """The ``keep`` largest same-shape groups of ``count`` random Table-I action
    problems (:func:`optimize.random_problems.random_problem`, 1-3 fingers); each
    group batches into one compilation."""
    from optimize.random_problems import random_problem

    rng = np.random.default_rng(seed)
    groups: dict = {}
    for _ in range(count):
        p = random_problem(rng, d, int(rng.integers(1, 4)))
        groups.setdefault((p.n_actuated, p.n_av), []).append(p)
    return sorted(groups.values(), key=len, reverse=True)[:keep]
