"""The command line's on-disk compilation cache (JAX's persistent cache).

Every ``jaxscore`` run traces and compiles its jitted programs afresh, and compiling
is most of a short run (tens of seconds for ``optimize`` and ``refine`` on a small
CPU). JAX can keep the compiled executables on disk and load them in a later
process that lowers the same program (``jax_compilation_cache_dir``; the key
covers the program, the jax/jaxlib versions and the device), so the command line
turns that on. Tracing and lowering still run every time.

Where: ``$JAXSCORE_CACHE_DIR`` if set (``off``, ``0``, ``none`` or empty: no
cache), else ``$XDG_CACHE_HOME/jaxscore/xla`` (default ``~/.cache/jaxscore/xla``).
A JAX cache directory the user configured already (``JAX_COMPILATION_CACHE_DIR``)
is kept as it is. Only the console entry point turns the cache on: ``main(argv)``
called in-process leaves JAX's process-wide configuration to its caller.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import jax

ENVIRONMENT_VARIABLE = "JAXSCORE_CACHE_DIR"
_OFF = ("", "0", "off", "none", "false")
# JAX evicts least recently used entries beyond this (one `optimize` run of the
# planar example wrote 89 entries, 1.5 MB).
MAX_BYTES = 2**30


def cache_directory(environ: Mapping[str, str] = os.environ) -> Path | None:
    """The cache directory ``environ`` asks for, or ``None`` for no cache."""
    value = environ.get(ENVIRONMENT_VARIABLE)
    if value is not None:
        return None if value.strip().lower() in _OFF else Path(value).expanduser()
    base = environ.get("XDG_CACHE_HOME") or str(Path("~").expanduser() / ".cache")
    return Path(base) / "jaxscore" / "xla"


def enable_compilation_cache(directory: Path | None) -> str | None:
    """Point JAX's persistent compilation cache at ``directory``.

    Returns a one-line warning where the directory cannot be used (the run goes on
    without a cache), else ``None``. Does nothing for ``None`` or when JAX already
    has a cache directory.
    """
    if directory is None or jax.config.jax_compilation_cache_dir:
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        return _warning(directory, error.strerror or str(error))
    if not os.access(directory, os.W_OK | os.X_OK):
        return _warning(directory, "not writable")
    jax.config.update("jax_compilation_cache_dir", str(directory))
    # Every compile is kept, not only those over JAX's default of 1 s: a run is
    # many small programs (the optimizer's lane pool compiles one per width).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return None


def _warning(directory: Path, reason: str) -> str:
    return f"warning: no compilation cache ({ENVIRONMENT_VARIABLE}={directory}: {reason})"
