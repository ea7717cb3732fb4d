"""Wall time of ``jaxscore score --json`` on many systems of mixed sizes (a script, not a test).

    .venv/bin/python benchmarks/bench_cli_score.py [--count 5000] [--npz 100000]

Writes a JSON file of ``count`` systems in 4 shape groups (the mixed set of
tests/test_cli_score.py) and an NPZ batch of ``npz`` planar blocks to a temporary
folder, then times the CLI in-process, cold (compilation included) and warm.
"""

from __future__ import annotations

import argparse
import contextlib
import io as std_io
import json
import os
import pathlib
import platform
import sys
import tempfile
import time

import jax
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_cli_score import _mixed_systems  # noqa: E402

from jaxscore import io  # noqa: E402
from jaxscore.cli import main  # noqa: E402


def timed_cli(argv: list[str]) -> tuple[float, str]:
    out = std_io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(out):
        code = main(argv)
    elapsed = time.perf_counter() - start
    assert code == 0
    return elapsed, out.getvalue()


def main_benchmark() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--count", type=int, default=5000)
    parser.add_argument("--npz", type=int, default=100_000)
    args = parser.parse_args()
    folder = tempfile.mkdtemp()
    json_path = os.path.join(folder, "mixed.json")
    with open(json_path, "w") as file:
        json.dump(_mixed_systems(args.count), file)
    jax.config.update("jax_enable_x64", True)
    system, action = io.load_npz(ROOT / "examples" / "planar_block_sweep.npz")
    repeat = -(-args.npz // 32)
    tile = lambda leaf: np.concatenate([np.asarray(leaf)] * repeat)[: args.npz]  # noqa: E731
    npz_path = os.path.join(folder, "sweep.npz")
    io.save_npz(npz_path, jax.tree.map(tile, system), jax.tree.map(tile, action))

    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__}, backend {jax.default_backend()}")
    for label, path in ((f"{args.count} mixed JSON systems, 4 shape groups", json_path), (f"{args.npz} planar blocks, NPZ", npz_path)):
        cold, out = timed_cli(["score", "--json", path])
        warm, _ = timed_cli(["score", "--json", path])
        assert len(json.loads(out)) in (args.count, args.npz)
        print(f"{label}: cold {cold:.2f} s (compilation included), warm {warm:.2f} s")


if __name__ == "__main__":
    main_benchmark()
