"""Batch action search: K restarts x B systems in one jitted call, best per system.

Restart 0 starts from the OCHS action (:func:`optimize.baselines.ochs`) when
``from_ochs`` is set, the others from uniformly random frames; every start gets its
force command from :func:`optimize.force.force_command` (least-norm ``b_D`` meeting
the guards, within the budget). All restarts are solved with ``jax.vmap`` of
:func:`optimize.solve` and the best is kept: feasible (all scores positive, goal
realized) before infeasible, then the highest objective.

Starting at OCHS means a restart can only improve on OCHS's objective ``J``.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from jaxscore._batch import sharded_map

from ._frames import ActionParams, params_from_action, params_to_action, random_params
from ._objective import Weights
from ._solve import RESULTS, Solution, Solver, default_solver, solve
from .baselines import ochs
from .force import force_command
from .goal import ActionProblem


def _with_qp_force(params: ActionParams, problem: ActionProblem) -> ActionParams:
    """Replace the start's force command by the least-norm guard-meeting one."""
    if problem.n_af == 0:
        return params
    action = params_to_action(params, problem)
    limit = problem.force_limit
    max_force = jnp.where(jnp.isfinite(limit), limit, 1e12)
    command = force_command(problem.system, action, min_normal_force=problem.min_normal_force, max_force=max_force)
    b_D = jnp.where(jnp.all(jnp.isfinite(command.b_D)), command.b_D, 0.0)
    # Start strictly inside the budget so the tanh chart has a finite parameter.
    b_D = jnp.clip(b_D, -0.99 * max_force, 0.99 * max_force)
    return params._replace(force=params_from_action(problem, dataclasses.replace(action, b_D=b_D)).force)


def initial_params(problem: ActionProblem, key: Array, restarts: int, from_ochs: bool = True) -> ActionParams:
    """``restarts`` starts (leaves stacked on axis 0): OCHS first if ``from_ochs``."""
    keys = jax.random.split(key, restarts)
    starts = jax.vmap(lambda k: random_params(problem, k))(keys)
    if from_ochs and problem.n_av > 0:
        first = params_from_action(problem, ochs(problem).action, keys[0])
        starts = jax.tree.map(lambda s, f: s.at[0].set(f), starts, first)
    return jax.vmap(lambda p: _with_qp_force(p, problem))(starts)


def _merit(solution: Solution) -> Array:
    ok = (solution.status == RESULTS.successful) | (solution.status == RESULTS.max_steps_reached)
    finite = jnp.where(jnp.isfinite(solution.objective), solution.objective, -1e9)
    count = jnp.sum(solution.negative, axis=-1).astype(finite.dtype)
    # Failures rank below every success, then by fewer non-positive scores, then by
    # S_crash (offsets small enough not to be absorbed in float64).
    return jnp.where(ok, finite, -1e12 - 1e3 * count + solution.scores.crash)


def search(
    problem: ActionProblem,
    key: Array,
    restarts: int = 8,
    weights: Weights = Weights(),
    solver: Solver | None = None,
    from_ochs: bool = True,
) -> Solution:
    """Best of ``restarts`` solves of one problem (jittable, vmappable; ``restarts`` static).

    Examples:
      >>> import jax, jax.numpy as jnp, jaxscore
      >>> from optimize.goal import make_problem
      >>> system, _ = jaxscore.builders.planar_block(alpha=0.0, p_x=0.0)
      >>> problem = make_problem(system, jnp.array([[1.0, 0, 0, 0, 0]]), jnp.array([1.0]), force_limit=50.0)
      >>> best = jax.jit(search, static_argnames="restarts")(problem, jax.random.key(0), restarts=2)
      >>> int(best.status)
      0
    """
    solver = default_solver() if solver is None else solver
    starts = initial_params(problem, key, restarts, from_ochs)
    solutions = jax.vmap(lambda p: solve(problem, p, weights, solver))(starts)
    best = jnp.argmax(_merit(solutions))
    return jax.tree.map(lambda x: x[best], solutions)


@functools.partial(jax.jit, static_argnames=("restarts", "solver", "from_ochs"))
def _search_chunk(problems: ActionProblem, keys: Array, weights: Weights, restarts: int, solver: Solver, from_ochs: bool) -> Solution:
    return jax.vmap(lambda p, k: search(p, k, restarts, weights, solver, from_ochs))(problems, keys)


@functools.lru_cache(maxsize=None)
def _search_one(restarts: int, weights: Weights, solver: Solver, from_ochs: bool) -> Any:
    # One callable per configuration: sharded_map caches its compiled program per callable.
    return lambda problem, key: search(problem, key, restarts, weights, solver, from_ochs)


def search_batch(
    problems: ActionProblem,
    key: Array,
    restarts: int = 8,
    weights: Weights = Weights(),
    solver: Solver | None = None,
    from_ochs: bool = True,
    chunk_size: int = 256,
    progress: bool | None = None,
    mesh: Any = None,
) -> Solution:
    """:func:`search` over a batch of problems (leaves stacked on axis 0).

    Chunks of ``chunk_size`` systems go through one compiled ``jit(vmap(search))``
    (the last chunk is padded by repeating a problem, so it reuses the compilation);
    ``progress`` shows a tqdm bar on stderr (default: when there is more than one chunk).
    With ``mesh`` (a ``jax.sharding.Mesh`` with a ``"batch"`` axis, e.g.
    ``jaxscore._batch.default_mesh()``) each chunk is sharded over its devices with
    :func:`jaxscore.sharded_map`.

    Returns:
      The per-problem best :class:`Solution`, leaves stacked on axis 0.
    """
    solver = default_solver() if solver is None else solver
    count = int(jax.tree.leaves(problems)[0].shape[0])
    keys = jax.random.split(key, count)
    size = max(1, min(chunk_size, count))
    chunks = range(0, count, size)
    if progress is None:
        progress = len(chunks) > 1
    if progress:
        from tqdm import tqdm

        chunks = tqdm(chunks, file=sys.stderr, desc="optimize", unit="chunk")
    outputs = []
    for start in chunks:
        index = np.minimum(np.arange(start, start + size), count - 1)
        chunk = jax.tree.map(lambda x: x[index], problems)
        if mesh is None:
            result = _search_chunk(chunk, keys[index], weights, restarts, solver, from_ochs)
        else:
            result = sharded_map(_search_one(restarts, weights, solver, from_ochs), chunk, keys[index], mesh=mesh)
        take = min(size, count - start)
        outputs.append(jax.tree.map(lambda x: x[:take], result))
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *outputs)
