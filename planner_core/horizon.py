"""Horizons: a cheap, rigorous proof that a segment is blocked, before any exact test.

Seen from a point ``p`` outside a convex zone ``Z``, ``Z`` fills an open angular interval of
directions; a ray from ``p`` strictly inside that interval crosses ``Z``'s interior and has
left ``Z`` after the distance ``far`` of ``Z``'s farthest vertex. So a segment from ``p`` in
such a direction and longer than ``far`` enters the interior of ``Z``, hence of the union: it
is blocked. A *horizon* keeps, per point and per angular bin, the least such ``far`` over the
nearest convex zones whose interval (shrunk by a margin) covers the whole bin.

Only ever used to *drop* candidate segments (proved blocked). The margins (1e-9 rad, a relative
1e-9 in distance) are many orders above the rounding of the angles and distances involved, so
a segment the horizon drops is blocked in exact arithmetic; everything else goes to the exact
tests of :class:`planner_core.field.ObstacleField`.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import shapely
from scipy.spatial import cKDTree

from planner_core.field import BoolArray, FloatArray, IntArray, ObstacleField

BINS = 256
NEAREST_ZONES = 48
#: zones per horizon for the corners of a field whose graph needs many exact tests (a sparse
#: field with many zones: measured on the sparse large family, seed 1, the graph's exact
#: tests 145,087 -> 74,540 and its plan 8.9 -> 3.3 s CPU; dense cities gain nothing from it,
#: so they keep NEAREST_ZONES; see ``planner_core.graph.WIDE_HORIZON_MIN_TESTS``)
NEAREST_ZONES_WIDE = 256
MAX_OCCLUDER_VERTICES = 64
ANGLE_MARGIN = 1e-9
BIN_WIDTH = 2 * math.pi / BINS
HORIZON_ROWS = 1024  #: points per block in :func:`horizons` (memory ~ rows x zones x vertices)
assert BINS & (BINS - 1) == 0  # a power of two: bins wrap with a mask


class Occluders:
    """The field's convex zones (as inflated), padded vertex arrays and a centroid tree."""

    def __init__(self, fld: ObstacleField) -> None:
        shapes = np.asarray(fld.zone_shapes, dtype=object).reshape(-1)
        if len(shapes):
            # the same tests as one by one (no holes, few vertices, GEOS: equals its convex
            # hull), vectorised over the zones
            rings = shapely.get_exterior_ring(shapes)
            n_verts = shapely.get_num_coordinates(rings) - 1
            ok = (shapely.get_num_interior_rings(shapes) == 0) & (
                n_verts <= MAX_OCCLUDER_VERTICES)
            idx = np.flatnonzero(ok)
            convex = shapely.equals(shapes[idx], shapely.convex_hull(shapes[idx]))
            idx = idx[convex]
        else:
            idx = np.zeros(0, dtype=np.intp)
        # every exterior ring's vertices at once (without the closing one), each padded to
        # the widest with repeats of its first vertex (changes neither min/max angle nor far)
        ext = shapely.get_exterior_ring(shapes[idx]) if len(idx) else np.zeros(0, object)
        n_coords = shapely.get_num_coordinates(ext).astype(np.intp)
        coords = shapely.get_coordinates(ext).reshape(-1, 2)
        lens = n_coords - 1
        self.count = len(idx)
        width = int(lens.max(initial=1))
        if self.count:
            start = np.cumsum(n_coords) - n_coords
            k = np.arange(width)[None, :]
            pick = start[:, None] + np.where(k < lens[:, None], k, 0)
            self.verts: FloatArray = coords[pick]
        else:
            self.verts = np.zeros((0, 1, 2))
        self.boxes = (shapely.bounds(shapes[idx]).astype(np.float64).reshape(-1, 4) if len(idx)
                      else np.zeros((0, 4)))
        #: the boxes' slack for the inside test (per zone, once)
        self.slack = 1e-9 * (1.0 + np.abs(self.boxes).max(axis=1))
        centre = (self.boxes[:, :2] + self.boxes[:, 2:]) / 2
        self.tree = cKDTree(centre) if self.count else None
        #: every zone is an axis-aligned rectangle whose four vertices are exactly its box's
        #: corners (the benchmark families, most city maps): :func:`horizons` then takes the
        #: vertices' coordinates from the boxes (the same values) and gathers no vertex array
        self.all_boxes = bool(self.count) and _all_boxes(self.verts, self.boxes)
        #: the boxes' columns, contiguous (x0, y0, x1, y1), for that path
        self.box_cols = tuple(np.ascontiguousarray(self.boxes[:, c]) for c in range(4))


