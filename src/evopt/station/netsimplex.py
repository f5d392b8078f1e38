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
thread, the entering arc by block search (Dantzig's rule in blocks, taken in turn), the leaving arc
the last blocking one of the cycle (which keeps the tree strongly feasible and the method finite).
Flows, capacities and costs are int64, so the optimum is exact: the caller scales its costs
(`evopt.station.flow` chooses the scale).

Two choices differ from LEMON's, for networks with a few nodes of very many arcs (the V2G day's
station steps, its grid and its shortfall, with the vehicles' chains hanging from them). After a
pivot, the potentials of the subtree it moved change by one amount; held plainly, that is a walk over
the smaller side of the tree, and on these networks the subtrees moved are a station node with the
vehicles below it, whose size grows with the station. So each node's potential is held as its nearest
hub's (an ancestor of many arcs, or the root) plus its own offset: a pivot moves the hubs in the
subtree (found through each hub's nearest hub above) and re-offsets only the nodes whose nearest hub
changed, those hanging from the rerooted path down to the next hubs (a few dozen). The potentials are
the same integers, so the pivots are the same. With pivots that cheap, pricing is the bulk, and a
block of at most `BLOCK_MAX` arcs rather than sqrt(arcs) wins on large days (a few more pivots, each
priced over fewer arcs). Both are measured by benchmarks/bench_netsimplex.py on the V2G day's merged relaxation
against LEMON's choices (docs/station.md prints the recorded run).

A caller that knows a good flow may give the first basis instead of the artificial one (``start``: each
node's arc to its parent and the other arcs' flows, each at a bound); it is taken if it is a strongly
feasible tree. The V2G flow starts from the one-way day's optimum this way (fewer pivots, measured in
benchmarks/bench_large_station.py).
"""

from __future__ import annotations

import numpy as np

from ..errors import SolverError

try:
    from numba import njit
except ImportError:  # the V2G flow then is not offered (flow.v2g_available)
    njit = None

_NONE = -1
# A node of at least this many arcs is a hub (the V2G network's station steps, the grid, the
# shortfall: hundreds of arcs, every other node at most six), at most max(64, HUB_SHARE x sqrt(nodes))
# of them, those of most arcs (a pivot that moves hubs visits every hub once).
HUB_DEGREE = 16
HUB_SHARE = 2.0
# The block search's block: sqrt(arcs), at most BLOCK_MAX arcs (the fastest of those
# benchmarks/bench_netsimplex.py tries on the 1000- and 4000-vehicle V2G days; on the thesis day,
# sqrt(arcs) is faster: docs/station.md prints both).
BLOCK_MAX = 200


def available() -> bool:
    """Whether numba can be imported (the network simplex is compiled by it)."""
    return njit is not None


def _init_tree(src, dst, cap, cost, demand):  # pragma: no cover - compiled by numba
    """The arcs with the artificial ones appended (root ``n``) and the initial tree: every node below the
    root by its artificial arc, carrying its supply or demand (a strongly feasible tree)."""
    n, m = demand.shape[0], src.shape[0]
    root, M = n, m + n
    # node and arc indices in 32 bits (measured 5 % faster: less memory traffic), flows and costs in 64
    S, D, C, W = np.empty(M, np.int32), np.empty(M, np.int32), np.empty(M, np.int64), np.empty(M, np.int64)
    F = np.zeros(M, np.int64)
    S[:m], D[:m], C[:m], W[:m] = src, dst, cap, cost
    tot_cap, tot_w, tot_d = 0, 0, 0
    for k in range(m):
        tot_cap += cap[k]
        tot_w += abs(cost[k])
    for v in range(n):
        tot_d += abs(demand[v])
    # the artificial arcs: more capacity than any flow, a cost above any path's
    faux_c, faux_w = 3 * max(tot_cap, tot_d, 1), 3 * max(tot_w, 1)
    pi = np.zeros(n + 1, np.int64)
    tree = np.empty((6, n + 1), np.int32)  # parent, parent arc, subtree size, thread next, previous, last
    for v in range(n):
        e = m + v
        if demand[v] > 0:
            S[e], D[e], pi[v] = root, v, -faux_w
        else:
            S[e], D[e], pi[v] = v, root, faux_w
        C[e], W[e], F[e] = faux_c, faux_w, abs(demand[v])
        tree[0, v], tree[1, v], tree[2, v], tree[3, v], tree[4, v], tree[5, v] = root, e, 1, v + 1, v - 1, v
    tree[3, n - 1], tree[4, 0] = root, root
    tree[0, root], tree[1, root], tree[2, root], tree[3, root], tree[4, root], tree[5, root] = \
        _NONE, _NONE, n + 1, 0, n - 1, n - 1
    return S, D, C, W, F, pi, tree


def _init_given(src, dst, cap, cost, demand, flow0, pred):  # pragma: no cover - compiled by numba
    """The arcs as `_init_tree`'s, and the tree given by each node's arc to its parent (``pred``; -1: its
    artificial arc to the root) with the non-tree arcs' flows ``flow0`` (each 0 or its capacity). The tree
    arcs' flows follow from the balances. Returns the tree or, if it is not a strongly feasible one (an arc
    past its bounds, a zero arc directed away from the root, a full one towards it, a cycle), ok False."""
    n, m = demand.shape[0], src.shape[0]
    root = n
    S, D, C, W, F, pi, tree = _init_tree(src, dst, cap, cost, demand)
    parent, pedge, size, nxt, prv, last = tree[0], tree[1], tree[2], tree[3], tree[4], tree[5]
    intree = np.zeros(m, np.bool_)
    for v in range(n):
        a = pred[v]
        if a >= 0:
            if S[a] != v and D[a] != v:  # not an arc of v's
                return S, D, C, W, F, pi, tree, False
            intree[a] = True
            F[m + v] = 0  # its artificial arc is out of the tree, empty
            pedge[v] = a
            parent[v] = S[a] if D[a] == v else D[a]
        else:
            parent[v] = root
    # what the tree must bring into each node, given the other arcs' flows
    need = demand.copy()
    for k in range(m):
        F[k] = 0 if intree[k] else flow0[k]
        need[S[k]] += F[k]
        need[D[k]] -= F[k]
    # preorder by an explicit stack over each node's children (CSR)
    count = np.zeros(n + 2, np.int64)
    for v in range(n):
        count[parent[v] + 1] += 1
    for v in range(n + 1):
        count[v + 1] += count[v]
    kids, fill = np.empty(n, np.int32), count.copy()
    for v in range(n):
        kids[fill[parent[v]]] = v
        fill[parent[v]] += 1
    order, stack = np.empty(n + 1, np.int32), np.empty(n + 1, np.int32)
    top, seen = 1, 0
    stack[0] = root
    while top > 0:
        top -= 1
        u = stack[top]
        order[seen] = u
        seen += 1
        for r in range(count[u], count[u + 1]):
            stack[top] = kids[r]
            top += 1
    if seen != n + 1:  # a cycle among the given arcs: some nodes never reached from the root
        return S, D, C, W, F, pi, tree, False
    ok = True
    sub = np.zeros(n + 1, np.int64)
    for r in range(n, 0, -1):  # children before parents: subtree sizes, balances and tree flows
        v = order[r]
        sub[v] += need[v]
        e = pedge[v]
        if e >= m:  # the artificial arc: oriented so that its flow is not negative
            if sub[v] > 0:
                S[e], D[e], F[e] = root, v, sub[v]
            else:
                S[e], D[e], F[e] = v, root, -sub[v]
        else:
            F[e] = sub[v] if D[e] == v else -sub[v]
            if F[e] < 0 or F[e] > C[e] or (F[e] == 0 and D[e] == v) or (F[e] == C[e] and S[e] == v):
                ok = False
        sub[parent[v]] += sub[v]
    size[:] = 1
    for r in range(n, 0, -1):
        size[parent[order[r]]] += size[order[r]]
    for r in range(n + 1):
        v = order[r]
        nxt[v] = order[r + 1] if r < n else root
        prv[v] = order[r - 1] if r > 0 else order[n]
        last[v] = order[r + size[v] - 1]
        if r > 0:
            e, u = pedge[v], parent[v]
            pi[v] = W[e] + pi[u] if S[e] == v else pi[u] - W[e]
    pi[root] = 0
    parent[root], pedge[root] = _NONE, _NONE
    return S, D, C, W, F, pi, tree, ok


def _entering(S, D, W, F, pi, m, f, B):  # pragma: no cover - compiled by numba
    """Block search: the arc of most negative reduced cost among B from ``f`` (-1 if none)."""
    best, bi = 0, -1
    for r in range(B):
        k = f + r
        if k >= m:
            k -= m
        c = W[k] - pi[S[k]] + pi[D[k]]
        if F[k] != 0:
            c = -c
        if c < best:
            best, bi = c, k
    return bi


def _cycle(i, p, q, tree, Wn, We, Rn, Re):  # pragma: no cover - compiled by numba
    """The cycle of arc i = (p, q) with the tree, oriented from p to q: its nodes ``Wn`` and arcs ``We``
    (arc r traversed from node r), from their apex down to p, then i, then q back up. Returns (length,
    position of i)."""
    parent, pedge, size = tree[0], tree[1], tree[2]
    a, b = p, q
    while a != b:  # the lowest common ancestor, by subtree sizes
        if size[a] < size[b]:
            a = parent[a]
        elif size[a] > size[b]:
            b = parent[b]
        else:
            a, b = parent[a], parent[b]
    w = a
    npath, x = 0, p
    Rn[0] = p
    while x != w:
        Re[npath] = pedge[x]
        x = parent[x]
        npath += 1
        Rn[npath] = x
    for r in range(npath + 1):
        Wn[r] = Rn[npath - r]
    for r in range(npath):
        We[r] = Re[npath - 1 - r]
    le = npath
    We[le] = i
    le += 1
    L, x = npath + 1, q
    while x != w:
        We[le] = pedge[x]
        Wn[L] = x
        le += 1
        L += 1
        x = parent[x]
    return le, npath


def _leave_and_augment(S, C, F, Wn, We, le):  # pragma: no cover - compiled by numba
    """The leaving arc (the last blocking one in the cycle's orientation, which keeps the tree strongly
    feasible) and the flow sent round the cycle; returns its position."""
    jpos, delta = -1, 0
    for r in range(le - 1, -1, -1):
        e = We[r]
        res = C[e] - F[e] if S[e] == Wn[r] else F[e]
        if jpos < 0 or res < delta:
            delta, jpos = res, r
    if delta > 0:
        for r in range(le):
            e = We[r]
            if S[e] == Wn[r]:
                F[e] += delta
            else:
                F[e] -= delta
    return jpos


def _cut(s, t, tree):  # pragma: no cover - compiled by numba
    """Remove the tree arc from s to its child t: t's subtree leaves the thread."""
    parent, pedge, size, nxt, prv, last = tree[0], tree[1], tree[2], tree[3], tree[4], tree[5]
    size_t, prev_t, last_t = size[t], prv[t], last[t]
    next_last_t = nxt[last_t]
    parent[t], pedge[t] = _NONE, _NONE
    nxt[prev_t], prv[next_last_t] = next_last_t, prev_t
    nxt[last_t], prv[t] = t, last_t
    x = s
    while x != _NONE:
        size[x] -= size_t
        if last[x] == last_t:
            last[x] = prev_t
        x = parent[x]


