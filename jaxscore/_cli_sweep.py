"""``jaxscore sweep {alpha,px,grid,lever,tilt,all}``: the paper's example sweeps to
CSV (every score per point) and PNG + SVG figures."""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

NAMES = ("alpha", "px", "grid", "lever", "tilt")
DEFAULT_POINTS = {"alpha": 181, "px": 101, "grid": 100, "lever": 101, "tilt": 101}
MAX_POINTS = 2000  # per axis: the grid holds points**2 systems in memory


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "sweep",
        help="run the paper's example sweeps; write CSV + PNG/SVG figures",
        description=__doc__,
    )
    parser.add_argument("which", choices=(*NAMES, "all"), help="which sweep (all: every one)")
    parser.add_argument("--out", default="out", help="output directory (default: out)")
    parser.add_argument(
        "--points",
        type=int,
        default=None,
        help="points per swept axis (default: alpha 181, px 101, grid 100 (x 100), lever 101, tilt 101)",
    )
    parser.add_argument(
        "--x64", action=argparse.BooleanOptionalAction, default=True, help="compute in float64 (default) or float32"
    )
    parser.set_defaults(func=run)


def _write_csv(path: Path, columns: dict) -> None:
    names = list(columns)
    rows = zip(*(columns[k] for k in names), strict=True)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        for row in rows:
            writer.writerow(["" if (isinstance(v, float) and v != v) else _format(v) for v in row])


def _format(value) -> str:
    import numpy as np

    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def run(args: argparse.Namespace) -> int:
    from .cli import CliError

    names = NAMES if args.which == "all" else (args.which,)
    if args.points is not None and not 2 <= args.points <= MAX_POINTS:
        raise CliError(f"sweep: --points must be between 2 and {MAX_POINTS}, got {args.points}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CliError(f"sweep: --out {str(out)!r} exists and is not a directory")

    import jax

    previous_x64 = bool(jax.config.read("jax_enable_x64"))
    jax.config.update("jax_enable_x64", bool(args.x64))
    try:
        tables = _compute(names, args.points)
        written = _write_all(tables, out)
    finally:
        jax.config.update("jax_enable_x64", previous_x64)
    for path in written:
        print(f"wrote {path}")
    return 0


def _compute(names: tuple[str, ...], points: int | None) -> list:
    from tqdm import tqdm

    from . import sweeps

    tables = []
    bar = tqdm(names, desc="sweeps", unit="sweep", file=sys.stderr, disable=len(names) == 1 and names[0] != "grid")
    for name in bar:
        bar.set_postfix_str(name)
        start = time.perf_counter()
        count = points or DEFAULT_POINTS[name]
        table = sweeps.alpha_px_grid(count, progress=True) if name == "grid" else sweeps.EXAMPLES[name](count)
        tables.append((table, time.perf_counter() - start))
    return tables


def _write_all(tables: list, out: Path) -> list[Path]:
    """Render and write everything into a temporary directory next to ``out``, then
    move the files in: an error before the move leaves ``out`` untouched."""
    import matplotlib.pyplot as plt

    from . import _figures

    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".jaxscore-sweep-", dir=out.parent))
    try:
        names = []
        for table, _seconds in tables:
            _write_csv(staging / f"{table.name}.csv", table.columns())
            figure = _figures.figure_for(table)
            for suffix in ("png", "svg"):
                figure.savefig(staging / f"{table.name}.{suffix}", dpi=120)
            plt.close(figure)
            names += [f"{table.name}.{suffix}" for suffix in ("csv", "png", "svg")]
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for name in names:
            os.replace(staging / name, out / name)
            written.append(out / name)
        return written
    finally:
        shutil.rmtree(staging, ignore_errors=True)
