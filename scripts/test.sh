#!/usr/bin/env bash
# The README's test command: set-up (idempotent), lint, type check, then the whole suite (sim, core, app, browser).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
echo "[test] ruff check"
.venv/bin/ruff check obeyed_core app tests scripts
echo "[test] mypy (obeyed_core, app; config in pyproject.toml)"
.venv/bin/mypy
echo "[test] pytest"
exec .venv/bin/pytest --timeout=900 -p no:cacheprovider --durations=25 "$@"