def _reroot(q, tree, anc):  # pragma: no cover - compiled by numba
    """Make q the root of its (cut) subtree, reversing the path from the old root down to q."""
    parent, pedge, size, nxt, prv, last = tree[0], tree[1], tree[2], tree[3], tree[4], tree[5]
    na, x = 0, q
    while x != _NONE:
        anc[na] = x
        na += 1
        x = parent[x]
    for r in range(na - 1, 0, -1):
        pp, qq = anc[r], anc[r - 1]
        size_p, last_p, prev_q, last_q = size[pp], last[pp], prv[qq], last[qq]
        next_last_q = nxt[last_q]
        parent[pp], parent[qq] = qq, _NONE
        pedge[pp], pedge[qq] = pedge[qq], _NONE
        size[pp], size[qq] = size_p - size[qq], size_p
        nxt[prev_q], prv[next_last_q] = next_last_q, prev_q
        nxt[last_q], prv[qq] = qq, last_q
        if last_p == last_q:
            last[pp] = prev_q
            last_p = prev_q
        prv[pp], nxt[last_q] = last_q, pp
        nxt[last_p], prv[qq] = qq, last_p
        last[qq] = last_p
    return na


def _hang(i, p, q, tree):  # pragma: no cover - compiled by numba
    """Hang the subtree rooted at q below p by the entering arc i."""
    parent, pedge, size, nxt, prv, last = tree[0], tree[1], tree[2], tree[3], tree[4], tree[5]
    last_p, size_q, last_q = last[p], size[q], last[q]
    next_last_p = nxt[last_p]
    parent[q], pedge[q] = p, i
    nxt[last_p], prv[q] = q, last_p
    prv[next_last_p], nxt[last_q] = last_q, next_last_p
    x = p
    while x != _NONE:
        size[x] += size_q
        if last[x] == last_p:
            last[x] = last_q
        x = parent[x]