def _all_boxes(verts: FloatArray, boxes: FloatArray) -> bool:
    """Are all zones rectangles with their box's four corners as their (four) vertices?"""
    if verts.shape[1] != 4:
        return False
    x, y = verts[..., 0], verts[..., 1]
    x0, y0, x1, y1 = (boxes[:, c, None] for c in range(4))
    on = ((x == x0) | (x == x1)) & ((y == y0) | (y == y1))
    # four distinct corners of the 2 x 2 set {x0, x1} x {y0, y1}: all of them (no padding)
    code = (x == x1).astype(np.intp) * 2 + (y == y1).astype(np.intp)
    distinct = np.sort(code, axis=1) == np.arange(4)[None, :]
    return bool(on.all() and distinct.all() and (x0 < x1).all() and (y0 < y1).all())


def horizons(occ: Occluders, pts: FloatArray, nearest: int = NEAREST_ZONES,
             skip: int = 0) -> FloatArray:
    """(len(pts), BINS): per point and direction bin, a distance beyond which every segment
    from the point in that bin is blocked (``inf``: no proof), from the ``nearest`` zones
    of each point (any number gives a valid horizon; more prove more, at more cost), without
    the ``skip`` nearest of them (whose horizon the caller has: the element-wise minimum of
    the two is the horizon of all ``nearest``)."""
    n = len(pts)
    out = np.full((n, BINS), math.inf)
    k = min(nearest, occ.count)
    if occ.count == 0 or n == 0 or k <= skip:
        return out
    # the same memory per block whatever k: fewer rows for more zones
    block = max(1, HORIZON_ROWS * NEAREST_ZONES // max(k - skip, NEAREST_ZONES))
    if k >= GROUPED_MIN_ZONES and n >= GROUPED_MIN_POINTS:
        near = _grouped_nearest(occ, pts, k, skip)
    else:
        _, near = occ.tree.query(pts, k=k)  # type: ignore[union-attr]
        near = np.asarray(near, dtype=np.intp).reshape(n, k)[:, skip:]
    pad = 1e-9 * (1.0 + np.abs(pts).max(axis=1))
    #: per point, bins 0..2 BINS - 1: a covered range starting in 0..BINS-1 never wraps
    wide = np.full((n, 2 * BINS), math.inf)
    wide_view = wide.reshape(-1)
    # all k nearest zones of a block of points at once, (rows, k[, vertices]) arrays: the
    # same arithmetic, element by element, as one zone column at a time, without a
    # Python-level loop over the columns (its per-call overhead dominated small point sets)
    width = occ.verts.shape[1]
    for s in range(0, n, block):
        p = pts[s:s + block]
        z = near[s:s + block]
        slack = np.take(occ.slack, z)
        px, py = p[:, 0, None], p[:, 1, None]
        if occ.all_boxes:
            inside, ref, a_lo, a_hi, d2_hi = _box_extents(occ, z, px, py, slack)
        else:
            # row gathers with ``take`` (several times faster than fancy indexing by a 2-D
            # array)
            bx = np.take(occ.boxes, z, axis=0)  # (m, k, 4)
            inside = ((px >= bx[..., 0] - slack) & (px <= bx[..., 2] + slack)
                      & (py >= bx[..., 1] - slack) & (py <= bx[..., 3] + slack))
            v = np.take(occ.verts, z, axis=0) - p[:, None, None, :]  # (m, k, width, 2)
            vx, vy = v[..., 0], v[..., 1]
            centre = (bx[..., :2] + bx[..., 2:]) / 2 - p[:, None, :]
            ref = np.arctan2(centre[..., 1], centre[..., 0])
            ang = np.arctan2(vy, vx) - ref[..., None]
            # wrap into [-pi, pi] (ang is in (-2 pi, 2 pi)); a select, not a float modulo
            ang = np.where(ang > math.pi, ang - 2 * math.pi,
                           np.where(ang < -math.pi, ang + 2 * math.pi, ang))
            d2 = vx * vx + vy * vy
            # min / max over the vertices, one vertex plane at a time (exact, the same values
            # as a reduction over the axis; much faster than numpy's reduce over a short axis)
            a_lo, a_hi, d2_hi = ang[..., 0].copy(), ang[..., 0].copy(), d2[..., 0].copy()
            for w in range(1, width):
                np.minimum(a_lo, ang[..., w], out=a_lo)
                np.maximum(a_hi, ang[..., w], out=a_hi)
                np.maximum(d2_hi, d2[..., w], out=d2_hi)
        lo = a_lo + ref + ANGLE_MARGIN
        hi = a_hi + ref - ANGLE_MARGIN
        # one square root of the largest squared distance, not a hypot per vertex: a few
        # units of 2**-53 off, far below the relative 1e-9 margin added next
        far = np.sqrt(d2_hi)
        far = far * (1 + 1e-9) + pad[s:s + block, None]
        first = np.ceil((lo + math.pi) / BIN_WIDTH).astype(np.intp)  # first bin starting >= lo
        last = np.floor((hi + math.pi) / BIN_WIDTH).astype(np.intp) - 1  # last ending <= hi
        span = last - first  # covered bins: first..last (mod BINS)
        r, c = np.nonzero(~inside & (span >= 0) & (hi - lo < math.pi))
        if len(r) == 0:
            continue
        counts = span[r, c] + 1
        total = int(counts.sum())
        before = np.cumsum(counts) - counts
        # per covered bin, its flat index in ``wide``: the entry's row, its first bin (in
        # 0..BINS-1) plus the bin's offset (< BINS / 2: hi - lo < pi), unwrapped; one repeat
        # of a combined start, not a row, a column and a wrap per covered bin
        start = (r + s) * (2 * BINS) + (first[r, c] & (BINS - 1)) - before
        # a point's zones cover overlapping bins: an unbuffered minimum (exact, any order)
        np.minimum.at(wide_view, np.repeat(start, counts) + np.arange(total),
                      np.repeat(far[r, c], counts))
    # fold the unwrapped bins BINS.. onto 0..: the same minimum as wrapping each bin
    np.minimum(wide[:, :BINS], wide[:, BINS:], out=out)
    return out


#: :func:`horizons` finds the nearest zones of nearby points together (:func:`_grouped_nearest`)
#: from this many zones per point and this many points on (the widening of a large field's
#: corners: its 256-nearest tree query of every corner was ~40 % of the widening's time)
GROUPED_MIN_ZONES = 128
GROUPED_MIN_POINTS = 512
#: points per grid cell (on average) in :func:`_grouped_nearest`; measured on the large
#: family's corners (seed 1, 256 zones): 4: 0.10 s, 8: 0.07, 16-32: 0.06 (the tree: 0.085)
GROUP_POINTS = 16


def _grouped_nearest(occ: Occluders, pts: FloatArray, k: int, skip: int) -> IntArray:
    """(len(pts), k - skip): per point, its zones of rank ``skip`` to ``k - 1`` by centre
    distance (in no particular order), as the tree's ``query(pts, k)[:, skip:]`` gives them
    (the same sets but at exact ties of distance, where either choice is as valid: any zones
    give a valid horizon). One tree query per grid cell of points: its centre ``g``, its
    points within ``r`` of it; a point's ``k`` nearest are within ``d_k(g) + r`` of it, hence
    within ``d_k(g) + 2 r`` of ``g``: the cell's candidates, from which each point's ranks
    are picked by its own squared distances."""
    tree = occ.tree
    assert tree is not None
    n = len(pts)
    lo = pts.min(axis=0)
    side = max(1, int(math.sqrt(n / GROUP_POINTS)))
    size = max(float((pts.max(axis=0) - lo).max()) / side, 1e-9)
    cell = np.minimum(np.floor((pts - lo) / size).astype(np.intp), side - 1)
    key = cell[:, 0] * side + cell[:, 1]
    order = np.argsort(key, kind="stable")
    _, start, counts = np.unique(key[order], return_index=True, return_counts=True)
    g = np.empty((len(start), 2))
    r = np.empty(len(start))
    for c, (a, m) in enumerate(zip(start.tolist(), counts.tolist(), strict=True)):
        mp = pts[order[a:a + m]]
        g[c] = (mp.min(axis=0) + mp.max(axis=0)) / 2
        r[c] = math.sqrt(float(((mp - g[c]) ** 2).sum(axis=1).max()))
    dk, _ = tree.query(g, k=k)
    dk = np.asarray(dk, dtype=np.float64).reshape(len(g), k)[:, -1]
    # a relative margin far above the rounding of the distances
    radius = (dk + 2 * r) * (1 + 1e-9) + 1e-9
    lists = tree.query_ball_point(g, radius, return_sorted=False)
    centres = tree.data
    out = np.empty((n, k - skip), dtype=np.intp)
    kth = [skip - 1, k - 1] if skip else [k - 1]
    for c, (a, m) in enumerate(zip(start.tolist(), counts.tolist(), strict=True)):
        members = order[a:a + m]
        cand = np.asarray(lists[c], dtype=np.intp)
        diff = pts[members][:, None, :] - centres[cand][None, :, :]
        d2 = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]
        sel = np.argpartition(d2, kth, axis=1)[:, skip:k]
        out[members] = cand[sel]
    return out


