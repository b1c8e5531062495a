#!/usr/bin/env bash
# The shipped reference ensemble: pair runs of ensemble seed 0 at Table 1, bins of 0.01 s.
#
#   bash scripts/reference.sh compute FIRST LAST [SIZE]   # chunks of SIZE runs (default 20) in
#                                                         # FIRST..LAST-1, one worker, nice;
#                                                         # an unfinished chunk is resumed
#   bash scripts/reference.sh merge                       # fold the finished chunks into the
#                                                         # package file (exact) and delete them
#   bash scripts/reference.sh report                      # docs/reproduction.md + figures from
#                                                         # the package file and the merged variant
#                                                         # files data/chunks/variants/{onset,pair}-X-seed0.h5
#                                                         # (pair-X, when there, instead of onset-X),
#                                                         # README table from it
#   bash scripts/reference.sh variant X CONFIG FIRST LAST [SIZE]   # onset chunks of variant X
#   bash scripts/reference.sh merge-variant X             # fold its finished chunks into
#                                                         # data/chunks/variants/onset-X-seed0.h5
#   bash scripts/reference.sh pair-variant X CONFIG FIRST LAST [SIZE]  # pair (onset + decay)
#                                                         # chunks of variant X (e.g. h)
#   bash scripts/reference.sh merge-pair-variant X        # fold them into
#                                                         # data/chunks/variants/pair-X-seed0.h5
#
# One copy of each datum (docs/data.md): chunks live in data/chunks/pair-seed0/ only until they
# are folded in (committed as they finish: each is a valid, resumable ensemble file); the merged
# file src/granchaos/data/reference/pair-seed0.h5 then holds their runs and names each chunk
# (sha256, runs, command) in its `inputs`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
source scripts/setup.sh
CHUNKS=data/chunks/pair-seed0
OUT=src/granchaos/data/reference/pair-seed0.h5
mkdir -p "$CHUNKS"

chunk_name() { printf '%s/pair-seed0-runs%05d-%05d.h5' "$CHUNKS" "$1" "$(($1 + $2 - 1))"; }

source scripts/chunks.sh

# variant_chunks KIND X CONFIG FIRST LAST [SIZE]: the KIND (onset | pair) ensemble of variant X,
# runs FIRST..LAST-1 in chunks of SIZE (10), skipping folded and finished chunks, resuming the rest.
variant_chunks() {
    local kind=$1 x=${2:?X} config=${3:?CONFIG} first=${4:?FIRST} last=${5:?LAST} size=${6:-10} i f
    mkdir -p data/chunks/variants
    for ((i = first; i < last; i += size)); do
        f=$(printf 'data/chunks/variants/%s-%s-seed0-runs%05d-%05d.h5' "$kind" "$x" "$i" "$((i + size - 1))")
        if folded "data/chunks/variants/$kind-$x-seed0.h5" "$i" ||
            { [ -f "$f" ] && chunk_complete "$f"; }; then continue; fi
        local resume=(); [ -f "$f" ] && resume=(--resume)
        nice -n 10 granchaos ensemble "$kind" --seed 0 --first "$i" --runs "$size" --bin 0.01 \
            --config "$config" --workers 1 --quiet --out "$f" "${resume[@]}"
    done
}

case "${1:-}" in
compute)
    first=${2:?FIRST}; last=${3:?LAST}; size=${4:-20}
    for ((i = first; i < last; i += size)); do
        f=$(chunk_name "$i" "$size")
        if folded "$OUT" "$i" || { [ -f "$f" ] && chunk_complete "$f"; }; then continue; fi
        resume=(); [ -f "$f" ] && resume=(--resume)
        nice -n 10 granchaos ensemble pair --seed 0 --first "$i" --runs "$size" --bin 0.01 \
            --workers 1 --quiet --out "$f" "${resume[@]}"
    done
    ;;
merge)
    fold_finished "$OUT" "$CHUNKS"/pair-seed0-runs*.h5
    ;;
report)
    variants=()
    for f in data/chunks/variants/onset-?-seed0.h5 data/chunks/variants/pair-?-seed0.h5; do
        [ -f "$f" ] || continue                          # merged variant ensembles, if any
        v=${f#data/chunks/variants/*-}; x=${v%%-*}
        # a pair ensemble of X holds its onset records too: it replaces onset-X
        [[ $f == */onset-* && -f data/chunks/variants/pair-$x-seed0.h5 ]] && continue
        variants+=(--variant "$x=$f")
    done
    finite=()                                            # the finite-perturbation study's files
    for f in data/finite-perturbations/pair-seed0-runs*.h5; do [ -f "$f" ] && finite+=("$f"); done
    [ "${#finite[@]}" -gt 0 ] && finite=(--finite "${finite[@]}")
    granchaos study reproduction --out docs/reproduction/ "${variants[@]}" "${finite[@]}"
    python3 scripts/readme_results.py
    ;;
variant)
    variant_chunks onset "${@:2}"
    ;;
merge-variant)
    x=${2:?X}
    fold_finished "data/chunks/variants/onset-$x-seed0.h5" data/chunks/variants/onset-"$x"-seed0-runs*.h5
    ;;
pair-variant)
    variant_chunks pair "${@:2}"
    ;;
merge-pair-variant)
    x=${2:?X}
    fold_finished "data/chunks/variants/pair-$x-seed0.h5" data/chunks/variants/pair-"$x"-seed0-runs*.h5
    ;;
*)
    echo "usage: bash scripts/reference.sh compute FIRST LAST [SIZE] | merge | report |" \
         "variant X CONFIG FIRST LAST [SIZE] | merge-variant X |" \
         "pair-variant X CONFIG FIRST LAST [SIZE] | merge-pair-variant X" >&2
    exit 2
    ;;
esac
