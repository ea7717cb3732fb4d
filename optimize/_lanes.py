"""Many solves at once without waiting for the slowest: a fixed-width pool of lanes.

``jax.vmap`` of a ``while_loop`` runs every lane until the last one is done, so a
batch of solves costs its slowest solve times the batch size. On the benchmark's
problems most solves stop early (a start that can't reach every score positive
stops when its feasibility penalty stalls; a feasible one when it converges), while a
few use every step: ``vmap(search)`` spent 100 steps on each of them.

Here each ``(problem, start)`` pair is a *lane*. A compiled ``advance`` runs
``segment`` solver steps on ``width`` slots at once (``vmap`` of a ``fori_loop``; a
finished lane is left unchanged, as ``vmap(while_loop)`` does); between segments the
host hands each finished slot the next waiting lane. The lane pool is on the device
and updated in place (donated), so a segment only gathers and scatters its slots.
The widths are powers of two (:func:`padded_size`), never a count of lanes: the pool
starts with the largest that the waiting lanes fill, and once none is waiting and
the running lanes fit half the slots, it moves them to the smallest that holds them
(down to ``min_width``). So a batch compiles a few widths, and a later batch of the
same shapes, whatever its data, reuses them.

Every lane goes through exactly the steps :func:`optimize._solve.run_stage` would
give it, so the results are those of ``vmap(solve)``; unless ``prune`` is given, which
stops a lane once it is clearly behind a feasible lane of its own problem
(:func:`solve_lanes`).
"""

from __future__ import annotations

import functools
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from ._frames import ActionParams
from ._objective import Weights
from ._solve import PRUNE_EVERY, SolveState, Solver, _feasible_values, _finished, _select, behind_best
from .goal import ActionProblem


def _take(tree: Any, index: Array) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


# The host-side glue between compiled calls, compiled too: eagerly, a gather or
# scatter is one dispatch per leaf (a Solution has dozens), about 20 ms each.
_gather = jax.jit(_take)


@jax.jit
def _scatter(tree: Any, index: Array, values: Any) -> Any:
    """``tree`` with rows ``index`` replaced by ``values`` (every leaf)."""
    return jax.tree.map(lambda x, v: x.at[index].set(v), tree, values)


@functools.partial(jax.jit, static_argnames=("solver",))
def _init_lanes(problems: ActionProblem, lane_problem: Array, starts: ActionParams, weights: Weights, solver: Solver) -> SolveState:
    return jax.vmap(lambda index, start: solver.init(start, _take(problems, index), weights))(lane_problem, starts)


@functools.partial(jax.jit, static_argnames=("solver", "segment"), donate_argnums=(0,))
def _advance(
    states: SolveState, slots: Array, problems: ActionProblem, lane_problem: Array, weights: Weights, solver: Solver, segment: int
) -> tuple[SolveState, Array, Array]:
    """``segment`` steps of the lanes in ``slots``.

    Returns the pool, the slots' finished flags and their best barrier-phase losses
    (``inf`` where still infeasible), which ``prune`` reads: returned here so that the
    host reads both after one dispatch.
    """

    def run(state: SolveState, problem: ActionProblem) -> SolveState:
        def body(_: Any, current: SolveState) -> SolveState:
            return _select(~_finished(current, solver), solver.step(current, problem, weights), current)

        return jax.lax.fori_loop(0, segment, body, state)

    advanced = jax.vmap(run)(_take(states, slots), _take(problems, lane_problem[slots]))
    states = jax.tree.map(lambda pool, new: pool.at[slots].set(new), states, advanced)
    return states, _finished(advanced, solver), _feasible_values(advanced)


@functools.partial(jax.jit, donate_argnums=(0,))
def _mark_done(states: SolveState, mask: Array) -> SolveState:
    """``states`` with ``done`` set where ``mask`` (``(L,)`` bool): lanes stopped by the host."""
    return states._replace(done=states.done | mask)


@jax.jit
def _unmark_done(states: SolveState, mask: Array) -> SolveState:
    """``states`` with ``done`` cleared where ``mask``: a pruned lane did not converge."""
    return states._replace(done=states.done & ~mask)


def padded_size(count: int) -> int:
    """``count`` (>= 1) rounded up to a power of two.

    Every lane count the host chooses from the data (the pool's widths, the OCHS
    starts' margin LPs, the re-scored candidates, the second round) is padded to this
    ladder, so one compilation per size serves every later batch of the same shapes:
    with one size per doubling, new data seldom needs a new one. Compiling a size costs
    seconds (a planar pool width about 5 s, a second round's pipeline about 50 s), so
    that is worth the padded rows' compute (at most as many again).

    Raises:
        ValueError: ``count`` is below 1 (no lane to pad).
    """
    _check_lane_count(count)
    return 1 << (count - 1).bit_length()


def ladder_floor(count: int) -> int:
    """The largest :func:`padded_size` value ``<= count`` (``count >= 1``)."""
    _check_lane_count(count)
    return 1 << (count.bit_length() - 1)


