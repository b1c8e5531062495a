#!/usr/bin/env bash
# The finite-perturbation study of docs/finite-perturbations.md (issue 26 item 3): two-trajectory
# growth rates beside the tangent lambda on pair runs of the shipped ensemble (seed 0).
#
#   bash scripts/finite.sh compute FIRST LAST [SIZE]   # runs FIRST..LAST-1 in files of SIZE runs
#                                                      # (default 5), one worker, nice; a file
#                                                      # holds every finished run and resumes
#   bash scripts/finite.sh report                      # the tables of all files, read together
#
# The committed data are the files data/finite-perturbations/pair-seed0-runsAAAAA-BBBBB.h5
# (format granchaos-finite-runs/1, each naming its command), one copy of each run: the study
# reads them together (granchaos.formats.finite_runs.read_many), so nothing is folded.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
source scripts/setup.sh
DIR=data/finite-perturbations
EPSILONS=(1e-10 1e-9 1e-8 1e-7 1e-6 1e-5 1e-4 1e-3)
mkdir -p "$DIR"

case "${1:-}" in
compute)
    first=${2:?FIRST}; last=${3:?LAST}; size=${4:-5}
    for ((i = first; i < last; i += size)); do
        f=$(printf '%s/pair-seed0-runs%05d-%05d.h5' "$DIR" "$i" "$((i + size - 1))")
        nice -n 10 granchaos finite --protocol pair --into "$f" --index "$i" --runs "$size" \
            --every 10 100 --bin 0.1 --quiet --epsilon "${EPSILONS[@]}"
    done
    ;;
report)
    exec python3 studies/finite-perturbations/run.py "$DIR"/pair-seed0-runs*.h5
    ;;
*)
    echo "usage: bash scripts/finite.sh compute FIRST LAST [SIZE] | report" >&2
    exit 2
    ;;
esac
