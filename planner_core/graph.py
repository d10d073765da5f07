"""One exact reduced visibility graph per obstacle field, and shortest paths from every stop.

The graph's nodes are the field's corners (``ObstacleField.corner_xy``, one per free wedge at a
pinch); an edge joins two corners whose segment is clear and tangent at both ends (the
*reduced*, or bitangent, visibility graph): a Euclidean shortest path bends only at corners,
arriving and leaving tangentially, so it is a path in this graph. Invariants:

- ``edges`` is exactly the set of corner pairs ``i < j`` that the field's tangency cull keeps
  and :meth:`ObstacleField.blocking` calls clear (decisive floating-point tests, GEOS for the
  near-degenerate ones): the same tests as the lazy router, on every corner at once.
- Candidates are culled before any exact test, by decisive tests only: the segment must leave
  both corners outside the zone's wedge and on one side of both neighbours (tangency).
- :func:`updated` derives the graph of a changed field from the graph of the old one: an edge
  whose segment misses every changed zone (closed bounding box) and whose corners are
  unchanged keeps its status; only the others are tested. The result equals a graph built
  from scratch (the property tests compare edge sets).

:class:`StopPaths` adds the stops (start, targets, final) and runs one compiled multi-source
Dijkstra (``scipy.sparse.csgraph``) from every stop: the exact cost matrix and every leg.
A stop has an *out* node (edges to the corners and stops it sees) and an *in* node (edges
from them), so a path never passes through another stop.

State shared by every caller in the process: ``_GAVE_UP`` remembers the fields (by their
zones' exact geometry, margin, bounds and the bound's settings) whose fresh graph
:func:`graph_if_within` gave up for the lazy router. Each verdict is a function of its key
alone, so the planner's results do not depend on the call history; only the work does.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planner_core.field import (
    BoolArray,
    FloatArray,
    IntArray,
    ObstacleField,
    _abs_max,
    _cross,
    take_rows,
)
from planner_core.horizon import (
    NEAREST_ZONES,
    NEAREST_ZONES_WIDE,
    Occluders,
    ball_pairs,
    bins_and_lengths,
    corner_horizons,
    horizons,
    proved_blocked,
    proved_blocked_by,
    reach,
)
from planner_core.zones import XY

#: Pairs handled per numpy batch (bounded memory: a few hundred MB at most).
CHUNK_PAIRS = 400_000


def corner_keys(fld: ObstacleField) -> FloatArray:
    """Per corner: its point and the two neighbours that define its wedge, (n, 6)."""
    return np.hstack([fld.corner_xy, fld.corner_prev, fld.corner_next]).reshape(-1, 6)


def _surely_not_tangent(fld: ObstacleField, k: IntArray, here: FloatArray,
                        other: FloatArray) -> BoolArray:
    """The segment from corner ``k`` towards ``other`` surely cannot be on a shortest path:
    it enters the zone at ``k`` or its line separates ``k``'s two neighbours."""
    p, n = take_rows(fld.corner_prev, k), take_rows(fld.corner_next, k)
    tx, ty = other[:, 0] - here[:, 0], other[:, 1] - here[:, 1]
    big = np.maximum(_abs_max(here, other), fld.scale) + 1.0
    thr = 1e-9 * big * big
    s1 = _cross(tx, ty, p[:, 0] - here[:, 0], p[:, 1] - here[:, 1])
    s2 = _cross(tx, ty, n[:, 0] - here[:, 0], n[:, 1] - here[:, 1])
    straddle = ((s1 > thr) & (s2 < -thr)) | ((s1 < -thr) & (s2 > thr))
    # Into the wedge: strictly left of next-direction and right of prev-direction.
    nx_, ny_ = n[:, 0] - here[:, 0], n[:, 1] - here[:, 1]
    vx, vy = p[:, 0] - here[:, 0], p[:, 1] - here[:, 1]
    c1 = _cross(nx_, ny_, tx, ty)
    c2 = _cross(tx, ty, vx, vy)
    into = (c1 > thr) & (c2 > thr)
    return np.asarray(straddle | into)


def _kept(keep: BoolArray, *arrays: Any) -> list[Any]:
    """The rows of every array where ``keep``, by one index array and ``take`` (several times
    faster than boolean indexing of (n, 2) arrays, the same rows)."""
    sel = np.flatnonzero(keep)
    return [take_rows(a, sel) for a in arrays]


def _meets_boxes(p: FloatArray, q: FloatArray, boxes: FloatArray) -> BoolArray:
    """Per segment: may it meet one of the closed ``boxes`` (conservative: never a false no)."""
    out = np.zeros(len(p), dtype=bool)
    for xmin, ymin, xmax, ymax in boxes:
        lo, hi = np.minimum(p, q), np.maximum(p, q)
        near = (lo[:, 0] <= xmax) & (hi[:, 0] >= xmin) & (lo[:, 1] <= ymax) & (hi[:, 1] >= ymin)
        idx = np.flatnonzero(near & ~out)
        if len(idx) == 0:
            continue
        # The box's four corners all strictly on one side of the segment's line: it misses.
        a, b = p[idx], q[idx]
        dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        sides = np.stack([_cross(dx, dy, cx - a[:, 0], cy - a[:, 1])
                          for cx, cy in ((xmin, ymin), (xmax, ymin), (xmax, ymax),
                                         (xmin, ymax))])
        big = np.maximum(np.abs(a).max(axis=1), np.abs(b).max(axis=1))
        big = np.maximum(big, max(abs(xmin), abs(ymin), abs(xmax), abs(ymax))) + 1.0
        thr = 1e-9 * big * big
        miss = np.all(sides > thr, axis=0) | np.all(sides < -thr, axis=0)
        out[idx[~miss]] = True
    return out