def _shift(q, d, tree, pi, n):  # pragma: no cover - compiled by numba
    """Potentials of q's subtree by d, or (the same, potentials being relative) the rest by -d,
    whichever is smaller."""
    nxt, last, size = tree[3], tree[5], tree[2]
    if 2 * size[q] <= n + 1:
        x, lq = q, last[q]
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


def _entering_hubs(S, D, W, F, PH, HR, m, f, B):  # pragma: no cover - compiled by numba
    """`_entering` with each node's potential held as its hub's (``PH``) plus its own offset (`_hub_update`)."""
    best, bi = 0, -1
    for r in range(B):
        k = f + r
        if k >= m:
            k -= m
        u, v = S[k], D[k]
        c = W[k] - PH[HR[u, 0]] - HR[u, 1] + PH[HR[v, 0]] + HR[v, 1]
        if F[k] != 0:
            c = -c
        if c < best:
            best, bi = c, k
    return bi


def _hub_init(tree, pi, hix, HR, PH, hp, n):  # pragma: no cover - compiled by numba
    """Each node's hub (itself if it is one, else its nearest hub ancestor; by index, ``hix``) and its
    offset from the potentials ``pi``, and each hub's nearest hub above (``hp``), walking the tree in
    thread order (parents before children)."""
    parent, nxt = tree[0], tree[3]
    x = n
    while True:
        u = parent[x]
        if hix[x] >= 0:
            HR[x, 0], HR[x, 1], PH[hix[x]] = hix[x], 0, pi[x]
            hp[hix[x]] = -1 if u < 0 else (hix[u] if hix[u] >= 0 else HR[u, 0])
        else:
            h = hix[u] if hix[u] >= 0 else HR[u, 0]
            HR[x, 0], HR[x, 1] = h, pi[x] - PH[h]
        x = nxt[x]
        if x == n:
            break


