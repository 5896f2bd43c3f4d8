"""The guide: an obstacle-aware distance to the goal on a coarse grid, for the searches'
heuristic (Hybrid A*'s second heuristic, Dolgov et al. 2008, beside its kinematic one).

The searches' own heuristic (the OBVP cost to the goal, search_kernel.obvp) knows the
vehicle's dynamics and no obstacle, so a wall between the vehicle and the goal costs the
search every node in front of it (held-out walls with gaps: 23861 expansions on average,
13 % of them out of budget). The guide is the shortest 26-connected path from each coarse
cell to the goal's through cells whose centre clears the vehicle's body; a node's
heuristic becomes max(OBVP cost, w_time x d / v_max), the time that path takes at the
velocity bound weighed as the OBVP weighs time (search_kernel.open_successors).

The grid samples the ESDF at every ``stride``-th voxel (cells of stride x resolution). A
cell the body does not clear at its centre but next to one it does gets its neighbour's
distance plus the step (nodes beside an obstacle lie in such cells); cells cut off from
the goal stay at inf, and a node there keeps the OBVP alone. Pure numba, no clock.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _heap_push(HF, HI, n, f, i):
    k = n
    while k > 0:
        p = (k - 1) // 2
        if HF[p] <= f:
            break
        HF[k], HI[k] = HF[p], HI[p]
        k = p
    HF[k], HI[k] = f, i
    return n + 1


@njit(cache=True, nogil=True)
def _grown(HF, HI):
    """The heap's arrays at twice the size, their entries kept."""
    F, I = np.empty(2 * HF.shape[0]), np.empty(2 * HI.shape[0], np.int64)
    F[:HF.shape[0]], I[:HI.shape[0]] = HF, HI
    return F, I


@njit(cache=True, nogil=True)
def _heap_pop(HF, HI, n):
    f, i = HF[0], HI[0]
    n -= 1
    lf, li = HF[n], HI[n]
    k = 0
    while True:
        c = 2 * k + 1
        if c >= n:
            break
        if c + 1 < n and HF[c + 1] < HF[c]:
            c += 1
        if HF[c] >= lf:
            break
        HF[k], HI[k] = HF[c], HI[c]
        k = c
    HF[k], HI[k] = lf, li
    return f, i, n


@njit(cache=True, nogil=True)
def distance_field(esdf, mp, stride, radius_m, goal):
    """Distance (m) from each coarse cell to the goal's (nx, ny, nz), cells of stride
    voxels; the field's own map parameters [ox, oy, oz, cell]. esdf (X, Y, Z), mp as in
    search_kernel, goal (3,)."""
    X, Y, Z = esdf.shape
    nx, ny, nz = (X + stride - 1) // stride, (Y + stride - 1) // stride, \
        (Z + stride - 1) // stride
    cell = mp[3] * stride
    free = np.zeros((nx, ny, nz), np.bool_)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                a = min(i * stride + stride // 2, X - 1)
                b = min(j * stride + stride // 2, Y - 1)
                c = min(k * stride + stride // 2, Z - 1)
                free[i, j, k] = esdf[a, b, c] - mp[4] >= radius_m
    gi = min(max(int((goal[0] - mp[0]) / cell), 0), nx - 1)
    gj = min(max(int((goal[1] - mp[1]) / cell), 0), ny - 1)
    gk = min(max(int((goal[2] - mp[2]) / cell), 0), nz - 1)
    free[gi, gj, gk] = True
    dist = np.full((nx, ny, nz), np.inf)
    # a cell is pushed once per improvement of its distance, a few times at most: the
    # heap starts at 4 entries a cell and doubles when full (26 a cell, the bound, took
    # 3.3 GB for the 0.1 m cells of a 40 x 40 x 5 m map)
    HF = np.empty(4 * nx * ny * nz + 1)
    HI = np.empty(HF.shape[0], np.int64)
    dist[gi, gj, gk] = 0.0
    n = _heap_push(HF, HI, 0, 0.0, (gi * ny + gj) * nz + gk)
    while n > 0:
        f, idx, n = _heap_pop(HF, HI, n)
        i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
        if f > dist[i, j, k]:
            continue                                        # a stale entry
        for a in range(-1, 2):
            for b in range(-1, 2):
                for c in range(-1, 2):
                    u, v, w = i + a, j + b, k + c
                    if (a == 0 and b == 0 and c == 0) or u < 0 or v < 0 or w < 0 or \
                            u >= nx or v >= ny or w >= nz or not free[u, v, w]:
                        continue
                    d = f + cell * math.sqrt(a * a + b * b + c * c)
                    if d < dist[u, v, w]:
                        dist[u, v, w] = d
                        if n == HF.shape[0]:
                            HF, HI = _grown(HF, HI)
                        n = _heap_push(HF, HI, n, d, (u * ny + v) * nz + w)
    # a blocked cell beside a reached one: its neighbour's distance plus the step
    out = dist.copy()
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if free[i, j, k]:
                    continue
                best = np.inf
                for a in range(-1, 2):
                    for b in range(-1, 2):
                        for c in range(-1, 2):
                            u, v, w = i + a, j + b, k + c
                            if u < 0 or v < 0 or w < 0 or u >= nx or v >= ny or w >= nz \
                                    or not free[u, v, w]:
                                continue
                            d = dist[u, v, w] + cell * math.sqrt(a * a + b * b + c * c)
                            if d < best:
                                best = d
                out[i, j, k] = best
    return out, np.array([mp[0], mp[1], mp[2], cell])


@njit(cache=True, nogil=True, inline="always")
def guide_distance(field, gmp, x, y, z):
    """The field's distance (m) at (x, y, z): its cell's; inf outside the grid."""
    i = int(math.floor((x - gmp[0]) / gmp[3]))
    j = int(math.floor((y - gmp[1]) / gmp[3]))
    k = int(math.floor((z - gmp[2]) / gmp[3]))
    if i < 0 or j < 0 or k < 0 or i >= field.shape[0] or j >= field.shape[1] or \
            k >= field.shape[2]:
        return np.inf
    return field[i, j, k]
