"""Target ordering (the paper's Algorithm 1, and a better one).

Both orderings build an open path: a fixed start, every target once, a fixed final point.

- ``paper``: the paper's greedy nearest neighbour with its cost estimate: the straight length,
  plus ``width + height`` of the bounding box of every zone the straight segment enters.
- ``best``: exact (Held-Karp) up to 9 targets; beyond, nearest neighbour, 2-opt and Or-opt on
  the **true** leg costs (exact shortest path lengths), then seeded iterated local search
  (local double-bridge kicks). True costs are
  computed lazily: the straight distance is a lower bound, so a move whose lower-bound gain
  is not positive is rejected without routing anything.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable

import numpy as np
import shapely

from planner_core.field import FloatArray, ObstacleField

EPS = 1e-9


def paper_cost(field: ObstacleField, a: tuple[float, float], b: tuple[float, float]) -> float:
    """Straight length + (width + height) of each zone's bounding box the segment enters."""
    cost = math.dist(a, b)
    if a == b or not field.zone_shapes:
        return cost
    line = shapely.LineString([a, b])
    for zi in field.zone_tree.query(line, predicate="intersects"):
        shape = field.zone_shapes[int(zi)]
        if shapely.relate_pattern(line, shape, "T********"):
            xmin, ymin, xmax, ymax = shape.bounds
            cost += (xmax - xmin) + (ymax - ymin)
    return cost


def nearest_neighbour(n: int, cost: Callable[[int, int], float], start: int) -> list[int]:
    """Greedy nearest neighbour over nodes ``0..n-1`` from ``start`` (a node id >= n)."""
    left = list(range(n))
    seq: list[int] = []
    cur = start
    while left:
        best = min(left, key=lambda t: (cost(cur, t), t))
        seq.append(best)
        left.remove(best)
        cur = best
    return seq


class LazyCosts:
    """Symmetric true costs, computed on first use, with a Euclidean lower bound.

    ``true(i, j)`` may be ``inf`` (no path); ``lb(i, j)`` never exceeds ``true(i, j)``.
    """

    def __init__(self, xy: FloatArray, true_cost: Callable[[int, int], float],
                 free_node: int | None = None, matrix: FloatArray | None = None) -> None:
        diff = xy[:, None, :] - xy[None, :, :]
        self.lb_matrix: FloatArray = np.hypot(diff[..., 0], diff[..., 1])
        if free_node is not None:  # a node joined to every other at no cost
            self.lb_matrix[free_node, :] = 0.0
            self.lb_matrix[:, free_node] = 0.0
        self.lb_rows: list[list[float]] = self.lb_matrix.tolist()
        m = len(xy)
        #: every true cost known up front (``matrix``, symmetric): the local search then reads
        #: the rows directly (the same moves: a lower bound only ever skips a non-improving one)
        self.complete = matrix is not None
        if matrix is not None:
            full = np.array(matrix, dtype=np.float64).reshape(m, m)
            if free_node is not None:
                full[free_node, :] = 0.0
                full[:, free_node] = 0.0
            self._known: list[list[float]] = full.tolist()
        else:
            self._known = [[-1.0] * m for _ in range(m)]
        self._true = true_cost
        self.evaluations = 0

    def lb(self, i: int, j: int) -> float:
        return self.lb_rows[i][j]

    def true(self, i: int, j: int) -> float:
        got = self._known[i][j]
        if got < 0:
            got = self._true(i, j) if i < j else self._true(j, i)
            self._known[i][j] = self._known[j][i] = got
            self.evaluations += 1
        return got

    def lazy_nearest(self, cur: int, left: list[int]) -> int:
        """The node of ``left`` with the least true cost from ``cur`` (ties: smallest id)."""
        cand = sorted(left, key=lambda t: (self.lb(cur, t), t))
        best, best_cost = cand[0], self.true(cur, cand[0])
        for t in cand[1:]:
            if self.lb(cur, t) > best_cost + EPS:
                break
            c = self.true(cur, t)
            if c < best_cost - EPS or (abs(c - best_cost) <= EPS and t < best):
                best, best_cost = t, c
        return best


def path_cost(seq: list[int], costs: LazyCosts) -> float:
    return sum(costs.true(seq[i], seq[i + 1]) for i in range(len(seq) - 1))


class _Tour:
    """An open path ``seq`` with fixed ends and the position of every node in it."""

    def __init__(self, seq: list[int]) -> None:
        self.seq = seq
        self.pos = {v: k for k, v in enumerate(seq)}

    def reverse(self, i: int, j: int) -> None:
        """Reverse ``seq[i..j]`` (inclusive)."""
        s = self.seq
        s[i:j + 1] = s[i:j + 1][::-1]
        for k in range(i, j + 1):
            self.pos[s[k]] = k

    def move(self, i: int, k: int, after: int, flip: bool) -> None:
        """Move ``seq[i:i+k]`` (optionally reversed) to just after position ``after``."""
        s = self.seq
        seg = s[i:i + k]
        if flip:
            seg.reverse()
        rest = s[:i] + s[i + k:]
        at = after + 1 if after < i else after + 1 - k
        s[:] = rest[:at] + seg + rest[at:]
        lo, hi = min(i, at), max(i + k, at + k)
        for t in range(lo, hi):
            self.pos[s[t]] = t


