"""The guide: an obstacle-aware distance to the goal on a coarse grid, for the searches'
heuristic (Hybrid A*'s second heuristic, Dolgov et al. 2008, beside its kinematic one).

The searches' own heuristic (the OBVP cost to the goal, search_kernel.obvp) knows the
vehicle's dynamics and no obstacle, so a wall between the vehicle and the goal costs the
search every node in front of it (held-out walls with gaps: 23861 expansions on average,
13 % of them out of budget). The guide is the shortest 26-connected path from each coarse
cell to the goal's through cells whose centre clears the vehicle's body; a node's
heuristic becomes max(OBVP cost, w_time x d / v_max), the time that path takes at the
velocity bound weighed as the OBVP weighs time (search_kernel.heuristic).

The grid samples the ESDF at every ``stride``-th voxel (cells of stride x resolution). A
cell the body does not clear at its centre but next to one it does gets its neighbour's
distance plus the step (nodes beside an obstacle lie in such cells); cells cut off from
the goal stay at inf, and a node there keeps the OBVP alone.

The field is exact and lazy (Reverse Resumable A*, Silver 2005): an A* from the goal
towards the search's start, its heap kept, resumed only until the cell a node asks for
is settled. Cells near the way to the start settle first, so an easy search pays for a
band of the grid rather than all of it (a whole 80 x 80 x 10 field took 8 ms, the
search it guided often less). Pure numba, no clock; the state is a tuple of arrays
(``guide_state``) that the searches of one plan share and advance.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# meta (int64) indices: heap size, the grid's (nx, ny, nz), its padded strides, the start's
# padded cell (i, j, k)
M_HEAP, M_NX, M_NY, M_NZ, M_PY, M_PZ, M_SI, M_SJ, M_SK = range(9)
N_META = 9
SETTLED, NEVER_QUEUED, BESIDE = -2, -1, -3      # pos[] of a cell not in the heap
SQRT2, SQRT3 = math.sqrt(2.0), math.sqrt(3.0)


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
    pos[top] = SETTLED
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


@njit(cache=True, nogil=True, inline="always")
def _to_start(meta, cell, u):
    """The 26-connected distance (m) from padded cell u to the start's with no obstacle
    (diagonal steps first): the A*'s heuristic, consistent, and exact in free space, so the
    A* settles little beyond the shortest way (the straight line, up to 8 % shorter, let
    it settle a third of the grid)."""
    pz, pyz = meta[M_PZ], meta[M_PY] * meta[M_PZ]
    a = abs(u // pyz - meta[M_SI])
    b = abs((u // pz) % meta[M_PY] - meta[M_SJ])
    c = abs(u % pz - meta[M_SK])
    if a < b:
        a, b = b, a
    if b < c:
        b, c = c, b
    if a < b:
        a, b = b, a
    return cell * ((a - b) + SQRT2 * (b - c) + SQRT3 * c)


@njit(cache=True, nogil=True)
def guide_state(esdf, mp, stride, radius_m, goal, start):
    """A guide field for goal (3,), nothing settled yet but the goal queued; its A* aims
    at start (3,). esdf (X, Y, Z), mp as in search_kernel. The grid is padded by one
    blocked cell on every side, so a neighbour is an index offset, never out of bounds.

    Returns (dist, pos, HK, HC, free, meta, offsets, steps, gmp): per padded cell its
    distance (m, inf until reached), heap slot (or SETTLED / NEVER_QUEUED / BESIDE),
    whether its centre clears radius_m; the heap's keys and cells; meta (see M_*); the 26
    neighbours' index offsets and step lengths (m); gmp = [ox, oy, oz, cell]."""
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
    meta = np.zeros(N_META, np.int64)
    meta[M_NX], meta[M_NY], meta[M_NZ], meta[M_PY], meta[M_PZ] = nx, ny, nz, py, pz
    meta[M_SI] = min(max(int((start[0] - mp[0]) / cell), 0), nx - 1) + 1
    meta[M_SJ] = min(max(int((start[1] - mp[1]) / cell), 0), ny - 1) + 1
    meta[M_SK] = min(max(int((start[2] - mp[2]) / cell), 0), nz - 1) + 1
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
    pos = np.full(n_cells, NEVER_QUEUED, np.int64)
    HK, HC = np.empty(n_cells), np.empty(n_cells, np.int64)
    dist[g] = 0.0
    _sift_up(HK, HC, pos, 0, _to_start(meta, cell, g), g)
    meta[M_HEAP] = 1
    return dist, pos, HK, HC, free, meta, offsets, steps, np.array([mp[0], mp[1], mp[2], cell])


def unread_state() -> tuple:
    """A state typed as guide_state's (one cell, nothing queued) for the searches that
    never read the guide (P_GUIDE 0): plain numpy, so importing the searches does not
    load the compiled guide."""
    return (np.full(1, np.inf), np.full(1, NEVER_QUEUED, np.int64), np.empty(1),
            np.empty(1, np.int64), np.zeros(1, np.bool_), np.zeros(N_META, np.int64),
            np.zeros(26, np.int64), np.zeros(26), np.array([0.0, 0.0, 0.0, 1.0]))


