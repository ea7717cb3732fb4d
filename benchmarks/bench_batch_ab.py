"""Benchmark: one shape group's ``search_batch``, in two checkouts of this repository, for A/B runs in alternation.

Times ``search_batch`` (4 restarts, ``bench_optimize.py``'s weights and solver, the
lanes schedule, one chunk, the defaults otherwise) on one shape group of
``bench_optimize.py``'s draw, after a first call that compiles it: the median of
``REPEATS`` calls, in ms per problem, and how many problems end with every score
positive. ``ROOT`` is the checkout whose ``jaxscore`` and ``optimize`` are imported
(a ``git worktree`` of an earlier commit, or this one); run it for both roots in
turn, several rounds, so both see the same machine (as ``bench_single_ab.py`` does
for one problem alone).

Usage::

    git worktree add /tmp/wt_before 1a400b1
    for r in 1 2 3; do for root in /tmp/wt_before .; do
      .venv/bin/python benchmarks/bench_batch_ab.py $(realpath $root) 2 9,1 3
    done; done
"""
import sys
import time

root = sys.argv[1]
sys.path.insert(0, root)
sys.path.insert(0, root + "/benchmarks")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402
import bench_search_parts  # noqa: E402
import jaxscore  # noqa: E402
from optimize import search_batch  # noqa: E402
from optimize._solve import default_solver  # noqa: E402

assert jaxscore.__file__.startswith(root), jaxscore.__file__
d, key, repeats = int(sys.argv[2]), tuple(int(x) for x in sys.argv[3].split(",")), int(sys.argv[4])
problems, batch = bench_search_parts.shape_group(d, key)
count, solver = len(problems), default_solver()


def run():  # noqa: ANN201
    return search_batch(batch, jax.random.key(0), 4, bench_optimize.WEIGHTS, solver, chunk_size=count, progress=False)


best = jax.block_until_ready(run())
positive = int(np.asarray(bench_optimize._summary(best.scores)["positive"]).sum())
times = []
for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(run())
    times.append(time.perf_counter() - start)
per_problem = 1e3 * float(np.median(times)) / count
print(f"{root} d={d} {key} {count} problems: {per_problem:.2f} ms per problem (median of {repeats}), all positive {positive}", flush=True)
