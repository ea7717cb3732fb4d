"""The README's Python example runs as written."""

from pathlib import Path

import jax
from test_docs_examples import python_blocks

from jaxscore.mjx import _standard_promotion


def test_readme_example_runs():
    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    blocks = python_blocks(text)
    assert blocks, "README has no python example"
    namespace: dict = {}
    with _standard_promotion():
        exec(compile(blocks[0], "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["batch"].crash.shape == (1000,)
    assert bool(jax.numpy.isfinite(namespace["d_slide_d_px"]))