def _improve_at(t: _Tour, a: int, costs: LazyCosts, neigh: list[list[int]]) -> list[int]:
    """Apply the first improving 2-opt or Or-opt move involving node ``a``.

    Returns the nodes whose incident edges changed (empty: no improving move).
    """
    c, lb = costs.true, costs.lb
    s, pos = t.seq, t.pos
    last = len(s) - 1
    i = pos[a]
    for nb in neigh[a]:
        j = pos.get(nb)
        if j is None:
            continue
        # 2-opt: edges (p, p+1) and (q, q+1) become (p, q) and (p+1, q+1).
        for p, q in ((i, j) if i < j else (j, i), (i - 1, j - 1) if i < j else (j - 1, i - 1)):
            if p < 0 or q > last - 1 or q - p < 2:
                continue
            sp, sp1, sq, sq1 = s[p], s[p + 1], s[q], s[q + 1]
            old = c(sp, sp1) + c(sq, sq1)
            if lb(sp, sq) + lb(sp1, sq1) >= old - EPS:
                continue
            if c(sp, sq) + c(sp1, sq1) < old - EPS:
                t.reverse(p + 1, q)
                return [sp, sp1, sq, sq1]
    # Or-opt: move a segment of 1..3 nodes that starts or ends at ``a`` next to a neighbour.
    for k in (1, 2, 3):
        for i0 in (i, i - k + 1):
            if i0 < 1 or i0 + k > last:
                continue
            seg0, seg1 = s[i0], s[i0 + k - 1]
            before, after = s[i0 - 1], s[i0 + k]
            removal = c(before, seg0) + c(seg1, after)
            joined_lb = lb(before, after)
            for nb in neigh[a]:
                j0 = pos.get(nb)
                if j0 is None:
                    continue
                for j in (j0 - 1, j0):
                    if j < 0 or j >= last or i0 - 1 <= j <= i0 + k - 1:
                        continue
                    u, v = s[j], s[j + 1]
                    old = removal + c(u, v)
                    for first, end, flip in ((seg0, seg1, False), (seg1, seg0, True)):
                        if joined_lb + lb(u, first) + lb(end, v) >= old - EPS:
                            continue
                        if c(before, after) + c(u, first) + c(end, v) < old - EPS:
                            t.move(i0, k, j, flip)
                            return [before, after, u, v, seg0, seg1]
    return []


def _improve_at_known(t: _Tour, a: int, rows: list[list[float]],
                      neigh: list[list[int]]) -> list[int]:
    """:func:`_improve_at` on a complete cost matrix ``rows``: the same moves tried in the
    same order (the lower-bound tests there only skip moves that do not improve)."""
    s, pos = t.seq, t.pos
    last = len(s) - 1
    i = pos[a]
    lim = EPS
    # the neighbours' positions, once (the tour only changes when a move is made: return)
    near = [j for j in (pos.get(nb) for nb in neigh[a]) if j is not None]
    for j in near:
        for p, q in ((i, j) if i < j else (j, i), (i - 1, j - 1) if i < j else (j - 1, i - 1)):
            if p < 0 or q > last - 1 or q - p < 2:
                continue
            sp, sp1, sq, sq1 = s[p], s[p + 1], s[q], s[q + 1]
            rp, rp1 = rows[sp], rows[sp1]
            if rp[sq] + rp1[sq1] < rp[sp1] + rows[sq][sq1] - lim:
                t.reverse(p + 1, q)
                return [sp, sp1, sq, sq1]
    # the insertion edges (j, j + 1) next to the neighbours, in the order they are tried,
    # each once (a repeat would test the same move again on the same tour)
    seen: set[int] = set()
    slots: list[tuple[int, int, int, float]] = []
    for j0 in near:
        for j in (j0 - 1, j0):
            if 0 <= j < last and j not in seen:
                seen.add(j)
                u, v = s[j], s[j + 1]
                slots.append((j, u, v, rows[u][v]))
    # k = 1: the segment is the node itself, tried once and unflipped (both tries, and both
    # orientations, are the same sum of the same three numbers)
    if 1 <= i < last:
        before, after = s[i - 1], s[i + 1]
        removal = rows[before][a] + rows[a][after]
        joined = rows[before][after]
        r0 = rows[a]
        for j, u, v, ruv in slots:
            if i - 1 <= j <= i:
                continue
            if joined + r0[u] + r0[v] < removal + ruv - lim:
                t.move(i, 1, j, False)
                return [before, after, u, v, a, a]
    for k in (2, 3):
        for i0 in (i, i - k + 1):
            if i0 < 1 or i0 + k > last:
                continue
            seg0, seg1 = s[i0], s[i0 + k - 1]
            before, after = s[i0 - 1], s[i0 + k]
            removal = rows[before][seg0] + rows[seg1][after]
            joined = rows[before][after]
            r0, r1 = rows[seg0], rows[seg1]
            lo_j, hi_j = i0 - 1, i0 + k - 1
            for j, u, v, ruv in slots:
                if lo_j <= j <= hi_j:
                    continue
                old = removal + ruv - lim
                if joined + r0[u] + r1[v] < old:
                    t.move(i0, k, j, False)
                    return [before, after, u, v, seg0, seg1]
                if joined + r1[u] + r0[v] < old:
                    t.move(i0, k, j, True)
                    return [before, after, u, v, seg0, seg1]
    return []


