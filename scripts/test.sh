#!/usr/bin/env bash
# The test suite (what CI runs): unit tests and the notebooks (executed by nbmake).
# Extra arguments replace the default paths and go to pytest.
source "$(dirname "$0")/env.sh"
if [ "$#" -eq 0 ]; then set -- tests notebooks; fi
set +e
python -m pytest --nbmake "$@"
rc=$?
set -e
# Exit code 5 means pytest collected nothing: for CI that is a failure, not a pass.
if [ "$rc" -eq 5 ]; then echo "error: pytest collected no tests" >&2; exit 1; fi
exit "$rc"
