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
    (pairs, npairs): `pairs` is a new, larger array (2 P + 64 rows, doubled again as often as
    needed) when the buffer was too small.
    """
    npairs = fill_pairs(pos, diam, is_wall, skin, pairs)
    while npairs < 0:
        pairs = np.empty((2 * pairs.shape[0] + 64, 2), dtype=np.int64)
        npairs = fill_pairs(pos, diam, is_wall, skin, pairs)
    return pairs, npairs


@njit(cache=True, inline="always")
def cell_grid(pos, diam, skin, m):
    """The cell list's square cells: (side, x origin, y origin, columns, rows) in reduced units.
    The side is the largest diameter plus the skin, so a pair's disks sit in neighbouring
    cells; sparse configurations get coarser cells (still valid) so the grid stays O(M)."""
    cell = diam.max() + skin
    xmin = pos[:, 0].min()
    ymin = pos[:, 1].min()
    width = pos[:, 0].max() - xmin
    height = pos[:, 1].max() - ymin
    while (width / cell + 1.0) * (height / cell + 1.0) > 4.0 * m + 64.0:
        cell *= 2.0
    return cell, xmin, ymin, int(width / cell) + 1, int(height / cell) + 1


@njit(cache=True)
def fill_pairs(pos, diam, is_wall, skin, pairs):
    """Write the pair list into pairs (P, 2); returns npairs, or -1 when P rows are too few.

    Pairs run by ascending i; for each i by the neighbouring cells in (row, column) order and
    within a cell by descending j.  The buffer is never replaced in here: growing it inside
    the loop (as this function did before) made every candidate test pay reference counting of
    the array, ten times the time of the tests themselves (benchmarks/README.md).
    """
    m = pos.shape[0]
    if m == 0:
        return 0
    cell, xmin, ymin, nx, ny = cell_grid(pos, diam, skin, m)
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
    capacity = pairs.shape[0]
    for i in range(m):
        xi = pos[i, 0]
        yi = pos[i, 1]
        wall_i = is_wall[i]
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
                    if not (wall_i and is_wall[j]):
                        dx = xi - pos[j, 0]
                        dy = yi - pos[j, 1]
                        cut = 0.5 * (diam[i] + diam[j]) + skin
                        if dx * dx + dy * dy < cut * cut:
                            if npairs == capacity:
                                return -1
                            pairs[npairs, 0] = i
                            pairs[npairs, 1] = j
                            npairs += 1
                    j = nxt[j]
    return npairs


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


# The near list: by default the Verlet pairs whose gap is below NEAR_REACH skins
# (0.01 d_s with the default skin); kernels/integrate.py :data:`NEAR_MOVE` sets how far a disk
# may move before it is selected again.
NEAR_REACH = 0.05


@njit(cache=True)
def select_near_pairs(pos, diam, pairs, npairs, reach, near, cd, md):
    """near[:n] = the pairs of pairs[:npairs], in their order, whose gap |r_i - r_j| - (d_i + d_j)/2
    is at most reach (reduced units); returns n.  near (P', 2) int64 with P' >= npairs; cd, md
    (P',) get each selected pair's contact distance (d_i + d_j)/2 and smaller diameter
    min(d_i, d_j), the same numbers as kernels/contact.py :func:`pair_contact_distances`.

    Every pair in contact (gap <= 0) is among them as long as no disk has moved more than
    reach / 2 since this selection, so the pair loops may run over the near list instead of
    the Verlet list: the pairs they skip are out of contact, which adds nothing to any sum, and
    the pairs they keep come in the Verlet list's order, so every force is summed in the same
    order and comes out bitwise the same.
    """
    n = 0
    for k in range(npairs):
        i = pairs[k, 0]
        j = pairs[k, 1]
        dx = pos[i, 0] - pos[j, 0]
        dy = pos[i, 1] - pos[j, 1]
        contact_distance = 0.5 * (diam[i] + diam[j])
        cut = contact_distance + reach
        if dx * dx + dy * dy <= cut * cut:
            near[n, 0] = i
            near[n, 1] = j
            cd[n] = contact_distance
            md[n] = min(diam[i], diam[j])
            n += 1
    return n