def _local_search(seq: list[int], costs: LazyCosts, neigh: list[list[int]],
                  focus: list[int] | None = None) -> None:
    """2-opt + Or-opt to a local optimum, driven by a queue of nodes to look at.

    ``seq[0]`` and ``seq[-1]`` stay fixed. ``focus``: the nodes to look at first (default:
    all); a node goes back on the queue whenever one of its edges changes.
    """
    t = _Tour(seq)
    queue = deque(seq if focus is None else focus)
    queued = set(queue)
    while queue:
        a = queue.popleft()
        queued.discard(a)
        touched = (_improve_at_known(t, a, costs._known, neigh) if costs.complete
                   else _improve_at(t, a, costs, neigh))
        for v in touched:
            if v not in queued:
                queued.add(v)
                queue.append(v)
        if touched and a not in queued:
            queued.add(a)
            queue.append(a)


#: Up to this many targets ``best`` is exact (Held-Karp dynamic programme on true costs).
EXACT_MAX_TARGETS = 9


def exact_order(costs: LazyCosts, n: int, start: int, final: int) -> list[int]:
    """The optimal open path start -> all of ``0..n-1`` -> final (Held-Karp, O(2^n n^2))."""
    c = costs.true
    full = (1 << n) - 1
    dp: dict[tuple[int, int], tuple[float, int]] = {
        (1 << j, j): (c(start, j), -1) for j in range(n)}
    for mask in range(1, full + 1):
        for j in range(n):
            cur = dp.get((mask, j))
            if cur is None:
                continue
            for k in range(n):
                if mask & (1 << k):
                    continue
                key = (mask | (1 << k), k)
                cand = cur[0] + c(j, k)
                if key not in dp or cand < dp[key][0] - EPS:
                    dp[key] = (cand, j)
    last = min(range(n), key=lambda j: (dp[(full, j)][0] + c(j, final), j))
    seq = [last]
    mask = full
    while dp[(mask, seq[-1])][1] >= 0:
        prev = dp[(mask, seq[-1])][1]
        mask &= ~(1 << seq[-1])
        seq.append(prev)
    return seq[::-1]


def best_order(costs: LazyCosts, n: int, start: int, final: int, kicks: int,
               seed: int, neighbours: int = 10) -> list[int]:
    """Visiting order of nodes ``0..n-1`` from ``start`` to ``final`` on true costs.

    Exact for ``n <= EXACT_MAX_TARGETS``; otherwise nearest neighbour, local search and
    ``kicks`` seeded iterated-local-search kicks.
    """
    if n <= 1:
        return list(range(n))
    if n <= EXACT_MAX_TARGETS:
        return exact_order(costs, n, start, final)
    left = list(range(n))
    seq = [start]
    while left:
        nxt = costs.lazy_nearest(seq[-1], left)
        seq.append(nxt)
        left.remove(nxt)
    seq.append(final)
    order = np.argsort(costs.lb_matrix, axis=1, kind="stable")
    neigh = [[v for v in row if v != u][:neighbours] for u, row in enumerate(order.tolist())]
    _local_search(seq, costs, neigh)
    best, best_len = seq[:], path_cost(seq, costs)
    rng = random.Random(seed)
    for _ in range(kicks if n >= 8 else 0):
        cand = best[:]
        # A local double bridge: three cuts within a short window, so the new edges join
        # near nodes (their true costs are cheap and often known already).
        span = min(n - 1, 3 * 10)
        a = rng.randrange(2, n + 1 - min(span, n - 2) + 1) if n > 3 else 2
        b, d = sorted(rng.sample(range(a + 1, min(a + span, n + 1) + 1), 2))
        cand[1:n + 1] = cand[1:a] + cand[b:d] + cand[a:b] + cand[d:n + 1]
        touched = [cand[x] for x in {a - 1, a, b - 1, b, d - 1, d} if 0 <= x <= n + 1]
        _local_search(cand, costs, neigh, touched)
        length = path_cost(cand, costs)
        if length < best_len - EPS:
            best, best_len = cand, length
    return best[1:-1]
