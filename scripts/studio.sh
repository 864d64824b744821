#!/usr/bin/env bash
# The README's studio command: set-up (idempotent), then the studio on the embedded defaults
# (sim world, sim oracle VLM) at http://127.0.0.1:8080. Extra arguments go to `obeyed studio`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup.sh"
cd "$ROOT"
exec .venv/bin/obeyed studio "$@"
