#!/usr/bin/env bash
# The shipped reference ensemble: pair runs of ensemble seed 0 at Table 1, bins of 0.01 s.
#
#   bash scripts/reference.sh compute FIRST LAST [SIZE]   # chunks of SIZE runs (default 20) in
#                                                         # FIRST..LAST-1, one worker, nice;
#                                                         # an unfinished chunk is resumed
#   bash scripts/reference.sh merge                       # every chunk -> the package file
#   bash scripts/reference.sh report                      # docs/reproduction.md + figures from
#                                                         # the package file and the merged variant
#                                                         # files data/chunks/variants/onset-X-seed0.h5,
#                                                         # README table from it
#   bash scripts/reference.sh variant X CONFIG FIRST LAST [SIZE]   # onset chunks of variant X
#   bash scripts/reference.sh merge-variant X             # its complete chunks -> onset-X-seed0.h5
#
# Chunks live in data/chunks/pair-seed0/ (committed as they finish: each is a valid, resumable
# ensemble file); the merged file is src/granchaos/data/reference/pair-seed0.h5.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
source scripts/setup.sh
CHUNKS=data/chunks/pair-seed0
OUT=src/granchaos/data/reference/pair-seed0.h5
mkdir -p "$CHUNKS"

chunk_name() { printf '%s/pair-seed0-runs%05d-%05d.h5' "$CHUNKS" "$1" "$(($1 + $2 - 1))"; }

chunk_complete() { granchaos ensemble info --check-complete --quiet "$1"; }

case "${1:-}" in
compute)
    first=${2:?FIRST}; last=${3:?LAST}; size=${4:-20}
    for ((i = first; i < last; i += size)); do
        f=$(chunk_name "$i" "$size")
        if [ -f "$f" ] && chunk_complete "$f"; then continue; fi
        resume=(); [ -f "$f" ] && resume=(--resume)
        nice -n 10 granchaos ensemble pair --seed 0 --first "$i" --runs "$size" --bin 0.01 \
            --workers 1 --quiet --out "$f" "${resume[@]}"
    done
    ;;
merge)
    files=()
    for f in "$CHUNKS"/pair-seed0-runs*.h5; do
        if chunk_complete "$f"; then files+=("$f"); else echo "skipping unfinished $f"; fi
    done
    new="${OUT%.h5}.new.h5"
    rm -f "$new"
    if [ "${#files[@]}" -eq 1 ]; then
        cp "${files[0]}" "$new"
    else
        granchaos ensemble merge "${files[@]}" --out "$new"
    fi
    mv "$new" "$OUT"
    ;;
report)
    variants=()
    for f in data/chunks/variants/onset-?-seed0.h5; do   # merged variant ensembles, if any
        [ -f "$f" ] || continue
        v=${f#data/chunks/variants/onset-}; variants+=(--variant "${v%%-*}=$f")
    done
    granchaos study reproduction --out docs/reproduction/ "${variants[@]}"
    python3 scripts/readme_results.py
    ;;
variant)
    x=${2:?X}; config=${3:?CONFIG}; first=${4:?FIRST}; last=${5:?LAST}; size=${6:-10}
    mkdir -p data/chunks/variants
    for ((i = first; i < last; i += size)); do
        f=$(printf 'data/chunks/variants/onset-%s-seed0-runs%05d-%05d.h5' "$x" "$i" "$((i + size - 1))")
        if [ -f "$f" ] && chunk_complete "$f"; then continue; fi
        resume=(); [ -f "$f" ] && resume=(--resume)
        nice -n 10 granchaos ensemble onset --seed 0 --first "$i" --runs "$size" --bin 0.01 \
            --config "$config" --workers 1 --quiet --out "$f" "${resume[@]}"
    done
    ;;
merge-variant)
    x=${2:?X}; files=()
    for f in data/chunks/variants/onset-"$x"-seed0-runs*.h5; do
        if chunk_complete "$f"; then files+=("$f"); else echo "skipping unfinished $f"; fi
    done
    out=data/chunks/variants/onset-$x-seed0.h5
    rm -f "$out.new"
    if [ "${#files[@]}" -eq 1 ]; then cp "${files[0]}" "$out.new"
    else granchaos ensemble merge "${files[@]}" --out "$out.new"; fi
    mv "$out.new" "$out"
    ;;
*)
    echo "usage: bash scripts/reference.sh compute FIRST LAST [SIZE] | merge | report |" \
         "variant X CONFIG FIRST LAST [SIZE] | merge-variant X" >&2
    exit 2
    ;;
esac
