"""The guard misses again, with far more ascended frames than the search's second round.

``optimize_misses.py`` ascends 1000 random frames per problem from one key. This
script asks two things of each problem given (by default the planar guard misses
that remain, 681, 697, 750; 125 has a one-angle chart, ``slide_chart_grid.py``):

* does any action have every score positive? ``optimize_misses.explain`` with
  ``--ascents`` frames ascended 200 Adam steps up ``min(S_crash, S_slide)`` and the
  exact force LP on each, for each ascent key in ``--ascent-seeds``;
* does ``search`` find one when its second round gets ``--retry-restarts`` starts
  instead of the default 16? One problem alone, ``jax.jit(search)``, keys 0 to
  ``--keys - 1``, the benchmark's weights and solver; the first call (compilation)
  is not counted.

Usage::

    .venv/bin/python benchmarks/retry_misses.py --results benchmarks/results/optimize_cpu_d2 \\
        --out benchmarks/results/retry_misses_d2
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
from _results import write_results  # noqa: E402
from optimize._solve import all_positive_status, default_solver  # noqa: E402
from optimize.random_problems import to_problem  # noqa: E402
from optimize_misses import explain, load_results  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--results", required=True, help="bench_optimize.py --out prefix (its per-problem file)")
    parser.add_argument("--problems", default="681,697,750")
    parser.add_argument("--ascents", type=int, default=5000)
    parser.add_argument("--ascent-seeds", default="1,2")
    parser.add_argument("--retry-restarts", type=int, default=1024)
    parser.add_argument("--retry-ascent-steps", type=int, default=100)
    parser.add_argument("--keys", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="bench_optimize.py's --seed")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    _, problems = load_results(args.results, args.dims, args.seed)
    solver, weights = default_solver(), bench_optimize.WEIGHTS
    retry, steps = args.retry_restarts, args.retry_ascent_steps
    single = jax.jit(
        lambda problem, key: search_module.search(problem, key, 4, weights, solver, retry_restarts=retry, retry_ascent_steps=steps)
    )
    lines = [f"d={args.dims}: {args.ascents} ascended frames (200 Adam steps) per ascent seed; search alone with "
             f"retry_restarts={retry}, retry_ascent_steps={steps} (default 16, 100)"]
    report: dict = {}
    for index in (int(i) for i in args.problems.split(",")):
        entry: dict = {"ascents": {}, "search": []}
        for seed in (int(s) for s in args.ascent_seeds.split(",")):
            found = explain(problems[index], samples=100, seed=seed, ascents=args.ascents, ascent_steps=200)
            entry["ascents"][seed] = found
            lines.append(f"{index} ascent seed {seed}: {found['ascended_all_positive']} of {args.ascents} ascended frames "
                         f"all positive (largest smallest margin {found['best']:+.4f}; largest S_slide {found['max_slide']:+.4f})")
        problem = to_problem(problems[index], bench_optimize.FORCE_LIMIT, bench_optimize.MIN_NORMAL_FORCE)
        start = time.perf_counter()
        jax.block_until_ready(single(problem, jax.random.key(0)))
        first = time.perf_counter() - start
        for key in range(args.keys):
            start = time.perf_counter()
            best = jax.block_until_ready(single(problem, jax.random.key(key)))
            elapsed = time.perf_counter() - start
            positive = bool(all_positive_status(best.status))
            entry["search"].append(dict(key=key, status=int(best.status), all_positive=positive,
                                        crash=float(best.scores.crash), seconds=elapsed))
            lines.append(f"{index} search key {key}: status {int(best.status)} ({'all positive' if positive else 'not all positive'}), "
                         f"S_crash {float(best.scores.crash):.4f}, {elapsed:.1f} s (first call {first:.1f} s)")
        report[index] = entry
        print("\n".join(lines[-(len(entry['ascents']) + args.keys):]), flush=True)
    if args.out:
        write_results(args.out, {"args": vars(args), "problems": report}, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
