"""Whole-chart check of the sliding scores where the velocity chart is one angle.

``optimize_misses.py`` samples and ascends velocity commands, which is evidence, not
proof, that no action of the search space has every score positive. Where the goal
leaves a problem one velocity-controlled direction (``n_av = 1``) in a
goal-compatible space of dimension 2, every velocity command of the search space is
``C = B_c [cos t, sin t]`` (zero unactuated part; ``b_C = C v*``) for one angle
``t`` in ``[0, pi]`` (``C`` and ``-C`` give the same command). This script scores
``--angles`` evenly spaced angles with the core's exact scores and reports the
largest smallest-sliding score over them, and the largest change between
neighbouring angles (how finely the grid resolves the function).

Usage::

    .venv/bin/python benchmarks/slide_chart_grid.py --results benchmarks/results/optimize_cpu_d2 \\
        --problems 125 --out benchmarks/results/slide_chart_grid_d2
"""

from __future__ import annotations

import argparse
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxscore  # noqa: E402
from _results import write_results  # noqa: E402
from bench_optimize import FORCE_LIMIT, MIN_NORMAL_FORCE  # noqa: E402
from optimize._frames import params_to_action, random_params  # noqa: E402
from optimize.random_problems import to_problem  # noqa: E402
from optimize_misses import load_results  # noqa: E402


def chart_scores(problem, angles: jax.Array) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """``S_crash`` and the smallest ``S_slide`` of the command at each angle."""
    n_a = problem.system.n_actuated
    template = random_params(problem, jax.random.key(0))

    def at(angle: jax.Array) -> tuple[jax.Array, jax.Array]:
        c, s = jnp.cos(angle), jnp.sin(angle)
        # The chart's base frame: the first two basis columns turned by the angle.
        base = jnp.eye(n_a).at[0, 0].set(c).at[1, 0].set(s).at[0, 1].set(-s).at[1, 1].set(c)
        action = params_to_action(template._replace(base=base, skew=jnp.zeros_like(template.skew)), problem)
        scores = jaxscore.scores(problem.system, action)
        return scores.crash, jnp.min(jnp.where(scores.slide_mask, scores.slide, jnp.inf))

    crash, slide = jax.jit(jax.vmap(at))(angles)
    return np.asarray(crash), np.asarray(slide)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--results", required=True, help="bench_optimize.py --out prefix (its per-problem file)")
    parser.add_argument("--problems", default="125", help="comma-separated problem indices")
    parser.add_argument("--angles", type=int, default=1_000_001)
    parser.add_argument("--seed", type=int, default=0, help="bench_optimize.py's --seed")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    data, problems = load_results(args.results, args.dims, args.seed)
    angles = jnp.linspace(0.0, jnp.pi, args.angles)
    lines = [f"d={args.dims}: velocity commands C = B_c [cos t, sin t], {args.angles} angles t in [0, pi]; the core's exact scores"]
    report = {}
    for index in (int(i) for i in args.problems.split(",")):
        problem = to_problem(problems[index], FORCE_LIMIT, MIN_NORMAL_FORCE)
        if problem.n_av != 1 or int(problem.n_compatible) != 2:
            lines.append(f"{index}: skipped, n_av {problem.n_av}, compatible dimension {int(problem.n_compatible)} (not a 1-D chart)")
            continue
        crash, slide = chart_scores(problem, angles)
        best = int(np.argmax(slide))
        entry = dict(
            max_min_slide=float(slide[best]),
            angle=float(angles[best]),
            crash_there=float(crash[best]),
            angles_slide_positive=int(np.sum(slide > 0)),
            min_min_slide=float(np.min(slide)),
            max_neighbour_change=float(np.max(np.abs(np.diff(slide)))),
            ours_min_slide=float(data["ours_slide"][index]),
        )
        report[index] = entry
        lines.append(
            f"{index}: largest smallest S_slide {entry['max_min_slide']:+.6f} at t = {entry['angle']:.6f} "
            f"(S_crash {entry['crash_there']:.4f}); S_slide > 0 at {entry['angles_slide_positive']} angles; "
            f"smallest {entry['min_min_slide']:+.4f}; largest change between neighbours {entry['max_neighbour_change']:.2e}; "
            f"ours {entry['ours_min_slide']:+.4f}"
        )
    print("\n".join(lines))
    if args.out:
        write_results(args.out, {"angles": args.angles, "problems": report}, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
