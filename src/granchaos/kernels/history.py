"""Per-contact history keyed by the pair, carried across Verlet-list rebuilds; compiled with Numba.

The tangential-spring model (:mod:`granchaos.kernels.frictional`) stores one 2-vector per entry of
the Verlet pair list: the tangential displacement xi (reduced length d_s) of pair (i, j), i < j,
and, when the tangent map runs, its perturbation dxi.  Row k of ``hist`` belongs to ``pairs[k]``.
A rebuild reorders and changes the list; :func:`remap_history` moves each pair's row to the pair's
new index (the key is (i, j), not the index), as LAMMPS's ``fix NEIGH_HISTORY`` does with the
partner tags.  A pair that leaves the list is more than a skin apart, so its history is zero
already (history is erased when a contact opens); a pair that enters the list starts at zero.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def remap_history(old_pairs, old_n, old_hist, new_pairs, new_n, new_hist, n_disks):
    """Copy rows of old_hist (P_old, 2) to new_hist (P_new, 2) by pair key (i, j).

    old_pairs, new_pairs (P, 2) int64 (first old_n / new_n rows used), indices < n_disks.
    new_hist rows of pairs absent from the old list are set to zero.  O(P + M): the old list is
    bucketed by its first disk i (counting sort), each new pair scans the few old pairs of its i.
    """
    start = np.zeros(n_disks + 1, dtype=np.int64)
    for k in range(old_n):
        start[old_pairs[k, 0] + 1] += 1
    for i in range(n_disks):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    order = np.empty(old_n, dtype=np.int64)
    for k in range(old_n):
        i = old_pairs[k, 0]
        order[fill[i]] = k
        fill[i] += 1
    for k in range(new_n):
        i = new_pairs[k, 0]
        j = new_pairs[k, 1]
        new_hist[k, 0] = 0.0
        new_hist[k, 1] = 0.0
        for s in range(start[i], start[i + 1]):
            q = order[s]
            if old_pairs[q, 1] == j:
                new_hist[k, 0] = old_hist[q, 0]
                new_hist[k, 1] = old_hist[q, 1]
                break


@njit(cache=True)
def grown(hist, size):
    """hist itself if it has at least `size` rows, else a zeroed (size, 2) copy of it."""
    if hist.shape[0] >= size:
        return hist
    out = np.zeros((size, 2))
    out[: hist.shape[0]] = hist
    return out
