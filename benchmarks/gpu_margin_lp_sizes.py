"""GPU repro: the margin LP (``optimize.search._margin_force``) vmapped over the first
``size`` problems of the spatial shape group ``n_a = 6, n_av = 1``, each at a random
frame, for several batch sizes; prints ``ok`` or the error's first line per size.

On the device machine's H100 with its own CUDA build of JAX 0.11.2 (twentieth
session), sizes 2 to 32 failed at run time with ``INVALID_ARGUMENT: Reshape input
and output shapes must be the same, got 1 -> 1x16`` (or ``2 -> 2x2``, ``2 -> 2x4``,
``2 -> 2x8``), while sizes 1 and 97 ran; the same LP unbatched under ``jit``, and
``lax.map`` over it, ran too, and JAX 0.11.2 on this CPU ran the whole group.
Results: ``benchmarks/results/gpu_h100_d3/margin_lp_sizes.txt``. An XLA dump
(``XLA_FLAGS=--xla_dump_to=...``) showed Triton fusions holding the margin LP's
right-hand side, a concatenation of a vector with a scalar; with that side built by
a select and an optimization barrier before qpax (``optimize/force.py``, twenty-first
session) every size ran there (``gpu_h100_d3_fixed/margin_lp_sizes.txt``). Run as::

    run(command="PYTHONPATH=/tmp/site:$PWD python3 benchmarks/gpu_margin_lp_sizes.py", carry=[".whl"])

after installing ``.whl`` to ``/tmp/site`` as ``benchmarks/gpu_optimize.sh`` does.
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)

import bench_search_parts  # noqa: E402  (beside this script)
from optimize._frames import params_to_action, random_params  # noqa: E402

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function
SIZES = (1, 2, 3, 4, 5, 8, 16, 17, 32, 97)


def main() -> int:
    _, batch = bench_search_parts.shape_group(3, (6, 1))
    margin = jax.jit(jax.vmap(lambda p, k: search_module._margin_force(p, params_to_action(random_params(p, k), p))))
    print(f"jax {jax.__version__} {jax.devices()}", flush=True)
    failed = 0
    for size in SIZES:
        sub = jax.tree.map(lambda x: x[:size], batch)
        try:
            jax.block_until_ready(margin(sub, jax.random.split(jax.random.key(0), size)))
            print(size, "ok", flush=True)
        except Exception as error:  # noqa: BLE001  (report every size)
            failed += 1
            print(size, "FAILED", str(error).splitlines()[0][:120], flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
