"""Batched, sharded and chunked evaluation of single-instance functions.

Every function in jaxscore scores one system; :func:`sharded_map` runs one over a
leading batch axis on all devices of a mesh: the batch is padded to a multiple of
``devices x chunk_size`` (with copies of element 0, so padding never makes a
degenerate system), placed with a :class:`jax.sharding.NamedSharding` along the
mesh axis ``"batch"``, evaluated by ``jax.vmap`` on each device (inside
``jax.shard_map``, so no device ever talks to another) in chunks of
``chunk_size`` with ``jax.lax.map`` to bound memory, and the padding is stripped.

Results equal those of ``jax.jit(jax.vmap(fn))`` on one device: each element is
computed by the same per-instance program, whatever device and chunk it lands in.

:func:`batch_scores` runs :func:`jaxscore._fast.chunk_scores` per chunk by
default: a factorization-sharing fast path for well-conditioned systems, with
the whole chunk recomputed by :func:`jaxscore.scores` when any of its systems is
not (so a chunk's results depend on its neighbours only through which of two
equal-to-rounding paths computed them).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._fast import chunk_scores
from ._nominal import nominal
from ._scores import scores
from ._types import Action, ContactSystem, Nominal, Scores

BATCH_AXIS = "batch"
"""Name of the mesh axis the batch is sharded over."""

FAST_CHUNK_SIZE = 256
"""Default chunk of :func:`batch_scores`' fast path: the unit that falls back to the
exact path together, and small enough to stay in cache (of chunks of 250, 1000
and all of 20 000 planar systems, 250 ran fastest on the 2-core CPU: see
docs/scaling.md, "The fast path of batch_scores")."""


def default_mesh() -> Mesh:
    """A 1-D mesh over all local devices, axis ``"batch"``."""
    return Mesh(np.asarray(jax.local_devices()), (BATCH_AXIS,))


def batch_size(*batched_args: Any) -> int:
    """The common size of the leading axis of every array leaf of ``batched_args``.

    Raises:
      ValueError: naming the first leaf whose leading axis differs or that has none.
    """
    flat, _ = jax.tree_util.tree_flatten_with_path(batched_args)
    if not flat:
        raise ValueError("sharded_map: batched_args hold no arrays; expected pytrees with a leading batch axis")
    size = None
    first_name = ""
    for path, leaf in flat:
        name = "batched_args" + jax.tree_util.keystr(path)
        shape = np.shape(leaf)
        if len(shape) == 0:
            raise ValueError(f"{name}: expected a leading batch axis, got a scalar")
        if size is None:
            size, first_name = shape[0], name
        elif shape[0] != size:
            raise ValueError(
                f"{name}: expected leading batch axis of size {size} (as {first_name}), got shape {tuple(shape)}"
            )
    assert size is not None
    return int(size)


def _check_mesh(mesh: Mesh) -> int:
    if not isinstance(mesh, Mesh):
        raise ValueError(f"mesh: expected a jax.sharding.Mesh, got {type(mesh).__name__}")
    if BATCH_AXIS not in mesh.axis_names:
        raise ValueError(f"mesh: expected an axis named {BATCH_AXIS!r}, got axes {mesh.axis_names}")
    return int(mesh.shape[BATCH_AXIS])


def padded_size(size: int, devices: int, chunk_size: int | None) -> int:
    """Smallest multiple of ``devices * chunk_size`` (``devices`` if no chunking) ``>= size``."""
    per_device = math.ceil(size / devices)
    if chunk_size is not None:
        per_device = math.ceil(per_device / chunk_size) * chunk_size
    return per_device * devices


def _pad_leaf(leaf: jax.Array, padded: int) -> jax.Array:
    # Copies of element 0, not zeros: a zero Jacobian is a degenerate system, and
    # padding must never be what makes a batch slow or non-finite. A gather, not
    # concatenate(broadcast): XLA's SPMD partitioner shards a gather's output
    # directly but replicates the broadcast first (an "involuntary full
    # rematerialization" warning).
    size = leaf.shape[0]
    index = jnp.where(jnp.arange(padded) < size, jnp.arange(padded), 0)
    return jnp.take(leaf, index, axis=0)


@functools.lru_cache(maxsize=32)
def _placer(mesh: Mesh) -> Callable[[Any, int], Any]:
    """Pads a tree to ``padded`` and places it sharded along ``"batch"``.

    Jitted over the whole tree: one small compile per shape, where eager padding
    and ``jax.device_put`` compile a few programs per leaf.
    """
    sharding = NamedSharding(mesh, PartitionSpec(BATCH_AXIS))

    def place(tree: Any, padded: int) -> Any:
        return jax.tree_util.tree_map(lambda leaf: _pad_leaf(leaf, padded), tree)

    return jax.jit(place, static_argnums=1, out_shardings=sharding)


@functools.partial(jax.jit, static_argnums=1)
def _unpad(tree: Any, size: int) -> Any:
    return jax.tree_util.tree_map(lambda leaf: leaf[:size], tree)


@functools.lru_cache(maxsize=128)
def _compiled(fn: Callable[..., Any], mesh: Mesh, chunk_size: int | None, batched: bool = False) -> Callable[..., Any]:
    """One jitted sharded program per ``(fn, mesh, chunk_size, batched)``; jit caches per shape."""
    spec = PartitionSpec(BATCH_AXIS)
    mapped = fn if batched else jax.vmap(fn)

    def per_device(*local_args: Any) -> Any:
        if chunk_size is None:
            return mapped(*local_args)
        local = jax.tree_util.tree_leaves(local_args)[0].shape[0]
        chunks = local // chunk_size

        def split(leaf: jax.Array) -> jax.Array:
            return leaf.reshape(chunks, chunk_size, *leaf.shape[1:])

        def merge(leaf: jax.Array) -> jax.Array:
            return leaf.reshape(chunks * chunk_size, *leaf.shape[2:])

        # lax.map runs the chunks one after another: peak memory is one chunk's.
        out = jax.lax.map(lambda chunk: mapped(*chunk), jax.tree_util.tree_map(split, local_args))
        return jax.tree_util.tree_map(merge, out)

    @jax.jit
    def run(*batched_args: Any) -> Any:
        # One spec per argument (a bare PartitionSpec is itself a tuple, so it is
        # not used as a prefix). Mesh axes other than "batch" replicate the work.
        specs = tuple(spec for _ in batched_args)
        return jax.shard_map(per_device, mesh=mesh, in_specs=specs, out_specs=spec, check_vma=False)(*batched_args)

    return run


def _is_placed(leaf: Any, sharding: NamedSharding) -> bool:
    """Whether a concrete array already lies as ``sharding`` says (tracers: unknown, so no)."""
    if isinstance(leaf, jax.core.Tracer) or not isinstance(leaf, jax.Array):
        return False
    return leaf.sharding.is_equivalent_to(sharding, leaf.ndim)


def sharded_map(
    fn: Callable[..., Any],
    *batched_args: Any,
    mesh: Mesh | None = None,
    chunk_size: int | None = None,
    batched: bool = False,
) -> Any:
    """``jax.vmap(fn)(*batched_args)``, sharded over a device mesh and chunked.

    Args:
      fn: a single-instance function of pytrees of arrays, returning a pytree of
        arrays. Pass the same callable object each time (a module-level function
        or one ``functools.partial`` kept around): compiled programs are cached
        per callable, so a fresh lambda each call recompiles each call.
      *batched_args: pytrees whose every array leaf has the same leading batch
        axis ``B``.
      mesh: a :class:`jax.sharding.Mesh` with an axis named ``"batch"``; default
        all local devices (:func:`default_mesh`).
      chunk_size: elements evaluated at once per device; ``None`` evaluates each
        device's whole share in one ``vmap``. Bounds memory for large batches
        (see docs/scaling.md). Capped at a device's share of the batch; the
        batch is padded to a multiple of ``devices * chunk_size``, so a chunk
        size that divides the share wastes nothing.
      batched: ``fn`` already maps a leading batch axis (it is applied to each
        chunk as is, not through ``jax.vmap``); its outputs must keep that axis.

    Returns:
      ``fn``'s output pytree with a leading axis ``B`` on every leaf, sharded
      along ``"batch"`` when ``B`` is a multiple of the padded size.

    Raises:
      ValueError: leaves with differing leading axes, a mesh without a
        ``"batch"`` axis, or a non-positive ``chunk_size``.

    Examples:
      >>> import jax.numpy as jnp
      >>> from jaxscore._batch import sharded_map
      >>> out = sharded_map(jnp.sum, jnp.ones((5, 3)), chunk_size=2)
      >>> out.shape, float(out[4])
      ((5,), 3.0)
    """
    if chunk_size is not None:
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
            raise ValueError(f"chunk_size: expected a positive int or None, got {chunk_size!r}")
        chunk_size = int(chunk_size)
    mesh = default_mesh() if mesh is None else mesh
    devices = _check_mesh(mesh)
    size = batch_size(*batched_args)
    if size == 0:
        shapes = jax.eval_shape(fn if batched else jax.vmap(fn), *batched_args)
        return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    if chunk_size is not None:
        # A chunk larger than a device's share would only add padding.
        chunk_size = min(chunk_size, math.ceil(size / devices))
    padded = padded_size(size, devices, chunk_size)
    args = jax.tree_util.tree_map(jnp.asarray, batched_args)
    sharding = NamedSharding(mesh, PartitionSpec(BATCH_AXIS))
    placed = all(_is_placed(leaf, sharding) for leaf in jax.tree_util.tree_leaves(args))
    if padded != size or not placed:
        args = _placer(mesh)(args, padded)
    out = _compiled(fn, mesh, chunk_size, batched)(*args)
    return out if padded == size else _unpad(out, size)


def _check_batched(systems: ContactSystem, actions: Action) -> None:
    if not isinstance(systems, ContactSystem):
        raise ValueError(f"systems: expected a ContactSystem with a leading batch axis, got {type(systems).__name__}")
    if not isinstance(actions, Action):
        raise ValueError(f"actions: expected an Action with a leading batch axis, got {type(actions).__name__}")
    if np.ndim(systems.jacobian) != 4:
        raise ValueError(
            f"systems.jacobian: expected shape (batch, l, d, n), got {tuple(np.shape(systems.jacobian))}"
        )
    if np.ndim(actions.C) != 3:
        raise ValueError(f"actions.C: expected shape (batch, n_av, n), got {tuple(np.shape(actions.C))}")


def batch_scores(
    systems: ContactSystem,
    actions: Action,
    *,
    mesh: Mesh | None = None,
    chunk_size: int | None = None,
    fast: bool | None = None,
) -> Scores:
    """:func:`jaxscore.scores` of a batch of systems and actions, sharded and chunked.

    With ``fast`` each chunk goes through :func:`jaxscore._fast.chunk_scores`:
    one Gram-Schmidt factorization of ``Lambda^T`` and one of the force equalities
    instead of four SVDs and an eigh per contact, several times faster on a CPU;
    a chunk holding any system that is not well conditioned (redundant contacts,
    rank-deficient ``N``, ``S_crash`` near 0, a slide quantity near a rank
    threshold) is recomputed exactly by :func:`jaxscore.scores`. Results equal
    ``jax.vmap(jaxscore.scores)`` to rounding (tests/test_fast_scores.py).

    Args:
      systems: a :class:`ContactSystem` whose leaves have one leading batch axis ``B``.
      actions: an :class:`Action` with the same leading axis.
      mesh: device mesh with an axis ``"batch"``; default all local devices.
      chunk_size: systems per device evaluated at once (memory bound; with
        ``fast``, also the unit that falls back together); default
        :data:`FAST_CHUNK_SIZE` with ``fast``, else all.
      fast: use the fast path with exact fallback; False: ``jax.vmap(jaxscore.scores)``
        per chunk; None (default): fast for planar systems (``d = 2``), exact for
        spatial ones. Measured (benchmarks/results/scores_cpu_run5.txt): planar
        float32 1.3-1.4e5 systems/s fast against 1.3-1.8e4/s exact; random spatial
        systems (n = 12, l = 5) were fast-safe only 43 % of the time, so most chunks
        fell back and paid for both paths (2.9e3/s fast against 5.3e3/s exact).

    Returns:
      :class:`Scores` with leading axis ``B``.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> from jaxscore._batch import batch_scores
      >>> build = lambda a: jaxscore.builders.planar_block(alpha=a, p_x=0.0)
      >>> systems, actions = jax.vmap(build)(jnp.linspace(-0.3, 0.3, 7))
      >>> batch_scores(systems, actions, chunk_size=4).crash.shape
      (7,)
    """
    _check_batched(systems, actions)
    if fast is None:
        fast = systems.jacobian.shape[-2] == 2  # d: planar contacts
    if not fast:
        return sharded_map(scores, systems, actions, mesh=mesh, chunk_size=chunk_size)
    chunk_size = FAST_CHUNK_SIZE if chunk_size is None else chunk_size
    return sharded_map(chunk_scores, systems, actions, mesh=mesh, chunk_size=chunk_size, batched=True)


def batch_nominal(
    systems: ContactSystem,
    actions: Action,
    *,
    mesh: Mesh | None = None,
    chunk_size: int | None = None,
) -> Nominal:
    """:func:`jaxscore.nominal` of a batch, sharded and chunked like :func:`batch_scores`.

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> from jaxscore._batch import batch_nominal
      >>> build = lambda a: jaxscore.builders.planar_block(alpha=a, p_x=0.0)
      >>> systems, actions = jax.vmap(build)(jnp.linspace(-0.3, 0.3, 7))
      >>> batch_nominal(systems, actions).velocity.shape
      (7, 5)
    """
    _check_batched(systems, actions)
    return sharded_map(nominal, systems, actions, mesh=mesh, chunk_size=chunk_size)