@njit(cache=True, nogil=True)
def settle(gs, u):
    """Resume the A* until padded cell u is settled (or every reachable cell is): its
    distance is then exact, the heuristic being consistent."""
    dist, pos, HK, HC, free, meta, offsets, steps, gmp = gs
    n = meta[M_HEAP]
    while n > 0 and pos[u] != SETTLED:
        c, n = _pop(HK, HC, pos, n)
        dc = dist[c]
        for m in range(26):
            v = c + offsets[m]
            if not free[v] or pos[v] == SETTLED:
                continue
            d = dc + steps[m]
            if d < dist[v]:
                if pos[v] == NEVER_QUEUED:
                    key = d + _to_start(meta, gmp[3], v)
                    pos[v] = n
                    n += 1
                else:                               # the same h: the key falls as d does
                    key = HK[pos[v]] - (dist[v] - d)
                dist[v] = d
                _sift_up(HK, HC, pos, pos[v], key, v)
    meta[M_HEAP] = n


@njit(cache=True, nogil=True)
def _beside(gs, u):
    """A blocked cell's distance: its reachable neighbours' least distance plus the step,
    kept in dist[u] once known."""
    dist, pos, free, offsets, steps = gs[0], gs[1], gs[4], gs[6], gs[7]
    best = np.inf
    for m in range(26):
        v = u + offsets[m]
        if free[v]:
            if pos[v] != SETTLED:
                settle(gs, v)
            if dist[v] + steps[m] < best:
                best = dist[v] + steps[m]
    dist[u] = best
    pos[u] = BESIDE
    return best


@njit(cache=True, nogil=True, inline="always")
def _padded(meta, i, j, k):
    """The padded index of grid cell (i, j, k); -1 outside the grid."""
    if i < 0 or j < 0 or k < 0 or i >= meta[M_NX] or j >= meta[M_NY] or k >= meta[M_NZ]:
        return -1
    return ((i + 1) * meta[M_PY] + j + 1) * meta[M_PZ] + k + 1


@njit(cache=True, nogil=True, inline="always")
def _padded_at(meta, gmp, x, y, z):
    """The padded index of the cell holding (x, y, z); -1 outside the grid."""
    return _padded(meta, int(math.floor((x - gmp[0]) / gmp[3])),
                   int(math.floor((y - gmp[1]) / gmp[3])),
                   int(math.floor((z - gmp[2]) / gmp[3])))


@njit(cache=True, nogil=True, inline="always")
def _distance(gs, u):
    """The distance (m) of padded cell u (-1: outside, inf), settled on demand; inf where
    it is cut off from the goal."""
    dist, pos, free = gs[0], gs[1], gs[4]
    if u < 0:
        return np.inf
    if pos[u] == SETTLED or pos[u] == BESIDE:
        return dist[u]
    if free[u]:
        settle(gs, u)
        return dist[u]
    return _beside(gs, u)


@njit(cache=True, nogil=True, inline="always")
def cell_distance(gs, i, j, k):
    """The distance (m) of grid cell (i, j, k), settled on demand; inf outside the grid
    or cut off from the goal."""
    return _distance(gs, _padded(gs[5], i, j, k))


@njit(cache=True, nogil=True, inline="always")
def guide_distance(gs, x, y, z):
    """The field's distance (m) at (x, y, z): its cell's; inf outside the grid."""
    return _distance(gs, _padded_at(gs[5], gs[8], x, y, z))


@njit(cache=True, nogil=True, inline="always")
def guide_lower(gs, x, y, z):
    """A lower bound (m) of guide_distance at (x, y, z) that settles nothing: the distance
    where its cell is settled or known; else, the A*'s keys being d + h with h
    consistent, the heap's least key less the cell's h (for a blocked cell, also its
    settled neighbours' distances plus the step)."""
    dist, pos, HK, HC, free, meta, offsets, steps, gmp = gs
    u = _padded_at(meta, gmp, x, y, z)
    if u < 0:
        return np.inf
    if pos[u] == SETTLED or pos[u] == BESIDE:
        return dist[u]
    lower = HK[0] - _to_start(meta, gmp[3], u) if meta[M_HEAP] > 0 else np.inf
    if not free[u]:
        for m in range(26):
            v = u + offsets[m]
            if pos[v] == SETTLED and dist[v] + steps[m] < lower:
                lower = dist[v] + steps[m]
    return max(lower, 0.0)


@njit(cache=True, nogil=True)
def distance_field(esdf, mp, stride, radius_m, goal):
    """The whole field at once, (nx, ny, nz) distances (m) and its grid [ox, oy, oz, cell]:
    for plots and tests (the searches settle theirs on demand)."""
    gs = guide_state(esdf, mp, stride, radius_m, goal, goal)
    meta = gs[5]
    out = np.empty((meta[M_NX], meta[M_NY], meta[M_NZ]))
    for i in range(meta[M_NX]):
        for j in range(meta[M_NY]):
            for k in range(meta[M_NZ]):
                out[i, j, k] = cell_distance(gs, i, j, k)
    return out, gs[8].copy()
