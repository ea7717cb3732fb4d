"""Run a check script in a subprocess with several XLA host devices.

XLA fixes the host device count when JAX starts, so tests that need several devices
run a script (``tests/*_check.py``) in a fresh interpreter with
``--xla_force_host_platform_device_count`` and read the JSON object it prints last.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run_check(script: str, devices: int, timeout: int) -> dict:
    """``python tests/<script>`` on ``devices`` CPU devices; its last stdout line as JSON."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}").strip()
    env["JAX_PLATFORMS"] = "cpu"
    done = subprocess.run(
        [sys.executable, str(HERE / script)], env=env, capture_output=True, text=True, timeout=timeout, cwd=HERE.parent
    )
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(done.stdout.strip().splitlines()[-1])