def _check_lane_count(count: int) -> None:
    if count < 1:
        raise ValueError(f"count: expected a lane count >= 1, got {count}")


def solve_lanes(
    problems: ActionProblem,
    lane_problem: Int[Array, " L"],
    starts: ActionParams,
    weights: Weights,
    solver: Solver,
    width: int = 256,
    segment: int = PRUNE_EVERY,
    min_width: int = 16,
    progress: bool = False,
    skip: Any = None,
    prune: float | None = None,
) -> SolveState:
    """Final :class:`SolveState` of every lane (leaves stacked on axis 0, lane order).

    Args:
      problems: problems, leaves stacked on axis 0.
      lane_problem: ``(L,)`` the problem index of each lane.
      starts: ``(L, ...)`` the start of each lane.
      weights: objective weights (shared).
      solver: a :func:`optimize.make_solver` result.
      width: the most lanes stepped at once. The pool's widths (the compiled
        batches) are values of :func:`padded_size`'s ladder, at most ``width``, so
        they depend on no lane count: another batch of the same shapes reuses
        every compiled width.
      segment: steps between refills (the host reads the finished flags after each).
      min_width: the smallest width the pool shrinks to as it drains.
      progress: a tqdm bar of finished lanes on stderr.
      skip: optional ``(L,)`` bool (host): lanes never stepped, left at their
        initial state and marked done.
      prune: optional relative margin. After each segment the host stops every
        running lane whose best barrier-phase loss is worse than the best one of
        its problem's lanes so far by more than ``prune * (1 + |best|)``
        (:func:`optimize._solve.behind_best`), and hands its slot on, as
        :func:`optimize._solve.race_stage` does within one problem's search. Such a lane has every score
        positive but is climbing a lower optimum; on the benchmark's problems most
        barrier-phase steps went to those (docs/optimize.md, "Pruned restarts"). A
        stopped lane keeps its best point and is reported as not converged
        (``done`` false). ``None``: every lane runs to its own stopping rule.
    """
    problem_of = np.asarray(lane_problem, np.int32)
    lane_problem = jnp.asarray(lane_problem, jnp.int32)
    count = int(lane_problem.shape[0])
    best = np.full(int(problem_of.max()) + 1 if count else 0, np.inf)  # per problem, for prune
    pruned = np.zeros(count, bool)
    states = _init_lanes(problems, lane_problem, starts, weights, solver)
    if skip is not None and np.any(skip):
        # Marked done in the pool too, so a skipped lane used as a filler slot stays a no-op.
        states = states._replace(done=states.done | jnp.asarray(skip))
    done = np.array(_finished(states, solver))  # a writable copy
    waiting = np.flatnonzero(~done)  # in lane order; handed out from the front
    # The largest ladder width the lanes fill; the lanes beyond it wait for a slot
    # (refilling kept a planar pool busier than starting every lane at once and
    # idling the finished ones' slots: docs/optimize.md, "Batches").
    width = ladder_floor(min(width, waiting.size)) if waiting.size else 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=count, initial=count - waiting.size, file=sys.stderr, desc="optimize", unit="lane")
    # Slot -> lane; a slot without a waiting lane repeats a finished one (a no-op).
    # The bookkeeping is numpy on the host: a Python loop over the slots cost about
    # 5 % of a planar batch.
    slots = waiting[:width].astype(np.int32)
    waiting = waiting[width:]
    running = slots.size
    while running:
        # A copy: slots changes below, and on the CPU jax may alias a numpy argument.
        states, finished, values = _advance(states, slots.copy(), problems, lane_problem, weights, solver, segment)
        finished = np.array(finished)  # writable: pruned slots are finished too
        if prune is not None:
            values = np.asarray(values)
            np.minimum.at(best, problem_of[slots], values)
            stop = ~finished & ~done[slots] & behind_best(values, best[problem_of[slots]], prune)
            if stop.any():
                mask = np.zeros(count, bool)
                mask[slots[stop]] = True
                states = _mark_done(states, jnp.asarray(mask))
                pruned |= mask
                finished |= stop
        if bar is not None:
            bar.update(int(np.sum(finished & ~done[slots])))  # a filler's lane is already done
        done[slots[finished]] = True
        free = np.flatnonzero(finished)[: waiting.size]  # the first finished slots take the next lanes
        slots[free] = waiting[: free.size]
        waiting = waiting[free.size :]
        running = int(np.sum(~finished)) + free.size
        target = max(min_width, padded_size(running)) if running else width
        if not waiting.size and target < width:
            # Drain: the running lanes in the ladder width that holds them; the other
            # slots repeat a finished lane (a no-op).
            live = slots[~done[slots]]
            filler = np.flatnonzero(done)[0]
            width = target
            slots = np.concatenate([live, np.full(width - live.size, filler)]).astype(np.int32)
    if bar is not None:
        bar.close()
    if pruned.any():
        states = _unmark_done(states, jnp.asarray(pruned))
    return states
