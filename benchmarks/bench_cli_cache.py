"""Wall time of ``jaxscore`` runs without / with the on-disk compilation cache (a script, not a test).

    .venv/bin/python benchmarks/bench_cli_cache.py --out benchmarks/results/cli_cache_cpu

Each command runs as its own process three times, one after another: with the
cache off (``JAXSCORE_CACHE_DIR=off``), with an empty cache directory (cold: it
compiles and writes) and again with that directory (warm: it loads). Outputs of
the three runs must be the same: stdout and the CSV and JSON files written (the
sweep's CSV files, refine's summary.json; figures are not compared, since
matplotlib stamps them). Wall time includes Python's start-up and
the imports.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

from _results import write_results  # benchmarks/_results.py, beside this script

ROOT = pathlib.Path(__file__).resolve().parents[1]

COMMANDS = {
    "score": ["score", "--json", "examples/systems.json"],
    "optimize": ["optimize", "--json", "examples/optimize_planar_block.json"],
    "sweep all (main job)": ["sweep", "all", "--out", "{out}"],
    "refine block": ["refine", "block", "--out", "{out}"],
}


def _digest(stdout: str, out: pathlib.Path) -> str:
    h = hashlib.sha256(stdout.encode())
    for path in sorted([*out.rglob("*.csv"), *out.rglob("*.json")]):
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _run(argv: list[str], cache: str, work: pathlib.Path) -> tuple[float, str]:
    out = work / "out"
    out.mkdir(parents=True, exist_ok=True)
    for old in out.rglob("*"):
        if old.is_file():
            old.unlink()
    env = dict(os.environ, JAXSCORE_CACHE_DIR=cache, MPLBACKEND="Agg")
    args = [a.replace("{out}", str(out)) for a in argv]
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "jaxscore", *args], cwd=ROOT, env=env, capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"jaxscore {' '.join(args)} failed: {done.stderr.strip().splitlines()[-1:]}")
    return elapsed, _digest(done.stdout, out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(COMMANDS), help="comma-separated names of COMMANDS")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    report: dict = {"machine": f"{platform.machine()} cpus={os.cpu_count()} load1_start={os.getloadavg()[0]:.1f}",
                    "python": sys.version.split()[0], "rows": {}}
    lines = [report["machine"], "wall s per run: cache off / cold (empty cache) / warm; warm/off ratio; cache size"]
    for name in args.only.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            work = pathlib.Path(tmp)
            cache = work / "cache"
            off, digest_off = _run(COMMANDS[name], "off", work)
            cold, digest_cold = _run(COMMANDS[name], str(cache), work)
            warm, digest_warm = _run(COMMANDS[name], str(cache), work)
            if not digest_off == digest_cold == digest_warm:
                raise SystemExit(f"{name}: outputs differ between cache off / cold / warm")
            size = sum(p.stat().st_size for p in cache.iterdir())
            entries = sum(1 for p in cache.iterdir() if p.name.endswith("-cache"))
        row = {"off_s": off, "cold_s": cold, "warm_s": warm, "entries": entries, "bytes": size,
               "load1": os.getloadavg()[0], "argv": COMMANDS[name]}
        report["rows"][name] = row
        lines.append(f"  {name:20s} {off:6.1f} / {cold:6.1f} / {warm:6.1f} s   {off / warm:4.1f}x   "
                     f"{entries} entries, {size / 1e6:.1f} MB   load {row['load1']:.1f}")
        print(lines[-1], flush=True)
    lines.append("outputs identical across the three runs of each command (stdout, the sweep's CSV files, refine's summary.json)")
    if args.out:
        write_results(args.out, report, lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
