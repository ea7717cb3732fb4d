# Sourced by the other scripts: creates .venv with Python 3.12 and installs the pinned lock.
# Re-installs only when requirements.lock or pyproject.toml changed (stamp file).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
pick_python() {
  for c in "${JAXSCORE_PYTHON:-}" "$(pyenv root 2>/dev/null)/versions/$(cat .python-version)/bin/python" python3.12 python3; do
    [ -n "$c" ] || continue
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; then
      echo "$c"; return 0
    fi
  done
  echo "error: Python >= 3.12 not found (install it, or set JAXSCORE_PYTHON)" >&2; return 1
}
if [ ! -x "$VENV/bin/python" ]; then
  PY="$(pick_python)"
  "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.jaxscore-stamp"
WANT="$(cat requirements.lock pyproject.toml | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check -r requirements.lock
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
  echo "$WANT" > "$STAMP"
fi
export PATH="$VENV/bin:$PATH"
export MPLBACKEND=Agg
