"""Benchmark: where ``search_batch``'s time goes on one shape group, and how many steps its lanes take.

Times the three compiled parts of the lane schedule (the starts, the lanes, the final
best-of) on one shape group of ``bench_optimize.py``'s problems (same draw, same
budget and weights), after a first call that compiles them, and prints each lane's
final phase and step count. ``--feasibility-steps`` replaces
``default_solver()``'s limit on the feasibility phase (``0``: the default), so runs
with different limits compare results problem by problem (``--out`` keeps each
problem's best S_crash and status).

Usage::

    .venv/bin/python benchmarks/bench_search_parts.py --dims 3 --group 18,1 --feasibility-steps 50
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
from optimize._frames import random_params  # noqa: E402
from optimize._lanes import solve_lanes  # noqa: E402
from optimize._solve import _DEFAULT_STOPPING, make_solver  # noqa: E402
from optimize.random_problems import batch_problems  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function


def shape_group(d: int, key: tuple[int, int], count: int = 1000):  # noqa: ANN201
    """The problems of ``bench_optimize.py``'s draw (``count`` problems of dimension
    ``d``) in the shape group ``key = (n_a, n_av)``, and their batch (its budget and
    minimum normal force); ``None`` when the draw has no such group."""
    groups = dict(_draw(d, count))
    if key not in groups:
        return None, sorted(groups)
    return groups[key], _batch(groups[key])


def shape_groups(d: int, count: int = 1000):  # noqa: ANN201
    """Every shape group of that draw, from one draw: ``(key, problems, batch)`` in
    ``bench_optimize.py``'s order (each batch built when reached)."""
    for key, problems in _draw(d, count):
        yield key, problems, _batch(problems)


def _draw(d: int, count: int) -> list:
    return bench_optimize._draw_groups(np.random.default_rng(0), d, count, [1, 2, 3])


def _batch(problems: list):  # noqa: ANN202
    return batch_problems(problems, force_limit=bench_optimize.FORCE_LIMIT, min_normal_force=bench_optimize.MIN_NORMAL_FORCE)


def loss_pairs(batch, count: int, evaluations: int = 1000):  # noqa: ANN001, ANN201
    """``evaluations`` (problem, random start) pairs of a group's batch (``count``
    problems, cycled), for timing the solver's loss vmapped over them: ``(problems,
    params)``, the starts from ``jax.random.key(1)``."""
    index = np.arange(evaluations) % count
    problems = jax.tree.map(lambda x: x[index], batch)
    return problems, jax.vmap(random_params)(problems, jax.random.split(jax.random.key(1), evaluations))


def group_from_spec(spec: str):  # noqa: ANN201
    """``(d, key, problems, batch)`` of a ``"d:n_a,n_av"`` spec (:func:`shape_group`);
    ``None`` (the groups listed on stderr) when the draw has no such group."""
    d, key = spec.split(":")
    key = tuple(int(x) for x in key.split(","))
    problems, batch = shape_group(int(d), key)
    if problems is None:
        print(f"--groups: no shape group {key} in d={d}; there are {batch}", file=sys.stderr)
        return None
    return int(d), key, problems, batch


def add_group_arguments(parser) -> None:  # noqa: ANN001
    """``--dims`` and ``--group`` (``n_a,n_av``): the shape group of :func:`group_from_args`."""
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--group", default="6,1", help="n_a,n_av of the shape group")


def group_from_args(args):  # noqa: ANN001, ANN201
    """``(key, problems, batch)`` of :func:`shape_group` for ``--dims`` and ``--group``;
    ``None`` (the groups listed on stderr) when the draw has no such group."""
    key = tuple(int(x) for x in args.group.split(","))
    problems, batch = shape_group(args.dims, key)
    if problems is None:
        print(f"--group: no shape group {key}; there are {batch}", file=sys.stderr)
        return None
    return key, problems, batch


def as_lanes(starts, count: int, restarts: int):  # noqa: ANN001, ANN201
    """``search_batch``'s lanes: the ``(count, restarts, ...)`` starts flattened, and each lane's problem index."""
    lanes = jax.tree.map(lambda x: x.reshape((count * restarts,) + x.shape[2:]), starts)
    return lanes, jnp.repeat(jnp.arange(count, dtype=jnp.int32), restarts)


def _timed(fn, *args):  # noqa: ANN001, ANN202
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--group", default="9,1", help="n_a,n_av of the shape group")
    parser.add_argument("--count", type=int, default=1000, help="problems drawn (as bench_optimize.py)")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--feasibility-steps", type=int, default=0)
    parser.add_argument("--out", default=None, help="an .npz of each problem's best S_crash and status")
    args = parser.parse_args(argv)
    key = tuple(int(x) for x in args.group.split(","))
    problems, batch = shape_group(args.dims, key, args.count)
    if problems is None:
        print(f"--group: no shape group {key}; there are {batch}", file=sys.stderr)
        return 2
    count, restarts, weights = len(problems), args.restarts, bench_optimize.WEIGHTS
    stopping = dict(_DEFAULT_STOPPING)
    if args.feasibility_steps:
        stopping["feasibility_steps"] = args.feasibility_steps
    solver = make_solver("lbfgs", max_steps=100, **stopping)  # default_solver() unless --feasibility-steps
    keys = jax.random.split(jax.random.key(0), count)
    print(f"d={args.dims} group n_a={key[0]} n_av={key[1]}: {count} problems, {restarts} restarts, "
          f"feasibility_steps {stopping['feasibility_steps']}, load1 {os.getloadavg()[0]:.1f}", flush=True)
    for run in ("compile", "timed"):
        starts, starts_s = _timed(search_module._batch_starts, batch, keys, restarts, True)
        lanes, lane_problem = as_lanes(starts, count, restarts)
        states, lanes_s = _timed(lambda: solve_lanes(batch, lane_problem, lanes, weights, solver, width=count * restarts))
        def best_of(states):  # noqa: ANN001, ANN202  (lane scoring, the re-scored candidates, the best per problem)
            solutions = search_module._lane_solutions(batch, lane_problem, states, weights)
            rescored = search_module._rescored_lanes(batch, restarts, solutions, weights)
            return search_module._best_of_lanes(batch, starts, solutions, rescored, weights, True, "weighted")

        best, best_s = _timed(best_of, states)
        total = starts_s + lanes_s + best_s
        print(f"  {run}: starts {starts_s:.3f} s, lanes {lanes_s:.3f} s, best-of {best_s:.3f} s: "
              f"{1e3 * total / count:.1f} ms per problem", flush=True)
    steps = np.asarray(states.step).reshape(count, restarts)
    phase = np.asarray(states.phase).reshape(count, restarts)
    ok = np.isin(np.asarray(best.status), [0, 1])
    print(f"  lane steps: mean {steps.mean():.1f}, {1e6 * lanes_s / steps.sum():.0f} us per lane-step; "
          f"every score positive on {ok.sum()} of {count} problems")
    for value, name in ((0, "feasibility"), (1, "barrier")):
        lanes_in = phase == value
        print(f"  ended in the {name} phase: {lanes_in.sum()} lanes, {(lanes_in & (steps >= 100)).sum()} of them at 100 steps")
    if args.out:
        np.savez(args.out, crash=np.asarray(best.scores.crash), status=np.asarray(best.status))
    return 0


if __name__ == "__main__":
    sys.exit(main())
