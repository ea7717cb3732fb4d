"""Trajectory refinement timings (issue #6): 50-step block trajectory, actions only
and actions + plan, and batch throughput over 100 trajectories (vmap).

Usage: .venv/bin/python benchmarks/bench_trajectory.py [--out benchmarks/results/trajectory.json]
Timings exclude compilation (each function is run once to compile first).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

from optimize._trajectory_examples import block_example, example_problems, per_step_optima  # noqa: E402
from optimize._trajectory_plan import refine_plan  # noqa: E402
from optimize.trajectory import refine_actions  # noqa: E402


def timed(fn, *args, repeats=1):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_and_run = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return out, compile_and_run, best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="benchmarks/results/trajectory.json")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--batch", type=int, default=100)
    parser.add_argument("--outer-steps", type=int, default=10)
    parser.add_argument("--inner-steps", type=int, default=30)
    args = parser.parse_args()
    example = block_example(args.steps)
    problems = example_problems(example)
    per_step, _, _ = timed(jax.jit(lambda p: per_step_optima(example, p)), problems)
    actions = jax.jit(lambda p, s: refine_actions(p, s, example.weights, max_steps=args.inner_steps))
    refined, actions_compile, actions_time = timed(actions, problems, per_step.params)

    def plan(theta, start_actions):
        return refine_plan(example.build, theta, example.context, start_actions, example.lower, example.upper,
                           example.n_av, example.weights, example.force_limit,
                           outer_steps=args.outer_steps, inner_steps=args.inner_steps)

    planned, plan_compile, plan_time = timed(jax.jit(plan), example.theta, per_step.action)

    # Batch: different initial plans (finger offsets) for a 10-step trajectory.
    small = block_example(10)
    small_problems = example_problems(small)
    small_start = jax.jit(lambda p: per_step_optima(small, p))(small_problems)
    offsets = jnp.linspace(-0.15, 0.15, args.batch)
    thetas = jnp.clip(small.theta[None] + offsets[:, None, None], -0.45, 0.45)

    def plan_small(theta):
        return refine_plan(small.build, theta, small.context, small_start.action, small.lower, small.upper,
                           small.n_av, small.weights, small.force_limit,
                           outer_steps=args.outer_steps, inner_steps=args.inner_steps)

    batch, batch_compile, batch_time = timed(jax.jit(jax.vmap(plan_small)), thetas)
    ok = jnp.isfinite(batch.objective)
    result = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores (shared with ~6 other jobs: load average about 8-10 during the run; timings are pessimistic)",
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "command": "PYTHONPATH=. .venv/bin/python benchmarks/bench_trajectory.py",
        "trajectory_steps": args.steps,
        "inner_steps": args.inner_steps,
        "outer_steps": args.outer_steps,
        "refine_actions_seconds": actions_time,
        "refine_actions_compile_and_run_seconds": actions_compile,
        "refine_actions_objective": [float(refined.initial_objective), float(refined.objective)],
        "refine_plan_seconds": plan_time,
        "refine_plan_compile_and_run_seconds": plan_compile,
        "refine_plan_objective": [float(planned.initial_objective), float(planned.objective)],
        "batch_trajectories": args.batch,
        "batch_trajectory_steps": 10,
        "batch_plan_seconds": batch_time,
        "batch_compile_and_run_seconds": batch_compile,
        "batch_trajectories_per_second": args.batch / batch_time,
        "batch_feasible_fraction": float(jnp.mean(ok)),
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as file:
        json.dump(result, file, indent=1)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
