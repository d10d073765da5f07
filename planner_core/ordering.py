"""Target ordering (the paper's Algorithm 1, and a better one).

Both orderings build an open path: a fixed start, every target once, a fixed final point.

- ``paper``: the paper's greedy nearest neighbour with its cost estimate: the straight length,
  plus ``width + height`` of the bounding box of every zone the straight segment enters.
- ``best``: nearest neighbour, 2-opt and Or-opt on the **true** leg costs (exact shortest
  path lengths), then seeded iterated local search (double-bridge kicks). True costs are
  computed lazily: the straight distance is a lower bound, so a move whose lower-bound gain
  is not positive is rejected without routing anything.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import numpy as np
import shapely

from planner_core.field import FloatArray, ObstacleField

EPS = 1e-9


def paper_cost(field: ObstacleField, a: tuple[float, float], b: tuple[float, float]) -> float:
    """Straight length + (width + height) of each zone's bounding box the segment enters."""
    line = shapely.LineString([a, b]) if a != b else None
    cost = math.dist(a, b)
    if line is None or not field.zone_shapes:
        return cost
    for shape in field.zone_shapes:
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

    def __init__(self, xy: FloatArray, true_cost: Callable[[int, int], float]) -> None:
        diff = xy[:, None, :] - xy[None, :, :]
        self.lb_matrix: FloatArray = np.hypot(diff[..., 0], diff[..., 1])
        self._known: dict[tuple[int, int], float] = {}
        self._true = true_cost
        self.evaluations = 0

    def lb(self, i: int, j: int) -> float:
        return float(self.lb_matrix[i, j])

    def true(self, i: int, j: int) -> float:
        key = (i, j) if i < j else (j, i)
        got = self._known.get(key)
        if got is None:
            got = self._true(*key)
            self._known[key] = got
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


def _local_search(seq: list[int], costs: LazyCosts, neigh: list[list[int]]) -> None:
    """2-opt and Or-opt (segments of 1..3) to a local optimum; ends ``seq[0]``/``seq[-1]`` fixed."""
    improved = True
    while improved:
        improved = _two_opt(seq, costs, neigh) | _or_opt(seq, costs, neigh)


def _gain_possible(old: float, new_lb: float) -> bool:
    return new_lb < old - EPS


def _two_opt(seq: list[int], costs: LazyCosts, neigh: list[list[int]]) -> bool:
    c, lb = costs.true, costs.lb
    last = len(seq) - 1
    any_move = False
    changed = True
    while changed:
        changed = False
        pos = {v: k for k, v in enumerate(seq)}
        for i in range(last + 1):
            a = seq[i]
            for nb in neigh[a]:
                j = pos.get(nb)
                if j is None:
                    continue
                for p, q in (sorted((i, j)), sorted((i - 1, j - 1))):
                    if p < 0 or q > last - 1 or q - p < 2:
                        continue
                    old = c(seq[p], seq[p + 1]) + c(seq[q], seq[q + 1])
                    if not _gain_possible(old, lb(seq[p], seq[q]) + lb(seq[p + 1], seq[q + 1])):
                        continue
                    new = c(seq[p], seq[q]) + c(seq[p + 1], seq[q + 1])
                    if new < old - EPS:
                        seq[p + 1:q + 1] = seq[p + 1:q + 1][::-1]
                        changed = any_move = True
                        break
                if changed:
                    break
            if changed:
                break
    return any_move


def _or_opt(seq: list[int], costs: LazyCosts, neigh: list[list[int]]) -> bool:
    c, lb = costs.true, costs.lb
    any_move = False
    changed = True
    while changed:
        changed = False
        last = len(seq) - 1
        for k in (1, 2, 3):
            for i in range(1, last - k + 1):
                seg = seq[i:i + k]
                before, after = seq[i - 1], seq[i + k]
                removal = c(before, seg[0]) + c(seg[-1], after)
                if not math.isfinite(removal):
                    continue
                pos = {v: t for t, v in enumerate(seq)}
                for nb in set(neigh[seg[0]] + neigh[seg[-1]]):
                    j0 = pos.get(nb)
                    if j0 is None:
                        continue
                    for j in (j0 - 1, j0):
                        if j < 0 or j >= last or i - 1 <= j <= i + k - 1:
                            continue
                        u, v = seq[j], seq[j + 1]
                        for first, endseg in ((seg[0], seg[-1]), (seg[-1], seg[0])):
                            old = removal + c(u, v)
                            new_lb = lb(before, after) + lb(u, first) + lb(endseg, v)
                            if not _gain_possible(old, new_lb):
                                continue
                            new = c(before, after) + c(u, first) + c(endseg, v)
                            if new < old - EPS:
                                moved = seg if first == seg[0] else seg[::-1]
                                rest = seq[:i] + seq[i + k:]
                                at = j + 1 if j < i else j + 1 - k
                                seq[:] = rest[:at] + moved + rest[at:]
                                changed = any_move = True
                                break
                        if changed:
                            break
                    if changed:
                        break
                if changed:
                    break
            if changed:
                break
    return any_move


def best_order(costs: LazyCosts, n: int, start: int, final: int, kicks: int,
               seed: int, neighbours: int = 12) -> list[int]:
    """Visiting order of nodes ``0..n-1`` from ``start`` to ``final`` on true costs."""
    if n <= 1:
        return list(range(n))
    left = list(range(n))
    seq = [start]
    while left:
        nxt = costs.lazy_nearest(seq[-1], left)
        seq.append(nxt)
        left.remove(nxt)
    seq.append(final)
    m = costs.lb_matrix.shape[0]
    neigh = [[int(v) for v in np.argsort(costs.lb_matrix[u])[1:neighbours + 1] if v < m]
             for u in range(m)]
    _local_search(seq, costs, neigh)
    best, best_len = seq[:], path_cost(seq, costs)
    rng = random.Random(seed)
    inner = n  # positions 1..n
    for _ in range(kicks if inner >= 8 else 0):
        cand = best[:]
        a, b, d = sorted(rng.sample(range(2, inner + 1), 3))
        cand[1:inner + 1] = cand[1:a] + cand[b:d] + cand[a:b] + cand[d:inner + 1]
        _local_search(cand, costs, neigh)
        length = path_cost(cand, costs)
        if length < best_len - EPS:
            best, best_len = cand, length
    return best[1:-1]
