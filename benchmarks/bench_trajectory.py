"""Trajectory refinement timings (issue #6): the block example (optimize/_trajectory_examples.py).

* one 50-step trajectory: per-step optima (the warm start), actions refined
  (``refine_actions``), actions + plan refined (``refine_plan``);
* batch: 100 trajectories of 10 steps with different initial plans (finger offsets)
  in one call, actions only (``refine_actions_batch``) and actions + plan
  (``refine_plan_batch``), as trajectories/s.

Every function is jitted; its first call (compile + run) is reported apart from the
best of ``--repeats`` later calls. Iteration counts are capped (``--inner-steps``,
``--outer-steps``) to keep the run short on the shared 2-core machine; the load
average is recorded at the start and the end.

Usage: PYTHONPATH=. .venv/bin/python benchmarks/bench_trajectory.py [--out benchmarks/results/trajectory_cpu]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from optimize._frames import params_from_action  # noqa: E402
from optimize._trajectory_examples import block_example, example_problems, per_step_optima  # noqa: E402
from optimize._trajectory_plan import refine_plan, refine_plan_batch  # noqa: E402
from optimize.trajectory import refine_actions, refine_actions_batch  # noqa: E402


def timed(fn, *args, repeats=1):
    """``(output, first call seconds (compile + run), best later call seconds)``."""
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return out, first, best


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="benchmarks/results/trajectory_cpu", help="writes OUT.json and OUT.txt")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--batch", type=int, default=100)
    parser.add_argument("--batch-steps", type=int, default=10)
    parser.add_argument("--outer-steps", type=int, default=10)
    parser.add_argument("--inner-steps", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    load_start = os.getloadavg()
    rows: dict[str, dict] = {}

    example = block_example(args.steps)
    problems = example_problems(example)
    per_step, first, best = timed(jax.jit(lambda p: per_step_optima(example, p)), problems, repeats=args.repeats)
    rows["per_step_optima"] = dict(steps=args.steps, first_call_s=first, seconds=best)

    actions = jax.jit(lambda p, s: refine_actions(p, s, example.weights, max_steps=args.inner_steps))
    refined, first, best = timed(actions, problems, per_step.params, repeats=args.repeats)
    rows["refine_actions"] = dict(
        steps=args.steps, first_call_s=first, seconds=best, iterations=int(refined.iterations),
        objective=[float(refined.initial_objective), float(refined.objective)],
    )

    def plan(theta, start_actions):
        return refine_plan(example.build, theta, example.context, start_actions, example.lower, example.upper,
                           example.n_av, example.weights, example.force_limit,
                           outer_steps=args.outer_steps, inner_steps=args.inner_steps)

    planned, first, best = timed(jax.jit(plan), example.theta, per_step.action, repeats=args.repeats)
    rows["refine_plan"] = dict(
        steps=args.steps, first_call_s=first, seconds=best, outer_steps=args.outer_steps,
        objective=[float(planned.initial_objective), float(planned.objective)],
        all_iterations_feasible=bool(np.all(planned.history_ok)),
    )

    # Batch: different initial plans (finger offsets) of a shorter trajectory, all
    # started from the per-step optima of the unshifted plan.
    small = block_example(args.batch_steps)
    small_problems = example_problems(small)
    small_start = jax.jit(lambda p: per_step_optima(small, p))(small_problems)
    offsets = jnp.linspace(-0.15, 0.15, args.batch, dtype=small.theta.dtype)
    thetas = jnp.clip(small.theta[None] + offsets[:, None, None], small.lower, small.upper)
    batch_actions = jax.tree.map(lambda x: jnp.broadcast_to(x, (args.batch,) + x.shape), small_start.action)

    def actions_batch(thetas, start_actions):
        problems = jax.vmap(lambda th: example_problems(small, th))(thetas)
        starts = jax.vmap(jax.vmap(params_from_action))(problems, start_actions)
        return refine_actions_batch(problems, starts, small.weights, max_steps=args.inner_steps)

    out, first, best = timed(jax.jit(actions_batch), thetas, batch_actions, repeats=args.repeats)
    rows["batch_refine_actions"] = dict(
        trajectories=args.batch, steps=args.batch_steps, first_call_s=first, seconds=best,
        trajectories_per_second=args.batch / best,
        improved_fraction=float(jnp.mean(out.objective > out.initial_objective)),
        any_frozen_fraction=float(jnp.mean(jnp.any(out.frozen, axis=1))),
    )

    def plans_batch(thetas, start_actions):
        return refine_plan_batch(small.build, thetas, small.context, start_actions, small.lower, small.upper,
                                 small.n_av, small.weights, force_limit=small.force_limit,
                                 outer_steps=args.outer_steps, inner_steps=args.inner_steps)

    out, first, best = timed(jax.jit(plans_batch), thetas, batch_actions, repeats=args.repeats)
    feasible = jnp.isfinite(out.objective)
    rows["batch_refine_plan"] = dict(
        trajectories=args.batch, steps=args.batch_steps, first_call_s=first, seconds=best,
        outer_steps=args.outer_steps, trajectories_per_second=args.batch / best,
        feasible_fraction=float(jnp.mean(feasible)),
        improved_fraction=float(jnp.mean(feasible & (out.objective > out.initial_objective))),
    )

    load_end = os.getloadavg()
    result = {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": f"{cpu_name()}, {os.cpu_count()} cores, shared with other engineers' jobs",
        "load_average_start": load_start,
        "load_average_end": load_end,
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "dtype": "float64",
        "command": "PYTHONPATH=. .venv/bin/python benchmarks/bench_trajectory.py " + " ".join(
            f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if k != "out"),
        "inner_steps_cap": args.inner_steps,
        "outer_steps": args.outer_steps,
        "results": rows,
    }
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out + ".json", "w") as file:
        json.dump(result, file, indent=1)
    lines = [
        "jaxscore trajectory refinement (benchmarks/bench_trajectory.py), block example, float64",
        f"date {result['date']}; {result['machine']}; backend {result['backend']}; jax {result['jax']}",
        f"load average start {tuple(round(x, 2) for x in load_start)}, end {tuple(round(x, 2) for x in load_end)}",
        f"iterations capped: inner L-BFGS {args.inner_steps}, outer (plan) {args.outer_steps}; seconds = best of {args.repeats} calls after the first",
        "",
    ]
    for name, row in rows.items():
        extra = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items() if k not in ("first_call_s", "seconds"))
        lines.append(f"{name:22s} {row['seconds']:9.3f} s   (first call, compile + run: {row['first_call_s']:7.1f} s)   {extra}")
    with open(args.out + ".txt", "w") as file:
        file.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
