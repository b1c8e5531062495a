#!/usr/bin/env bash
# The main job: a small reproduction of the paper (pair ensemble on a local Dask cluster, then
# Figs. 2-5 and the summary of onset and sign-change times) into results/.  Installs what it
# needs.  Extra arguments go to `granchaos reproduce`, e.g. `--runs 40`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
source scripts/setup.sh
exec granchaos reproduce --out results "$@"
