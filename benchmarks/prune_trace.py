"""Benchmark: where a shape group's lane steps go, and what pruning them would keep.

Traces every lane of ``search_batch``'s first round on one shape group of
``bench_optimize.py``'s draw (its starts, 4 restarts, ``default_solver()``, the
benchmark's weights): each step's phase and best loss, all 100 steps in one
``scan`` (no pruning). Then counts the steps of the uncertified lanes by phase and
by whether the lane ends best for its problem, and replays the pruning rule
(:func:`optimize._solve.behind_best` every 5 steps) on the traces, for several
margins: the share of steps it keeps, and how many problems' best loss it would
raise. A replay, not a timing; the search's own pruning is what
``bench_optimize.py`` times.

Usage::

    .venv/bin/python benchmarks/prune_trace.py --dims 2 --group 9,1 --out benchmarks/results/prune_trace_d2_g91
"""

from __future__ import annotations

import argparse
import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from _results import write_results  # noqa: E402
from optimize._lanes import _take  # noqa: E402
from optimize._solve import PRUNE_EVERY, _finished, _select, behind_best, default_solver  # noqa: E402

search_module = sys.modules["optimize.search"]
MARGINS = (1.0, 0.1, 0.01, 0.001)


def trace(batch, count: int, restarts: int):  # noqa: ANN001, ANN201
    """Per lane and step: phase, best loss, finished-before-the-step; and which lanes are certified."""
    keys = jax.random.split(jax.random.key(0), count)
    starts = search_module._batch_starts(batch, keys, restarts, True)
    lanes, lane_problem = bench_search_parts.as_lanes(starts, count, restarts)
    certified = np.repeat(np.asarray(search_module._batch_forces_infeasible(batch)), restarts)
    solver, weights = default_solver(), bench_optimize.WEIGHTS

    @jax.jit
    def run(lanes, lane_problem):  # noqa: ANN001, ANN202
        def one(start, index):  # noqa: ANN001, ANN202
            problem = _take(batch, index)

            def body(state, _):  # noqa: ANN001, ANN202
                finished = _finished(state, solver)  # the lane pool's rule
                state = _select(~finished, solver.step(state, problem, weights), state)
                return state, (state.phase, state.best_value, finished)

            return jax.lax.scan(body, solver.init(start, problem, weights), None, length=solver.max_steps)[1]

        return jax.vmap(one)(lanes, lane_problem)

    phase, value, finished = (np.asarray(x) for x in run(lanes, lane_problem))
    return phase, value, finished, certified


def replay(phase, value, finished, certified, restarts: int, margin: float):  # noqa: ANN001, ANN201
    """Steps kept and each problem's best final loss with pruning at ``margin``."""
    lanes, steps = phase.shape
    problems = lanes // restarts
    ran = ~finished & ~certified[:, None]
    stopped_at = np.full(lanes, steps)
    for t in range(PRUNE_EVERY - 1, steps, PRUNE_EVERY):
        values = np.where(phase[:, t] == 1, value[:, t], np.inf)
        best = values.reshape(problems, restarts).min(1)
        live = ~finished[:, t] & ~certified & (stopped_at == steps)
        stop = live & behind_best(values, np.repeat(best, restarts), margin)
        stopped_at[stop] = t + 1
    kept = int((ran & (np.arange(steps)[None, :] < stopped_at[:, None])).sum())
    last = np.minimum(stopped_at, steps) - 1
    ends = np.where(phase[np.arange(lanes), last] == 1, value[np.arange(lanes), last], np.inf)
    return kept, ends.reshape(problems, restarts).min(1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench_search_parts.add_group_arguments(parser)
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    found = bench_search_parts.group_from_args(args)
    if found is None:
        return 2
    key, problems, batch = found
    phase, value, finished, certified = trace(batch, len(problems), args.restarts)
    R = args.restarts
    ran = ~finished & ~certified[:, None]
    final = np.where(phase[:, -1] == 1, value[:, -1], np.inf).reshape(-1, R)
    winner = np.zeros(final.shape, bool)
    has = np.isfinite(final.min(1))
    winner[np.flatnonzero(has), final[has].argmin(1)] = True
    winner = winner.reshape(-1)
    barrier = ran & (phase == 1)
    total = int(ran.sum())
    lines = [
        f"d={args.dims} group {key}: {len(problems)} problems, {R} restarts, {int((~certified).sum())} uncertified lanes, "
        f"{int(has.sum())} of {int((~certified).sum()) // R} uncertified problems with a feasible lane",
        f"lane steps {total}: barrier phase {int(barrier.sum())} (of lanes that end best {int((barrier & winner[:, None]).sum())}, "
        f"of the others {int((barrier & ~winner[:, None]).sum())}), feasibility phase {int((ran & (phase == 0)).sum())}",
    ]
    report = {"dims": args.dims, "group": list(key), "restarts": R, "lane_steps": total, "margins": {}}
    best = final.min(1)
    for margin in MARGINS:
        kept, ends = replay(phase, value, finished, certified, R, margin)
        gap = np.zeros(best.shape)
        gap[has] = ends[has] - best[has]  # the best lane is never stopped: finite where has
        report["margins"][str(margin)] = {"kept": kept, "raised_1e-6": int(np.sum(gap > 1e-6)), "raised_1e-3": int(np.sum(gap > 1e-3)), "max_raise": float(gap.max())}
        lines.append(f"prune {margin:g}: keeps {kept} steps ({kept / total:.2f}); best loss raised by > 1e-6 on {int(np.sum(gap > 1e-6))} problems, "
                     f"> 1e-3 on {int(np.sum(gap > 1e-3))}, at most {gap.max():.2g}")
    print("\n".join(lines))
    if args.out:
        write_results(args.out, report, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
