"""What the re-scored candidate of ``optimize.search`` costs and gains.

``search_batch`` (lanes schedule) and one ``search`` alone, with ``rescore=True``
and ``rescore=False``, interleaved in one process on the same problems
(``bench_optimize.py``'s draw, weights and solver), so the ratio holds on a machine
whose speed drifts. For each listed shape group: the batch time (median of
``--repeats``), the alone time of its first ``--single`` problems (median of 3 calls
each, then the median over problems), and how many problems end with every score
positive either way.

Usage::

    .venv/bin/python benchmarks/bench_rescore.py --dims 2 --groups 0,2,4 --out benchmarks/results/rescore_cpu_d2
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from bench_optimize import FORCE_LIMIT, MIN_NORMAL_FORCE, WEIGHTS, _draw_groups, _summary  # noqa: E402
from optimize._solve import default_solver  # noqa: E402
from optimize.random_problems import batch_problems  # noqa: E402
from optimize.search import search, search_batch  # noqa: E402
from _results import write_results  # noqa: E402


def _seconds(fn) -> float:  # noqa: ANN001
    start = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - start


def run_group(problems: list, args: argparse.Namespace) -> dict:
    batch = batch_problems(problems, force_limit=FORCE_LIMIT, min_normal_force=MIN_NORMAL_FORCE)
    count, restarts, solver = len(problems), args.restarts, default_solver()
    keys = jax.random.split(jax.random.key(args.seed), count)
    first = jax.tree.map(lambda x: x[0], batch)
    result: dict = {"count": count}
    batches, alone = {}, {}
    for rescore in (True, False):
        batches[rescore] = lambda rescore=rescore: search_batch(
            batch, jax.random.key(args.seed), restarts, WEIGHTS, solver, chunk_size=count, progress=False, rescore=rescore
        )

        def one(p, k, rescore=rescore):  # noqa: ANN001, ANN202
            best = search(p, k, restarts, WEIGHTS, solver, rescore=rescore)
            return best.scores, best.status

        alone[rescore] = jax.jit(one).lower(first, keys[0]).compile()
        best = jax.block_until_ready(batches[rescore]())  # compiles the batch's parts
        result[f"positive_{rescore}"] = int(_summary(best.scores)["positive"].sum())
    batch_s = {True: [], False: []}
    for _ in range(args.repeats):
        for rescore in (True, False):
            batch_s[rescore].append(_seconds(batches[rescore]))
    alone_s = {True: [], False: []}
    for index in range(min(args.single, count)):
        problem = jax.tree.map(lambda x: x[index], batch)
        for rescore in (True, False):
            call = lambda rescore=rescore: alone[rescore](problem, keys[index])  # noqa: E731
            call()
            alone_s[rescore].append(float(np.median([_seconds(call) for _ in range(3)])))
    for rescore in (True, False):
        result[f"batch_ms_per_problem_{rescore}"] = 1e3 * float(np.median(batch_s[rescore])) / count
        result[f"alone_ms_median_{rescore}"] = 1e3 * float(np.median(alone_s[rescore]))
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--count", type=int, default=1000, help="problems drawn (as bench_optimize.py)")
    parser.add_argument("--groups", default="0,2,4", help="comma-separated shape group indices")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--single", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    groups = _draw_groups(np.random.default_rng(args.seed), args.dims, args.count, [1, 2, 3])
    lines = [f"d={args.dims}, {args.restarts} restarts; rescore on / off interleaved in one process; load1 {os.getloadavg()[0]:.2f} at start",
             "n_a n_av problems | all positive on / off | batch ms per problem on / off (ratio) | alone median ms on / off (ratio)"]
    rows = []
    for index in (int(i) for i in args.groups.split(",")):
        (n_a, n_av), problems = groups[index]
        row = dict(n_a=n_a, n_av=n_av, **run_group(problems, args), load1_after=os.getloadavg()[0])
        rows.append(row)
        on, off = row["batch_ms_per_problem_True"], row["batch_ms_per_problem_False"]
        a_on, a_off = row["alone_ms_median_True"], row["alone_ms_median_False"]
        lines.append(f"{n_a:3d} {n_av:4d} {row['count']:8d} | {row['positive_True']} / {row['positive_False']}"
                     f" | {on:.2f} / {off:.2f} ({on / off:.2f}x) | {a_on:.1f} / {a_off:.1f} ({a_on / a_off:.2f}x)")
        print(lines[-1], flush=True)
    if args.out:
        write_results(args.out, {"dims": args.dims, "args": vars(args), "groups": rows}, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
