"""Subprocess half of tests/test_search_devices.py: ``search_batch(devices=...)`` on two host devices.

Run as ``XLA_FLAGS=--xla_force_host_platform_device_count=2 python tests/devices_check.py``;
prints one JSON object: the device count, which devices the shares ran on, where the
result lies, and the split result against one pool on one device.
"""

from __future__ import annotations

import json
import os
import sys

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jaxscore  # noqa: E402
from optimize._objective import Weights  # noqa: E402
from block_problems import block_problem  # noqa: E402  (beside this script)

search_module = sys.modules["optimize.search"]  # `import optimize.search` gives the function


def main() -> None:
    devices = jax.devices()
    # Four solvable blocks and one certified infeasible (100 N of normal force on a
    # 1 N budget), in an order the shares must restore.
    problems = [block_problem(-0.2), block_problem(0.25, force_limit=1.0, min_normal_force=100.0), block_problem(0.3),
                block_problem(0.0), block_problem(-0.1)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *problems)
    seen = []
    inner = search_module._search_batch_keys

    def spy(problems, keys, **options):  # noqa: ANN001, ANN003, ANN202
        seen.append(sorted(str(d) for d in jax.tree.leaves(problems)[0].devices()))
        return inner(problems, keys, **options)

    search_module._search_batch_keys = spy
    options = dict(restarts=2, weights=Weights(crash=1.0))
    split = search_module.search_batch(stacked, jax.random.key(3), devices=devices, **options)
    seen_split = list(seen)
    plain = search_module.search_batch(stacked, jax.random.key(3), **options)
    report = {
        "device_count": len(devices),
        "share_devices": seen_split,
        "result_devices": sorted(str(d) for d in split.status.devices()),
        "status_split": np.asarray(split.status).tolist(),
        "status_plain": np.asarray(plain.status).tolist(),
        "crash_split": np.asarray(split.scores.crash).tolist(),
        "crash_plain": np.asarray(plain.scores.crash).tolist(),
        "objective_split": np.asarray(split.objective).tolist(),
        "objective_plain": np.asarray(plain.objective).tolist(),
        "goal_included_split": np.asarray(split.goal_included).tolist(),
        # Each returned action scored again on its own problem: the order is restored.
        "crash_rescored": [float(jaxscore.crash_score(p.system, jax.tree.map(lambda x: x[i], split.action))) for i, p in enumerate(problems)],
    }
    print(json.dumps(report))


if __name__ == "__main__":
    main()
