"""Strict JAX configuration for the whole suite (as lineax/equinox do)."""

import os
import sys
from pathlib import Path

# The CLI's on-disk compilation cache stays off for programs the tests start
# (subprocesses inherit this); tests/test_compilation_cache.py turns it on in a
# temporary directory.
os.environ["JAXSCORE_CACHE_DIR"] = "off"

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def project_python() -> str:
    """The interpreter for tests that start ``python -m jaxscore``: the project's
    virtual environment where there is one (the README's commands make it), else
    the one running the tests."""
    python = ROOT / ".venv" / "bin" / "python"
    return str(python) if python.exists() else sys.executable


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module.

    One pytest process compiles thousands of XLA programs over the suite; kept
    alive, their code mappings grew until a late compile aborted the process
    ("Fatal Python error: Aborted" in backend_compile, at ~12 minutes into a full
    run; every module passes alone). Programs are rarely shared between modules.
    """
    yield
    jax.clear_caches()
