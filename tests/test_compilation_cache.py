"""The command line's on-disk compilation cache (jaxscore/_compilation_cache.py)."""

import os
import subprocess
from pathlib import Path

import jax
import pytest

from jaxscore import cli
from jaxscore._compilation_cache import ENVIRONMENT_VARIABLE, cache_directory, enable_compilation_cache

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = str(ROOT / "examples" / "planar_block.json")


def test_cache_directory_from_environment(tmp_path):
    assert cache_directory({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "jaxscore" / "xla"
    assert cache_directory({}) == Path("~").expanduser() / ".cache" / "jaxscore" / "xla"
    assert cache_directory({ENVIRONMENT_VARIABLE: str(tmp_path / "c"), "XDG_CACHE_HOME": "/elsewhere"}) == tmp_path / "c"
    assert cache_directory({ENVIRONMENT_VARIABLE: "~/c"}) == Path("~").expanduser() / "c"
    for off in ("", "off", "OFF", "0", "none", " false "):
        assert cache_directory({ENVIRONMENT_VARIABLE: off}) is None


def test_unusable_directory_warns_and_changes_nothing(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    before = jax.config.jax_compilation_cache_dir
    warning = enable_compilation_cache(blocker / "cache")
    assert warning == f"warning: no compilation cache ({ENVIRONMENT_VARIABLE}={blocker / 'cache'}: Not a directory)"
    assert jax.config.jax_compilation_cache_dir == before
    assert enable_compilation_cache(None) is None


def test_read_only_directory_warns_and_changes_nothing(tmp_path, monkeypatch):
    # os.access itself, since a chmod does not stop root (the CI may run as root).
    monkeypatch.setattr("jaxscore._compilation_cache.os.access", lambda path, mode: False)
    before = jax.config.jax_compilation_cache_dir
    warning = enable_compilation_cache(tmp_path)
    assert warning == f"warning: no compilation cache ({ENVIRONMENT_VARIABLE}={tmp_path}: not writable)"
    assert jax.config.jax_compilation_cache_dir == before


def test_in_process_main_leaves_jax_cache_alone(capsys):
    before = jax.config.jax_compilation_cache_dir
    assert cli.main(["score", "--json", EXAMPLE]) == 0
    capsys.readouterr()
    assert jax.config.jax_compilation_cache_dir == before


def _run(python: str, cache: str, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, **{ENVIRONMENT_VARIABLE: cache})
    return subprocess.run([python, "-m", "jaxscore", *args], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)


@pytest.mark.slow
def test_second_run_loads_every_program_from_the_cache(tmp_path, project_python):
    cache = tmp_path / "cache"
    first = _run(project_python, str(cache), "score", "--json", EXAMPLE)
    assert first.returncode == 0 and first.stderr == "", first.stderr
    entries = sorted(p.name for p in cache.iterdir() if p.name.endswith("-cache"))
    assert entries, "the first run wrote no cache entry"
    second = _run(project_python, str(cache), "score", "--json", EXAMPLE)
    assert second.returncode == 0 and second.stderr == "", second.stderr
    assert second.stdout == first.stdout
    # Every compile is written (no minimum compile time), so a second run that
    # compiled anything would have added an entry.
    assert sorted(p.name for p in cache.iterdir() if p.name.endswith("-cache")) == entries


@pytest.mark.slow
def test_unusable_cache_directory_is_one_warning(tmp_path, project_python):
    blocker = tmp_path / "file"
    blocker.write_text("")
    done = _run(project_python, str(blocker / "cache"), "score", "--json", EXAMPLE)
    assert done.returncode == 0
    assert done.stderr == f"warning: no compilation cache ({ENVIRONMENT_VARIABLE}={blocker / 'cache'}: Not a directory)\n"
    assert done.stdout == _run(project_python, "off", "score", "--json", EXAMPLE).stdout
