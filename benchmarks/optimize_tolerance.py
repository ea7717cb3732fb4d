"""Targets of ``bench_optimize.py`` recounted with "positive" meaning ``> tol``, not ``> 0``.

A score that is zero up to rounding (a contact force exactly on its friction cone's
edge, say) is ``+1e-17`` for one method and ``-1e-17`` for another; counting it as
positive for either is a coin toss. This script reads the per-problem files that
``bench_optimize.py --out PREFIX`` writes and recounts the positivity targets at
each tolerance, for all methods alike (scores in their own units: N for engage and
stick, dimensionless for crash and slide).

Usage::

    .venv/bin/python benchmarks/optimize_tolerance.py benchmarks/results/optimize_cpu_d2_d2_per_problem.npz ...
"""

from __future__ import annotations

import sys

import numpy as np

TOLERANCES = (0.0, 1e-12, 1e-9, 1e-6)


def positive(data: np.lib.npyio.NpzFile, method: str, tol: float) -> np.ndarray:
    ok = data[f"{method}_crash"] > tol
    for score in ("engage", "stick", "slide"):
        ok &= np.nan_to_num(data[f"{method}_{score}"], nan=np.inf) > tol  # nan: no such contact
    return ok


def main(paths: list[str]) -> int:
    for path in paths:
        data = np.load(path)
        print(path)
        for tol in TOLERANCES:
            ours, hs3, ochs = (positive(data, m, tol) for m in ("ours", "hs3", "ochs"))
            either = hs3 | ochs
            guards = data["hs3_guards_met"] | data["ochs_guards_met"]
            print(f"  tol {tol:g}: all positive ours {ours.sum()} / HS3 {hs3.sum()} / OCHS {ochs.sum()} of {ours.size}; "
                  f"ours where a baseline is all positive {np.sum(ours & either)}/{either.sum()}; "
                  f"ours where a baseline meets its guards {np.sum(ours & guards)}/{guards.sum()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
