"""Random sequential placement of disks without overlap (the initial fill of Section II.2)."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def place_disks(diam, unit_candidates, free_radius):
    """Place disks in order at the first candidate that overlaps neither a placed disk nor the wall.

    diam (N,) reduced diameters; unit_candidates (K, 2) points uniform in the unit disk, consumed
    in order; free_radius: radius of the drum interior (circumradius - d_w/2) around the origin.
    A disk of diameter d is accepted at free_radius_d * point, free_radius_d = free_radius - d/2,
    if it overlaps no placed disk.  Returns (positions (N, 2), number placed).
    """
    n = diam.shape[0]
    pos = np.zeros((n, 2))
    k = 0
    for i in range(n):
        reach = free_radius - 0.5 * diam[i]
        placed = False
        while k < unit_candidates.shape[0] and not placed:
            x = reach * unit_candidates[k, 0]
            y = reach * unit_candidates[k, 1]
            k += 1
            ok = True
            for j in range(i):
                cut = 0.5 * (diam[i] + diam[j])
                dx = x - pos[j, 0]
                dy = y - pos[j, 1]
                if dx * dx + dy * dy < cut * cut:
                    ok = False
                    break
            if ok:
                pos[i, 0] = x
                pos[i, 1] = y
                placed = True
        if not placed:
            return pos, i
    return pos, n
