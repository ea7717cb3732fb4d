"""Check: do the baselines' force commands keep the benchmark's budget?

``force_command``'s phase 1 weights the budget's violation by ``_BUDGET_PENALTY``
(an exact penalty only when that weight exceeds the budget rows' multipliers). This
runs HS3 and OCHS on ``bench_optimize.py``'s problems (same draw, budget and minimum
normal force) and prints the largest ``|b_D|_inf / budget`` and how many problems
exceed ``1 + 1e-9``.

Usage::

    .venv/bin/python benchmarks/baseline_budget.py | tee benchmarks/results/baseline_budget_cpu.txt
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import bench_optimize  # noqa: E402  (beside this script)
from optimize.baselines import hs, ochs  # noqa: E402
from optimize.random_problems import batch_problems  # noqa: E402


def main() -> int:
    ratios: dict = {}
    for d in (2, 3):
        for _, problems in bench_optimize._draw_groups(np.random.default_rng(0), d, 1000, [1, 2, 3]):
            batch = batch_problems(problems, force_limit=bench_optimize.FORCE_LIMIT, min_normal_force=bench_optimize.MIN_NORMAL_FORCE)
            keys = jax.random.split(jax.random.key(0), len(problems))
            outs = {"ochs": jax.jit(jax.vmap(ochs))(batch), "hs3": jax.jit(jax.vmap(lambda p, k: hs(p, k, starts=3)))(batch, keys)}
            for name, out in outs.items():
                ratio = np.max(np.abs(np.asarray(out.action.b_D)), axis=1) / bench_optimize.FORCE_LIMIT
                ratios.setdefault((d, name), []).append(ratio)
    for (d, name), values in ratios.items():
        values = np.concatenate(values)
        over = int(np.sum(values > 1 + 1e-9))
        print(f"d={d} {name:4s}: largest |b_D|_inf / budget {values.max():.12f}; above 1 + 1e-9 on {over} of {len(values)} problems")
    return 0


if __name__ == "__main__":
    sys.exit(main())
