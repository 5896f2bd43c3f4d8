"""Compiled core of both route searches (numba, cached on disk): Algorithm 1 and the two
expansions, Kino-RS's input grid and Kino-JSS's jumps (Algorithms 2 and 3).

The Python side (search.py) validates the problem, allocates the node store, draws the
noise, keeps the wall-clock budget (the kernel runs ``chunk`` expansions per call and
returns RUNNING) and rebuilds the route. Everything here is plain loops over float64
arrays; the map is its ESDF with ``mp = [ox, oy, oz, res, err]`` (see VoxelMap).

State arrays (mutated in place), N nodes:
  P, V (N, 3) f8 · G (N,) f8 · PAR (N,) i8 · A0, AN (N,) i8 index/count into the piece
  accelerations ACC (NA, 3) · B0, BN (N,) i8 index/count into forced neighbours NBP (NB, 3)
  heap: HF (H,) f8 keys, HN (H,) i8 nodes, HS (H,) i8 insertion order (FIFO tie-break)
  cnt (12,) i8: see the C_* indices · closed, open_index: typed dicts key -> node
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from kinojgm_onboard.planning.guide import guide_distance, guide_lower

RUNNING, REACHED, NO_PATH, BUDGET, MEMORY = 0, 1, 2, 3, 4
KIND_RS, KIND_JSS = 0, 1

# cnt indices
C_NODES, C_ACC, C_NB, C_HEAP, C_EXP, C_INS, C_JUMP, C_SEQ, C_BEST, C_GOALNODE = range(10)

# prm indices (float parameters)
(P_VMAX, P_AMAX, P_TAU, P_INIT_TAU, P_WTIME, P_LAMBDA, P_KEYRES, P_STEP, P_SHOT_R,
 P_GOAL_TOL, P_CLEAR, P_AROUND, P_JSS_AMAX, P_JUMP_STEPS, P_LAYERS, P_MAX_EXP,
 P_FEA_AMAX, P_AXIS_GOAL, P_WHEU, P_LOOKAHEAD, P_COST_EF, P_INNER_STEPS,
 P_CUBOID_HEADING, P_SPEED, P_LEVEL, P_EF_IN_MOTIONS, P_THRUST_AMAX, P_HEU_VMAX,
 P_GUIDE) = range(29)
N_PRM = 29

TIE_BREAKER = 1.0 + 1e-4
MAX_SUCC = 160  # successors of one expansion at most (125 inputs; 9 layers + 2 + 26 jumps)
# the one-shot's durations, as multiples of the OBVP's optimal time: fine enough that a
# stop from speed finds a duration near the shortest its acceleration limit allows
SHOT_STRETCH = np.array([1.0, 1.1, 1.2, 1.32, 1.45, 1.6, 1.76, 1.94, 2.13, 2.35, 2.6])


@njit(cache=True, nogil=True, inline="always")
def clearance(esdf, mp, x, y, z):
    """Lower bound on the distance from (x, y, z) to an obstacle; -inf outside the map."""
    i = int(math.floor((x - mp[0]) / mp[3]))
    j = int(math.floor((y - mp[1]) / mp[3]))
    k = int(math.floor((z - mp[2]) / mp[3]))
    if i < 0 or j < 0 or k < 0 or i >= esdf.shape[0] or j >= esdf.shape[1] or \
            k >= esdf.shape[2]:
        return -np.inf
    return esdf[i, j, k] - mp[4]


@njit(cache=True, nogil=True, inline="always")
def speed_scale(bound, v0x, v0y, v0z, v1x, v1y, v1z):
    """For a piece from velocity v0 to v1 that ends above the speed bound (P_SPEED) and
    faster than it began: the factor (< 1) on v1 that ends it at the bound (or at its
    start speed, if that was faster: a route already too fast may slow down to it, not
    speed up). 1.0 otherwise. The speed along a constant-acceleration piece is convex in
    time, so its ends bound it. (Scalars, as glide_acc's: an inlined helper's array
    arguments cost a reference count each, per jump step.)"""
    s1 = math.sqrt(v1x ** 2 + v1y ** 2 + v1z ** 2)
    if s1 <= bound + 1e-9:
        return 1.0
    s0 = math.sqrt(v0x ** 2 + v0y ** 2 + v0z ** 2)
    if s1 <= s0 + 1e-9:
        return 1.0
    return max(bound, s0) / s1


@njit(cache=True, nogil=True)
def edge_clear(esdf, mp, p, v, a, tau, clear_m, step_m):
    """An edge keeps clear_m: sphere tracing along it, samples at most step_m apart.

    The end is looked at first. The trace looks there last anyway, so the answer is the
    same, but an edge that ends in an obstacle is refused at one look instead of after the
    trace has crept up to the obstacle in steps of step_m (docs/benchmarks/routes.md, for
    the effect)."""
    vb = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) + \
        math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2) * tau
    vb = max(vb, 1e-6)
    # the end first: where an edge ends in an obstacle, one look refuses it
    if clearance(esdf, mp, p[0] + v[0] * tau + 0.5 * a[0] * tau * tau,
                 p[1] + v[1] * tau + 0.5 * a[1] * tau * tau,
                 p[2] + v[2] * tau + 0.5 * a[2] * tau * tau) < clear_m:
        return False
    t = 0.0
    while True:
        t = min(t, tau)
        c = clearance(esdf, mp, p[0] + v[0] * t + 0.5 * a[0] * t * t,
                      p[1] + v[1] * t + 0.5 * a[1] * t * t,
                      p[2] + v[2] * t + 0.5 * a[2] * t * t)
        if c < clear_m:
            return False
        if t >= tau:
            return True
        # free for (c - clear_m) / vb more seconds; where it is tighter than step_m, go on
        # in steps of step_m (the spacing of a dense check)
        t += max(c - clear_m, step_m) / vb


@njit(cache=True, nogil=True, inline="always")
def _largest_cubic_root(a, b, c):
    """The largest real root of m^3 + a m^2 + b m + c (Cardano / the trigonometric form),
    polished by two Newton steps."""
    P = b - a * a / 3.0
    Q = 2.0 * a * a * a / 27.0 - a * b / 3.0 + c
    disc = 0.25 * Q * Q + P * P * P / 27.0
    if disc >= 0.0:
        sq = math.sqrt(disc)
        u, w = -0.5 * Q + sq, -0.5 * Q - sq
        y = math.copysign(abs(u) ** (1.0 / 3.0), u) + math.copysign(abs(w) ** (1.0 / 3.0), w)
    else:                                       # three real roots: the largest
        rho = math.sqrt(-P / 3.0)
        arg = max(-1.0, min(1.0, -0.5 * Q / (rho * rho * rho)))
        y = 2.0 * rho * math.cos(math.acos(arg) / 3.0)
    m = y - a / 3.0
    for _ in range(2):
        f = ((m + a) * m + b) * m + c
        df = (3.0 * m + 2.0 * a) * m + b
        if df != 0.0:
            m -= f / df
    return m


@njit(cache=True, nogil=True)
def depressed_quartic_roots(p, q, r, out):
    """Real roots of T^4 + p T^2 + q T + r into out (4,), by Ferrari's method; returns how
    many. (It replaces np.linalg.eigvals on the companion matrix, a LAPACK call for every
    heuristic; docs/benchmarks/routes.md, for the effect.)"""
    n = 0
    m = _largest_cubic_root(p, 0.25 * p * p - r, -0.125 * q * q)
    if m <= 1e-12 * (1.0 + abs(p) + abs(r)):    # q ~ 0: T^4 + p T^2 + r, in u = T^2
        d = p * p - 4.0 * r
        if d < 0.0:
            return 0
        for u in (0.5 * (-p + math.sqrt(d)), 0.5 * (-p - math.sqrt(d))):
            if u >= 0.0:
                out[n] = math.sqrt(u)
                out[n + 1] = -math.sqrt(u)
                n += 2
        return n
    s = math.sqrt(2.0 * m)
    for sign in (1.0, -1.0):                    # T^2 -+ s T + (p / 2 + m +- q / (2 s))
        b = -sign * s
        c0 = 0.5 * p + m + sign * q / (2.0 * s)
        d = b * b - 4.0 * c0
        if d >= 0.0:
            sq = math.sqrt(d)
            out[n] = 0.5 * (-b + sq)
            out[n + 1] = 0.5 * (-b - sq)
            n += 2
    return n


@njit(cache=True, nogil=True)
def obvp(dpx, dpy, dpz, v0x, v0y, v0z, w_time, v_max):
    """Closed-form OBVP heuristic to (goal, v = 0): (cost, optimal time). See kinodynamic.py.

    J(T) = -c1 / (3 T^3) - c2 / (2 T^2) - c3 / T + w T is least where T >= t_bar (the
    velocity limit's bound) at t_bar or at a root of J'(T) T^4 / w, a depressed quartic."""
    c1 = -36.0 * (dpx * dpx + dpy * dpy + dpz * dpz)
    c2 = 24.0 * (v0x * dpx + v0y * dpy + v0z * dpz)
    c3 = -4.0 * (v0x * v0x + v0y * v0y + v0z * v0z)
    t_bar = max(max(abs(dpx), abs(dpy), abs(dpz)) / v_max, 1e-3)
    best_t = t_bar
    best = -c1 / (3 * t_bar ** 3) - c2 / (2 * t_bar ** 2) - c3 / t_bar + w_time * t_bar
    if w_time > 0:
        roots = np.empty(4)
        n = depressed_quartic_roots(c3 / w_time, c2 / w_time, c1 / w_time, roots)
        for i in range(n):
            t = roots[i]
            if t >= t_bar:
                c = -c1 / (3 * t ** 3) - c2 / (2 * t ** 2) - c3 / t + w_time * t
                if c < best:
                    best, best_t = c, t
    return TIE_BREAKER * best, best_t


@njit(cache=True, nogil=True)
def shot(esdf, mp, prm, p0, v0, goal, e_f, t_star, coef_out):
    """One-shot cubic to (goal, 0) within the limits and clearance; returns T or -1."""
    for s in range(SHOT_STRETCH.shape[0]):
        T = max(t_star * SHOT_STRETCH[s], 1e-2)
        ok = True
        for d in range(3):
            dp = goal[d] - p0[d] - v0[d] * T
            dv = -v0[d]
            coef_out[3, d] = (-12.0 / T ** 3 * dp + 6.0 / T ** 2 * dv) / 6.0
            coef_out[2, d] = 0.5 * (6.0 / T ** 2 * dp - 2.0 / T * dv)
            coef_out[1, d] = v0[d]
            coef_out[0, d] = p0[d]
            # the acceleration is linear in t: over the limit at an end, over it somewhere.
            # The route's own acceleration keeps the kinematic limit; with the disturbance
            # in the motions (disturbance: paper) the thrust's part a - E_f keeps the
            # thrust's (inf otherwise)
            a_start, a_end = 2 * coef_out[2, d], 2 * coef_out[2, d] + 6 * coef_out[3, d] * T
            if max(abs(a_start), abs(a_end)) > prm[P_FEA_AMAX] + 1e-9:
                ok = False
            if prm[P_EF_IN_MOTIONS] > 0.5 and \
                    max(abs(a_start - e_f[d]), abs(a_end - e_f[d])) > prm[P_THRUST_AMAX] + 1e-9:
                ok = False
        if not ok:
            continue
        speed = 0.0
        for d in range(3):
            speed = max(speed, abs(coef_out[1, d]) + 2 * abs(coef_out[2, d]) * T +
                        3 * abs(coef_out[3, d]) * T * T)
        k = int(math.ceil(max(speed * T, 1e-9) / prm[P_STEP])) + 2
        # the speed bound (or the start speed, if faster: the shot may only slow down)
        bound = max(prm[P_SPEED], math.sqrt(v0[0] ** 2 + v0[1] ** 2 + v0[2] ** 2)) + 1e-9
        for i in range(k):
            t = T * i / (k - 1)
            s2 = 0.0
            for d in range(3):
                vel = coef_out[1, d] + 2 * coef_out[2, d] * t + 3 * coef_out[3, d] * t * t
                s2 += vel * vel
                if abs(vel) > prm[P_VMAX] + 1e-9:          # (the acceleration: checked above)
                    ok = False
            if s2 > bound * bound:
                ok = False
            if not ok:
                break
            x = coef_out[0, 0] + coef_out[1, 0] * t + coef_out[2, 0] * t * t + \
                coef_out[3, 0] * t ** 3
            y = coef_out[0, 1] + coef_out[1, 1] * t + coef_out[2, 1] * t * t + \
                coef_out[3, 1] * t ** 3
            z = coef_out[0, 2] + coef_out[1, 2] * t + coef_out[2, 2] * t * t + \
                coef_out[3, 2] * t ** 3
            if clearance(esdf, mp, x, y, z) < prm[P_CLEAR]:
                ok = False
                break
        if ok:
            return T
    return -1.0


@njit(cache=True, nogil=True, inline="always")
def in_shot_region(prm, kind, dist, vx, vy, vz):
    """Whether a node ``dist`` from the goal tries the one-shot (Alg. 1 lines 6-7). For
    Kino-JSS the region reaches one step further at the node's speed, where its jumps stop
    (expand_jss): a jump at 3 m/s moves 1.8 m a step, and the first point inside
    shot_radius can be too close to stop by a cubic. Kino-RS keeps Fast-Planner's radius."""
    reach = 0.0 if kind == KIND_RS else prm[P_TAU] * math.sqrt(vx * vx + vy * vy + vz * vz)
    return dist <= prm[P_SHOT_R] + reach


@njit(cache=True, nogil=True, inline="always")
def key_of(mp, dims, keyres, x, y, z):
    i = min(max(int(math.floor((x - mp[0]) / keyres)), 0), dims[0] - 1)
    j = min(max(int(math.floor((y - mp[1]) / keyres)), 0), dims[1] - 1)
    k = min(max(int(math.floor((z - mp[2]) / keyres)), 0), dims[2] - 1)
    return i + dims[0] * (j + dims[1] * k)


@njit(cache=True, nogil=True)
def heap_push(HF, HN, HS, cnt, f, node):
    i = cnt[C_HEAP]
    cnt[C_HEAP] += 1
    cnt[C_SEQ] += 1
    seq = cnt[C_SEQ]
    while i > 0:
        parent = (i - 1) // 2
        if HF[parent] < f or (HF[parent] == f and HS[parent] < seq):
            break
        HF[i], HN[i], HS[i] = HF[parent], HN[parent], HS[parent]
        i = parent
    HF[i], HN[i], HS[i] = f, node, seq


@njit(cache=True, nogil=True, inline="always")
def sift_down(HF, HN, HS, i, n, f, nd, sq):
    """Place the entry (f, node nd, insertion sq) at slot i of the heap's first n slots
    or below it, in (f, insertion order)."""
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and (HF[c + 1] < HF[c] or (HF[c + 1] == HF[c] and HS[c + 1] < HS[c])):
            c += 1
        if f < HF[c] or (f == HF[c] and sq < HS[c]):
            break
        HF[i], HN[i], HS[i] = HF[c], HN[c], HS[c]
        i = c
    HF[i], HN[i], HS[i] = f, nd, sq


@njit(cache=True, nogil=True)
def heap_pop(HF, HN, HS, cnt):
    node = HN[0]
    n = cnt[C_HEAP] - 1
    cnt[C_HEAP] = n
    if n == 0:
        return node
    sift_down(HF, HN, HS, 0, n, HF[n], HN[n], HS[n])
    return node


# The expansions stage their successors in rows of SB and run() opens them afterwards,
# in the same order (open_successors), so a search is the same node for node: the node
# store is written in one place, and a call per successor that carried the whole store
# cost a reference count per array (NRT_incref's callers, counted with gdb, were a third
# push_successor; docs/benchmarks/routes.md has the time). A row: p (3), v (3), g, tau, the
# number of piece accelerations and of forced neighbours, the accelerations (from
# SB_ACC, 3 per piece), and the neighbours (from the row's nb_base column, 3 each).
SB_P, SB_V, SB_G, SB_TAU, SB_NACC, SB_NNB, SB_ACC = 0, 3, 6, 7, 8, 9, 10


@njit(cache=True, nogil=True, inline="always")
def stage(SB, k, nb_base, p, v, g, tau, accs, n_acc, nbs, n_nb):
    """Row k of SB := the successor (Algorithm 2 line 8's candidate); returns k + 1."""
    for d in range(3):
        SB[k, SB_P + d] = p[d]
        SB[k, SB_V + d] = v[d]
    SB[k, SB_G] = g
    SB[k, SB_TAU] = tau
    SB[k, SB_NACC] = n_acc
    SB[k, SB_NNB] = n_nb
    for i in range(n_acc):
        for d in range(3):
            SB[k, SB_ACC + 3 * i + d] = accs[i, d]
    for i in range(n_nb):
        for d in range(3):
            SB[k, nb_base + 3 * i + d] = nbs[i, d]
    return k + 1


@njit(cache=True, nogil=True, inline="always")
def heuristic(prm, goal, guide, x, y, z, vx, vy, vz):
    """h of a node at (x, y, z) moving at (vx, vy, vz) as it is pushed: the OBVP cost to
    the goal, and with P_GUIDE at least the time the guide's path (planning/guide.py)
    takes at the velocity bound, weighed as the OBVP weighs time, from what of the
    guide is settled (guide_lower): run() makes it exact when the node is popped."""
    h, _ = obvp(goal[0] - x, goal[1] - y, goal[2] - z, vx, vy, vz, prm[P_WHEU],
                prm[P_HEU_VMAX])
    if prm[P_GUIDE] > 0.0:           # inf where the guide's grid does not reach: h stays
        h_guide = prm[P_WHEU] * guide_lower(guide, x, y, z) / prm[P_VMAX]
        if h < h_guide < np.inf:
            h = h_guide
    return h


@njit(cache=True, nogil=True)
def rekey(st, prm, goal, guide):
    """Every open entry's f again, g + lambda_heu * h under prm's heuristic now (the
    guide turned on mid-search), and the heap rebuilt in (f, insertion order)."""
    P, V, G, HF, HN, HS, cnt = st[0], st[1], st[2], st[10], st[11], st[12], st[13]
    n = cnt[C_HEAP]
    for i in range(n):
        node = HN[i]
        HF[i] = G[node] + prm[P_LAMBDA] * heuristic(prm, goal, guide, P[node, 0],
                                                    P[node, 1], P[node, 2], V[node, 0],
                                                    V[node, 1], V[node, 2])
    for top in range(n // 2 - 1, -1, -1):             # Floyd's heap construction
        sift_down(HF, HN, HS, top, n, HF[top], HN[top], HS[top])


@njit(cache=True, nogil=True)
def open_successors(st, mp, dims, prm, goal, parent, SB, n_staged, nb_base, guide):
    """Algorithm 2 lines 8-16 for the staged successors, in order: open each unless its
    voxel is closed or already open at no higher cost. False when the node store is
    full (run() checks the room before each expansion, so it is not). h: ``heuristic``."""
    (P, V, G, PAR, A0, AN, B0, BN, ACC, NBP, HF, HN, HS, cnt, closed, open_index, TAUS) = st
    for q in range(n_staged):
        x, y, z = SB[q, SB_P], SB[q, SB_P + 1], SB[q, SB_P + 2]
        g = SB[q, SB_G]
        n_acc, n_nb = int(SB[q, SB_NACC]), int(SB[q, SB_NNB])
        key = key_of(mp, dims, prm[P_KEYRES], x, y, z)
        if key in closed:
            continue
        if key in open_index and G[open_index[key]] <= g:
            continue
        n = cnt[C_NODES]
        if n >= P.shape[0] or cnt[C_ACC] + n_acc > ACC.shape[0] or \
                cnt[C_NB] + n_nb > NBP.shape[0] or cnt[C_HEAP] >= HF.shape[0]:
            return False
        for d in range(3):
            P[n, d] = SB[q, SB_P + d]
            V[n, d] = SB[q, SB_V + d]
        G[n] = g
        PAR[n] = parent
        a0 = cnt[C_ACC]
        A0[n] = a0
        AN[n] = n_acc
        for i in range(n_acc):
            for d in range(3):
                ACC[a0 + i, d] = SB[q, SB_ACC + 3 * i + d]
            TAUS[a0 + i] = SB[q, SB_TAU]
        cnt[C_ACC] += n_acc
        b0 = cnt[C_NB]
        B0[n] = b0
        BN[n] = n_nb
        for i in range(n_nb):
            for d in range(3):
                NBP[b0 + i, d] = SB[q, nb_base + 3 * i + d]
        cnt[C_NB] += n_nb
        cnt[C_NODES] = n + 1
        h = heuristic(prm, goal, guide, x, y, z, V[n, 0], V[n, 1], V[n, 2])
        open_index[key] = n
        heap_push(HF, HN, HS, cnt, g + prm[P_LAMBDA] * h, n)
        cnt[C_INS] += 1
    return True


@njit(cache=True, nogil=True)
def expand_rs(st, esdf, mp, dims, prm, goal, node, inputs, init_acc, first, SB, nb_base):
    """Kino-RS: every input of the grid held for max_tau (the start acceleration for 20
    durations on a moving start's first expansion). Stages its successors in SB and
    returns how many."""
    P, V, G = st[0], st[1], st[2]
    p0, v0 = P[node].copy(), V[node].copy()
    k0 = key_of(mp, dims, prm[P_KEYRES], p0[0], p0[1], p0[2])
    closed = st[14]
    n_in = 20 if first else inputs.shape[0]
    bounded = prm[P_SPEED] != np.inf         # (a test out of the loop: cheaper in it)
    accs = np.zeros((1, 3))
    nbs = np.zeros((0, 3))
    p1 = np.zeros(3)
    v1 = np.zeros(3)
    ns = 0
    for i in range(n_in):
        if first:
            a = init_acc
            tau = prm[P_INIT_TAU] * (i + 1) / 20.0
        else:
            a = inputs[i]
            tau = prm[P_TAU]
        ok = True
        for d in range(3):
            p1[d] = p0[d] + v0[d] * tau + 0.5 * a[d] * tau * tau
            v1[d] = v0[d] + a[d] * tau
            if abs(v1[d]) > prm[P_VMAX] + 1e-9:
                ok = False
        if not ok or (bounded and speed_scale(prm[P_SPEED], v0[0], v0[1], v0[2], v1[0], v1[1],
                                              v1[2]) < 1.0) or \
                clearance(esdf, mp, p1[0], p1[1], p1[2]) == -np.inf:
            continue
        k1 = key_of(mp, dims, prm[P_KEYRES], p1[0], p1[1], p1[2])
        if k1 == k0 or k1 in closed:
            continue
        if not edge_clear(esdf, mp, p0, v0, a, tau, prm[P_CLEAR], prm[P_STEP]):
            continue
        g = G[node] + (a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + prm[P_WTIME]) * tau
        accs[0, :] = a
        ns = stage(SB, ns, nb_base, p1, v1, g, tau, accs, 1, nbs, 0)
    return ns


@njit(cache=True, nogil=True)
def frame(hx, hy, hz):
    """Rows (d, e1, e2): unit heading, a horizontal lateral axis, and their cross product."""
    out = np.zeros((3, 3))
    n = math.sqrt(hx * hx + hy * hy + hz * hz)
    dx, dy, dz = hx / n, hy / n, hz / n
    h = math.sqrt(dx * dx + dy * dy)
    if h < 1e-6:
        e1x, e1y, e1z = 0.0, 1.0, 0.0
    else:
        e1x, e1y, e1z = -dy / h, dx / h, 0.0
    out[0, 0], out[0, 1], out[0, 2] = dx, dy, dz
    out[1, 0], out[1, 1], out[1, 2] = e1x, e1y, e1z
    out[2, 0] = dy * e1z - dz * e1y
    out[2, 1] = dz * e1x - dx * e1z
    out[2, 2] = dx * e1y - dy * e1x
    return out


@njit(cache=True, nogil=True)
def occupied_around(esdf, mp, prm, p, v):
    """checkOccupiedAround (Alg. 2 line 6): an obstacle within clearance + around_m of the
    node or of the points it coasts through in its next P_LOOKAHEAD steps (every half
    step)."""
    lim = prm[P_CLEAR] + prm[P_AROUND]
    tau = prm[P_TAU]
    for i in range(int(2 * prm[P_LOOKAHEAD]) + 1):
        s = 0.5 * i * tau
        if clearance(esdf, mp, p[0] + s * v[0], p[1] + s * v[1], p[2] + s * v[2]) < lim:
            return True
    return False


@njit(cache=True, nogil=True)
def heading_frame(p, v, goal, by_velocity, level):
    """frame() of a node's heading: its velocity when faster than 0.3 m/s (and
    by_velocity), else the way to the goal; with level, their horizontal parts only (the
    flat search's level pyramid). False where that way is undefined (the node at the
    goal, or level and the goal straight above or below; the frame then takes +x)."""
    vz = 0.0 if level else v[2]
    if by_velocity and math.sqrt(v[0] ** 2 + v[1] ** 2 + vz ** 2) > 0.3:
        return frame(v[0], v[1], vz), True
    hx, hy = goal[0] - p[0], goal[1] - p[1]
    hz = 0.0 if level else goal[2] - p[2]
    if hx * hx + hy * hy + hz * hz < 1e-12:
        return frame(1.0, hy, hz), False
    return frame(hx, hy, hz), True


@njit(cache=True, nogil=True, inline="always")
def glide_acc(vmax, tau, dx, dy, dz, vx, vy, vz, amax):
    """The level pyramid's vertical acceleration: what brings the vertical speed vz in one
    step (tau) to the glide slope that reaches the goal's height over the horizontal way
    left at the node's horizontal speed (0 at the goal's height: level flight); (dx, dy,
    dz) is the goal less the node's position."""
    dh = math.sqrt(dx ** 2 + dy ** 2)
    vz_glide = 0.0
    if dh > 1e-6:
        vz_glide = dz * math.sqrt(vx ** 2 + vy ** 2) / dh
        vz_glide = min(max(vz_glide, -vmax), vmax)
    return min(max((vz_glide - vz) / tau, -amax), amax)


@njit(cache=True, nogil=True)
def jss_neighbor(esdf, mp, prm, cuboid, p, v, goal, out):
    """JSSNeighbor (Fig. 3): free points of the cuboid around where the node coasts to in
    max_tau, in world axes or (P_CUBOID_HEADING) in the frame of the node's heading (see
    kino_jss.py)."""
    n = 0
    tau = prm[P_TAU]
    cx, cy, cz = p[0] + v[0] * tau, p[1] + v[1] * tau, p[2] + v[2] * tau
    if prm[P_CUBOID_HEADING] > 0.5:
        F, defined = heading_frame(p, v, goal, True, False)
        if not defined:
            return 0
        for i in range(cuboid.shape[0]):
            x, y, z = cx, cy, cz
            for r in range(3):
                x += cuboid[i, r] * F[r, 0]
                y += cuboid[i, r] * F[r, 1]
                z += cuboid[i, r] * F[r, 2]
            if clearance(esdf, mp, x, y, z) >= prm[P_CLEAR]:
                out[n, 0], out[n, 1], out[n, 2] = x, y, z
                n += 1
        return n
    for i in range(cuboid.shape[0]):                 # world axes
        x, y, z = cx + cuboid[i, 0], cy + cuboid[i, 1], cz + cuboid[i, 2]
        if clearance(esdf, mp, x, y, z) >= prm[P_CLEAR]:
            out[n, 0], out[n, 1], out[n, 2] = x, y, z
            n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def authority_scale(dx, dy, dz, mag, e_f, thrust_amax):
    """disturbance: paper: the largest s in [0, mag] whose route acceleration s * d the
    thrust can give under the disturbance, |s d - e_f|_inf <= thrust_amax; -1 where no s > 0
    can (the wind overpowers the thrust in that direction)."""
    lo, hi = 0.0, mag
    for k in range(3):
        dk = dx if k == 0 else (dy if k == 1 else dz)
        if abs(dk) < 1e-12:
            if abs(e_f[k]) > thrust_amax + 1e-9:
                return -1.0
            continue
        b1 = (e_f[k] - thrust_amax) / dk
        b2 = (e_f[k] + thrust_amax) / dk
        lo = max(lo, min(b1, b2))
        hi = min(hi, max(b1, b2))
    if hi < lo or hi <= 1e-3 * mag:
        return -1.0
    return hi


@njit(cache=True, nogil=True)
def jss_work(prm, tilts, cuboid):
    """expand_jss's scratch, made once per run() call: rows for p0, v0, E_fcor and the jump's
    p, v, p1, a, v1 (8, 3); the motions (the pyramid's layers, coast, hold, brake and the
    forced neighbours); one jump's piece accelerations; the cuboid's free points."""
    n_motions = int(prm[P_LAYERS]) * tilts.shape[0] + 3 + cuboid.shape[0]
    return (np.zeros((8, 3)), np.zeros((n_motions, 3)),
            np.zeros((max(int(prm[P_JUMP_STEPS]), 1), 3)), np.zeros((cuboid.shape[0], 3)))


@njit(cache=True, nogil=True)
def expand_jss(st, esdf, mp, dims, prm, goal, e_f, node, start_key, tilts, cuboid, noise, SB,
               nb_base, work):
    """KinoJSSRecursion (Alg. 2) with JSSMotion (Alg. 3); see kino_jss.py. Stages its
    successors in SB and returns how many. work: run()'s scratch (jss_work), so an
    expansion allocates nothing of its own."""
    P, V, G, B0, BN, NBP, cnt, closed = st[0], st[1], st[2], st[6], st[7], st[9], st[13], st[14]
    J, motions, pieces, nbs = work
    p0, v0, efc, p, v, p1, a, v1 = J[0], J[1], J[2], J[3], J[4], J[5], J[6], J[7]
    for d in range(3):
        p0[d], v0[d] = P[node, d], V[node, d]
        efc[d] = e_f[d] + noise[d]                              # Alg. 3 line 1
    tau = prm[P_TAU]
    vmax = prm[P_VMAX]
    # disturbance: paper (Alg. 3 line 3): the motion set is thrust inputs u; the route flies
    # a = u + E_fcor. Each pyramid edge d is the thrust that gives the route acceleration
    # s d under the estimate E_f, s as large as the thrust's authority allows
    # (authority_scale): downwind s reaches the pyramid's magnitude, upwind it shrinks or
    # the edge is gone; E_fcor's noise then moves the route's acceleration. cost_only:
    # the pyramid is the route's own acceleration, u = a - E_fcor, and E_f enters the
    # edge cost only
    in_motions = prm[P_EF_IN_MOTIONS] > 0.5
    thrust_amax = prm[P_THRUST_AMAX]
    # Alg. 3 lines 2-5: the pyramid around the heading, plus coasting and braking
    speed = math.sqrt(v0[0] ** 2 + v0[1] ** 2 + v0[2] ** 2)
    by_velocity = prm[P_AXIS_GOAL] < 0.5
    # the flat search's pyramid is level, and every motion glides to the goal's height
    # (a pyramid around a sinking velocity kept sinking, to the floor's clearance)
    level = prm[P_LEVEL] > 0.5
    F, defined = heading_frame(p0, v0, goal, by_velocity, level)
    if level and not defined:              # the goal straight above or below: 3-D heading
        level = False
        F, _ = heading_frame(p0, v0, goal, by_velocity, False)
    n_nb = BN[node]
    layers = int(prm[P_LAYERS])
    nm = 0
    amax_j = prm[P_JSS_AMAX]
    n_outer = 0                                       # motions [n_outer, inner_end): inner
    for layer in range(layers):                       # layer 0: max_acc; then max_acc / 2 ...
        mag = amax_j / (layer + 1)
        for t in range(tilts.shape[0]):
            if layer > 0 and tilts[t, 1] != 0.0:      # inner layers: horizontal tilts only
                continue
            mx = F[0, 0] + tilts[t, 0] * F[1, 0] + tilts[t, 1] * F[2, 0]
            my = F[0, 1] + tilts[t, 0] * F[1, 1] + tilts[t, 1] * F[2, 1]
            mz = F[0, 2] + tilts[t, 0] * F[1, 2] + tilts[t, 1] * F[2, 2]
            inf = max(abs(mx), abs(my), abs(mz))
            mx, my, mz = mx / inf, my / inf, mz / inf
            if in_motions:                            # u = s d - E_f; a = u + E_fcor
                sc = authority_scale(mx, my, mz, mag, e_f, thrust_amax)
                if sc < 0.0:
                    continue
                motions[nm, 0] = sc * mx - e_f[0]
                motions[nm, 1] = sc * my - e_f[1]
                motions[nm, 2] = sc * mz - e_f[2]
            else:                                     # a = mag d; u = a - E_fcor
                motions[nm, 0] = mag * mx - efc[0]
                motions[nm, 1] = mag * my - efc[1]
                motions[nm, 2] = mag * mz - efc[2]
            nm += 1
        if layer == 0:
            n_outer = nm                              # the outer pyramid's edges kept
    inner_end = nm
    if in_motions:
        for d in range(3):                          # coast, the paper's: u = 0, a = E_fcor
            motions[nm, d] = 0.0
        nm += 1
        ef_inf = max(abs(e_f[0]), abs(e_f[1]), abs(e_f[2]))
        if 1e-9 < ef_inf <= thrust_amax:
            for d in range(3):                      # hold the velocity against the wind
                motions[nm, d] = -e_f[d]
            nm += 1
    else:
        for d in range(3):                          # coast: a = 0
            motions[nm, d] = -efc[d]
        nm += 1
    if speed > 0.3:
        vinf = max(abs(v0[0]), abs(v0[1]), abs(v0[2]))
        bx, by, bz = -v0[0] / vinf, -v0[1] / vinf, -v0[2] / vinf      # brake
        if in_motions:
            sc = authority_scale(bx, by, bz, amax_j, e_f, thrust_amax)
            if sc > 0.0:
                motions[nm, 0] = sc * bx - e_f[0]
                motions[nm, 1] = sc * by - e_f[1]
                motions[nm, 2] = sc * bz - e_f[2]
                nm += 1
        else:
            motions[nm, 0] = bx * amax_j - efc[0]
            motions[nm, 1] = by * amax_j - efc[1]
            motions[nm, 2] = bz * amax_j - efc[2]
            nm += 1
    # Alg. 3 lines 6-13: the forced neighbours as motions (posToMotion + checkFea)
    bounded = prm[P_SPEED] != np.inf
    for q in range(B0[node], B0[node] + n_nb):
        ok = True
        for d in range(3):
            a_d = 2.0 * (NBP[q, d] - p0[d] - v0[d] * tau) / (tau * tau)
            motions[nm, d] = a_d - efc[d]
            v1[d] = v0[d] + a_d * tau
            # checkFea (Alg. 3 line 10): the route's a, the velocity, and (paper) the
            # thrust's u = a - E_fcor
            if abs(a_d) > amax_j + 1e-9 or abs(v1[d]) > vmax + 1e-9 or \
                    (in_motions and abs(a_d - efc[d]) > thrust_amax + 1e-9):
                ok = False
        if ok and not (bounded and speed_scale(prm[P_SPEED], v0[0], v0[1], v0[2], v1[0],
                                               v1[1], v1[2]) < 1.0):
            nm += 1
    max_steps = int(prm[P_JUMP_STEPS])
    inner_steps = min(max_steps, max(1, int(prm[P_INNER_STEPS])))
    # the edge cost's wind term (below), the same for every step of this expansion
    ef_cost = prm[P_COST_EF] * (efc[0] ** 2 + efc[1] ** 2 + efc[2] ** 2)
    ns = 0
    # the jump loop copies element by element: a motion's slice copy allocated an array
    # per motion, and slice assignments cost refcounting (a search the same node for node)
    for j in range(nm):
        for d in range(3):
            p[d] = p0[d]
            v[d] = v0[d]
        m0, m1, m2 = motions[j, 0], motions[j, 1], motions[j, 2]
        cost = G[node]
        # the inner pyramids' gentler motions jump less far: a greedy search would prefer
        # them for the ground their longer way to the velocity limit covers
        steps_j = inner_steps if n_outer <= j < inner_end else max_steps
        for step in range(steps_j):
            limited = False
            a[0] = m0 + efc[0]
            a[1] = m1 + efc[1]
            a[2] = m2 + efc[2]
            if level:                                   # per step: the slope moves on
                a[2] = glide_acc(vmax, tau, goal[0] - p[0], goal[1] - p[1], goal[2] - p[2],
                                 v[0], v[1], v[2], amax_j)
            for d in range(3):
                if abs(v[d] + a[d] * tau) > vmax + 1e-9:   # this axis reaches its limit
                    a[d] = ((vmax if a[d] > 0 else -vmax) - v[d]) / tau   # and holds it
                    limited = abs(a[d]) > 1e-9 or limited
                v1[d] = v[d] + a[d] * tau
            scale = speed_scale(prm[P_SPEED], v[0], v[1], v[2], v1[0], v1[1], v1[2]) \
                if bounded else 1.0
            if scale < 1.0:                         # past the speed bound: reach it, hold it
                turned = False
                for d in range(3):
                    v1[d] *= scale
                    a[d] = (v1[d] - v[d]) / tau
                    turned = abs(a[d]) > 1e-6 or turned
                limited = turned or limited
            for d in range(3):
                p1[d] = p[d] + v[d] * tau + 0.5 * a[d] * tau * tau
            cnt[C_JUMP] += 1
            feasible = True
            for d in range(3):                                  # checkFea
                if abs(a[d]) > prm[P_FEA_AMAX] + 1e-9 or \
                        (in_motions and abs(a[d] - efc[d]) > thrust_amax + 1e-9):
                    feasible = False
            if not feasible or clearance(esdf, mp, p1[0], p1[1], p1[2]) == -np.inf:
                break
            k1 = key_of(mp, dims, prm[P_KEYRES], p1[0], p1[1], p1[2])
            if k1 == start_key or k1 in closed:                 # Alg. 2 lines 4-5
                break
            if not edge_clear(esdf, mp, p, v, a, tau, prm[P_CLEAR], prm[P_STEP]):
                if step > 0:                                    # the jump point before it
                    nn = jss_neighbor(esdf, mp, prm, cuboid, p, v, goal, nbs)
                    ns = stage(SB, ns, nb_base, p, v, cost, tau, pieces, step, nbs, nn)
                break
            for d in range(3):
                p[d] = p1[d]
                v[d] = v1[d]
            # P_COST_EF = 1: the thrust's |a - E|^2 tau plus 2 E . (v1 - v0) = 2 E . a tau,
            # what braking away the speed the wind lent will cost (routes end at rest at
            # the goal). The sum, (|a|^2 + |E|^2) tau, is this edge's share of the route's
            # thrust energy; the thrust term alone priced downwind speed as free, and the
            # search drifted downwind (in either disturbance mode: with the motions as
            # thrust inputs and |u|^2 alone, paper's routes were slower than cost_only's
            # where the thrust's bound did not bind). P_COST_EF = 0: the route's |a|^2,
            # as Kino-RS's.
            cost += (a[0] ** 2 + a[1] ** 2 + a[2] ** 2 + ef_cost + prm[P_WTIME]) * tau
            for d in range(3):
                pieces[step, d] = a[d]
            around = occupied_around(esdf, mp, prm, p, v)
            dgoal = math.sqrt((p[0] - goal[0]) ** 2 + (p[1] - goal[1]) ** 2 +
                              (p[2] - goal[2]) ** 2)
            stopped = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) < 0.05
            near_goal = in_shot_region(prm, KIND_JSS, dgoal, v[0], v[1], v[2])
            if around or near_goal or stopped or step == steps_j - 1 or limited:
                nn = jss_neighbor(esdf, mp, prm, cuboid, p, v, goal, nbs) if around else 0
                ns = stage(SB, ns, nb_base, p, v, cost, tau, pieces, step + 1, nbs, nn)
                break
    return ns


@njit(cache=True, nogil=True)
def run(st, esdf, mp, dims, prm, kind, goal, e_f, inputs, init_acc, moving_start, tilts,
        cuboid, noise, guide, chunk, coef_out, tshot_out):
    """Algorithm 1 for up to ``chunk`` expansions: returns a status (RUNNING to go on).
    guide: the guide's state (P_GUIDE; planning/guide.guide_state), settled on demand."""
    P, V, G, HF, HN, HS, cnt, closed, open_index = (st[0], st[1], st[2], st[10], st[11],
                                                    st[12], st[13], st[14], st[15])
    start_key = key_of(mp, dims, prm[P_KEYRES], P[0, 0], P[0, 1], P[0, 2])
    done = 0
    steps = int(prm[P_JUMP_STEPS])
    nb_base = SB_ACC + 3 * max(steps, 1)
    SB = np.empty((MAX_SUCC, nb_base + 3 * cuboid.shape[0]))
    work = jss_work(prm, tilts, cuboid)
    while cnt[C_HEAP] > 0:
        if cnt[C_EXP] >= prm[P_MAX_EXP]:     # before the pop: a raised cap resumes here
            return BUDGET
        # room for the largest expansion, or the caller grows the store and calls again
        if cnt[C_NODES] + MAX_SUCC > P.shape[0] or cnt[C_HEAP] + MAX_SUCC > HF.shape[0] or \
                cnt[C_ACC] + MAX_SUCC * steps > st[8].shape[0] or \
                cnt[C_NB] + MAX_SUCC * cuboid.shape[0] > st[9].shape[0]:
            return MEMORY
        f = HF[0]
        node = heap_pop(HF, HN, HS, cnt)
        key = key_of(mp, dims, prm[P_KEYRES], P[node, 0], P[node, 1], P[node, 2])
        if key in closed or (key in open_index and open_index[key] != node):
            continue                                             # closed, or a stale entry
        if prm[P_GUIDE] > 0.0 and cnt[C_HEAP] > 0:
            # the guide's exact distance, settled now: pushed on a lower bound, the node
            # goes back if its f rises past the heap's least (lazy keys, so only the
            # nodes a search pops pay for the field)
            d = guide_distance(guide, P[node, 0], P[node, 1], P[node, 2])
            f_exact = G[node] + prm[P_LAMBDA] * prm[P_WHEU] * d / prm[P_VMAX]
            if f < f_exact < np.inf and f_exact > HF[0]:
                heap_push(HF, HN, HS, cnt, f_exact, node)
                continue
        dx, dy, dz = P[node, 0] - goal[0], P[node, 1] - goal[1], P[node, 2] - goal[2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if in_shot_region(prm, kind, dist, V[node, 0], V[node, 1], V[node, 2]):
            _, t_star = obvp(-dx, -dy, -dz, V[node, 0], V[node, 1], V[node, 2],
                             prm[P_WHEU], prm[P_HEU_VMAX])
            T = shot(esdf, mp, prm, P[node], V[node], goal, e_f, t_star, coef_out)
            if T > 0:
                tshot_out[0] = T
                cnt[C_GOALNODE] = node
                return REACHED
            if dist <= prm[P_GOAL_TOL] and (cnt[C_BEST] < 0 or G[node] < G[cnt[C_BEST]]):
                cnt[C_BEST] = node
        closed[key] = node                                       # Alg. 1 line 5
        if key in open_index:
            del open_index[key]
        cnt[C_EXP] += 1
        if kind == KIND_RS:
            ns = expand_rs(st, esdf, mp, dims, prm, goal, node, inputs, init_acc,
                           moving_start and node == 0, SB, nb_base)
        else:
            ns = expand_jss(st, esdf, mp, dims, prm, goal, e_f, node, start_key, tilts,
                            cuboid, noise[done % noise.shape[0]], SB, nb_base, work)
        if not open_successors(st, mp, dims, prm, goal, node, SB, ns, nb_base, guide):
            # cannot happen: room was checked before the pop
            return MEMORY
        done += 1
        if done >= chunk:
            return RUNNING
    return NO_PATH


@njit(cache=True, nogil=True)
def route_pieces(node, P, V, PAR, A0, AN, ACC, taus, coefs, durations):
    """The route to ``node``: the constant-acceleration cubic of every jump step from the
    start, into coefs (n, 4, 3) and durations (n,); returns n (-1: the arrays are short)."""
    chain = np.empty(PAR.shape[0], np.int64)
    m = 0
    while node >= 0:
        chain[m] = node
        m += 1
        node = PAR[node]
    n = 0
    for c in range(m - 2, -1, -1):                 # from the start's first child on
        child = chain[c]
        parent = PAR[child]
        px, py, pz = P[parent, 0], P[parent, 1], P[parent, 2]
        vx, vy, vz = V[parent, 0], V[parent, 1], V[parent, 2]
        for i in range(A0[child], A0[child] + AN[child]):
            if n >= coefs.shape[0]:
                return -1
            ax, ay, az, tau = ACC[i, 0], ACC[i, 1], ACC[i, 2], taus[i]
            coefs[n, 0, 0], coefs[n, 0, 1], coefs[n, 0, 2] = px, py, pz
            coefs[n, 1, 0], coefs[n, 1, 1], coefs[n, 1, 2] = vx, vy, vz
            coefs[n, 2, 0], coefs[n, 2, 1], coefs[n, 2, 2] = 0.5 * ax, 0.5 * ay, 0.5 * az
            coefs[n, 3, :] = 0.0
            durations[n] = tau
            px, py, pz = (px + vx * tau + 0.5 * ax * tau * tau,
                          py + vy * tau + 0.5 * ay * tau * tau,
                          pz + vz * tau + 0.5 * az * tau * tau)
            vx, vy, vz = vx + ax * tau, vy + ay * tau, vz + az * tau
            n += 1
    return n

