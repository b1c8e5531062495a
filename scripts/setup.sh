#!/usr/bin/env bash
# Create (once) the project's virtual environment in .venv and install granchaos into it.
# Sourced by scripts/test.sh and scripts/reproduce.sh; safe to run again (fast when up to date).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${GRANCHAOS_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
stamp="$VENV/.granchaos-installed"
if [ ! -f "$stamp" ] || [ "$ROOT/pyproject.toml" -nt "$stamp" ]; then
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
    "$VENV/bin/python" -m pip install --quiet -e "$ROOT[${GRANCHAOS_EXTRAS:-test}]"
    touch "$stamp"
fi
export PATH="$VENV/bin:$PATH"
