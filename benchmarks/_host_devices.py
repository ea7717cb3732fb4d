"""``--host-devices N``: XLA's host (CPU) device count, set before JAX is imported.

XLA reads ``--xla_force_host_platform_device_count`` once, when JAX starts, so a
benchmark that offers the option calls :func:`from_argv` before its ``import jax``.
"""

from __future__ import annotations

import os


def from_argv(argv: list[str]) -> int | None:
    """The value of ``--host-devices N`` (or ``--host-devices=N``) in ``argv``, else ``None``;
    when given, appended to ``XLA_FLAGS`` as ``--xla_force_host_platform_device_count=N``."""
    count = None
    for i, arg in enumerate(argv):
        if arg == "--host-devices" and i + 1 < len(argv):
            count = int(argv[i + 1])
        elif arg.startswith("--host-devices="):
            count = int(arg.split("=", 1)[1])
    if count is not None:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={count}").strip()
    return count
