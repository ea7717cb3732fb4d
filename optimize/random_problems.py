"""Seedable random action problems after the ICRA 2021 (OCHS) paper's Table I (numpy).

One object (a rigid body, centre at the origin); 1-3 environment contacts, each
sticking or sliding; 1-3 fingers, each a rigid body (actuated) with 1-3 sticking
contacts on the object; planar (``d = 2``) or spatial (``d = 3``); random contact
points in ``[-1, 1]^d`` and random unit normals; the object's weight (1 kg, 9.81
m/s^2) along ``-y`` / ``-z``; ``mu`` uniform in ``[0.3, 1.0]``.

The goal is feasible by construction: ``v_goal`` is a random motion in ``Null(N)``
(a standard normal vector projected onto it, so the draw depends on the seed
alone, not on the LAPACK build's choice of a basis) with the object moving, some actuated velocity command realizes it (else redrawn), ``G = [I 0]`` selects the object's twist and ``b_G`` is
``v_goal``'s; sliding contacts slide along ``v_goal``'s tangential velocity (a
problem is redrawn when some sliding contact would not slide, or the object cannot
move). Contact slots are padded (``active = False``) to ``3 + 3 * n_fingers`` so
problems with the same ``(d, n_fingers, n_av)`` stack into one batch.

Examples:
  >>> import numpy as np
  >>> p = random_problem(np.random.default_rng(0), d=2, n_fingers=1)
  >>> p.jacobian.shape, p.G.shape
  ((6, 2, 6), (3, 6))
"""

from __future__ import annotations

import dataclasses

import numpy as np

GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class RandomProblem:
    """numpy arrays of one problem (fields as :func:`jaxscore.builders.from_matrices`)."""

    jacobian: np.ndarray  # (l, d, n)
    sliding: np.ndarray  # (l,) bool
    mu: np.ndarray  # (l,)
    slide_direction: np.ndarray  # (l, d-1)
    external_force: np.ndarray  # (n,)
    active: np.ndarray  # (l,) bool
    n_actuated: int
    G: np.ndarray  # (n_g, n)
    b_G: np.ndarray  # (n_g,)
    n_av: int  # rank([N; G]) - rank(N)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _frame(normal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    if normal.shape[0] == 2:
        return np.stack([normal, np.array([normal[1], -normal[0]])])
    q, _ = np.linalg.qr(np.column_stack([normal, rng.normal(size=(3, 2))]))
    frame = q.T.copy()
    frame[0] = normal
    return frame


def _point_jacobian(point: np.ndarray, offset: int, n: int) -> np.ndarray:
    """Translational Jacobian of a rigid body (coordinates at ``offset``, centre 0... its own)."""
    k = point.shape[0]
    out = np.zeros((k, n))
    if k == 2:  # (v_x, v_y, omega): v_p = v + omega (-r_y, r_x)
        out[:, offset : offset + 3] = [[1.0, 0.0, -point[1]], [0.0, 1.0, point[0]]]
    else:  # (v, omega): v_p = v + omega x r = v - [r]_x omega
        r = point
        skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        out[:, offset : offset + 3] = np.eye(3)
        out[:, offset + 3 : offset + 6] = -skew
    return out


def _rank(a: np.ndarray) -> int:
    if a.size == 0:
        return 0
    s = np.linalg.svd(a, compute_uv=False)
    return int(np.sum(s > 10 * max(a.shape) * np.finfo(float).eps * max(s[0], 1.0)))


def _null(a: np.ndarray) -> np.ndarray:
    """Columns spanning ``Null(a)``."""
    _, _, vt = np.linalg.svd(np.concatenate([a, np.zeros((max(a.shape[1] - a.shape[0], 0), a.shape[1]))]))
    return vt[_rank(a) :].T


def _realizable(stacked: np.ndarray, natural: np.ndarray, rank_stacked: int, n_u: int) -> bool:
    """Some actuated velocity command realizes the goal: the compatible directions
    (actuated, orthogonal to ``Null([N; G])``) plus ``Row(N)`` span ``Row([N; G])``."""
    null = _null(stacked)
    n = stacked.shape[1]
    if null.shape[1] == 0:
        compatible = np.eye(n - n_u)
    else:
        compatible = _null(null[n_u:].T)
    rows = np.concatenate([np.zeros((compatible.shape[1], n_u)), compatible.T], axis=1)
    return _rank(np.concatenate([natural, rows])) == rank_stacked


