"""Benchmark: the alpha x p_x grid of the planar block (10^4 points) in one jitted call.

Measures compile time (lower + compile, ahead of time) and run time (median of
repeats, after a warm-up) separately, in float64 and float32, each in a fresh
process (x64 is a process-wide switch). Writes benchmarks/results/grid_cpu.{json,txt}.

Usage: python benchmarks/bench_grid.py [--points 100] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def measure(points: int, repeats: int, x64: bool) -> dict:
    import jax

    jax.config.update("jax_enable_x64", x64)
    import jax.numpy as jnp
    import numpy as np

    import jaxscore
    from jaxscore.builders import planar_block

    dtype = jnp.float64 if x64 else jnp.float32
    alpha = jnp.linspace(-jnp.pi / 2, jnp.pi / 2, points, dtype=dtype)
    p_x = jnp.linspace(-0.5, 0.5, points, dtype=dtype)
    a, p = (x.reshape(-1) for x in jnp.meshgrid(alpha, p_x, indexing="ij"))

    # The same computation as jaxscore.sweeps.grid(planar_block, alpha=..., p_x=...).
    def grid_scores(a, p):
        return jax.vmap(lambda ai, pi: jaxscore.scores(*planar_block(ai, pi, dtype=dtype)))(a, p)

    start = time.perf_counter()
    compiled = jax.jit(grid_scores).lower(a, p).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(a, p))  # warm-up
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(compiled(a, p))
        runs.append(time.perf_counter() - start)
    assert np.all(np.isfinite(np.asarray(out.crash)))
    return {
        "dtype": str(np.dtype(dtype)),
        "points": points * points,
        "compile_s": compile_s,
        "run_s_median": float(np.median(runs)),
        "run_s_min": float(np.min(runs)),
        "repeats": repeats,
        "us_per_point": float(np.median(runs)) / (points * points) * 1e6,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100, help="points per axis (default 100: 10^4 in all)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--child", choices=["float64", "float32"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.points, args.repeats, args.child == "float64")))
        return 0
    results = []
    for dtype in ("float64", "float32"):
        out = subprocess.run(
            [sys.executable, __file__, "--child", dtype, "--points", str(args.points), "--repeats", str(args.repeats)],
            check=True, capture_output=True, text=True,
        )
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
    import jax

    machine = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "jax": jax.__version__,
        "backend": jax.default_backend(),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "grid_cpu.json").write_text(json.dumps({"machine": machine, "results": results}, indent=2) + "\n")
    lines = [
        "alpha x p_x grid of the planar block, one jit(vmap(scores)) call (benchmarks/bench_grid.py)",
        f"machine: {machine['platform']}, {machine['cpu_count']} CPU cores, {machine['backend']} backend, jax {machine['jax']}",
        f"load average (1 min) when measured: {machine['load_average_1min']:.1f} (shared machine: other jobs ran too)",
        "",
        f"{'dtype':8} {'points':>7} {'compile (s)':>12} {'run median (s)':>15} {'run min (s)':>12} {'us/point':>9}",
    ]
    for r in results:
        lines.append(
            f"{r['dtype']:8} {r['points']:>7} {r['compile_s']:>12.2f} {r['run_s_median']:>15.3f} {r['run_s_min']:>12.3f} {r['us_per_point']:>9.1f}"
        )
    (RESULTS / "grid_cpu.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
