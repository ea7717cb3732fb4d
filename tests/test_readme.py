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
    # The optimizer's lines: the block pushed right has an action with every score positive.
    best = namespace["best"]
    assert bool(best.goal_included)
    assert int(best.status) == int(namespace["optimize"].RESULTS.successful)
    scores = best.scores
    assert float(scores.crash) > 0
    for values, mask in ((scores.engage, scores.engage_mask), (scores.stick, scores.stick_mask), (scores.slide, scores.slide_mask)):
        assert bool(jax.numpy.all(jax.numpy.where(mask, values > 0, True)))
