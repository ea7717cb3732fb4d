"""The docs' Python examples run as written and give the values they claim.

Every ```python block of ``docs/*.md`` runs, in a fresh namespace and a scratch
working directory (examples write files), except those that say on their first line
that they are a sketch (a signature with the user's own arrays). A line
``expression  # -> 0.894427`` claims the expression's value to the digits shown.
The README's example has its own test (``test_readme.py``).
"""

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxscore.mjx import _standard_promotion

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
CLAIM = re.compile(r"^(?P<expression>[^#\n]+?)\s+# -> (?P<value>-?\d+\.(?P<digits>\d+))", flags=re.M)
SKETCH = "# Sketch (not run"


def python_blocks(markdown: str) -> list[str]:
    """The bodies of ``markdown``'s ```python blocks, in order (``test_readme.py`` uses it too)."""
    return re.findall(r"```python\n(.*?)```", markdown, flags=re.S)


def _blocks() -> list[tuple[str, int, str]]:
    found = []
    for path in sorted(DOCS.glob("*.md")):
        for index, block in enumerate(python_blocks(path.read_text())):
            found.append((path.name, index, block))
    return found


BLOCKS = _blocks()
RUNNABLE = [pytest.param(block, id=f"{name}[{index}]") for name, index, block in BLOCKS if not block.startswith(SKETCH)]


def test_most_blocks_are_examples_that_run() -> None:
    # Guards against the collection silently finding nothing (a moved docs folder).
    assert len(RUNNABLE) >= 6 and len(RUNNABLE) * 2 > len(BLOCKS)


def test_claims_are_found() -> None:
    claims = [claim for _, _, block in BLOCKS for claim in CLAIM.finditer(block)]
    assert len(claims) >= 4, [claim.group(0) for claim in claims]


@pytest.mark.parametrize("block", RUNNABLE)
def test_docs_example_runs(block: str, tmp_path, monkeypatch) -> None:
    # Paths in the examples are relative to the repository root (examples/, tests/).
    for name in ("examples", "tests"):
        (tmp_path / name).symlink_to(ROOT / name)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", list(sys.path))  # examples may insert "tests"
    namespace: dict = {}
    # The user's default promotion rules (MJX's internals need them; the suite runs strict).
    with _standard_promotion():
        exec(compile(block, "docs example", "exec"), namespace)  # noqa: S102
        for claim in CLAIM.finditer(block):
            value = float(np.asarray(eval(claim["expression"], namespace)))  # noqa: S307
            tolerance = 0.5 * 10.0 ** -len(claim["digits"])
            assert abs(value - float(claim["value"])) <= tolerance, claim.group(0)
