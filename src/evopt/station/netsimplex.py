"""A primal network simplex for minimum-cost flows, compiled with numba: exact in integers.

The V2G day (`evopt.station.flow.solve_v2g_flow`) is a minimum-cost flow over a time-expanded
network: each vehicle's battery is a chain of inventory nodes over its stay. OR-tools' cost-scaling
push-relabel, which solves the plain day's bipartite network in about a second, is slow on such long
chains (measured on this machine: 30 s for 300 vehicles on a one-minute day, against 1 s here),
and HiGHS's simplex takes 82 s for 1000 vehicles. The network simplex walks a spanning tree of the
network instead, which follows the chains cheaply.

The method is the textbook one (Ahuja, Magnanti and Orlin, *Network Flows*, ch. 11), with the
choices of LEMON's ``NetworkSimplex`` and networkx's port of it: an artificial root joined to every
node (a strongly feasible initial tree), the tree held as parent, subtree size and a depth-first
thread, the entering arc by block search (Dantzig's rule in blocks of sqrt(arcs), blocks taken in
turn), the leaving arc the last blocking one of the cycle (which keeps the tree strongly feasible
and the method finite). Flows, capacities and costs are int64, so the optimum is exact: the caller
scales its costs (`evopt.station.flow` chooses the scale).
"""

from __future__ import annotations

import numpy as np

from ..errors import SolverError

try:
    from numba import njit
except ImportError:  # the V2G flow then is not offered (flow.v2g_available)
    njit = None

_NONE = -1


def available() -> bool:
    """Whether numba can be imported (the network simplex is compiled by it)."""
    return njit is not None


def _simplex(src, dst, cap, cost, demand, max_pivots):  # pragma: no cover - compiled by numba
    n = demand.shape[0]
    m = src.shape[0]
    root = n
    M = m + n
    S = np.empty(M, np.int64)
    D = np.empty(M, np.int64)
    C = np.empty(M, np.int64)
    W = np.empty(M, np.int64)
    F = np.zeros(M, np.int64)
    S[:m] = src
    D[:m] = dst
    C[:m] = cap
    W[:m] = cost
    tot_cap = 0
    tot_w = 0
    tot_d = 0
    for k in range(m):
        tot_cap += cap[k]
        tot_w += abs(cost[k])
    for v in range(n):
        tot_d += abs(demand[v])
    # the artificial arcs: more capacity than any flow, a cost above any path's
    faux_c = 3 * max(tot_cap, tot_d, 1)
    faux_w = 3 * max(tot_w, 1)
    pi = np.zeros(n + 1, np.int64)
    parent = np.empty(n + 1, np.int64)
    pedge = np.empty(n + 1, np.int64)
    size = np.empty(n + 1, np.int64)
    nxt = np.empty(n + 1, np.int64)
    prv = np.empty(n + 1, np.int64)
    last = np.empty(n + 1, np.int64)
    for v in range(n):
        e = m + v
        if demand[v] > 0:
            S[e] = root
            D[e] = v
            pi[v] = -faux_w
        else:
            S[e] = v
            D[e] = root
            pi[v] = faux_w
        C[e] = faux_c
        W[e] = faux_w
        F[e] = abs(demand[v])
        parent[v] = root
        pedge[v] = e
        size[v] = 1
        nxt[v] = v + 1
        prv[v] = v - 1
        last[v] = v
    nxt[n - 1] = root
    prv[0] = root
    parent[root] = _NONE
    pedge[root] = _NONE
    size[root] = n + 1
    nxt[root] = 0
    prv[root] = n - 1
    last[root] = n - 1
    Wn = np.empty(n + 2, np.int64)
    We = np.empty(n + 2, np.int64)
    Rn = np.empty(n + 2, np.int64)
    Re = np.empty(n + 2, np.int64)
    anc = np.empty(n + 2, np.int64)
    B = max(10, int(np.ceil(np.sqrt(m)))) if m > 0 else 1
    if B > m:
        B = max(m, 1)
    nblocks = (m + B - 1) // B
    f = 0
    miss = 0
    pivots = 0
    while miss < nblocks:
        if pivots >= max_pivots:
            return F[:m].copy(), False, pivots, False
        best = 0
        bi = -1
        for r in range(B):
            k = f + r
            if k >= m:
                k -= m
            if C[k] == 0:
                continue
            c = W[k] - pi[S[k]] + pi[D[k]]
            if F[k] != 0:
                c = -c
            if c < best:
                best = c
                bi = k
        f += B
        if f >= m:
            f -= m
        if bi < 0:
            miss += 1
            continue
        miss = 0
        pivots += 1
        i = bi
        if F[i] == 0:
            p = S[i]
            q = D[i]
        else:
            p = D[i]
            q = S[i]
        # the cycle: p and q up to their lowest common ancestor (the apex)
        a = p
        b = q
        sa = size[a]
        sb = size[b]
        while True:
            while sa < sb:
                a = parent[a]
                sa = size[a]
            while sa > sb:
                b = parent[b]
                sb = size[b]
            if a == b:
                break
            if sa == sb:
                a = parent[a]
                sa = size[a]
                b = parent[b]
                sb = size[b]
        w = a
        npath = 0
        x = p
        Rn[0] = p
        while x != w:
            Re[npath] = pedge[x]
            x = parent[x]
            npath += 1
            Rn[npath] = x
        L = 0
        for r in range(npath, -1, -1):
            Wn[L] = Rn[r]
            L += 1
        le = 0
        for r in range(npath - 1, -1, -1):
            We[le] = Re[r]
            le += 1
        We[le] = i
        le += 1
        ipos = le - 1
        x = q
        while x != w:
            We[le] = pedge[x]
            le += 1
            Wn[L] = x
            L += 1
            x = parent[x]
        # the leaving arc: the last blocking one in the cycle's orientation (from w, through i, back)
        jpos = -1
        delta = 0
        for r in range(le - 1, -1, -1):
            e = We[r]
            res = C[e] - F[e] if S[e] == Wn[r] else F[e]
            if jpos < 0 or res < delta:
                delta = res
                jpos = r
        j = We[jpos]
        s = Wn[jpos]
        t = D[j] if S[j] == s else S[j]
        if delta > 0:
            for r in range(le):
                e = We[r]
                if S[e] == Wn[r]:
                    F[e] += delta
                else:
                    F[e] -= delta
        if i == j:
            continue
        if parent[t] != s:
            s, t = t, s
        if ipos > jpos:
            p, q = q, p
        # cut the tree arc (s, t): t's subtree leaves the thread
        size_t = size[t]
        prev_t = prv[t]
        last_t = last[t]
        next_last_t = nxt[last_t]
        parent[t] = _NONE
        pedge[t] = _NONE
        nxt[prev_t] = next_last_t
        prv[next_last_t] = prev_t
        nxt[last_t] = t
        prv[t] = last_t
        x = s
        while x != _NONE:
            size[x] -= size_t
            if last[x] == last_t:
                last[x] = prev_t
            x = parent[x]
        # re-root the cut subtree at q
        na = 0
        x = q
        while x != _NONE:
            anc[na] = x
            na += 1
            x = parent[x]
        for r in range(na - 1, 0, -1):
            pp = anc[r]
            qq = anc[r - 1]
            size_p = size[pp]
            last_p = last[pp]
            prev_q = prv[qq]
            last_q = last[qq]
            next_last_q = nxt[last_q]
            parent[pp] = qq
            parent[qq] = _NONE
            pedge[pp] = pedge[qq]
            pedge[qq] = _NONE
            size[pp] = size_p - size[qq]
            size[qq] = size_p
            nxt[prev_q] = next_last_q
            prv[next_last_q] = prev_q
            nxt[last_q] = qq
            prv[qq] = last_q
            if last_p == last_q:
                last[pp] = prev_q
                last_p = prev_q
            prv[pp] = last_q
            nxt[last_q] = pp
            nxt[last_p] = qq
            prv[qq] = last_p
            last[qq] = last_p
        # hang it below p by the entering arc
        last_p = last[p]
        next_last_p = nxt[last_p]
        size_q = size[q]
        last_q = last[q]
        parent[q] = p
        pedge[q] = i
        nxt[last_p] = q
        prv[q] = last_p
        prv[next_last_p] = last_q
        nxt[last_q] = next_last_p
        x = p
        while x != _NONE:
            size[x] += size_q
            if last[x] == last_p:
                last[x] = last_q
            x = parent[x]
        # potentials: q's subtree moves by d, or (the same, potentials being relative) the rest by -d
        d = pi[p] - W[i] - pi[q] if q == D[i] else pi[p] + W[i] - pi[q]
        if 2 * size[q] <= n + 1:
            x = q
            lq = last[q]
            while True:
                pi[x] += d
                if x == lq:
                    break
                x = nxt[x]
        else:
            x = nxt[last[q]]
            while x != q:
                pi[x] -= d
                x = nxt[x]
    feasible = True
    for v in range(n):
        if F[m + v] != 0:
            feasible = False
    return F[:m].copy(), feasible, pivots, True


