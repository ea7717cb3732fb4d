"""The docstrings' Examples run (Google style, runnable) and print what they claim.

Every module of ``jaxscore`` and ``optimize`` whose docstrings hold an example is
found by walking the packages, so a new example can't be left out of the suite.
"""

import contextlib
import doctest
import importlib
import importlib.util
import pkgutil

import pytest

import jaxscore
import optimize
from jaxscore.mjx import _standard_promotion

# MJX's internals rely on JAX's default promotion rules (the user's default; this
# suite runs strict), as jaxscore.mjx's own functions arrange around their MJX calls.
STANDARD_PROMOTION = {"jaxscore.mjx"}


def _modules_with_examples() -> list[str]:
    names = []
    for package in (jaxscore, optimize):
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            spec = importlib.util.find_spec(info.name)
            if spec is not None and spec.origin and spec.origin.endswith(".py"):
                with open(spec.origin, encoding="utf-8") as source:
                    if ">>>" in source.read():
                        names.append(info.name)
    return sorted(names)


MODULES = _modules_with_examples()


def test_the_walk_finds_the_packages_examples() -> None:
    # The walk itself could silently find nothing (a renamed package, a failed import).
    assert {"jaxscore._scores", "jaxscore.mjx", "optimize.baselines", "optimize.search"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    with _standard_promotion() if name in STANDARD_PROMOTION else contextlib.nullcontext():
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0
