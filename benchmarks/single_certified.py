"""One problem alone, split by whether its forces are certified infeasible (reads committed runs).

``bench_optimize.py`` times the first 5 problems of each shape group alone
(``ours_single_ms`` in its JSON). A problem certified infeasible
(``optimize.forces_infeasible``) skips its solves, so the times of the two kinds
differ by an order of magnitude, and the median over all mostly measures the
certified ones. This script redraws the same problems (``bench_search_parts.shape_group``,
no timing; one draw per dimension), takes their certificates, and prints both kinds' times.

Usage (the figures in README.md's target table)::

    .venv/bin/python benchmarks/single_certified.py benchmarks/results/optimize_cpu_d2_hostdev2_iters_rerun benchmarks/results/optimize_cpu_d3_hostdev2_iters > benchmarks/results/single_certified.txt
"""

from __future__ import annotations

import json
import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import bench_search_parts  # noqa: E402  (beside this script)
import optimize  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    prefixes = sys.argv[1:] if argv is None else argv
    if not prefixes:
        print("usage: single_certified.py RESULTS_PREFIX [...] (a bench_optimize.py --out prefix)", file=sys.stderr)
        return 2
    for prefix in prefixes:
        with open(prefix + ".json", encoding="utf-8") as handle:
            report = json.load(handle)
        for dims, entry in report["dims"].items():
            alone: dict[bool, list[float]] = {True: [], False: []}
            batches = {key: batch for key, _, batch in bench_search_parts.shape_groups(int(dims))}
            for group in entry["group_detail"]:
                certified = np.asarray(jax.vmap(optimize.forces_infeasible)(batches[(group["n_a"], group["n_av"])]))
                for index, ms in enumerate(group.get("ours_single_ms", [])):
                    alone[bool(certified[index])].append(ms)
            print(f"{prefix} d={dims}")
            for kind, name in ((False, "not certified"), (True, "certified")):
                times = np.asarray(alone[kind])
                if times.size:
                    print(f"  {name:13s} {times.size:3d} problems: median {np.median(times):5.1f} ms, max {times.max():5.1f} ms, "
                          f"{int(np.sum(times <= 20))} within 20 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
