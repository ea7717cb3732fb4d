"""Benchmark: ``search_batch``'s lane pool with other steps per segment, interleaved in one process.

``optimize._lanes.solve_lanes`` runs ``segment`` solver steps between the host's
refills (default 5). A longer segment means fewer host round trips but finished
lanes idle longer in their slots. This times one shape group of
``bench_optimize.py``'s draw (4 restarts, its weights, the default solver) with each
``segment`` value, after compiling each, in alternating order, and compares every
problem's best ``S_crash`` with the first value's.

Usage::

    .venv/bin/python benchmarks/bench_lane_segment.py 2 9,1 5,10,3 6   # dims, group, segments, rounds
"""

import functools
import importlib
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402
import bench_search_parts  # noqa: E402
import optimize._lanes as lanes  # noqa: E402
from optimize import search_batch  # noqa: E402
from optimize._solve import default_solver  # noqa: E402

d, key = int(sys.argv[1]), tuple(int(x) for x in sys.argv[2].split(","))
variants = [int(x) for x in sys.argv[3].split(",")]
rounds = int(sys.argv[4])
problems, batch = bench_search_parts.shape_group(d, key)
count, solver = len(problems), default_solver()
search_module = importlib.import_module("optimize.search")  # `optimize.search` is also the function


def run(segment: int):  # noqa: ANN201
    # search_batch calls solve_lanes without a segment: give it this one.
    search_module.solve_lanes = functools.partial(lanes.solve_lanes, segment=segment)
    best = search_batch(batch, jax.random.key(0), 4, bench_optimize.WEIGHTS, solver, chunk_size=count, progress=False)
    return jax.block_until_ready(best)


print(f"d={d} {key}: {count} problems x 4 restarts, one device, load1 {os.getloadavg()[0]:.1f}")
results = {}
for segment in variants:
    start = time.perf_counter()
    results[segment] = run(segment)
    run(segment)
    positive = int(np.asarray(bench_optimize._summary(results[segment].scores)["positive"]).sum())
    print(f"segment {segment}: compile and two calls {time.perf_counter() - start:.1f} s, all positive {positive}", flush=True)
for segment in variants[1:]:
    diff = np.max(np.abs(np.asarray(results[segment].scores.crash) - np.asarray(results[variants[0]].scores.crash)))
    print(f"segment {segment} vs {variants[0]}: max |best S_crash difference| {float(diff):.2e}")
times: dict = {segment: [] for segment in variants}
for r in range(rounds):
    for segment in variants if r % 2 == 0 else variants[::-1]:
        start = time.perf_counter()
        run(segment)
        times[segment].append(time.perf_counter() - start)
for segment in variants:
    per_problem = [1e3 * t / count for t in times[segment]]
    print(f"segment {segment}: median {np.median(per_problem):.3f} ms/problem over {rounds} calls, "
          f"each {[round(x, 3) for x in per_problem]}")
