#!/usr/bin/env bash
# The test suite (what CI runs). Extra arguments go to pytest.
source "$(dirname "$0")/env.sh"
set +e
python -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then echo "pytest collected no tests: treated as failure" >&2; exit 1; fi
exit "$rc"