def _hub_update(p, d, tree, anc, na, hix, HR, PH, hp, top, memo, val, epoch):  # pragma: no cover - compiled by numba
    """Potentials of the subtree hung below p (rooted at anc[0], down the rerooted path anc[:na]) by d,
    each node's potential being its hub's ``PH`` plus its offset ``HR[., 1]``: the hubs in the subtree
    move by d, and only the nodes whose nearest hub changes (the path's nodes that are not hubs and
    what hangs below them down to the next hubs) get new hubs and offsets. The hubs whose nearest hub
    above changes are among the path's and those hanging from these nodes (``hp``); the subtree's
    topmost hubs are marked, and every hub below one of them moves. Returns the nodes touched."""
    nxt, last = tree[3], tree[5]
    touched, found = 0, False
    up = hix[p] if hix[p] >= 0 else HR[p, 0]  # the hub above the path's top node (outside the subtree)
    inside = False
    for r in range(na):
        y = anc[r]
        if hix[y] >= 0:
            hp[hix[y]] = up
            if not inside:
                top[hix[y]], found = epoch, True
            up, inside = hix[y], True
            continue
        # y and what hangs below it down to the next hubs: their hub is `up`
        below = anc[r + 1] if r + 1 < na else -1
        x, end = y, nxt[last[y]]
        while x != end:
            if x != y and (x == below or hix[x] >= 0):
                if x != below:
                    hp[hix[x]] = up
                    if not inside:
                        top[hix[x]], found = epoch, True
                x = nxt[last[x]]
                continue
            old = PH[HR[x, 0]] + HR[x, 1]
            HR[x, 0] = up
            HR[x, 1] = old - PH[up] + (0 if inside else d)
            touched += 1
            x = nxt[x]
    if found:  # every hub below a topmost one moves by d: up the hubs' tree to a mark or the root
        H = hp.shape[0]
        for h in range(H):
            x = h
            while x >= 0 and top[x] != epoch and memo[x] != epoch:
                x = hp[x]
            res = False if x < 0 else (top[x] == epoch or val[x])
            x = h
            while x >= 0 and top[x] != epoch and memo[x] != epoch:
                memo[x], val[x] = epoch, res
                x = hp[x]
            if res:
                PH[h] += d
        touched += H
    return touched


