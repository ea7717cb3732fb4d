"""Why fewer restarts can end with a higher ``S_crash``: the second round, by problem.

For each problem given (indices of ``bench_optimize.py``'s planar draw, in its
order of sorted shape groups), runs ``search_batch`` on that problem's whole shape
group on one device, with the benchmark's weights and solver, for ``restarts`` 4
and 1, each with the default second round and without it (``retry_restarts=0``),
and prints each given problem's ``S_crash`` and whether every score is positive.
A problem whose first round ends all positive gets no second round, so the two
rows of 4 restarts agree; with 1 restart (the OCHS start alone) the second round
may find an optimum the first round's 4 starts did not.

One device, so a problem's lanes are pooled differently from the two-device
benchmark run and its values may differ from that run's in the last digits (or
more, where a path forks).

Usage::

    .venv/bin/python benchmarks/restarts_retry.py --problems 466,475,678 \\
        --out benchmarks/results/restarts_retry_d2
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from _results import write_results  # noqa: E402
from optimize import default_solver, search_batch  # noqa: E402
from optimize._solve import all_positive_status  # noqa: E402

SETTINGS = ((4, None), (4, 0), (1, None), (1, 0))
"""``(restarts, retry_restarts)``; ``None``: the default second round."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", default="466,475,678", help="comma-separated problem indices of the planar draw")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    wanted = sorted(int(x) for x in args.problems.split(","))
    lines, rows = [], []
    offset = 0
    for key, problems in bench_search_parts._draw(2, 1000):
        inside = [index - offset for index in wanted if offset <= index < offset + len(problems)]
        if inside:
            batch = bench_search_parts._batch(problems)
            for restarts, retry in SETTINGS:
                options = {} if retry is None else {"retry_restarts": retry}
                best = search_batch(batch, jax.random.key(0), restarts, bench_optimize.WEIGHTS, default_solver(),
                                    chunk_size=len(problems), progress=False, **options)
                crash = np.asarray(best.scores.crash)
                positive = np.asarray(all_positive_status(best.status))
                second = "default second round" if retry is None else "no second round"
                for i in inside:
                    rows.append({"problem": offset + i, "group": list(key), "restarts": restarts,
                                 "retry_restarts": retry, "crash": float(crash[i]), "all_positive": bool(positive[i])})
                    lines.append(f"problem {offset + i} (group {key}): restarts {restarts}, {second}: "
                                 f"S_crash {crash[i]:.6f}, all positive {bool(positive[i])}")
                    print(lines[-1], flush=True)
                jax.clear_caches()  # no later call has these shapes (vm.max_map_count: bench_optimize.py)
        offset += len(problems)
    if args.out:
        write_results(args.out, {"jax": jax.__version__, "rows": rows}, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