def random_problem(rng: np.random.Generator, d: int, n_fingers: int, max_tries: int = 100) -> RandomProblem:
    """One random problem (see the module docstring)."""
    body = 3 if d == 2 else 6
    n = body * (1 + n_fingers)
    n_a = body * n_fingers
    slots = 3 + 3 * n_fingers
    up = np.eye(d)[d - 1]
    for _ in range(max_tries):
        rows, sliding, mus = [], [], []
        for _ in range(rng.integers(1, 4)):  # environment: world -> object
            normal = _unit(up + 0.7 * rng.normal(size=d))
            point = rng.uniform(-1.0, 1.0, size=d)
            rows.append(_frame(normal, rng) @ _point_jacobian(point, 0, n))
            sliding.append(bool(rng.integers(0, 2)))
        for finger in range(n_fingers):  # finger -> object, sticking
            offset = body * (1 + finger)
            for _ in range(rng.integers(1, 4)):
                normal = _unit(rng.normal(size=d))
                point = rng.uniform(-1.0, 1.0, size=d)
                # Finger's reference point at the origin too: M = R (J_obj(p) - J_finger(p)).
                rows.append(_frame(normal, rng) @ (_point_jacobian(point, 0, n) - _point_jacobian(point, offset, n)))
                sliding.append(False)
        l = len(rows)
        jacobian = np.stack(rows)
        sliding_arr = np.array(sliding)
        natural = np.concatenate([jacobian[i] if not sliding_arr[i] else jacobian[i][:1] for i in range(l)])
        rank_n = _rank(natural)
        if rank_n == n:
            continue
        # The projection of a standard normal vector onto Null(N): isotropic in
        # Null(N), and free of any basis of it. (Coefficients in an SVD basis of
        # Null(N) drew different problems from the same seed on two machines: the
        # basis's signs and rotation depend on the LAPACK build.)
        _, _, vt = np.linalg.svd(natural)
        row_space = vt[:rank_n]
        z = rng.normal(size=n)
        v_goal = z - row_space.T @ (row_space @ z)
        moving = np.linalg.norm(v_goal[:body])
        if moving < 1e-3 * np.linalg.norm(v_goal):
            continue
        v_goal /= moving  # the object's twist has unit norm
        directions = np.zeros((slots, d - 1))
        directions[:, 0] = 1.0
        ok = True
        for i in range(l):
            if sliding_arr[i]:
                tangential = jacobian[i][1:] @ v_goal
                if np.linalg.norm(tangential) < 1e-3:
                    ok = False
                    break
                directions[i] = tangential / np.linalg.norm(tangential)
        if not ok:
            continue
        G = np.eye(n)[:body]
        b_G = v_goal[:body]
        stacked = np.concatenate([natural, G])
        rank_stacked = _rank(stacked)
        n_av = rank_stacked - rank_n
        if not _realizable(stacked, natural, rank_stacked, body):
            continue
        padded = np.zeros((slots, d, n))
        padded[:l] = jacobian
        active = np.arange(slots) < l
        slide_pad = np.zeros(slots, bool)
        slide_pad[:l] = sliding_arr
        mu = rng.uniform(0.3, 1.0, size=slots)
        force = np.zeros(n)
        force[d - 1] = -GRAVITY
        return RandomProblem(
            jacobian=padded,
            sliding=slide_pad,
            mu=mu,
            slide_direction=directions,
            external_force=force,
            active=active,
            n_actuated=n_a,
            G=G,
            b_G=b_G,
            n_av=int(n_av),
        )
    raise RuntimeError(f"random_problem: no valid problem in {max_tries} draws (d={d}, n_fingers={n_fingers})")


def stack(problems: list[RandomProblem]) -> dict[str, np.ndarray]:
    """Stack same-shape problems' arrays along a new axis 0 (``n_actuated``/``n_av`` must agree)."""
    fields = ("jacobian", "sliding", "mu", "slide_direction", "external_force", "active", "G", "b_G")
    return {f: np.stack([getattr(p, f) for p in problems]) for f in fields}


def to_problem(p: RandomProblem, force_limit: float = np.inf, min_normal_force: float = 0.0):  # noqa: ANN201
    """A :class:`optimize.goal.ActionProblem` (eager; for batches vmap :func:`batch_problems`)."""
    import jax.numpy as jnp

    from jaxscore._types import ContactSystem

    from .goal import make_problem

    system = ContactSystem(
        jacobian=jnp.asarray(p.jacobian),
        sliding=jnp.asarray(p.sliding),
        mu=jnp.asarray(p.mu),
        slide_direction=jnp.asarray(p.slide_direction),
        external_force=jnp.asarray(p.external_force),
        active=jnp.asarray(p.active),
        n_actuated=p.n_actuated,
    )
    return make_problem(system, p.G, p.b_G, n_av=p.n_av, force_limit=force_limit, min_normal_force=min_normal_force)


def batch_problems(problems: list[RandomProblem], force_limit: float = np.inf, min_normal_force: float = 0.0):  # noqa: ANN201
    """Stacked :class:`optimize.goal.ActionProblem` of same-shape problems (one jit(vmap))."""
    import jax
    import jax.numpy as jnp

    from jaxscore._types import ContactSystem

    from .goal import make_problem

    arrays = {k: jnp.asarray(v) for k, v in stack(problems).items()}
    n_a, n_av = problems[0].n_actuated, problems[0].n_av

    def one(a: dict) -> object:
        system = ContactSystem(
            jacobian=a["jacobian"],
            sliding=a["sliding"],
            mu=a["mu"],
            slide_direction=a["slide_direction"],
            external_force=a["external_force"],
            active=a["active"],
            n_actuated=n_a,
        )
        return make_problem(system, a["G"], a["b_G"], n_av=n_av, force_limit=force_limit, min_normal_force=min_normal_force)

    return jax.jit(jax.vmap(one))(arrays)