def _box_extents(occ: Occluders, z: IntArray, px: FloatArray, py: FloatArray,
                 slack: FloatArray
                 ) -> tuple[BoolArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`horizons`' per-pair values when every zone is a box (``Occluders.all_boxes``):
    the point within the box (with its slack), the centre's angle, the least and greatest
    vertex angle relative to it, the greatest squared vertex distance. The same operations on
    the same numbers as the vertex path (a vertex's coordinates are its box's, ``x - px`` is
    ``vx``), so the same values bit for bit; the gain is no (rows, k, 4, 2) vertex gather and
    (rows, k) planes throughout. The largest
    ``vx * vx + vy * vy`` over the four corners is ``max(vx^2) + max(vy^2)`` exactly
    (rounding is monotone)."""
    x0, y0, x1, y1 = (np.take(col, z) for col in occ.box_cols)
    inside = ((px >= x0 - slack) & (px <= x1 + slack)
              & (py >= y0 - slack) & (py <= y1 + slack))
    dx0, dx1, dy0, dy1 = x0 - px, x1 - px, y0 - py, y1 - py
    ref = np.arctan2((y0 + y1) / 2 - py, (x0 + x1) / 2 - px)
    two_pi = 2 * math.pi

    def angle(dy: FloatArray, dx: FloatArray) -> FloatArray:
        ang = np.arctan2(dy, dx)
        ang -= ref
        # wrap into [-pi, pi] (ang is in (-2 pi, 2 pi)), as the vertex path does
        return np.where(ang > math.pi, ang - two_pi, np.where(ang < -math.pi, ang + two_pi, ang))

    a_lo = angle(dy0, dx0)
    a_hi = a_lo.copy()
    for dy, dx in ((dy0, dx1), (dy1, dx0), (dy1, dx1)):
        ang = angle(dy, dx)
        np.minimum(a_lo, ang, out=a_lo)
        np.maximum(a_hi, ang, out=a_hi)
    d2_hi = np.maximum(dx0 * dx0, dx1 * dx1) + np.maximum(dy0 * dy0, dy1 * dy1)
    return inside, ref, a_lo, a_hi, d2_hi


def corner_horizons(occ: Occluders, fld: ObstacleField,
                    idx: IntArray | None = None, nearest: int = NEAREST_ZONES) -> FloatArray:
    """Horizons of the field's corners (those of ``idx``, default all), plus: no segment from
    a corner into its own wedge (it enters the zone) or into the opposite wedge (its line is
    not tangent there)."""
    sel = slice(None) if idx is None else idx
    xy = fld.corner_xy[sel]
    nxt, prv = fld.corner_next[sel], fld.corner_prev[sel]
    out = horizons(occ, xy, nearest)
    if len(xy) == 0:
        return out
    a_next = np.arctan2(nxt[:, 1] - xy[:, 1], nxt[:, 0] - xy[:, 0])
    a_prev = np.arctan2(prv[:, 1] - xy[:, 1], prv[:, 0] - xy[:, 0])
    width = (a_prev - a_next) % (2 * math.pi)  # the wedge, counter-clockwise from next
    ok = (width > 4 * ANGLE_MARGIN) & (width < math.pi - 4 * ANGLE_MARGIN)
    bins = np.arange(BINS)
    for start in (a_next, a_next + math.pi):
        lo = start + ANGLE_MARGIN
        hi = start + width - ANGLE_MARGIN
        first = np.ceil((lo + math.pi) / BIN_WIDTH).astype(np.intp)
        last = np.floor((hi + math.pi) / BIN_WIDTH).astype(np.intp) - 1
        span = last - first
        rel = (bins[None, :] - first[:, None]) & (BINS - 1)  # mod BINS (a power of 2)
        covered = (ok & (span >= 0))[:, None] & (rel <= span[:, None])
        np.copyto(out, 0.0, where=covered)
    return out


def proved_blocked(h_here: FloatArray, here: FloatArray, there: FloatArray,
                   rows: IntArray) -> BoolArray:
    """Per segment ``here[k] -> there[k]``: does the horizon ``h_here[rows[k]]`` prove it
    blocked?"""
    d = there - here
    theta = np.arctan2(d[:, 1], d[:, 0])
    b = np.clip(np.floor((theta + math.pi) / BIN_WIDTH).astype(np.intp), 0, BINS - 1)
    # sqrt(dx^2 + dy^2), not hypot (much slower): off by a few units of 2**-53, far below
    # the horizons' relative 1e-9 margin; 0 exactly for equal points
    length = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    # h_here[rows, b], by a flat ``take`` (the same values, much faster than 2-D indexing)
    return np.asarray(length > np.ravel(h_here).take(rows * BINS + b))


def bins_and_lengths(here: FloatArray, there: FloatArray) -> tuple[IntArray, FloatArray]:
    """Per segment ``here[k] -> there[k]``: its direction's bin and its length, as
    :func:`proved_blocked` computes them. The reverse direction's bin is
    ``(bin + BINS // 2) & (BINS - 1)`` (:func:`proved_blocked_by`): the same bin but where the
    direction lies within rounding (~1e-15 rad) of a bin boundary, where the adjacent bin is
    as sound (a horizon covers a bin only with ``ANGLE_MARGIN`` to spare)."""
    d = there - here
    theta = np.arctan2(d[:, 1], d[:, 0])
    b = np.clip(np.floor((theta + math.pi) / BIN_WIDTH).astype(np.intp), 0, BINS - 1)
    return b, np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])


def proved_blocked_by(h_here: FloatArray, rows: IntArray, bins: IntArray,
                      length: FloatArray, reverse: bool = False) -> BoolArray:
    """:func:`proved_blocked` from :func:`bins_and_lengths` (``reverse``: of the segments
    the other way round, seen from ``there``, whose horizons ``h_here[rows]`` are)."""
    b = (bins + BINS // 2) & (BINS - 1) if reverse else bins
    return np.asarray(length > np.ravel(h_here).take(rows * BINS + b))


def reach(h: FloatArray) -> FloatArray:
    """Per point: no unblocked segment from it is longer than this (``inf``: unknown)."""
    return np.asarray(h.max(axis=1))


def ball_pairs(tree: cKDTree, pts: FloatArray, radius: FloatArray,
               n_all: int, first: IntArray | None = None) -> tuple[IntArray, IntArray]:
    """All (point, tree item) pairs within each point's radius; ``inf`` radius: every item
    (with ``first``: every item from ``first[point]`` on, for callers that keep only those)."""
    finite = np.isfinite(radius)
    out_i: list[IntArray] = []
    out_j: list[IntArray] = []
    idx = np.flatnonzero(finite)
    if len(idx):
        lists = tree.query_ball_point(pts[idx], radius[idx], return_sorted=False)
        counts = np.fromiter((len(x) for x in lists), dtype=np.intp, count=len(lists))
        flat = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.intp,
                           count=int(counts.sum()))
        out_i.append(np.repeat(idx, counts))
        out_j.append(flat)
    inf_rows = np.flatnonzero(~finite)
    if len(inf_rows):
        lo = (np.zeros(len(inf_rows), dtype=np.intp) if first is None
              else np.minimum(first[inf_rows], n_all).astype(np.intp))
        counts = n_all - lo
        out_i.append(np.repeat(inf_rows, counts))
        out_j.append(np.arange(int(counts.sum()), dtype=np.intp)
                     - np.repeat(np.cumsum(counts) - counts - lo, counts))
    if not out_i:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    return np.concatenate(out_i), np.concatenate(out_j)
