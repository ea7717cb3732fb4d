"""Benchmark: one problem's ``search`` with the force QPs' ``lax.cond`` skips against
the same code computing both branches (the behaviour before), in one process.

Twenty-eighth session. ``force_command`` skips its phase 2 (the least-norm QP) where
phase 1 finds the guards infeasible, and ``with_qp_forces`` skips OCHS's QP there
(both by ``lax.cond``). Under ``vmap`` a ``cond`` runs both branches, so only a
problem alone gains: the OCHS start of a problem certified infeasible computes
OCHS's forces (its margin LP is skipped), and now solves one QP of three.

"Before" is emulated by giving ``optimize.force`` and ``optimize.baselines`` a
``jax`` whose ``lax.cond`` computes both branches and selects (what the code did
with ``jnp.where``); everything else is the same code. Each version is compiled
ahead of time (``lower().compile()``), then the first ``COUNT`` problems of one
shape group of ``bench_optimize.py``'s draw are timed 5 rounds, the versions in
alternating order; per problem the median of the 5, then the median over
certified and over not certified problems. The results are checked equal first.

Usage::

    .venv/bin/python benchmarks/bench_qp_skip.py 2 9,1 12
"""

from __future__ import annotations

import importlib
import os
import sys
import time
import types

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from optimize import baselines, force, search  # noqa: E402
from optimize._solve import default_solver  # noqa: E402

search_module = importlib.import_module("optimize.search")
ROUNDS = 5


class _Module(types.ModuleType):
    def __init__(self, name: str, wrapped: types.ModuleType) -> None:
        super().__init__(name)
        self._wrapped = wrapped

    def __getattr__(self, name: str):  # noqa: ANN204
        return getattr(self._wrapped, name)


def _both_branches_jax() -> types.ModuleType:
    """``jax`` with a ``lax.cond`` that computes both branches and selects."""
    lax = _Module("lax", jax.lax)
    lax.cond = lambda pred, true_fn, false_fn: jax.tree.map(lambda a, b: jnp.where(pred, a, b), true_fn(), false_fn())
    shim = _Module("jax", jax)
    shim.lax = lax
    return shim


def main(argv: list[str]) -> int:
    d, key, count = int(argv[0]), tuple(int(x) for x in argv[1].split(",")), int(argv[2])
    _, batch = bench_search_parts.shape_group(d, key)
    keys = jax.random.split(jax.random.key(0), jax.tree.leaves(batch)[0].shape[0])
    solver = default_solver()
    take = lambda i: jax.tree.map(lambda x: x[i], batch)  # noqa: E731
    certified = np.asarray(search_module._batch_forces_infeasible(batch))[:count]

    def one(problem, key):  # noqa: ANN001, ANN202
        best = search(problem, key, 4, bench_optimize.WEIGHTS, solver)
        return best.scores, best.status, best.action

    compiled, outputs = {}, {}
    for before in (True, False):
        module_jax = _both_branches_jax() if before else jax
        force.jax = baselines.jax = module_jax
        jax.clear_caches()  # retrace force_command (jitted at import) with this jax
        compiled[before] = jax.jit(one).lower(take(0), keys[0]).compile()
        outputs[before] = [jax.block_until_ready(compiled[before](take(i), keys[i])) for i in range(count)]
    force.jax = baselines.jax = jax
    equal = all(
        np.allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-9, equal_nan=True)
        for x, y in zip(outputs[True], outputs[False])
        for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y))
    )
    times = {before: [[] for _ in range(count)] for before in (True, False)}
    for r in range(ROUNDS):
        for before in (True, False) if r % 2 == 0 else (False, True):
            for i in range(count):
                problem = take(i)
                start = time.perf_counter()
                jax.block_until_ready(compiled[before](problem, keys[i]))
                times[before][i].append(time.perf_counter() - start)
    median = {before: np.array([1e3 * np.median(t) for t in times[before]]) for before in times}
    print(f"d={d} group {key}, first {count} problems, load1={os.getloadavg()[0]:.1f}; results equal (atol 1e-9): {equal}")
    for label, rows in (("certified", certified), ("not certified", ~certified)):
        if rows.any():
            ratio = np.median(median[False][rows] / median[True][rows])
            print(
                f"  {label} ({int(rows.sum())}): both branches {np.median(median[True][rows]):.2f} ms, "
                f"cond {np.median(median[False][rows]):.2f} ms; per-problem ratio, median {ratio:.2f}"
            )
    return 0 if equal else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
