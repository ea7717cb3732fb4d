"""The docstrings' Examples run (Google style, runnable) and print what they claim."""

import doctest
import importlib

import pytest

MODULES = [
    "jaxscore._nominal",
    "jaxscore._scores",
    "jaxscore.builders._raw",
    "jaxscore.builders._block",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0
