"""How XLA's batched small-matrix factorizations scale with the size, on this device.

The planar benchmark's ``n_a = 9`` groups run several times slower per problem than
its ``n_a = 3, 6`` ones on a GPU, for the baselines too (docs/benchmark_log.md,
GPU). This times each factorization the scores and solves use
(``svd``, ``eigh``, ``qr``, ``cholesky`` + triangular solve), jitted and batched
over ``--batch`` float64 matrices, for square sizes ``--sizes``: median of 20 calls
after a warm-up. Prints one line per (op, size) with microseconds per batch.
``--shapes`` (``MxN,...``) then times the SVDs of rectangular matrices: XLA's CUDA
SVD is a batched Jacobi only up to 32 x 32, so a taller matrix is where it may
change, and a QR first (``R`` is ``N x N``) is the way around it; and
``jnp.linalg.pinv`` against ``jaxscore._linalg.pinv``, which takes that way past 32.
It runs on any backend (``JAX_PLATFORMS=cpu`` for this machine's CPU).

Usage (device tool)::

    python3 benchmarks/gpu_linalg_sizes.py --batch 800 --sizes 3,6,9,12,15,18 --shapes 12x12,32x12,33x12,45x12
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxscore import _linalg  # noqa: E402


def _ops():
    def spd(x):
        return x @ jnp.swapaxes(x, -1, -2) + 1e-3 * jnp.eye(x.shape[-1])

    def cholesky_solve(x):
        factor = jnp.linalg.cholesky(spd(x))
        return jax.scipy.linalg.solve_triangular(factor, x, lower=True)

    return {
        "svd (values)": lambda x: jnp.linalg.svd(x, compute_uv=False),
        "svd (full)": lambda x: jnp.linalg.svd(x, full_matrices=False),
        "eigh": lambda x: jnp.linalg.eigh(spd(x)),
        "qr": lambda x: jnp.linalg.qr(x),
        "cholesky+solve": cholesky_solve,
        "matmul (reference)": lambda x: spd(x),
    }


def _print_table(ops, shapes, batch: int, rng, label, width: int) -> None:  # noqa: ANN001
    """One line per op: the median microseconds of a jitted ``vmap`` over ``batch``
    random matrices of each shape."""
    for name, op in ops.items():
        compiled = jax.jit(jax.vmap(op))
        cells = []
        for m, n in shapes:
            x = jnp.asarray(rng.standard_normal((batch, m, n)))
            jax.block_until_ready(compiled(x))
            times = []
            for _ in range(20):
                start = time.perf_counter()
                jax.block_until_ready(compiled(x))
                times.append(time.perf_counter() - start)
            cells.append(f"{label(m, n)}: {1e6 * np.median(times):9.1f} us")
        print(f"{name:{width}s} " + " | ".join(cells), flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=800)
    parser.add_argument("--sizes", default="3,6,9,12,15,18")
    parser.add_argument("--shapes", default="", help="MxN,...: rectangular SVDs")
    args = parser.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0]}; batch {args.batch}, float64", flush=True)
    rng = np.random.default_rng(0)
    squares = [(int(n), int(n)) for n in args.sizes.split(",")]
    _print_table(_ops(), squares, args.batch, rng, lambda m, n: f"n={n}", 20)
    shapes = [tuple(int(k) for k in shape.split("x")) for shape in args.shapes.split(",") if shape]
    rectangular = {
        "svd (values, full_matrices)": lambda x: jnp.linalg.svd(x, full_matrices=True)[1:],
        "svd of qr's R (values, vt)": lambda x: jnp.linalg.svd(jnp.linalg.qr(x, mode="r"))[1:],
        "jnp.linalg.pinv": lambda x: jnp.linalg.pinv(x, rtol=_linalg.rank_rtol(x.dtype, *x.shape)),
        "_linalg.pinv (QR on GPUs)": _linalg.pinv,
    }
    _print_table(rectangular, shapes, args.batch, rng, lambda m, n: f"{m}x{n}", 30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