def _simplex(src, dst, cap, cost, demand, max_pivots, flow0, pred, hub, block):  # pragma: no cover - compiled by numba
    n, m = demand.shape[0], src.shape[0]
    warm = pred.shape[0] == n
    if warm:
        S, D, C, W, F, pi, tree, warm = _init_given(src, dst, cap, cost, demand, flow0, pred)
    if not warm:
        S, D, C, W, F, pi, tree = _init_tree(src, dst, cap, cost, demand)
    Wn, We, Rn, Re, anc = (np.empty(n + 2, np.int32), np.empty(n + 2, np.int32), np.empty(n + 2, np.int32),
                           np.empty(n + 2, np.int32), np.empty(n + 2, np.int32))
    H = 0
    hix = np.full(n + 1, -1, np.int32)  # each hub's index among the hubs, -1 elsewhere
    for v in range(n + 1):
        if hub[v]:
            hix[v] = H
            H += 1
    use_hubs = H > 1  # the root and at least one node of the network
    HR = np.zeros((n + 1 if use_hubs else 1, 2), np.int64)  # each node's hub and offset
    PH, hp = np.zeros(H, np.int64), np.full(H, -1, np.int64)
    top, memo, val = np.full(H, -1, np.int64), np.full(H, -1, np.int64), np.zeros(H, np.bool_)
    if use_hubs:
        _hub_init(tree, pi, hix, HR, PH, hp, n)
    B = min(max(10, int(np.ceil(np.sqrt(m)))), block, max(m, 1))
    nblocks = (m + B - 1) // B
    f, miss, pivots, shifted = 0, 0, 0, 0
    while miss < nblocks:
        if pivots >= max_pivots:
            break
        if use_hubs:
            i = _entering_hubs(S, D, W, F, PH, HR, m, f, B)
        else:
            i = _entering(S, D, W, F, pi, m, f, B)
        f += B
        if f >= m:
            f -= m
        if i < 0:
            miss += 1
            continue
        miss = 0
        pivots += 1
        p, q = (S[i], D[i]) if F[i] == 0 else (D[i], S[i])
        le, ipos = _cycle(i, p, q, tree, Wn, We, Rn, Re)
        jpos = _leave_and_augment(S, C, F, Wn, We, le)
        j, s = We[jpos], Wn[jpos]
        if i == j:
            continue
        t = D[j] if S[j] == s else S[j]
        if tree[0, t] != s:
            s, t = t, s
        if ipos > jpos:
            p, q = q, p
        if use_hubs:
            pp, pq = PH[HR[p, 0]] + HR[p, 1], PH[HR[q, 0]] + HR[q, 1]
        else:
            pp, pq = pi[p], pi[q]
        d = pp - W[i] - pq if q == D[i] else pp + W[i] - pq
        _cut(s, t, tree)
        na = _reroot(q, tree, anc)
        _hang(i, p, q, tree)
        if use_hubs:
            shifted += _hub_update(p, d, tree, anc, na, hix, HR, PH, hp, top, memo, val, pivots)
        else:
            shifted += min(tree[2, q], n + 1 - tree[2, q])  # the nodes whose potentials _shift moves
            _shift(q, d, tree, pi, n)
    if use_hubs:
        for v in range(n + 1):
            pi[v] = PH[HR[v, 0]] + HR[v, 1]
    finished = pivots < max_pivots or miss >= nblocks
    feasible = True
    for v in range(n):
        if F[m + v] != 0:
            feasible = False
    return F[:m].copy(), feasible, pivots, finished, warm, pi[:n] - pi[n], shifted


