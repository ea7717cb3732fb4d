"""Parameter sweeps: score a system builder over arrays of its parameters in one batch.

A *builder* is any function ``builder(**params) -> (ContactSystem, Action)`` whose
parameters are scalars (e.g. :func:`jaxscore.builders.planar_block`). :func:`sweep`
broadcasts the parameter arrays against each other (NumPy rules), :func:`grid` takes
their outer product (``meshgrid(..., indexing="ij")`` in keyword order); both
``jax.vmap`` the builder and the scoring function over the points inside one
``jax.jit`` and return results with the points' shape as leading axes.

The paper's examples (Sec. V and companions) are at the bottom: :func:`setting_one`,
:func:`setting_two`, :func:`alpha_px_grid`, :func:`lever`, :func:`tilt`, each
returning a :class:`Table` that ``jaxscore sweep`` writes to CSV and plots.

Examples:
  >>> import jax.numpy as jnp
  >>> from jaxscore.builders import planar_block
  >>> s = sweep(planar_block, alpha=jnp.linspace(-1.5, 1.5, 7), p_x=0.0)
  >>> s.crash.shape, s.engage.shape
  ((7,), (7, 3))
  >>> g = grid(planar_block, alpha=jnp.linspace(-1.5, 1.5, 7), p_x=jnp.linspace(-0.4, 0.4, 5))
  >>> g.engage.shape
  (7, 5, 3)
  >>> w = worst(g)
  >>> w.value.shape, KINDS[int(w.kind[3, 2])]  # alpha = 0, p_x = 0: a ground corner slides least firmly
  ((7, 5), 'slide')
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from ._scores import scores as _scores
from ._types import Action, ContactSystem, Scores

Builder = Callable[..., tuple[ContactSystem, Action]]

KINDS = ("crash", "engage", "stick", "slide")
"""Names of the score kinds, indexed by :attr:`Worst.kind`."""


# --- generic sweeps ------------------------------------------------------------------


@functools.partial(jax.jit, static_argnums=(0, 1))
def _batched(builder: Builder, fn: Callable, flat: dict[str, Array]) -> Any:
    return jax.vmap(lambda point: fn(*builder(**point)))(flat)


@functools.lru_cache(maxsize=None)
def _point_function(builder: Builder, fn: Callable) -> Callable:
    # One callable per (builder, fn): sharded_map caches compiled programs per callable.
    return lambda point: fn(*builder(**point))


def _run(
    builder: Builder,
    fn: Callable,
    arrays: dict[str, Array],
    shape: tuple[int, ...],
    chunk_size: int | None,
    progress: bool,
    mesh: Any = None,
) -> Any:
    flat = {k: jnp.broadcast_to(v, shape).reshape(-1) for k, v in arrays.items()}
    size = math.prod(shape)
    if mesh is not None:
        from ._batch import sharded_map

        out = sharded_map(_point_function(builder, fn), flat, mesh=mesh, chunk_size=chunk_size)
    elif chunk_size is None or chunk_size >= size:
        out = _batched(builder, fn, flat)
    else:
        # Fixed-size chunks (the last one padded with its final point) reuse one
        # compiled function and let a progress bar advance.
        chunks = []
        starts = range(0, size, chunk_size)
        if progress:
            from tqdm import tqdm

            starts = tqdm(starts, desc="sweep", unit="chunk", leave=False)
        for start in starts:
            index = jnp.minimum(jnp.arange(start, start + chunk_size), size - 1)
            chunk = {k: v[index] for k, v in flat.items()}
            chunks.append(jax.tree_util.tree_map(lambda x, n=min(chunk_size, size - start): x[:n], _batched(builder, fn, chunk)))
        out = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *chunks)
    return jax.tree_util.tree_map(lambda x: x.reshape(shape + x.shape[1:]), out)


def sweep(
    builder: Builder,
    fn: Callable[[ContactSystem, Action], Any] = _scores,
    *,
    chunk_size: int | None = None,
    progress: bool = False,
    mesh: Any = None,
    **params: ArrayLike,
) -> Any:
    """``fn(*builder(**point))`` at every point of the broadcast parameter arrays.

    Args:
      builder: ``builder(**params) -> (system, action)`` taking scalar parameters.
        Hashable (it is a static argument of the compiled sweep).
      fn: what to compute per point; default :func:`jaxscore.scores`.
      chunk_size: evaluate in chunks of this many points (one compiled function,
        bounded memory); default all at once.
      progress: show a tqdm bar (stderr) over chunks.
      mesh: a ``jax.sharding.Mesh`` with a ``"batch"`` axis (e.g.
        ``jaxscore._batch.default_mesh()``, all local devices): shard the points
        over it with :func:`jaxscore.sharded_map` (padded, chunked per device by
        ``chunk_size``); default one device.
      **params: the builder's parameters; arrays broadcast against each other
        (NumPy rules), scalars stay fixed.

    Returns:
      ``fn``'s output with the broadcast shape as leading axes of every leaf.
    """
    arrays = {k: jnp.asarray(v) for k, v in params.items()}
    shape = jnp.broadcast_shapes(*(a.shape for a in arrays.values())) if arrays else ()
    return _run(builder, fn, arrays, tuple(shape), chunk_size, progress, mesh)


def grid(
    builder: Builder,
    fn: Callable[[ContactSystem, Action], Any] = _scores,
    *,
    chunk_size: int | None = None,
    progress: bool = False,
    mesh: Any = None,
    **params: ArrayLike,
) -> Any:
    """Like :func:`sweep` over the outer product of 1-D parameter arrays.

    Each array parameter becomes one leading axis, in keyword order
    (``meshgrid(..., indexing="ij")``); scalars stay fixed.
    """
    arrays = {k: jnp.asarray(v) for k, v in params.items()}
    axes = [k for k, v in arrays.items() if v.ndim > 0]
    for k in axes:
        if arrays[k].ndim != 1:
            raise ValueError(f"grid: parameter {k!r} must be a scalar or 1-D, got shape {arrays[k].shape}")
    shape = tuple(arrays[k].shape[0] for k in axes)
    for position, k in enumerate(axes):
        view = [1] * len(axes)
        view[position] = -1
        arrays[k] = arrays[k].reshape(view)
    return _run(builder, fn, arrays, shape, chunk_size, progress, mesh)


class Worst(NamedTuple):
    """The smallest applicable score at each point, and which one it is."""

    value: Float[Array, "..."]
    """The smallest score (every score is good when > 0, so this one fails first)."""
    kind: Int[Array, "..."]
    """Index into :data:`KINDS`: 0 crash, 1 engage, 2 stick, 3 slide."""
    contact: Int[Array, "..."]
    """The contact it belongs to; -1 for ``crash`` (a property of the whole action)."""


def worst(scores: Scores) -> Worst:
    """Name the smallest applicable score per point (any leading batch axes).

    ``crash`` always applies; ``engage``/``stick``/``slide`` where their masks say.
    Ties go to the earlier kind, then the lower contact index.
    """
    inf = jnp.asarray(jnp.inf, scores.crash.dtype)
    candidates = jnp.concatenate(
        [
            scores.crash[..., None],
            jnp.where(scores.engage_mask, scores.engage, inf),
            jnp.where(scores.stick_mask, scores.stick, inf),
            jnp.where(scores.slide_mask, scores.slide, inf),
        ],
        axis=-1,
    )
    l = scores.engage.shape[-1]
    index = jnp.argmin(candidates, axis=-1)
    value = jnp.take_along_axis(candidates, index[..., None], axis=-1)[..., 0]
    kind = jnp.where(index == 0, 0, 1 + (index - 1) // l).astype(jnp.int32)
    contact = jnp.where(index == 0, -1, (index - 1) % l).astype(jnp.int32)
    return Worst(value=value, kind=kind, contact=contact)


# --- the paper's examples ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Table:
    """One example sweep's results: parameter columns, scores, extra columns.

    Every array has the points as its leading axes (``shape``).
    """

    name: str
    """Sweep name (``alpha``, ``px``, ``grid``, ``lever``, ``tilt``)."""
    title: str
    """What it shows, for figure titles."""
    params: dict[str, np.ndarray]
    """Swept parameters in display units; keys name the unit (``alpha_deg``, ``p_x_m``)."""
    scores: Scores
    """Scores per point (numpy leaves)."""
    contacts: tuple[str, ...]
    """A name per contact, for columns and legends."""
    extra: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """More columns (force command, its feasibility)."""

    @property
    def shape(self) -> tuple[int, ...]:
        return np.shape(self.scores.crash)

    def columns(self) -> dict[str, np.ndarray]:
        """Flat CSV columns: parameters, every score per contact (NaN where it doesn't
        apply), the worst score (value, kind, contact), then the extras."""
        size = int(np.prod(self.shape))
        flat = lambda x: np.asarray(x).reshape(size, *np.shape(x)[len(self.shape) :])  # noqa: E731
        if len(self.shape) > 1:
            mesh = np.meshgrid(*self.params.values(), indexing="ij")
            out = {k: m.reshape(-1) for k, m in zip(self.params, mesh, strict=True)}
        else:
            out = {k: flat(v) for k, v in self.params.items()}
        s = jax.tree_util.tree_map(flat, self.scores)
        out["crash"] = s.crash
        for kind in KINDS[1:]:
            values, mask = getattr(s, kind), getattr(s, f"{kind}_mask")
            for i, contact in enumerate(self.contacts):
                if np.any(mask[:, i]):
                    out[f"{kind}_{contact}"] = np.where(mask[:, i], values[:, i], np.nan)
        w = worst(jax.tree_util.tree_map(jnp.asarray, s))
        out["worst"] = np.asarray(w.value)
        out["worst_kind"] = np.array(KINDS)[np.asarray(w.kind)]
        out["worst_contact"] = np.where(np.asarray(w.contact) >= 0, np.array(self.contacts)[np.asarray(w.contact)], "")
        out["all_positive"] = np.asarray(w.value) > 0
        for k, v in self.extra.items():
            out[k] = flat(v)
        return out


def _with_force_command(min_normal_force: float, **force_kwargs: Any) -> Callable:
    """``fn(point) -> (scores, force command)`` with ``b_D`` from the force QP."""
    from optimize.force import force_command  # optimize builds on jaxscore, not vice versa

    def fn(system: ContactSystem, action: Action) -> tuple[Scores, Any]:
        command = force_command(system, action, min_normal_force=min_normal_force, **force_kwargs)
        return _scores(system, dataclasses.replace(action, b_D=command.b_D)), command

    return fn


@functools.lru_cache(maxsize=None)
def _force_fn(min_normal_force: float) -> Callable:
    # Cached: the same callable keeps the compiled sweep in jax.jit's cache.
    return _with_force_command(min_normal_force)


def _to_numpy(tree: Any) -> Any:
    return jax.tree_util.tree_map(np.asarray, tree)


def _force_extra(command: Any) -> dict[str, np.ndarray]:
    extra = {f"b_D_{k}": np.asarray(command.b_D)[..., k] for k in range(np.shape(command.b_D)[-1])}
    extra["force_feasible"] = np.asarray(command.feasible)
    extra["force_status"] = np.asarray(command.status)
    return extra


def _block(alpha: Array, p_x: Array) -> tuple[ContactSystem, Action]:
    from .builders import planar_block

    return planar_block(alpha, p_x)


BLOCK_CONTACTS = ("left", "right", "finger")


def setting_one(points: int = 181, min_normal_force: float = 1.0) -> Table:
    """Paper Sec. V-A, Fig. 8: velocity angle ``alpha`` in [-90, 90] degrees, finger at
    the top edge's centre, force command from the force QP (least norm keeping every
    normal force >= ``min_normal_force`` N and the finger in its friction cone)."""
    alpha = jnp.linspace(-jnp.pi / 2, jnp.pi / 2, points)
    s, command = sweep(_block, _force_fn(min_normal_force), alpha=alpha, p_x=0.0)
    return Table(
        name="alpha",
        title="Setting one (Fig. 8): velocity angle, least-norm force command",
        params={"alpha_deg": np.degrees(np.asarray(alpha))},
        scores=_to_numpy(s),
        contacts=BLOCK_CONTACTS,
        extra=_force_extra(command),
    )


def setting_two(points: int = 101) -> Table:
    """Paper Sec. V-B, Fig. 9: fixed commands (velocity right, 10 N pressing down),
    finger position ``p_x`` from the top-left to the top-right corner."""
    p_x = jnp.linspace(-0.5, 0.5, points)
    s = sweep(_block, alpha=0.0, p_x=p_x)
    return Table(
        name="px",
        title="Setting two (Fig. 9): finger position, fixed commands",
        params={"p_x_m": np.asarray(p_x)},
        scores=_to_numpy(s),
        contacts=BLOCK_CONTACTS,
    )


def alpha_px_grid(points: int = 100, progress: bool = False) -> Table:
    """Both settings at once: ``alpha`` in [-90, 90] degrees times ``p_x`` over the top
    edge, fixed 10 N force command; ``points`` per axis (``points**2`` in one call, or
    in 10 chunks with a progress bar when ``progress``)."""
    alpha = jnp.linspace(-jnp.pi / 2, jnp.pi / 2, points)
    p_x = jnp.linspace(-0.5, 0.5, points)
    chunk_size = -(-points * points // 10) if progress else None
    s = grid(_block, alpha=alpha, p_x=p_x, chunk_size=chunk_size, progress=progress)
    return Table(
        name="grid",
        title="Velocity angle x finger position, fixed 10 N force command",
        params={"alpha_deg": np.degrees(np.asarray(alpha)), "p_x_m": np.asarray(p_x)},
        scores=_to_numpy(s),
        contacts=BLOCK_CONTACTS,
    )


def _lever(theta: Array) -> tuple[ContactSystem, Action]:
    from .builders._lever import lever_block

    return lever_block(theta)


def _tilt(phi: Array) -> tuple[ContactSystem, Action]:
    from .builders._tilt import tilt_block

    return tilt_block(phi)


def lever(points: int = 101, min_normal_force: float = 0.5) -> Table:
    """Levering a block up against a corner (Fig. 1c, Fig. 5), over the lever angle
    ``theta`` in [5, 85] degrees, force command from the force QP."""
    theta = jnp.linspace(jnp.radians(5.0), jnp.radians(85.0), points)
    s, command = sweep(_lever, _force_fn(min_normal_force), theta=theta)
    return Table(
        name="lever",
        title="Levering up against a corner: lever angle, least-norm force command",
        params={"theta_deg": np.degrees(np.asarray(theta))},
        scores=_to_numpy(s),
        contacts=("floor", "wall", "finger"),
        extra=_force_extra(command),
    )


def tilt(points: int = 101, min_normal_force: float = 0.2) -> Table:
    """Tilting a 75 mm, 0.5 kg cube about a table edge (ICRA 2019), over the tilt
    angle ``phi`` in [0, 80] degrees, force command from the force QP."""
    phi = jnp.linspace(0.0, jnp.radians(80.0), points)
    s, command = sweep(_tilt, _force_fn(min_normal_force), phi=phi)
    return Table(
        name="tilt",
        title="Tilting a cube about a table edge: tilt angle, least-norm force command",
        params={"phi_deg": np.degrees(np.asarray(phi))},
        scores=_to_numpy(s),
        contacts=("edge_a", "edge_b", "finger"),
        extra=_force_extra(command),
    )


EXAMPLES: Mapping[str, Callable[..., Table]] = {
    "alpha": setting_one,
    "px": setting_two,
    "grid": alpha_px_grid,
    "lever": lever,
    "tilt": tilt,
}
"""The example sweeps by CLI name; each takes ``points`` (per axis)."""
