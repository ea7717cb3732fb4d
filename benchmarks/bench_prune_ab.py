"""Benchmark: ``search_batch`` with and without pruned restarts, side by side on shape groups.

For each shape group of ``bench_optimize.py``'s draw (its budget, weights and 4
restarts, one device), every ``prune`` value is compiled by a first call and then
timed in interleaved rounds (the median of each); the results are compared with
the first value's: every-score-positive counts, and ``S_crash`` lower or higher by
more than 1e-3.

Usage::

    .venv/bin/python benchmarks/bench_prune_ab.py --groups "3:18,1" --prune none,0.1 --out benchmarks/results/prune_ab_cpu_d3
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from _results import write_results  # noqa: E402
from optimize._solve import all_positive_status  # noqa: E402
from optimize.search import search_batch  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", default="3:18,1", help="d:n_a,n_av shape groups, ';'-separated")
    parser.add_argument("--prune", default="none,0.1", help="comma-separated prune values ('none': off); the first is the reference")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    values = [None if v == "none" else float(v) for v in args.prune.split(",")]
    report: dict = {"machine": f"{platform.machine()} cpus={os.cpu_count()} load1_start={os.getloadavg()[0]:.1f}",
                    "jax": jax.__version__, "args": vars(args), "groups": {}}
    lines = [report["machine"] + f" jax {jax.__version__}",
             f"search_batch, {args.restarts} restarts, one device; ms per problem, median of {args.rounds} interleaved rounds"]
    for spec in args.groups.split(";"):
        found = bench_search_parts.group_from_spec(spec)
        if found is None:
            return 2
        d, key, problems, batch = found
        count = len(problems)

        def run(prune):  # noqa: ANN001, ANN202
            best = search_batch(batch, jax.random.key(0), args.restarts, bench_optimize.WEIGHTS, chunk_size=count,
                                progress=False, prune=prune)
            return jax.block_until_ready(best)

        results = {v: run(v) for v in values}  # compiles each
        times: dict = {v: [] for v in values}
        for _ in range(args.rounds):
            for v in values:
                start = time.perf_counter()
                run(v)
                times[v].append(time.perf_counter() - start)
        reference = results[values[0]]
        crash0 = np.asarray(reference.scores.crash)
        entry = {}
        for v in values:
            best = results[v]
            crash = np.asarray(best.scores.crash)
            ms = float(np.median(times[v])) / count * 1e3
            row = {"ms_per_problem": ms, "ratio": ms / (float(np.median(times[values[0]])) / count * 1e3),
                   "all_positive": int(np.sum(np.asarray(all_positive_status(best.status)))),
                   "crash_lower_1e-3": int(np.sum(crash < crash0 - 1e-3)), "crash_higher_1e-3": int(np.sum(crash > crash0 + 1e-3)),
                   "crash_max_drop": float(np.max(crash0 - crash)), "steps": int(np.asarray(best.steps).sum()),
                   "seconds": [round(t, 3) for t in times[v]]}
            entry[str(v)] = row
            lines.append(f"d={d} {key} ({count} problems) prune={v}: {ms:.2f} ms ({row['ratio']:.2f}x), all positive {row['all_positive']}, "
                         f"S_crash lower / higher by > 1e-3 on {row['crash_lower_1e-3']} / {row['crash_higher_1e-3']} "
                         f"(largest drop {row['crash_max_drop']:.2g}), steps of the returned solves {row['steps']}")
        report["groups"][f"{d}:{key}"] = entry
        print("\n".join(lines[-len(values):]), flush=True)
        jax.clear_caches()  # each group's programs hold memory maps (docs/optimize.md, Batches)
    if args.out:
        write_results(args.out, report, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
