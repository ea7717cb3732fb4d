"""Benchmark: one problem's ``search`` alone, in two checkouts of this repository, for A/B runs in alternation.

Times ``jit(search)`` (4 restarts, ``bench_optimize.py``'s weights and solver) on the
first ``COUNT`` problems of one shape group of ``bench_optimize.py``'s draw, after a
first call that compiles it, each the median of 3 calls. ``ROOT`` is the checkout
whose ``jaxscore`` and ``optimize`` are imported (a ``git worktree`` of an earlier
commit, or this one); run it for both roots in turn, several rounds, so both see the
same machine.

Usage::

    git worktree add /tmp/wt_before abbf354
    for r in 1 2; do for root in /tmp/wt_before .; do
      .venv/bin/python benchmarks/bench_single_ab.py $(realpath $root) 2 6,1 10
    done; done
"""
import sys, time
root = sys.argv[1]
sys.path.insert(0, root); sys.path.insert(0, root + "/benchmarks")
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import jaxscore, bench_optimize, bench_search_parts as bsp
from optimize import search
from optimize._solve import default_solver
assert jaxscore.__file__.startswith(root), jaxscore.__file__
d = int(sys.argv[2]); key = tuple(int(x) for x in sys.argv[3].split(",")); n = int(sys.argv[4])
problems, batch = bsp.shape_group(d, key)
keys = jax.random.split(jax.random.key(0), len(problems))
solver = default_solver()
f = jax.jit(lambda p, k: (lambda b: (b.scores, b.status))(search(p, k, 4, bench_optimize.WEIGHTS, solver)))
take = lambda i: jax.tree.map(lambda x: x[i], batch)
jax.block_until_ready(f(take(0), keys[0]))
times = []
for i in range(n):
    p = take(i); jax.block_until_ready(f(p, keys[i]))
    ts = []
    for _ in range(3):
        t0 = time.perf_counter(); jax.block_until_ready(f(p, keys[i])); ts.append(time.perf_counter() - t0)
    times.append(1e3 * np.median(ts))
print(root, key, "per-problem ms:", " ".join(f"{t:.1f}" for t in times), "median", f"{np.median(times):.1f}")
