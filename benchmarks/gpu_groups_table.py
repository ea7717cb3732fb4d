"""Per-group batch times of a partial GPU run (``bench_optimize.py --only-groups``
files, e.g. from ``TIMED_GROUPS=... bash benchmarks/gpu_optimize.sh``) beside a CPU
run's ``group_detail``: ms per problem for ours, OCHS and HS3.

The two columns come from different machines: read them as magnitudes, not ratios.

Usage::

    python benchmarks/gpu_groups_table.py --dims 3 \\
        --gpu benchmarks/results/gpu_h100_d3_svd/optimize_gpu_d3_lanes \\
        --cpu benchmarks/results/optimize_cpu_d3.json
"""

from __future__ import annotations

import argparse
import glob
import json
import re

import numpy as np

METHODS = ("ours", "ochs", "hs3")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, default=3)
    parser.add_argument("--gpu", required=True, help="prefix of the per-group files (PREFIX_d{d}_g{i}.npz)")
    parser.add_argument("--cpu", required=True, help="bench_optimize.py JSON with group_detail")
    args = parser.parse_args(argv)
    cpu = {(g["n_a"], g["n_av"]): g for g in json.load(open(args.cpu))["dims"][str(args.dims)]["group_detail"]}
    paths = glob.glob(f"{args.gpu}_d{args.dims}_g*.npz")
    paths.sort(key=lambda p: int(re.search(r"_g(\d+)\.npz$", p).group(1)))
    print("group (n_a, n_av) | problems | GPU: ours / OCHS / HS3, ms per problem | CPU: ours / OCHS / HS3")
    for path in paths:
        data = np.load(path)
        key, count = (int(data["n_a"]), int(data["n_av"])), int(data["count"])
        gpu = " / ".join(f"{1e3 * float(data[m + '__run_s']) / count:.2f}" for m in METHODS)
        there = " / ".join(f"{1e3 * cpu[key][m + '_run_s'] / count:.2f}" for m in METHODS) if key in cpu else "-"
        print(f"{key} | {count} | {gpu} | {there}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