if njit is not None:
    _simplex = njit(cache=True)(_simplex)


def min_cost_flow(tails: np.ndarray, heads: np.ndarray, capacities: np.ndarray, costs: np.ndarray,
                  supplies: np.ndarray, *, max_pivots: int = 1 << 62) -> tuple[np.ndarray, bool, int]:
    """The minimum-cost flow of a network: arcs ``tails`` -> ``heads`` with integer ``capacities`` and
    integer unit ``costs``, node ``supplies`` (positive: sent, negative: received; they sum to zero).
    Returns (flow per arc, feasible, pivots). Arcs of capacity 0 and self-loops carry nothing."""
    if njit is None:
        raise SolverError("the network simplex needs numba (pip install numba)")
    supplies = np.asarray(supplies, np.int64)
    if int(supplies.sum()) != 0:
        raise SolverError(f"network simplex: supplies sum to {int(supplies.sum())}, not 0")
    tails, heads = np.asarray(tails, np.int64), np.asarray(heads, np.int64)
    keep = np.flatnonzero((np.asarray(capacities) > 0) & (tails != heads))
    flows = np.zeros(len(tails), np.int64)
    if not len(supplies):
        return flows, True, 0
    got, feasible, pivots, finished = _simplex(tails[keep], heads[keep], np.asarray(capacities, np.int64)[keep],
                                               np.asarray(costs, np.int64)[keep], -supplies, int(max_pivots))
    if not finished:
        raise SolverError(f"network simplex: stopped after {pivots} pivots (max_pivots)")
    flows[keep] = got
    return flows, bool(feasible), int(pivots)


def warm() -> None:
    """Compile (or load from numba's cache) the simplex now rather than inside the first solve."""
    if njit is not None:
        min_cost_flow(np.array([0]), np.array([1]), np.array([1]), np.array([1]), np.array([1, -1]))
