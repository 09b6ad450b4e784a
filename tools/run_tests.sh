#!/usr/bin/env bash
# The test suite. Each run isolates its ROS graph (own ROS_DOMAIN_ID, localhost-only
# discovery; see test/conftest.py). Extra arguments go to pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/tools/venv.sh"
cd "$ROOT"
exec python -m pytest -q -p no:cacheprovider "$@" test
