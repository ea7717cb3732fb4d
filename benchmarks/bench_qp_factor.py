"""Benchmark: the starts' force solves with qpax's LAPACK Cholesky against one in plain array arithmetic.

Thirty-seventh session. A batch's starts spend most of their time in interior-point
force solves (``search_pipeline_cpu_d*.txt``: OCHS's force QPs 0.47 of 1.37 ms per
problem planar ``(9, 1)``, 2.06 of 4.65 spatial ``(18, 1)``). Each iteration factors
``H = Q + G' diag(z/s) G`` with ``jax.scipy.linalg.cho_factor`` and solves with
``cho_solve``; on a CPU, a batched LAPACK call loops over the batch, one matrix at a
time. The closed forms of ``jaxscore/_linalg.py`` gained by replacing such calls on
the smallest matrices with arithmetic XLA fuses across the batch. This measures
whether the same helps here: qpax's ``_factor`` / ``_solve`` (``qpax.explicit.pdip``)
are swapped, for this process only, for a right-looking Cholesky and two triangular
substitutions written as array operations (``--unroll``: Python loops, so XLA sees
straight-line code; else ``lax.fori_loop``). Nothing in the library changes.

The workload is ``bench_qp_iterations.py``'s: at OCHS's velocity command, the force
command on the baselines' guards, OCHS's forces, and the margin LP of the OCHS start
on the problems not certified infeasible, over one shape group of
``bench_optimize.py``'s draw; both versions compiled ahead of time, 5 rounds in
alternating order, the median. Also timed: ``H``'s product alone over the same batch
shape, to show how much of an iteration is arithmetic that no factorization removes.

Usage::

    .venv/bin/python benchmarks/bench_qp_factor.py --groups 2:9,1 3:18,1 [--unroll] [--out FILE]
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import qpax.explicit.pdip as qpax_pdip  # noqa: E402

import bench_qp_iterations  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from optimize.baselines import FRICTION_FACETS, ochs_velocity_command  # noqa: E402
from optimize.goal import finite_force_limit  # noqa: E402
from optimize.force import force_constraints  # noqa: E402

search_module = sys.modules["optimize.search"]
LAPACK = (qpax_pdip._factor, qpax_pdip._solve)


def _loop(count: int, body, init, unroll: bool):  # noqa: ANN001, ANN202
    if not unroll:
        return jax.lax.fori_loop(0, count, body, init)
    for i in range(count):
        init = body(i, init)
    return init


def _cholesky(matrix: jax.Array, unroll: bool) -> jax.Array:
    """Lower factor ``L L' = matrix`` by rank-one updates, column by column."""
    n = matrix.shape[-1]
    rows = jnp.arange(n)

    def column(j, carry):  # noqa: ANN001, ANN202
        rest, factor = carry
        col = jnp.where(rows >= j, rest[:, j] / jnp.sqrt(rest[j, j]), 0.0)
        return rest - jnp.outer(col, col), factor.at[:, j].set(col)

    return _loop(n, column, (matrix, jnp.zeros_like(matrix)), unroll)[1]


def _substitute(factor: jax.Array, rhs: jax.Array, unroll: bool) -> jax.Array:
    """``(L L')^{-1} rhs`` for one right-hand side: forward, then backward substitution."""
    n = factor.shape[-1]

    def forward(i, y):  # noqa: ANN001, ANN202
        return y.at[i].set((rhs[i] - factor[i] @ y) / factor[i, i])

    def backward(k, x):  # noqa: ANN001, ANN202
        i = n - 1 - k
        return x.at[i].set((y[i] - factor[:, i] @ x) / factor[i, i])

    y = _loop(n, forward, jnp.zeros_like(rhs), unroll)
    return _loop(n, backward, jnp.zeros_like(rhs), unroll)


def _arithmetic_factor_and_solve(unroll: bool):  # noqa: ANN202
    def factor(matrix, solver):  # noqa: ANN001, ANN202
        return matrix if matrix.shape[0] == 0 else _cholesky(matrix, unroll)

    def solve(factored, rhs, solver):  # noqa: ANN001, ANN202
        if factored.shape[0] == 0:
            return rhs
        if rhs.ndim == 1:
            return _substitute(factored, rhs, unroll)
        return jax.vmap(lambda column: _substitute(factored, column, unroll), in_axes=1, out_axes=1)(rhs)

    return factor, solve


