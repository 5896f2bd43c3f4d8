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
def _sift_up(HK, HC, pos, k, key, c):
    """Place cell c with key at heap slot k or above; pos (cells,) follows every cell's
    slot."""
    while k > 0:
        p = (k - 1) // 2
        if HK[p] <= key:
            break
        HK[k], HC[k] = HK[p], HC[p]
        pos[HC[k]] = k
        k = p
    HK[k], HC[k] = key, c
    pos[c] = k


@njit(cache=True, nogil=True)
def _pop(HK, HC, pos, n):
    """The cell of least key; the heap's new size."""
    top = HC[0]
    pos[top] = -2                                    # settled
    n -= 1
    if n == 0:
        return top, 0
    key, c = HK[n], HC[n]
    k = 0
    while True:
        a = 2 * k + 1
        if a >= n:
            break
        if a + 1 < n and HK[a + 1] < HK[a]:
            a += 1
        if HK[a] >= key:
            break
        HK[k], HC[k] = HK[a], HC[a]
        pos[HC[k]] = k
        k = a
    HK[k], HC[k] = key, c
    pos[c] = k
    return top, n


@njit(cache=True, nogil=True)
def distance_field(esdf, mp, stride, radius_m, goal):
    """Distance (m) from each coarse cell to the goal's (nx, ny, nz), cells of stride
    voxels; the field's own map parameters [ox, oy, oz, cell]. esdf (X, Y, Z), mp as in
    search_kernel, goal (3,).

    Dijkstra over a grid padded by one blocked cell on every side (so a neighbour is an
    index offset, never out of bounds), with an indexed heap: each cell is in it at most
    once and its key decreases in place."""
    X, Y, Z = esdf.shape
    nx, ny, nz = (X + stride - 1) // stride, (Y + stride - 1) // stride, \
        (Z + stride - 1) // stride
    cell = mp[3] * stride
    py, pz = ny + 2, nz + 2                          # the padded grid's strides
    n_cells = (nx + 2) * py * pz
    free = np.zeros(n_cells, np.bool_)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                a = min(i * stride + stride // 2, X - 1)
                b = min(j * stride + stride // 2, Y - 1)
                c = min(k * stride + stride // 2, Z - 1)
                free[((i + 1) * py + j + 1) * pz + k + 1] = esdf[a, b, c] - mp[4] >= radius_m
    gi = min(max(int((goal[0] - mp[0]) / cell), 0), nx - 1)
    gj = min(max(int((goal[1] - mp[1]) / cell), 0), ny - 1)
    gk = min(max(int((goal[2] - mp[2]) / cell), 0), nz - 1)
    g = ((gi + 1) * py + gj + 1) * pz + gk + 1
    free[g] = True
    offsets = np.empty(26, np.int64)
    steps = np.empty(26)
    m = 0
    for a in range(-1, 2):
        for b in range(-1, 2):
            for c in range(-1, 2):
                if a != 0 or b != 0 or c != 0:
                    offsets[m] = (a * py + b) * pz + c
                    steps[m] = cell * math.sqrt(a * a + b * b + c * c)
                    m += 1
    dist = np.full(n_cells, np.inf)
    pos = np.full(n_cells, -1, np.int64)             # -1 never queued, -2 settled
    HK, HC = np.empty(n_cells), np.empty(n_cells, np.int64)     # the heap's keys, cells
    dist[g] = 0.0
    _sift_up(HK, HC, pos, 0, 0.0, g)
    n = 1
    while n > 0:
        u, n = _pop(HK, HC, pos, n)
        du = dist[u]
        for m in range(26):
            v = u + offsets[m]
            if not free[v] or pos[v] == -2:
                continue
            d = du + steps[m]
            if d < dist[v]:
                dist[v] = d
                if pos[v] == -1:
                    pos[v] = n
                    n += 1
                _sift_up(HK, HC, pos, pos[v], d, v)
    # a blocked cell beside a reached one: its neighbour's distance plus the step
    out = np.empty((nx, ny, nz))
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                u = ((i + 1) * py + j + 1) * pz + k + 1
                if free[u]:
                    out[i, j, k] = dist[u]
                    continue
                best = np.inf
                for m in range(26):
                    v = u + offsets[m]
                    if free[v] and dist[v] + steps[m] < best:
                        best = dist[v] + steps[m]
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
