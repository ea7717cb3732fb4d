"""Where ours' S_crash falls short of what ``crash_misses.py`` found reachable.

For each problem of ``crash_misses.py``'s results where our benchmark action's
``S_crash`` is more than ``--gap`` below the constrained maximum (every ``S_slide >=
0``), or where it found an all-positive action meeting OCHS's ``S_crash``:

* ``optimize.search`` alone (key 0, the benchmark's weights) with each of
  ``--restarts`` restarts: its exact ``S_crash`` and whether every score is positive.
  (The benchmark ran ``search_batch``, whose lanes draw other random frames.)
* where ``crash_misses.py`` found an all-positive action meeting the target: that
  action again (SLSQP from OCHS with the margin LP as a constraint), the principal
  angles between its ``C`` and OCHS's, and both actions' smallest scores.

Usage::

    .venv/bin/python benchmarks/crash_gaps.py --dims 2 --results benchmarks/results/optimize_cpu_d2 \\
        --misses benchmarks/results/crash_misses_d2.json --out benchmarks/results/crash_gaps_d2
"""

from __future__ import annotations

import argparse
import json

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from _results import write_results  # noqa: E402
from bench_optimize import FORCE_LIMIT, MIN_NORMAL_FORCE, WEIGHTS  # noqa: E402
from crash_misses import constrained_max_crash, summary  # noqa: E402
from optimize_misses import load_results  # noqa: E402

import jaxscore  # noqa: E402
import optimize  # noqa: E402
from optimize._frames import params_from_action  # noqa: E402
from optimize.baselines import ochs  # noqa: E402
from optimize.random_problems import to_problem  # noqa: E402


def _smallest(scores: jaxscore.Scores) -> str:
    row = summary(scores)
    text = [f"crash {row['crash']:.5f}"]
    text += [f"min {name} {row[name]:+.3g}" for name in ("engage", "stick", "slide") if not np.isnan(row[name])]
    return ", ".join(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--results", required=True, help="bench_optimize.py --out prefix")
    parser.add_argument("--misses", required=True, help="crash_misses.py's JSON")
    parser.add_argument("--restarts", default="4,16,64", help="comma-separated restart counts for search")
    parser.add_argument("--gap", type=float, default=5e-3)
    parser.add_argument("--seed", type=int, default=0, help="bench_optimize.py's --seed")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    restarts = [int(k) for k in args.restarts.split(",")]
    _, problems = load_results(args.results, args.dims, args.seed)
    with open(args.misses, encoding="utf-8") as handle:
        misses = json.load(handle)["misses"]
    chosen = [m for m in misses if m["constrained_max"] - m["ours_crash"] > args.gap or m["verdict"].startswith("reachable")]
    lines = [f"d={args.dims}: {len(chosen)} of {len(misses)} misses where ours' S_crash is > {args.gap:g} below the"
             " constrained max (S_slide >= 0), or an all-positive action meets the target",
             "problem | ours (benchmark batch) | constrained max | " + " | ".join(f"search, {k} restarts" for k in restarts)]
    solver = optimize.default_solver()
    rows = []
    for miss in chosen:
        i = miss["problem"]
        problem = to_problem(problems[i], FORCE_LIMIT, MIN_NORMAL_FORCE)
        row = dict(problem=i, ours_crash=miss["ours_crash"], constrained_max=miss["constrained_max"], search=[])
        cells = []
        for k in restarts:
            found = summary(jaxscore.scores(problem.system, optimize.search(problem, jax.random.key(0), k, WEIGHTS, solver).action))
            row["search"].append(dict(restarts=k, crash=found["crash"], all_positive=found["positive"]))
            cells.append(f"{found['crash']:.5f} ({'all positive' if found['positive'] else 'not all positive'})")
        lines.append(f"{i:4d} | {miss['ours_crash']:.5f} | {miss['constrained_max']:.5f} | " + " | ".join(cells))
        print(lines[-1], flush=True)
        if miss["verdict"].startswith("reachable"):
            baseline = ochs(problem).action
            crash, action, _ = constrained_max_crash(problem, [params_from_action(problem, baseline)], with_forces=True)
            if action is not None:
                cosines = np.clip(np.linalg.svd(np.asarray(baseline.C) @ np.asarray(action.C).T, compute_uv=False), -1, 1)
                angles = np.degrees(np.arccos(cosines))
                row.update(reachable_crash=crash, principal_angles_deg=angles.tolist())
                lines.append(f"     all-positive action from OCHS: {_smallest(jaxscore.scores(problem.system, action))};"
                             f" principal angles to OCHS's C {np.array2string(angles, precision=2)} deg")
                lines.append(f"     OCHS's own action: {_smallest(jaxscore.scores(problem.system, baseline))}")
                print("\n".join(lines[-2:]), flush=True)
        rows.append(row)
        jax.clear_caches()  # see crash_misses.py
    if args.out:
        write_results(args.out, {"dims": args.dims, "gap": args.gap, "restarts": restarts, "problems": rows}, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
