"""Benchmark: the solver's step in float32 against float64 on this CPU.

A lane's step is one ``value_and_grad`` of the solver's loss (``bench_objective._loss``)
plus the L-BFGS update, so the loss's ``value_and_grad`` says whether float32 lanes
could pay. For shape groups of ``bench_optimize.py``'s draw, 1000 (problem, random
start) pairs (the group's problems cycled), the same batch and starts cast to float32
and kept in float64, both compiled, then timed in interleaved rounds (the median of
each). Also the float32 results' relative error against float64 (values, and the
gradients by their norm per pair), over the pairs where both are finite, and how
many pairs are off by more than 1e-3 (a loss near a branch of the objective, such as
the feasibility phase's switch or a rank cutoff, can land on the other side).

Usage::

    .venv/bin/python benchmarks/bench_precision.py --out benchmarks/results/precision_cpu
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import bench_objective  # noqa: E402  (beside this script)
import bench_search_parts  # noqa: E402
from _results import write_results  # noqa: E402

GROUPS = "2:9,1;3:6,1;3:18,1"


def _cast(tree, dtype):  # noqa: ANN001, ANN202
    def one(x):  # noqa: ANN001, ANN202
        floating = isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating)
        return x.astype(dtype) if floating else x

    return jax.tree.map(one, tree)


def _relative(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got - want) / np.maximum(np.abs(want), 1e-12)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", default=GROUPS, help="d:n_a,n_av shape groups, ';'-separated")
    parser.add_argument("--evaluations", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    report: dict = {"machine": f"{platform.machine()} cpus={os.cpu_count()} load1_start={os.getloadavg()[0]:.1f}",
                    "jax": jax.__version__, "evaluations": args.evaluations, "rounds": args.rounds, "groups": {}}
    lines = [report["machine"] + f" jax {jax.__version__}",
             f"value_and_grad of the solver's loss, {args.evaluations} vmapped, us each (median of {args.rounds} interleaved rounds)"]
    step = jax.jit(jax.vmap(jax.value_and_grad(bench_objective._loss)))
    for spec in args.groups.split(";"):
        found = bench_search_parts.group_from_spec(spec)
        if found is None:
            return 2
        d, key, problems, batch = found
        pairs, params = bench_search_parts.loss_pairs(batch, len(problems), args.evaluations)  # Part 2's of bench_search_pipeline.py
        inputs = {name: (_cast(params, dtype), _cast(pairs, dtype)) for name, dtype in [("float64", jnp.float64), ("float32", jnp.float32)]}
        compiled = {name: step.lower(*x).compile() for name, x in inputs.items()}
        outputs = {name: jax.block_until_ready(compiled[name](*inputs[name])) for name in compiled}
        times: dict[str, list[float]] = {name: [] for name in compiled}
        for _ in range(args.rounds):
            for name in compiled:
                start = time.perf_counter()
                jax.block_until_ready(compiled[name](*inputs[name]))
                times[name].append(time.perf_counter() - start)
        value64, value32 = (np.asarray(outputs[name][0], np.float64) for name in ("float64", "float32"))
        grad64, grad32 = (np.concatenate([np.asarray(g, np.float64).reshape(args.evaluations, -1) for g in jax.tree.leaves(outputs[name][1])], axis=1)
                          for name in ("float64", "float32"))
        finite = np.isfinite(value32) & np.isfinite(value64) & np.all(np.isfinite(grad32), axis=1) & np.all(np.isfinite(grad64), axis=1)
        value_error = _relative(value32[finite], value64[finite])
        grad_error = np.linalg.norm(grad32[finite] - grad64[finite], axis=1) / np.maximum(np.linalg.norm(grad64[finite], axis=1), 1e-12)
        us = {name: 1e6 * float(np.median(ts)) / args.evaluations for name, ts in times.items()}
        row = {"us_per_evaluation": us, "float32_over_float64_time": us["float32"] / us["float64"],
               "finite_pairs": int(finite.sum()), "float32_finite_pairs": int(np.sum(np.isfinite(value32))),
               "value_relative_error_median": float(np.median(value_error)), "value_relative_error_max": float(np.max(value_error)),
               "gradient_relative_error_median": float(np.median(grad_error)), "gradient_relative_error_max": float(np.max(grad_error)),
               "value_error_above_1e-3": int(np.sum(value_error > 1e-3)), "gradient_error_above_1e-3": int(np.sum(grad_error > 1e-3)),
               "load1": os.getloadavg()[0]}
        report["groups"][f"d={d} n_a={key[0]} n_av={key[1]}"] = row
        lines.append(f"d={d} group n_a={key[0]} n_av={key[1]} ({len(problems)} problems): float64 {us['float64']:.1f} us, float32 {us['float32']:.1f} us "
                     f"({row['float32_over_float64_time']:.2f}x the time); float32 error against float64 over {row['finite_pairs']} pairs: "
                     f"value median {row['value_relative_error_median']:.1e} max {row['value_relative_error_max']:.1e}, "
                     f"gradient median {row['gradient_relative_error_median']:.1e} max {row['gradient_relative_error_max']:.1e}; "
                     f"above 1e-3: {row['value_error_above_1e-3']} values, {row['gradient_error_above_1e-3']} gradients (load {row['load1']:.1f})")
        print(lines[-1], flush=True)
    lines.append(f"load1 at the end {os.getloadavg()[0]:.1f}")
    if args.out:
        write_results(args.out, report, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
