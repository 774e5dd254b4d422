#!/usr/bin/env bash
# Set up if needed (scripts/setup.sh), then run the whole test suite on the CPU, offline.
# Extra arguments go to pytest, e.g. scripts/test.sh -k risk -x
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup.sh"
cd "$ROOT"
export DRAKE_ALLOW_NETWORK=none
export MPLBACKEND=Agg
exec "$ROOT/.venv/bin/python" -m pytest "$@"
