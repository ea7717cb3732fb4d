"""How often the second round's settings make a miss all positive (``RETRY_*`` in optimize/search.py).

The second round is ``restarts`` random starts, each ascended ``steps`` Adam steps at
``rate`` up the velocity scores, solved, best kept. This script runs that round alone
(``initial_params(..., from_ochs=False, ascent_steps, ascent_rate)``, ``solve`` of
each, ``best_of``) on the given problems of ``bench_optimize.py``'s draw, with
``--seeds`` keys each, and prints how many end with every score positive. (The
runs quoted were made by the same round as ``search(..., from_ochs=False,
ascent_steps=steps, retry_restarts=0)`` with the ascent's rate patched, before the
rate became an argument.)

Usage (the runs quoted in ``RETRY_ASCENT_RATE``'s docstring)::

    .venv/bin/python benchmarks/retry_settings.py --dims 2 --restarts 16 --steps 100 --rate 0.1 --problems 142,464,732,876 --seeds 6
    .venv/bin/python benchmarks/retry_settings.py --dims 3 --restarts 16 --steps 100 --rate 0.1 --problems 391 --seeds 4
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from bench_optimize import FORCE_LIMIT, MIN_NORMAL_FORCE, WEIGHTS, _draw_groups  # noqa: E402
from optimize._solve import all_positive_status, solve  # noqa: E402
from optimize.random_problems import batch_problems  # noqa: E402
from optimize.search import best_of, initial_params  # noqa: E402


def second_round(problem, key, restarts: int, steps: int, rate: float):  # noqa: ANN001, ANN201
    starts = initial_params(problem, key, restarts, from_ochs=False, ascent_steps=steps, ascent_rate=rate)
    solutions = jax.vmap(lambda p: solve(problem, p, WEIGHTS))(starts)
    return best_of(problem, starts, solutions, WEIGHTS, False, "weighted")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--count", type=int, default=1000, help="problems drawn (as bench_optimize.py)")
    parser.add_argument("--restarts", type=int, default=16)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--rate", type=float, default=0.1)
    parser.add_argument("--problems", required=True, help="comma-separated problem indices of the draw")
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args(argv)
    groups = _draw_groups(np.random.default_rng(0), args.dims, args.count, [1, 2, 3])
    problems = [p for _, group in groups for p in group]
    run = jax.jit(lambda p, k: second_round(p, k, args.restarts, args.steps, args.rate))
    counts = []
    for index in (int(i) for i in args.problems.split(",")):
        problem = jax.tree.map(lambda x: x[0], batch_problems([problems[index]], force_limit=FORCE_LIMIT, min_normal_force=MIN_NORMAL_FORCE))
        positive = sum(bool(all_positive_status(run(problem, jax.random.key(100 + seed)).status)) for seed in range(args.seeds))
        counts.append(f"{index}: {positive}/{args.seeds}")
    print(f"d={args.dims} restarts={args.restarts} steps={args.steps} rate={args.rate}: " + " ".join(counts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
