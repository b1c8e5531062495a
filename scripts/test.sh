#!/usr/bin/env bash
# The whole test suite, on a fresh machine: installs granchaos (in .venv) and the peer programs
# the tests compare against (Debian's lammps), then runs pytest.  Extra arguments go to pytest,
# e.g. `scripts/test.sh -m slow` for the long physics runs.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
source scripts/setup.sh
source scripts/peers.sh
exec python -m pytest -q -p no:cacheprovider "$@"
