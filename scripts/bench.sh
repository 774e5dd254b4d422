#!/usr/bin/env bash
# Run benchmark NAME (benchmarks/bench_NAME.py) and write benchmarks/results/NAME.json.
# Usage: scripts/bench.sh NAME [args...]     scripts/bench.sh --list
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [[ $# -lt 1 || "$1" == "--list" ]]; then
  echo "benchmarks:"; for f in "$ROOT"/benchmarks/bench_*.py; do b=$(basename "$f" .py); echo "  ${b#bench_}"; done
  [[ $# -lt 1 ]] && exit 2 || exit 0
fi
NAME="$1"; shift
SCRIPT="$ROOT/benchmarks/bench_${NAME}.py"
[[ -f "$SCRIPT" ]] || { echo "no benchmark named '$NAME' (expected $SCRIPT); try scripts/bench.sh --list" >&2; exit 2; }
"$ROOT/scripts/setup.sh"
cd "$ROOT"
export DRAKE_ALLOW_NETWORK=none
export MPLBACKEND=Agg
mkdir -p benchmarks/results
exec "$ROOT/.venv/bin/python" "$SCRIPT" --out "benchmarks/results/${NAME}.json" "$@"