if njit is not None:
    _init_tree, _entering, _cycle, _leave_and_augment, _cut, _reroot, _hang, _shift, _entering_hubs = (
        njit(cache=True, inline="always")(fn) for fn in (_init_tree, _entering, _cycle, _leave_and_augment, _cut,
                                                          _reroot, _hang, _shift, _entering_hubs))
    _hub_init, _hub_update = njit(cache=True)(_hub_init), njit(cache=True)(_hub_update)
    _init_given = njit(cache=True)(_init_given)
    _simplex = njit(cache=True)(_simplex)


def min_cost_flow(tails: np.ndarray, heads: np.ndarray, capacities: np.ndarray, costs: np.ndarray,
                  supplies: np.ndarray, *, max_pivots: int = 1 << 62,
                  start: tuple[np.ndarray, np.ndarray] | None = None, duals: bool = False,
                  scan: np.ndarray | None = None, info: dict | None = None,
                  hubs: np.ndarray | None = None) -> tuple:
    """The minimum-cost flow of a network: arcs ``tails`` -> ``heads`` with integer ``capacities`` and
    integer unit ``costs``, node ``supplies`` (positive: sent, negative: received; they sum to zero).
    Returns (flow per arc, feasible, pivots). Arcs of capacity 0 and self-loops carry nothing.

    ``start`` = (flows, parent arcs): a first basis instead of the artificial one (a crash start): each
    node's arc to its parent in a spanning tree (-1: the root's artificial arc) and every other arc's
    flow, 0 or its capacity; the tree's flows follow. If that tree is not strongly feasible, the
    artificial start is taken (``info["start"]`` says which ran: "given" or "artificial").

    ``duals``: also the node potentials ``pi`` (int64) of the optimal tree, a fourth item: each arc's
    reduced cost ``cost - pi[tail] + pi[head]`` is >= 0 where it is empty and <= 0 where it is full.

    ``scan``: the order in which the block search prices the arcs (a permutation of them; default as
    given). It changes the path, not the optimum: an order that keeps the arcs round one node together
    takes fewer pivots (the V2G flow's `_scan_order`).

    ``hubs``: which nodes hold their potential for the nodes below them in the tree (a mask; default:
    the nodes of at least `HUB_DEGREE` arcs, `_hubs`). It changes the work, not the path.

    ``info``: a dict to fill with how the solve went ("start", "pivots", "hubs", and "shifted": the
    nodes whose potentials the pivots' updates touched)."""
    if njit is None:
        raise SolverError("the network simplex needs numba (pip install numba)")
    supplies = np.asarray(supplies, np.int64)
    if int(supplies.sum()) != 0:
        raise SolverError(f"network simplex: supplies sum to {int(supplies.sum())}, not 0")
    tails, heads = np.asarray(tails, np.int64), np.asarray(heads, np.int64)
    caps = np.asarray(capacities, np.int64)
    keep = np.flatnonzero((caps > 0) & (tails != heads))
    if scan is not None:
        rank = np.empty(len(tails), np.int64)
        rank[np.asarray(scan, np.int64)] = np.arange(len(tails))
        keep = keep[np.argsort(rank[keep], kind="stable")]
    flows = np.zeros(len(tails), np.int64)
    if not len(supplies):
        return (flows, True, 0, np.zeros(0, np.int64)) if duals else (flows, True, 0)
    if len(supplies) + len(tails) >= 2 ** 31 - 2:
        raise SolverError(f"network simplex: {len(supplies)} nodes and {len(tails)} arcs are past its 32-bit indices")
    flow0, pred = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if start is not None:
        # the given arcs renumbered as kept; a parent arc of capacity 0 is replaced by the artificial one
        where = np.full(len(tails), -1, np.int64)
        where[keep] = np.arange(len(keep))
        given = np.asarray(start[1], np.int64)
        pred = np.where(given >= 0, where[np.maximum(given, 0)], -1)
        flow0 = np.asarray(start[0], np.int64)[keep]
    if hubs is not None and np.shape(hubs) != (len(supplies),):
        raise SolverError(f"network simplex: hubs has shape {np.shape(hubs)}, not one flag a node ({len(supplies)})")
    hub = _hubs(tails[keep], heads[keep], len(supplies)) if hubs is None else np.r_[np.asarray(hubs, bool), True]
    got, feasible, pivots, finished, warm, pi, shifted = _simplex(tails[keep], heads[keep], caps[keep],
                                                     np.asarray(costs, np.int64)[keep], -supplies, int(max_pivots),
                                                     flow0, pred, hub, BLOCK_MAX)
    if info is not None:
        info.update(start="given" if warm else "artificial", pivots=int(pivots), shifted=int(shifted),
                    hubs=int(hub.sum()) - 1)
    if not finished:
        raise SolverError(f"network simplex: stopped after {pivots} pivots (max_pivots)")
    flows[keep] = got
    if duals:
        return flows, bool(feasible), int(pivots), pi
    return flows, bool(feasible), int(pivots)


def _hubs(tails: np.ndarray, heads: np.ndarray, n: int) -> np.ndarray:
    """The default hubs (a mask over the nodes and the root, which is one): the nodes of at least
    `HUB_DEGREE` arcs, the max(64, HUB_SHARE x sqrt(n)) of most arcs if there are more."""
    deg = np.bincount(tails, minlength=n) + np.bincount(heads, minlength=n)
    cand = np.flatnonzero(deg >= HUB_DEGREE)
    limit = max(64, int(HUB_SHARE * np.sqrt(n)))
    if len(cand) > limit:
        cand = cand[np.argsort(-deg[cand], kind="stable")[:limit]]
    hub = np.zeros(n + 1, np.bool_)
    hub[cand] = True
    hub[n] = True
    return hub


def warm() -> None:
    """Compile (or load from numba's cache) the simplex now rather than inside the first solve."""
    if njit is not None:
        min_cost_flow(np.array([0]), np.array([1]), np.array([1]), np.array([1]), np.array([1, -1]))