def _clear_pairs(fld: ObstacleField, i: IntArray, j: IntArray, xy_i: FloatArray,
                 xy_j: FloatArray, ci: IntArray, cj: IntArray) -> BoolArray:
    """Exact clearance of the segments ``xy_i[k] - xy_j[k]`` (corner ids, -1 for none)."""
    ok = np.ones(len(i), dtype=bool)
    for s in range(0, len(i), CHUNK_PAIRS):
        sl = slice(s, s + CHUNK_PAIRS)
        blocked, _ = fld.blocking(xy_i[sl], xy_j[sl], ci[sl], cj[sl])
        ok[s + blocked] = False
    return ok


def occluders_of(fld: ObstacleField) -> Occluders:
    """The field's convex occluders (for horizons), built once and cached on the field."""
    if not isinstance(fld.occluders, Occluders):
        fld.occluders = Occluders(fld)
    return fld.occluders


def proved_blocked_pairs(fld: ObstacleField, xy: FloatArray,
                         stop_horizons: FloatArray | None = None) -> int:
    """How many of the pairs of points ``xy`` a horizon proves blocked: a lower bound on the
    number of blocked pairs, without any exact test."""
    s = len(xy)
    if s < 2:
        return 0
    hs = horizons(occluders_of(fld), xy) if stop_horizons is None else stop_horizons
    si, sj = np.triu_indices(s, k=1)
    si, sj = si.astype(np.intp), sj.astype(np.intp)
    a, b = xy[si], xy[sj]
    return int((proved_blocked(hs, a, b, si) | proved_blocked(hs, b, a, sj)).sum())


class Cull:
    """What the candidate cull needs about a field: horizons of its corners, a corner tree."""

    def __init__(self, fld: ObstacleField, occ: Occluders | None = None,
                 h: FloatArray | None = None) -> None:
        """``occ``/``h`` given: convex zones that are all obstacles of ``fld`` (the field
        before zones were added) and horizons of ``fld``'s corners computed from them."""
        self.fld = fld
        self.occ = occluders_of(fld) if occ is None else occ
        self.estimate: float | None = None  #: ``estimated_tests``, once computed
        self.h = corner_horizons(self.occ, fld) if h is None else h
        self.reach = reach(self.h)
        self.wide = False  #: horizons from ``NEAREST_ZONES_WIDE`` zones (:meth:`widen`)
        self.tree = cKDTree(fld.corner_xy) if len(fld.corner_xy) else None
        self.tangent: _TangentData | None = None  #: for the block pre-filter, on first use

    def widen(self) -> None:
        """The corners' horizons again, from the ``NEAREST_ZONES_WIDE`` nearest zones: they
        prove more segments blocked (fewer exact tests; the same graph)."""
        # the nearest NEAREST_ZONES zones' part is in ``h`` already: only the others' part,
        # then the element-wise minimum (the same values as all NEAREST_ZONES_WIDE at once)
        rest = horizons(self.occ, self.fld.corner_xy, NEAREST_ZONES_WIDE, skip=NEAREST_ZONES)
        self.h = np.minimum(self.h, rest)
        self.reach = reach(self.h)
        self.wide = True


class _TangentData:
    """Single-precision copies for :func:`_tangent_block`: corners (about their centre) and
    the vectors to their two neighbours, and the pre-filter's threshold."""

    def __init__(self, fld: ObstacleField) -> None:
        xy = fld.corner_xy
        centre = (xy.min(axis=0) + xy.max(axis=0)) / 2 if len(xy) else np.zeros(2)
        rel = xy - centre
        e1, e2 = fld.corner_prev - xy, fld.corner_next - xy
        self.xy = rel.astype(np.float32)
        self.e = np.stack([e1, e2]).astype(np.float32)
        big = max(float(fld.scale), float(np.abs(xy).max(initial=0.0))) + 1.0
        m_c = float(np.abs(rel).max(initial=0.0)) + 1.0
        e_max = float(np.abs(self.e).max(initial=0.0)) + 1.0
        # _surely_not_tangent's threshold for corner pairs (at most this), plus a bound far
        # above the single-precision rounding of coordinates, differences and products
        # (about 22 units of 2**-24 of m_c * e_max; here 2**-24 * 168)
        self.thr = np.float32(1e-9 * big * big + 1e-5 * m_c * e_max)


