#!/usr/bin/env bash
# The whole test suite, lint included: set up, ruff, import contracts, pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
export MPLBACKEND=Agg
echo "== ruff check"; .venv/bin/ruff check legmocap tests benchmarks examples
echo "== ruff format --check"; .venv/bin/ruff format --check legmocap tests benchmarks examples
echo "== import contracts"; .venv/bin/lint-imports
echo "== pytest"; .venv/bin/python -m pytest "$@"
