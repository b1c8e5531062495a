"""Verlet pair lists built from a cell list (Allen & Tildesley), compiled with Numba.

A pair (i, j), i < j, enters the list when |r_i - r_j| < (d_i + d_j)/2 + skin; pairs of two wall
disks never do.  The list stays valid until some disk has moved more than skin/2 since the build
(then two disks can have approached by at most one skin).  Lengths are in reduced units.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def build_pairs(pos, diam, is_wall, skin, pairs):
    """Fill the pair list; grow it (never truncate) when it would overflow.

    pos (M, 2), diam (M,), is_wall (M,) uint8, pairs (P, 2) int64 buffer.  Returns
    (pairs, npairs): `pairs` is a new, larger array when the buffer was too small.
    """
    m = pos.shape[0]
    if m == 0:
        return pairs, 0
    dmax = diam.max()
    cell = dmax + skin
    xmin = pos[:, 0].min()
    ymin = pos[:, 1].min()
    width = pos[:, 0].max() - xmin
    height = pos[:, 1].max() - ymin
    # Sparse configurations get coarser cells (still valid) so the grid stays O(M).
    while (width / cell + 1.0) * (height / cell + 1.0) > 4.0 * m + 64.0:
        cell *= 2.0
    nx = int(width / cell) + 1
    ny = int(height / cell) + 1
    head = np.full(nx * ny, -1, dtype=np.int64)
    nxt = np.empty(m, dtype=np.int64)
    cx = np.empty(m, dtype=np.int64)
    cy = np.empty(m, dtype=np.int64)
    for i in range(m):
        cx[i] = min(int((pos[i, 0] - xmin) / cell), nx - 1)
        cy[i] = min(int((pos[i, 1] - ymin) / cell), ny - 1)
        c = cy[i] * nx + cx[i]
        nxt[i] = head[c]
        head[c] = i
    npairs = 0
    for i in range(m):
        for oy in range(-1, 2):
            gy = cy[i] + oy
            if gy < 0 or gy >= ny:
                continue
            for ox in range(-1, 2):
                gx = cx[i] + ox
                if gx < 0 or gx >= nx:
                    continue
                j = head[gy * nx + gx]
                # A cell's chain runs in descending index order (disks are pushed onto its head
                # in ascending order), so its pairs j > i are a prefix: stop at the first j <= i.
                while j > i:
                    if not (is_wall[i] and is_wall[j]):
                        dx = pos[i, 0] - pos[j, 0]
                        dy = pos[i, 1] - pos[j, 1]
                        cut = 0.5 * (diam[i] + diam[j]) + skin
                        if dx * dx + dy * dy < cut * cut:
                            if npairs == pairs.shape[0]:
                                bigger = np.empty((2 * pairs.shape[0] + 64, 2), dtype=np.int64)
                                bigger[:npairs] = pairs[:npairs]
                                pairs = bigger
                            pairs[npairs, 0] = i
                            pairs[npairs, 1] = j
                            npairs += 1
                    j = nxt[j]
    return pairs, npairs


@njit(cache=True)
def needs_rebuild(pos, pos_at_build, skin):
    """True when any disk moved more than skin/2 since the list was built."""
    limit = 0.25 * skin * skin
    for i in range(pos.shape[0]):
        dx = pos[i, 0] - pos_at_build[i, 0]
        dy = pos[i, 1] - pos_at_build[i, 1]
        if dx * dx + dy * dy > limit:
            return True
    return False