def _use(version: str, unroll: bool) -> None:
    qpax_pdip._factor, qpax_pdip._solve = LAPACK if version == "lapack" else _arithmetic_factor_and_solve(unroll)


def _guard_rows(problem):  # noqa: ANN001, ANN202
    """The guard rows of the force command at OCHS's velocity command (``H``'s ``G``)."""
    velocity = ochs_velocity_command(problem)
    return force_constraints(
        problem.system, velocity, problem.min_normal_force, FRICTION_FACETS, finite_force_limit(problem)
    ).rows


def _product_line(batch) -> str:  # noqa: ANN001
    rows = jax.jit(jax.vmap(_guard_rows))(batch)
    weights = jnp.ones(rows.shape[:-1], rows.dtype)
    product = jax.jit(jax.vmap(lambda g, w: g.T @ (g * w[:, None])))
    jax.block_until_ready(product(rows, weights))
    times = []
    for _ in range(20):
        start = time.perf_counter()
        jax.block_until_ready(product(rows, weights))
        times.append(time.perf_counter() - start)
    count = rows.shape[0]
    return (
        f"    H = G' diag(w) G alone ({rows.shape[-2]} x {rows.shape[-1]} guard rows, {count} problems): "
        f"{1e6 * np.median(times) / count:.2f} us per problem and iteration"
    )


def run_group(spec: str, unroll: bool) -> list[str]:
    found = bench_search_parts.group_from_spec(spec)
    if found is None:
        return [f"  {spec}: no such shape group"]
    d, key, _, batch = found
    count = jax.tree.leaves(batch)[0].shape[0]
    keys = jax.random.split(jax.random.key(0), count)
    wanted = np.flatnonzero(~np.asarray(search_module._batch_forces_infeasible(batch)))
    pairs, outs = {}, {}
    for version in ("lapack", "arithmetic"):
        _use(version, unroll)
        start = time.perf_counter()
        pairs[version] = bench_qp_iterations._compiled_pair(batch, keys, wanted)
        outs[version] = jax.tree.map(np.asarray, bench_qp_iterations._run(pairs[version], batch, keys))
        print(f"  d={d} {key}: {version} compiled and run in {time.perf_counter() - start:.1f} s", flush=True)
    _use("lapack", unroll)
    # The swap is read when a program is traced; the compiled pairs keep their version.
    times = bench_qp_iterations.alternating_times(
        {version: functools.partial(bench_qp_iterations._run, pairs[version], batch, keys) for version in ("lapack", "arithmetic")}
    )
    parts = bench_qp_iterations.differences(outs["lapack"], outs["arithmetic"])
    # Where the guards cannot be met, the command is phase 1's least-violation point,
    # which 60 iterations leave short of convergence on an ill-conditioned problem.
    feasible = outs["lapack"]["status"] == 0
    feasible_parts = bench_qp_iterations.differences(
        *({name: outs[version][name][feasible] for name in ("command", "ochs")} for version in ("lapack", "arithmetic"))
    )
    ms = {version: 1e3 * np.median(t) / count for version, t in times.items()}
    return [
        f"  d={d} group {key}: {count} problems ({count - wanted.size} certified); largest difference: " + ", ".join(parts),
        f"    on the {int(feasible.sum())} problems whose guards can be met: " + ", ".join(feasible_parts),
        f"    force solves of the starts: LAPACK {ms['lapack']:.3f} ms/problem, arithmetic {ms['arithmetic']:.3f} "
        f"({ms['arithmetic'] / ms['lapack']:.2f}x), load1={os.getloadavg()[0]:.1f}",
        _product_line(batch),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", nargs="+", default=["2:9,1", "3:18,1"], help="d:n_a,n_av of the shape groups")
    parser.add_argument("--unroll", action="store_true", help="unroll the factorization's loops (else lax.fori_loop)")
    parser.add_argument("--out", default=None, help="append the report to this file")
    args = parser.parse_args(argv)
    lines = [
        f"the starts' force solves, qpax's cho_factor/cho_solve (LAPACK) against array arithmetic "
        f"({'unrolled' if args.unroll else 'fori_loop'}); jax {jax.__version__}, "
        f"load1={os.getloadavg()[0]:.1f} at {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}"
    ]
    print(lines[0], flush=True)
    for spec in args.groups:
        group_lines = run_group(spec, args.unroll)
        print("\n".join(group_lines), flush=True)
        lines += group_lines
    if args.out:
        with open(args.out, "a") as f:
            f.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