def _tangent_block(tan: _TangentData, r: IntArray, c0: int) -> BoolArray:
    """(len(r), n - c0): may corner pair ``(r[a], c0 + b)`` be tangent at both ends?

    A conservative pre-filter for :func:`_surely_not_tangent`, on a whole block of pairs at
    once in single precision (no trigonometry, no index arrays): it drops a pair only if the
    neighbours of one end straddle the line by more than ``tan.thr``, so that the exact test
    surely drops it too; the survivors are tested exactly afterwards."""
    xy, e, thr = tan.xy, tan.e, tan.thr
    tx = xy[None, c0:, 0] - xy[r, 0][:, None]
    ty = xy[None, c0:, 1] - xy[r, 1][:, None]
    bad: BoolArray | None = None
    for ee in (e[:, r, :][:, :, None, :], e[:, c0:, :][:, None, :, :]):
        s1 = tx * ee[0, ..., 1] - ty * ee[0, ..., 0]
        s2 = tx * ee[1, ..., 1] - ty * ee[1, ..., 0]
        # straddle: one above thr, the other below -thr (as min < -thr and max > thr)
        st = (np.minimum(s1, s2) < -thr) & (np.maximum(s1, s2) > thr)
        bad = st if bad is None else bad | st
    assert bad is not None
    return ~bad


def _candidate_pairs(cull: Cull, rows: IntArray, cols: BoolArray | None = None,
                     ordered: bool = True, boxes: FloatArray | None = None
                     ) -> tuple[IntArray, IntArray]:
    """Corner pairs ``(i, j)``, ``i`` in ``rows``, ``i < j`` if ``ordered``, ``j`` in the mask
    ``cols`` (default all), that no decisive test excludes: not proved blocked by a horizon,
    tangent at both ends (and, with ``boxes``, whose segment may meet a box).

    Rows whose horizon bounds their view (finite reach) list their pairs from the corner
    tree; the others (most, in a dense city) test tangency at both ends on a whole block of
    pairs at once (:func:`_tangent_block`) before the horizons' trigonometry, which then
    sees about a quarter of the pairs."""
    out_i: list[IntArray] = [np.zeros(0, np.intp)]
    out_j: list[IntArray] = [np.zeros(0, np.intp)]
    for i1, j1 in _candidate_chunks(cull, rows, cols, ordered, boxes):
        out_i.append(i1)
        out_j.append(j1)
    return np.concatenate(out_i), np.concatenate(out_j)


def _candidate_pairs_within(cull: Cull, rows: IntArray, limit: float
                            ) -> tuple[IntArray, IntArray] | None:
    """:func:`_candidate_pairs` (ordered, all columns), or None as soon as more than
    ``limit`` pairs are found: memory stays bounded by ``limit`` pairs and one chunk."""
    out_i: list[IntArray] = [np.zeros(0, np.intp)]
    out_j: list[IntArray] = [np.zeros(0, np.intp)]
    total = 0
    for i1, j1 in _candidate_chunks(cull, rows, None, True, None):
        total += len(i1)
        if total > limit:
            return None
        out_i.append(i1)
        out_j.append(j1)
    return np.concatenate(out_i), np.concatenate(out_j)


