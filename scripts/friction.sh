#!/usr/bin/env bash
# The static-friction pair ensembles of docs/friction.md (issue 12): ensemble seed 0, bins of 0.01 s.
#
#   bash scripts/friction.sh compute MODEL FIRST LAST [SIZE]   # MODEL: spring | spring-rotation;
#                                                              # chunks of SIZE runs (default 20),
#                                                              # one worker, nice; resumes a chunk
#   bash scripts/friction.sh fold MODEL                        # finished chunks folded into
#                                                              # data/chunks/friction/pair-MODEL-seed0.h5
#   bash scripts/friction.sh merge MODEL                       # that file + the chunks (unfinished
#                                                              # ones too) -> data/friction/pair-MODEL-seed0.h5
#   bash scripts/friction.sh report                            # merge both models, then
#                                                              # docs/friction-ensembles.md + figure
#
# The committed data are one folded file per model and the chunks computed since (docs/data.md);
# the merged files of data/friction/ are derived from them (exact), so they are not committed:
# `report` rebuilds them.
#
# The configs are studies/friction/MODEL.toml; the Eq. (1) baseline is the shipped reference ensemble
# (same seed, so run i starts from the same random fill before settling).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
source scripts/setup.sh
CHUNKS=data/chunks/friction
if [ "${1:-}" = report ]; then
    bash "$ROOT/scripts/friction.sh" merge spring
    bash "$ROOT/scripts/friction.sh" merge spring-rotation
    exec granchaos study compare \
        "Eq.1=src/granchaos/data/reference/pair-seed0.h5" \
        "spring=data/friction/pair-spring-seed0.h5" \
        "spring+rotation=data/friction/pair-spring-rotation-seed0.h5" \
        --out docs/friction-ensembles/ --title "Static friction and rotation against Eq. (1)"
fi
model=${2:?MODEL (spring | spring-rotation)}
config=studies/friction/$model.toml
[ -f "$config" ] || { echo "friction.sh: no config $config" >&2; exit 2; }
mkdir -p "$CHUNKS"

chunk_name() { printf '%s/pair-%s-seed0-runs%05d-%05d.h5' "$CHUNKS" "$model" "$1" "$(($1 + $2 - 1))"; }

folded_file=$CHUNKS/pair-$model-seed0.h5
source scripts/chunks.sh

case "${1:-}" in
compute)
    first=${3:?FIRST}; last=${4:?LAST}; size=${5:-20}
    for ((i = first; i < last; i += size)); do
        f=$(chunk_name "$i" "$size")
        if folded "$folded_file" "$i" || { [ -f "$f" ] && chunk_complete "$f"; }; then continue; fi
        resume=(); [ -f "$f" ] && resume=(--resume)
        nice -n 10 granchaos ensemble pair --seed 0 --first "$i" --runs "$size" --bin 0.01 \
            --config "$config" --workers 1 --quiet --out "$f" "${resume[@]}"
    done
    ;;
merge)
    # unfinished chunks are merged too (their runs_done; the file then says "ensemble
    # incomplete: n of m runs done"), so the comparison can use every run computed so far
    files=()
    [ -f "$folded_file" ] && files+=("$folded_file")
    for f in "$CHUNKS"/pair-"$model"-seed0-runs*.h5; do
        [ -f "$f" ] || continue
        chunk_complete "$f" || echo "including unfinished $f"
        files+=("$f")
    done
    mkdir -p data/friction
    out=data/friction/pair-$model-seed0.h5
    rm -f "$out.new"
    if [ "${#files[@]}" -eq 1 ]; then cp "${files[0]}" "$out.new"
    else granchaos ensemble merge "${files[@]}" --out "$out.new"; fi
    mv "$out.new" "$out"
    ;;
fold)
    fold_finished "$folded_file" "$CHUNKS"/pair-"$model"-seed0-runs*.h5
    ;;
*)
    echo "usage: bash scripts/friction.sh compute MODEL FIRST LAST [SIZE] | fold MODEL |" \
         "merge MODEL | report" >&2
    exit 2
    ;;
esac
