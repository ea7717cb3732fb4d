"""Writing a benchmark's results: ``OUT.json`` (the report) and ``OUT.txt`` (its lines)."""

from __future__ import annotations

import json
import os


def write_results(out: str, report: dict, lines: list[str]) -> None:
    """Write ``out + ".json"`` and ``out + ".txt"``, creating the folder if needed."""
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out + ".json", "w", encoding="utf-8") as handle:
        json.dump(report, handle, indent=1)
    with open(out + ".txt", "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")