def _candidate_chunks(cull: Cull, rows: IntArray, cols: BoolArray | None, ordered: bool,
                      boxes: FloatArray | None) -> Iterator[tuple[IntArray, IntArray]]:
    """The pairs of :func:`_candidate_pairs`, in its order, one block of rows at a time
    (at most about ``CHUNK_PAIRS`` raw pairs each), every block filtered at once."""
    fld = cull.fld
    n = len(fld.corner_xy)
    if len(rows) == 0 or n == 0 or cull.tree is None:
        return
    if cull.tangent is None:
        cull.tangent = _TangentData(fld)
    tan = cull.tangent
    xy = fld.corner_xy
    finite = np.isfinite(cull.reach[rows])
    fin_rows, open_rows = rows[finite], rows[~finite]
    if ordered:
        open_rows = np.sort(open_rows)
    step = max(1, CHUNK_PAIRS // n)
    for s in range(0, len(fin_rows), step):
        r = fin_rows[s:s + step]
        ii, jj = ball_pairs(cull.tree, xy[r], cull.reach[r], n)
        ii = r[ii]
        keep = ii < jj if ordered else ii != jj
        if cols is not None:
            keep &= cols[jj]
        yield from _filtered(cull, ii[keep], jj[keep], boxes)
    for s in range(0, len(open_rows), step):
        r = open_rows[s:s + step]
        c0 = int(r[0]) + 1 if ordered else 0
        if c0 >= n:
            break
        keep = _tangent_block(tan, r, c0)
        if ordered:
            keep &= (np.arange(c0, n)[None, :] > r[:, None])
        else:
            keep &= (np.arange(n)[None, :] != r[:, None])
        if cols is not None:
            keep &= cols[None, c0:]
        ra, cb = np.nonzero(keep)
        yield from _filtered(cull, r[ra], (cb + c0).astype(np.intp), boxes)


def _filtered(cull: Cull, ii: IntArray, jj: IntArray, boxes: FloatArray | None
              ) -> Iterator[tuple[IntArray, IntArray]]:
    """The pairs ``(ii, jj)`` that no decisive test excludes, in order, ``CHUNK_PAIRS`` at a
    time: the horizons at both ends, equal points, tangency, and the ``boxes``."""
    fld = cull.fld
    xy = fld.corner_xy
    for s in range(0, len(ii), CHUNK_PAIRS):
        i1, j1 = ii[s:s + CHUNK_PAIRS], jj[s:s + CHUNK_PAIRS]
        a, b = take_rows(xy, i1), take_rows(xy, j1)
        # the horizons at both ends, the cheapest, most selective test first; one direction
        # and one length per pair, for both ends (the reverse direction's bin by a shift)
        bins, length = bins_and_lengths(a, b)
        keep = ~proved_blocked_by(cull.h, i1, bins, length)
        i1, j1, a, b, bins, length = _kept(keep, i1, j1, a, b, bins, length)
        keep = ~proved_blocked_by(cull.h, j1, bins, length, reverse=True) & ~(
            (a[:, 0] == b[:, 0]) & (a[:, 1] == b[:, 1]))
        i1, j1, a, b = _kept(keep, i1, j1, a, b)
        keep = ~_surely_not_tangent(fld, i1, a, b) & ~_surely_not_tangent(fld, j1, b, a)
        i1, j1, a, b = _kept(keep, i1, j1, a, b)
        if boxes is not None:
            keep = _meets_boxes(a, b, boxes)
            i1, j1 = i1[keep], j1[keep]
        yield i1, j1


def cull_of(fld: ObstacleField) -> Cull:
    """The field's cull data, built once and cached on the field."""
    if not isinstance(fld.cull, Cull):
        fld.cull = Cull(fld)
    return fld.cull


#: Above this many estimated exact tests a graph is never worth it (memory and time bounded),
#: and above this many per blocked stop pair the lazy router is faster (measured on the
#: benchmark families, CPU time: small fields, mazes ~2-7 tests per blocked pair, the graph
#: 2x faster; dense-medium ~40, the graph ~15 % faster; the sparse large family ~28 (145,000
#: tests for 5,151 blocked pairs): its graph plan 10 s CPU, the lazy router's 15 s, the same
#: order and legs; the cap was 100,000 before, which kept that family lazy).
GRAPH_MAX_TESTS = 2_000_000
GRAPH_MAX_TESTS_PER_BLOCKED_PAIR = 60
SAMPLE_ROWS = 64
#: Above this many estimated exact tests (and with more zones than ``NEAREST_ZONES_WIDE``)
#: the corners' horizons are computed from ``NEAREST_ZONES_WIDE`` zones (``Cull.widen``):
#: measured, the sparse large family (~144,000 estimated) 8.9 -> 3.3 s CPU per plan; dense
#: cities (~32,000 on the dense family) gain nothing and stay below.
WIDE_HORIZON_MIN_TESTS = 60_000


def estimated_tests(fld: ObstacleField) -> float:
    """How many corner pairs a fresh build would test exactly, from a sample of corners."""
    n = len(fld.corner_xy)
    if n == 0:
        return 0.0
    cull = cull_of(fld)
    if cull.estimate is None:
        rows = np.unique(np.linspace(0, n - 1, min(n, SAMPLE_ROWS)).astype(np.intp))
        i, _ = _candidate_pairs(cull, rows, ordered=False)
        cull.estimate = len(i) / len(rows) * n / 2
        if (cull.estimate > WIDE_HORIZON_MIN_TESTS and not cull.wide
                and cull.occ.count > NEAREST_ZONES_WIDE):
            cull.widen()  # many exact tests ahead: prove more of them blocked first
            i, _ = _candidate_pairs(cull, rows, ordered=False)
            cull.estimate = len(i) / len(rows) * n / 2
    return cull.estimate


#: The estimate comes from a sample of rows: corners clustered between the sampled rows can
#: hide many more tests. A graph the ordering asked for (:func:`graph_if_within`) is given up
#: for the lazy router (exact too) when the actual candidate count exceeds this many times
#: the estimate (and ``GRAPH_FALLBACK_MIN_TESTS``), or twice ``GRAPH_MAX_TESTS``.
GRAPH_FALLBACK_FACTOR = 4.0
GRAPH_FALLBACK_MIN_TESTS = 20_000


#: Fields whose fresh build was given up (:func:`graph_if_within`), by content
#: (:func:`_field_key`) and the bound's settings, so that a re-plan on the same map, even on a
#: field built again, goes lazy at once without counting again; the oldest are forgotten.
_GAVE_UP: dict[tuple[bytes, tuple[float, ...]], None] = {}
GAVE_UP_MEMORY = 64


def _field_key(fld: ObstacleField) -> tuple[bytes, tuple[float, ...]]:
    """The field's zones (their exact geometry, in order), margin and bounds, and the
    settings the fallback's bound depends on: equal keys, equal verdicts."""
    h = hashlib.blake2b(digest_size=16)
    for z in fld.zones:
        h.update(len(z.wkb).to_bytes(8, "little"))
        h.update(z.wkb)
    b = fld.bounds
    h.update(repr((fld.margin_m, None if b is None else (b.xmin, b.ymin, b.xmax, b.ymax))
                  ).encode())
    settings = (float(GRAPH_MAX_TESTS), GRAPH_FALLBACK_FACTOR, float(GRAPH_FALLBACK_MIN_TESTS),
                float(SAMPLE_ROWS), float(WIDE_HORIZON_MIN_TESTS), float(NEAREST_ZONES_WIDE))
    return h.digest(), settings


def gave_up(fld: ObstacleField) -> bool:
    """Was a fresh graph of this field (the same zones, margin and bounds) given up before?"""
    return _field_key(fld) in _GAVE_UP


def graph_if_within(fld: ObstacleField) -> VisibilityGraph | None:
    """The field's graph (as :func:`graph_of`), or None, building nothing, when a fresh
    build's actual candidate count exceeds the estimate's bound (see
    ``GRAPH_FALLBACK_FACTOR``): the caller then routes lazily. The count stops as soon as
    it passes the bound (memory bounded), and the verdict is remembered (:func:`gave_up`)."""
    if isinstance(fld.visibility, VisibilityGraph) or (
            fld.parent is not None and isinstance(fld.parent[0].visibility, VisibilityGraph)):
        return graph_of(fld)  # built, or derived from the parent's graph near a change
    if gave_up(fld):
        return None
    est = estimated_tests(fld)
    bound = min(2 * GRAPH_MAX_TESTS, max(GRAPH_FALLBACK_MIN_TESTS, GRAPH_FALLBACK_FACTOR * est))
    cull = cull_of(fld)
    got = _candidate_pairs_within(cull, np.arange(len(fld.corner_xy), dtype=np.intp), bound)
    if got is None:
        _GAVE_UP[_field_key(fld)] = None
        while len(_GAVE_UP) > GAVE_UP_MEMORY:
            del _GAVE_UP[next(iter(_GAVE_UP))]
        return None
    g = VisibilityGraph._from_candidates(cull, *got)
    fld.visibility = g
    fld.parent = None
    return g


def graph_is_cheap(fld: ObstacleField, blocked_pairs: int) -> bool:
    """Is the field's graph built already, derived from its parent's (an incremental update
    near a zone change: no estimate, whose fresh horizons the update would throw away), or
    cheaper to build than routing ``blocked_pairs`` legs one by one with the lazy router?"""
    if fld.visibility is not None:
        return True
    if not graph_fits(fld):
        return False
    if fld.parent is not None and isinstance(fld.parent[0].visibility, VisibilityGraph):
        return True
    if gave_up(fld):
        return False
    est = estimated_tests(fld)
    return est <= GRAPH_MAX_TESTS and est <= GRAPH_MAX_TESTS_PER_BLOCKED_PAIR * blocked_pairs


@dataclass(frozen=True)
class VisibilityGraph:
    """The reduced visibility graph of ``field``'s corners: edges ``i < j`` and their lengths."""

    field: ObstacleField
    edges: IntArray  #: (m, 2) corner index pairs, i < j, sorted
    weights: FloatArray  #: (m,) Euclidean lengths
    cull: Cull
    tested: int = 0  #: candidate pairs that went to the exact test (build effort)

    @classmethod
    def build(cls, fld: ObstacleField) -> VisibilityGraph:
        """From scratch: every tangent corner pair, tested exactly in batches."""
        n = len(fld.corner_xy)
        cull = cull_of(fld)
        if cull.occ.count > NEAREST_ZONES_WIDE:
            estimated_tests(fld)  # may widen the horizons first (a sample of corners)
        i, j = _candidate_pairs(cull, np.arange(n, dtype=np.intp))
        return cls._from_candidates(cull, i, j)

    @classmethod
    def _from_candidates(cls, cull: Cull, i: IntArray, j: IntArray,
                         known: IntArray | None = None) -> VisibilityGraph:
        fld = cull.fld
        xy = fld.corner_xy
        ok = _clear_pairs(fld, i, j, xy[i], xy[j], i, j)
        e = np.stack([i[ok], j[ok]], axis=1).reshape(-1, 2)
        if known is not None and len(known):
            e = np.vstack([e, known])
        e = np.unique(e, axis=0) if len(e) else e.astype(np.intp)
        w = np.hypot(*(xy[e[:, 0]] - xy[e[:, 1]]).T) if len(e) else np.zeros(0)
        return cls(fld, e.astype(np.intp), w, cull, len(i))

    def edge_set(self) -> set[tuple[tuple[float, ...], tuple[float, ...]]]:
        """The edges as pairs of corner keys (point and wedge), independent of numbering."""
        keys = [tuple(map(float, k)) for k in corner_keys(self.field)]
        out = set()
        for a, b in self.edges.tolist():
            ka, kb = keys[a], keys[b]
            out.add((ka, kb) if ka <= kb else (kb, ka))
        return out


def updated(old: VisibilityGraph, new_field: ObstacleField,
            changed: Sequence[tuple[float, float, float, float]],
            added_only: bool = False) -> VisibilityGraph:
    """The graph of ``new_field``, from ``old`` (the graph before a zone change).

    ``changed``: the bounding boxes of every zone added or removed (inflated by the margin).
    The union, its pinches and its corners differ between the two fields only inside those
    closed boxes, so an old edge between unchanged corners whose segment misses them is still
    an edge, an old non-edge still a non-edge; every other tangent pair is tested exactly.

    ``added_only``: zones were only added (none removed or replaced). The obstacle only grew,
    so a pair of unchanged corners is an edge only if it was one (only those old edges that
    may meet a box are tested again), and the old field's convex zones still prove segments
    blocked: only the new corners' horizons are computed (:func:`_updated_by_additions`).
    """
    if added_only:
        return _updated_by_additions(old, new_field, changed)
    fld = new_field
    n_new = len(fld.corner_xy)
    old_keys = corner_keys(old.field)
    new_keys = corner_keys(fld)
    lookup = {tuple(k): idx for idx, k in enumerate(old_keys.tolist())}
    old_to_new = np.full(len(old_keys), -1, dtype=np.intp)
    fresh = np.ones(n_new, dtype=bool)
    for idx, k in enumerate(new_keys.tolist()):
        o = lookup.get(tuple(k))
        if o is not None:
            old_to_new[o] = idx
            fresh[idx] = False
    # a little slack around the boxes: rounding can never hide a meeting
    boxes = np.asarray(changed, dtype=np.float64).reshape(-1, 4)
    slack = 1e-9 * (1.0 + np.abs(boxes).max(axis=1, initial=0.0))
    boxes = boxes + np.stack([-slack, -slack, slack, slack], axis=1)
    # 1. old edges between kept corners that miss every box: kept without a test
    e = old_to_new[old.edges] if len(old.edges) else np.zeros((0, 2), np.intp)
    both = np.all(e >= 0, axis=1) if len(e) else np.zeros(0, bool)
    e = np.sort(e[both], axis=1)
    xy = fld.corner_xy
    if len(e) and len(boxes):
        e = e[~_meets_boxes(xy[e[:, 0]], xy[e[:, 1]], boxes)]
    # 2. pairs with a new corner, 3. pairs of kept corners whose segment may meet a box
    cull = cull_of(fld)
    new_ids = np.flatnonzero(fresh).astype(np.intp)
    kept_ids = np.flatnonzero(~fresh).astype(np.intp)
    i1, j1 = _candidate_pairs(cull, new_ids, ordered=False)
    both_new = fresh[j1]
    pick = ~both_new | (i1 < j1)  # each new-new pair once
    i1, j1 = i1[pick], j1[pick]
    i2, j2 = (_candidate_pairs(cull, kept_ids, ~fresh, boxes=boxes) if len(boxes) else
              (np.zeros(0, np.intp), np.zeros(0, np.intp)))
    i = np.concatenate([i1, i2])
    j = np.concatenate([j1, j2])
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    return VisibilityGraph._from_candidates(cull, lo, hi, e)


def _corner_map(old_fld: ObstacleField, fld: ObstacleField) -> tuple[IntArray, IntArray]:
    """(old corner -> new corner or -1, new corner -> old corner or -1), by corner key."""
    old_keys = corner_keys(old_fld).tolist()
    lookup = {tuple(k): idx for idx, k in enumerate(old_keys)}
    old_to_new = np.full(len(old_keys), -1, dtype=np.intp)
    new_to_old = np.full(len(fld.corner_xy), -1, dtype=np.intp)
    for idx, k in enumerate(corner_keys(fld).tolist()):
        o = lookup.get(tuple(k))
        if o is not None:
            old_to_new[o] = idx
            new_to_old[idx] = o
    return old_to_new, new_to_old


def _updated_by_additions(old: VisibilityGraph, fld: ObstacleField,
                          changed: Sequence[tuple[float, float, float, float]]
                          ) -> VisibilityGraph:
    """:func:`updated` when zones were only added (see there)."""
    old_to_new, new_to_old = _corner_map(old.field, fld)
    boxes = np.asarray(changed, dtype=np.float64).reshape(-1, 4)
    slack = 1e-9 * (1.0 + np.abs(boxes).max(axis=1, initial=0.0))
    boxes = boxes + np.stack([-slack, -slack, slack, slack], axis=1)
    xy = fld.corner_xy
    # 1. old edges between kept corners: kept if they miss every box, else tested again
    e = old_to_new[old.edges] if len(old.edges) else np.zeros((0, 2), np.intp)
    e = e[np.all(e >= 0, axis=1)] if len(e) else e
    e = np.sort(e, axis=1)
    near = (_meets_boxes(xy[e[:, 0]], xy[e[:, 1]], boxes) if len(e) and len(boxes)
            else np.zeros(len(e), dtype=bool))
    retest, e = e[near], e[~near]
    # 2. the new corners: horizons from the old field's convex zones (still obstacles);
    # kept corners keep their old horizons
    fresh = new_to_old < 0
    new_ids = np.flatnonzero(fresh).astype(np.intp)
    occ = old.cull.occ
    h = np.empty((len(xy), old.cull.h.shape[1]))
    kept = np.flatnonzero(~fresh)
    h[kept] = old.cull.h[new_to_old[kept]]
    if len(new_ids):
        h[new_ids] = corner_horizons(occ, fld, new_ids)
    cull = Cull(fld, occ, h)
    fld.cull = cull
    if fld.occluders is None:
        fld.occluders = occ
    i1, j1 = _candidate_pairs(cull, new_ids, ordered=False)
    pick = ~fresh[j1] | (i1 < j1)  # each new-new pair once
    i1, j1 = i1[pick], j1[pick]
    i = np.concatenate([i1, retest[:, 0]])
    j = np.concatenate([j1, retest[:, 1]])
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    return VisibilityGraph._from_candidates(cull, lo, hi, e)


#: Above this many corners no graph is built (memory ~ corners x BINS): the lazy router
#: routes each leg instead, exact too.
MAX_GRAPH_CORNERS = 20_000


def graph_fits(fld: ObstacleField) -> bool:
    return len(fld.corner_xy) <= MAX_GRAPH_CORNERS


def graph_of(fld: ObstacleField) -> VisibilityGraph:
    """The field's graph: cached on the field; derived from its parent field's graph (the
    field before a zone change) when that one was built, else built from scratch."""
    got = fld.visibility
    if isinstance(got, VisibilityGraph):
        return got
    parent = fld.parent
    if parent is not None and isinstance(parent[0].visibility, VisibilityGraph):
        g = updated(parent[0].visibility, fld, parent[1], parent[2])
    else:
        g = VisibilityGraph.build(fld)
    fld.visibility = g
    fld.parent = None
    return g


def _apart(fld: ObstacleField, xy: FloatArray) -> BoolArray:
    """``[a, b]``: stops ``a`` and ``b`` are both free and share no piece of free space
    (``ObstacleField.regions_of``: joined by a clear path iff they share one)."""
    regs = fld.regions_of_many([(float(x), float(y)) for x, y in xy])
    s = len(regs)
    apart = np.zeros((s, s), dtype=bool)
    single = np.array([len(r) == 1 for r in regs], dtype=bool)
    first = np.array([min(r) if r else -1 for r in regs], dtype=np.intp)
    apart[np.ix_(single, single)] = first[single][:, None] != first[single][None, :]
    for a in np.flatnonzero(~single & (first >= 0)).tolist():  # at a pinch: several pieces
        for b in range(s):
            if regs[b]:
                apart[a, b] = apart[b, a] = not (regs[a] & regs[b])
    return apart


class StopPaths:
    """Exact shortest paths between every pair of stops, over the field's graph.

    ``dist[a, b]`` is the length of the shortest clear path from stop ``a`` to stop ``b``
    (``inf``: none); :meth:`path` gives its waypoints. A clear straight pair is always the
    straight segment (two waypoints).
    """

    def __init__(self, graph: VisibilityGraph, stops: Sequence[XY],
                 stop_horizons: FloatArray | None = None) -> None:
        fld = graph.field
        self.graph: VisibilityGraph | None = graph
        self.xy = np.asarray(stops, dtype=np.float64).reshape(-1, 2)
        s = len(self.xy)
        nc = len(fld.corner_xy)
        self.n_corners = nc
        cull = graph.cull
        hs = horizons(cull.occ, self.xy) if stop_horizons is None else stop_horizons
        if cull.wide and len(self.xy):
            # the stops' horizons widened as the corners' were (from the nearest
            # NEAREST_ZONES_WIDE zones): measured on large seed 1, the stops' exact tests
            # 9,780 -> 8,163 and StopPaths 0.26-0.27 -> 0.25-0.26 s, the same paths
            hs = np.minimum(hs, horizons(cull.occ, self.xy, NEAREST_ZONES_WIDE,
                                         skip=NEAREST_ZONES))
        # stop - stop: straight and clear
        si, sj = np.triu_indices(s, k=1)
        si, sj = si.astype(np.intp), sj.astype(np.intp)
        a, b = self.xy[si], self.xy[sj]
        keep = np.any(a != b, axis=1)
        keep &= ~proved_blocked(hs, a, b, si) & ~proved_blocked(hs, b, a, sj)
        si, sj = si[keep], sj[keep]
        none = np.full(len(si), -1, dtype=np.intp)
        ok = _clear_pairs(fld, si, sj, self.xy[si], self.xy[sj], none, none)
        self.straight = np.zeros((s, s), dtype=bool)
        self.straight[si[ok], sj[ok]] = True
        self.straight |= self.straight.T
        same = np.all(self.xy[:, None, :] == self.xy[None, :, :], axis=2)
        self.straight |= same  # a stop and an equal one: the empty leg
        # stop - corner: not proved blocked, tangent at the corner, clear
        if cull.tree is not None:
            pi, pc = ball_pairs(cull.tree, self.xy, reach(hs), nc)
        else:
            pi, pc = np.zeros(0, np.intp), np.zeros(0, np.intp)
        a, b = take_rows(self.xy, pi), take_rows(fld.corner_xy, pc)
        keep = ~((a[:, 0] == b[:, 0]) & (a[:, 1] == b[:, 1]))
        bins, length = bins_and_lengths(a, b)  # one direction for both ends' horizons
        keep &= ~proved_blocked_by(hs, pi, bins, length) & ~proved_blocked_by(
            cull.h, pc, bins, length, reverse=True)
        pi, pc, a, b = _kept(keep, pi, pc, a, b)
        keep = ~_surely_not_tangent(fld, pc, b, a)
        pi, pc, a, b = _kept(keep, pi, pc, a, b)
        vis = _clear_pairs(fld, pi, pc, a, b, np.full(len(pi), -1, dtype=np.intp), pc)
        self._shortest(fld, graph.edges, graph.weights, pi[vis], pc[vis])

    @classmethod
    def from_visible(cls, fld: ObstacleField, stops: Sequence[XY], edges: IntArray,
                     weights: FloatArray, si: IntArray, sj: IntArray, pi: IntArray,
                     pc: IntArray) -> StopPaths:
        """The same paths from visibility found elsewhere (``planner_core.tiny``): the
        graph's ``edges``/``weights`` (as :class:`VisibilityGraph`'s), the clear straight
        stop pairs ``(si, sj)`` and the clear tangent stop-corner pairs ``(pi, pc)``."""
        self = cls.__new__(cls)
        self.graph = None
        self.xy = np.asarray(stops, dtype=np.float64).reshape(-1, 2)
        s = len(self.xy)
        self.n_corners = len(fld.corner_xy)
        self.straight = np.zeros((s, s), dtype=bool)
        self.straight[si, sj] = True
        self.straight |= self.straight.T
        self.straight |= np.all(self.xy[:, None, :] == self.xy[None, :, :], axis=2)
        self._shortest(fld, edges, weights, pi, pc)
        return self

    def _shortest(self, fld: ObstacleField, ge: IntArray, gw: FloatArray, pi: IntArray,
                  pc: IntArray) -> None:
        """Dijkstra from every stop over the graph ``ge``/``gw`` and the visible stop-corner
        pairs ``(pi, pc)``; ``self.xy`` and ``self.straight`` are set."""
        s = len(self.xy)
        nc = self.n_corners
        self._corner_xy = fld.corner_xy
        wv = np.hypot(*(self.xy[pi] - fld.corner_xy[pc]).T) if len(pi) else np.zeros(0)
        # nodes: corners 0..nc-1, stop out-nodes nc..nc+s-1, stop in-nodes nc+s..nc+2s-1
        out_n, in_n = nc + np.arange(s), nc + s + np.arange(s)
        # a clear straight pair is its own shortest path (set below): only paths that bend
        # need the graph, and they start and end with a stop-corner edge
        rows = np.concatenate([ge[:, 0], ge[:, 1], out_n[pi], pc])
        cols = np.concatenate([ge[:, 1], ge[:, 0], pc, in_n[pi]])
        w = np.concatenate([gw, gw, wv, wv])
        m = nc + 2 * s
        # zero-length edges cannot occur (equal points were dropped), so csr keeps them all
        mat = csr_matrix((w, (rows, cols)), shape=(m, m))
        self.dist_all, self.pred = dijkstra(mat, directed=True, indices=out_n,
                                            return_predecessors=True)
        # the two directions are the same path reversed: one value (from the lower id) for both
        d = self.dist_all[:, in_n]
        iu = np.triu_indices(s, k=1)
        dist = np.zeros((s, s))
        dist[iu] = d[iu]
        dist.T[iu] = d[iu]
        straight = np.hypot(self.xy[:, None, 0] - self.xy[None, :, 0],
                            self.xy[:, None, 1] - self.xy[None, :, 1])
        # Pinches are closed: a path whose segments are each clear can still pass from one
        # piece of free space to another through a point where two zones touch. Stops that
        # share no piece are never joined, whatever the graph says (the planner checks the
        # pieces first; the allocation's cost matrix reads this directly).
        apart = _apart(fld, self.xy)
        self.straight &= ~apart
        self.dist: FloatArray = np.where(apart, math.inf, np.where(self.straight, straight, dist))
        self._in = in_n

    def path(self, a: int, b: int) -> tuple[XY, ...] | None:
        """The waypoints of the shortest path from stop ``a`` to stop ``b`` (None: none)."""
        pa = (float(self.xy[a, 0]), float(self.xy[a, 1]))
        pb = (float(self.xy[b, 0]), float(self.xy[b, 1]))
        if self.straight[a, b]:
            return (pa, pb)
        lo, hi = (a, b) if a < b else (b, a)  # one direction for both: reversible legs
        if not math.isfinite(self.dist[lo, hi]):
            return None
        pred = self.pred[lo]
        node = int(pred[self._in[hi]])
        mid: list[XY] = []
        cxy = self._corner_xy
        while node < self.n_corners:
            mid.append((float(cxy[node, 0]), float(cxy[node, 1])))
            node = int(pred[node])
        mid.reverse()
        wps = ((self.xy[lo, 0], self.xy[lo, 1]), *mid, (self.xy[hi, 0], self.xy[hi, 1]))
        out = tuple((float(x), float(y)) for x, y in wps)
        return out if lo == a else out[::-1]
