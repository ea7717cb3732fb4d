"""Targets of ``bench_optimize.py`` recounted with "positive" meaning ``> tol``, not ``> 0``.

A score that is zero up to rounding (a contact force exactly on its friction cone's
edge, say) is ``+1e-17`` for one method and ``-1e-17`` for another; counting it as
positive for either is a coin toss. This script reads the per-problem files that
``bench_optimize.py --out PREFIX`` writes and recounts the positivity targets at
each tolerance, for all methods alike (scores in their own units: N for engage and
stick, dimensionless for crash and slide).

Given two files of the same draw (two runs of one benchmark), it also counts the
problems whose all-positive flag differs between them, at each tolerance.

Usage::

    .venv/bin/python benchmarks/optimize_tolerance.py benchmarks/results/optimize_cpu_d2_d2_per_problem.npz ...
"""

from __future__ import annotations

import sys

import numpy as np

# A negative tolerance counts a score that is zero up to rounding as positive (for
# every method alike); the positive ones ask for a margin.
TOLERANCES = (-1e-9, 0.0, 1e-12, 1e-9, 1e-6)


def positive(data: np.lib.npyio.NpzFile, method: str, tol: float) -> np.ndarray:
    ok = data[f"{method}_crash"] > tol
    for score in ("engage", "stick", "slide"):
        ok &= np.nan_to_num(data[f"{method}_{score}"], nan=np.inf) > tol  # nan: no such contact
    return ok


def main(paths: list[str]) -> int:
    loaded = [np.load(path) for path in paths]
    for path, data in zip(paths, loaded, strict=True):
        print(path)
        for tol in TOLERANCES:
            ours, hs3, ochs = (positive(data, m, tol) for m in ("ours", "hs3", "ochs"))
            either = hs3 | ochs
            guards = data["hs3_guards_met"] | data["ochs_guards_met"]
            print(f"  tol {tol:g}: all positive ours {ours.sum()} / HS3 {hs3.sum()} / OCHS {ochs.sum()} of {ours.size}; "
                  f"ours where a baseline is all positive {np.sum(ours & either)}/{either.sum()}; "
                  f"ours where a baseline meets its guards {np.sum(ours & guards)}/{guards.sum()}")
    if len(loaded) == 2 and loaded[0]["ours_crash"].shape == loaded[1]["ours_crash"].shape:
        print("all-positive flags that differ between the two files")
        for tol in TOLERANCES:
            differ = (int(np.sum(positive(loaded[0], m, tol) != positive(loaded[1], m, tol))) for m in ("ours", "hs3", "ochs"))
            print("  tol {:g}: ours {} / HS3 {} / OCHS {}".format(tol, *differ))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
