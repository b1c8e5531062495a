# Shell helpers of the chunked ensembles (sourced by scripts/reference.sh and scripts/friction.sh):
# a chunk is a valid, resumable ensemble file of runs FIRST..LAST; finished chunks are folded into
# their ensemble's one file (docs/data.md) and deleted.

chunk_complete() { granchaos ensemble info --check-complete --quiet "$1"; }

# folded TARGET FIRST: true if TARGET exists and already holds run FIRST (a chunk folded in).
folded() {
    [ -f "$1" ] && python3 -c 'import sys, h5py, numpy as np
with h5py.File(sys.argv[1], "r") as f:
    sys.exit(0 if int(sys.argv[2]) in np.atleast_1d(f.attrs["runs_done"]) else 1)' "$1" "$2"
}

# fold_finished TARGET CHUNK...: the finished chunks folded into TARGET (made from them if it does
# not exist yet), then deleted; unfinished chunks stay to be resumed.
fold_finished() {
    local target=$1; shift
    local files=()
    for f in "$@"; do
        [ -f "$f" ] || continue
        if chunk_complete "$f"; then files+=("$f"); else echo "skipping unfinished $f"; fi
    done
    [ "${#files[@]}" -gt 0 ] || { echo "nothing to fold into $target"; return 0; }
    if [ -f "$target" ]; then
        granchaos ensemble merge "${files[@]}" --into "$target"
    elif [ "${#files[@]}" -eq 1 ]; then
        cp "${files[0]}" "$target" && rm "${files[0]}"
    else
        granchaos ensemble merge "${files[@]}" --out "$target" && rm "${files[@]}"
    fi
}

