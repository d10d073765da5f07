"""The obstacle field: what a UAV at one altitude may not enter, and exact clearance tests.

The obstacle is the **union** of the zones that apply at the flight altitude, each grown by the
safety margin. Working on the union is what makes overlapping and touching zones right:

- a zone corner inside another zone is not a vertex of the union, so it is never used;
- two zones sharing an edge become one polygon, and the shared edge is interior: forbidden;
- two zones touching at a single point (a *pinch*) leave no gap either: a segment may not pass
  through a pinch point, a path may bend there only within one free wedge (each free wedge
  of 180 degrees or more is a corner of its own), and components that touch at a pinch are
  always considered together;
- outside the operating bounds is one more obstacle (a frame around them), so a zone that
  touches the bounds' edge leaves no zero-width gap along that edge either.

Tolerance (the contract): a segment is **clear** iff its relative interior meets neither the
interior of the union nor a pinch point, and it lies inside the operating bounds (boundary
allowed, and so is the bounds' edge). The test is exact against the union as shapely/GEOS
computes it in double precision:
a decisive floating-point orientation test (its magnitude above a rigorous error bound) settles
most cases in numpy; every near-degenerate case (a segment through a vertex, along an edge) is
settled by GEOS's robust predicates. Vertices that the union creates where zone edges cross
are rounded to double precision, so against a single original zone a path can sit within
about 1e-9 m of its boundary; touching a boundary exactly is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPoint, Polygon
from shapely.geometry.base import BaseGeometry

from planner_core.zones import XY, Zone

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

#: An orientation (2-D cross product of coordinate differences, all coordinates <= M in
#: magnitude) is trusted only if its magnitude exceeds ``ORIENT_ABS_TOL * M**2``. Its rounding
#: error is below ``20 * 2**-52 * M**2`` (about 4.4e-15 M^2), thousands of times smaller.
ORIENT_ABS_TOL = 1.6e-11

CLEAR, BLOCKED, AMBIGUOUS = 0, 1, 2


def _cross(ux: FloatArray, uy: FloatArray, vx: FloatArray, vy: FloatArray) -> FloatArray:
    return ux * vy - uy * vx


@dataclass(frozen=True)
class Bounds:
    """An axis-aligned operating area ``[xmin, ymin, xmax, ymax]``; its boundary is allowed."""

    xmin: float
    ymin: float
    xmax: float
    ymax: float

    def covers(self, xy: XY) -> bool:
        x, y = xy
        return self.xmin <= x <= self.xmax and self.ymin <= y <= self.ymax


class ObstacleField:
    """The union of applicable zones, its usable corners, and exact clearance tests.

    Invariants: ``components`` are the interior-disjoint polygons of the union, oriented with
    the obstacle on the left of every directed edge; ``corners`` are the convex vertices of
    those polygons (interior angle < 180 deg), minus pinch points and points outside the
    bounds: a Euclidean shortest path bends only at such corners.
    """

    def __init__(self, zones: Sequence[Zone], margin_m: float = 0.0,
                 altitude_m: float | None = None, bounds: Bounds | None = None) -> None:
        self.zones = tuple(z for z in zones if z.applies_at(altitude_m))
        self.margin_m = margin_m
        self.altitude_m = altitude_m
        self.bounds = bounds
        self.zone_shapes = [z.inflated(margin_m) for z in self.zones]
        self.zone_tree = shapely.STRtree(self.zone_shapes)
        shapes = list(self.zone_shapes)
        if bounds is not None:
            # Outside the bounds is an obstacle too, so a zone touching the bounds' edge
            # leaves no zero-width gap along it (the frame and the zone merge in the union).
            pad = (bounds.xmax - bounds.xmin) + (bounds.ymax - bounds.ymin)
            inner = shapely.box(bounds.xmin, bounds.ymin, bounds.xmax, bounds.ymax)
            outer = shapely.box(bounds.xmin - pad, bounds.ymin - pad, bounds.xmax + pad,
                                bounds.ymax + pad)
            shapes.append(outer.difference(inner))
        union = shapely.union_all(shapes) if shapes else Polygon()
        parts = [g for g in getattr(union, "geoms", [union]) if not g.is_empty]
        self.components: list[Polygon] = [shapely.orient_polygons(p) for p in parts]
        self.component_array = np.array(self.components, dtype=object)
        self.tree = shapely.STRtree(self.components)
        self._regions: list[BaseGeometry] | None = None
        self._region_tree: shapely.STRtree | None = None
        self._region_box: tuple[float, float, float, float] | None = None
        self._outer_region: int | None = None
        #: the reduced visibility graph, built on first use (``planner_core.graph.graph_of``)
        self.visibility: object | None = None
        #: the graph's candidate cull (``planner_core.graph.Cull``), built on first use
        self.cull: object | None = None
        #: the convex occluders for horizons (``planner_core.horizon.Occluders``), on first use
        self.occluders: object | None = None
        #: (field before a zone change, boxes of the changed zones, zones only added): derive
        #: the graph from it (``planner_core.graph.updated``)
        self.parent: tuple[ObstacleField, tuple[tuple[float, float, float, float], ...],
                           bool] | None
        self.parent = None
        self._build_rings()

    # -- construction -----------------------------------------------------------------------
    def _build_rings(self) -> None:
        """Edges, corners and pinches of the components, vectorised over every ring vertex
        (only pinch points, a few, go through Python)."""
        rings_pts: list[FloatArray] = []
        ring_comp: list[int] = []
        edge_offset = [0]
        total = 0
        for ci, poly in enumerate(self.components):
            for ring in (poly.exterior, *poly.interiors):
                pts = shapely.get_coordinates(ring)[:-1]
                rings_pts.append(pts)
                ring_comp.append(ci)
                total += len(pts)
            edge_offset.append(total)
        lens = np.fromiter((len(r) for r in rings_pts), dtype=np.intp, count=len(rings_pts))
        empty2 = np.zeros((0, 2))
        pts = np.concatenate(rings_pts) if rings_pts else empty2
        nv = len(pts)
        ring_start = np.cumsum(lens) - lens
        ring_of = np.repeat(np.arange(len(lens)), lens)
        k_in_ring = np.arange(nv) - ring_start[ring_of]
        n_ring = lens[ring_of]
        prev_i = ring_start[ring_of] + (k_in_ring - 1) % np.maximum(n_ring, 1)
        next_i = ring_start[ring_of] + (k_in_ring + 1) % np.maximum(n_ring, 1)
        prev, nxt = pts[prev_i], pts[next_i]
        comp_of_vertex = np.asarray(ring_comp, dtype=np.intp)[ring_of].astype(np.intp)
        turn = _cross(pts[:, 0] - prev[:, 0], pts[:, 1] - prev[:, 1],
                      nxt[:, 0] - pts[:, 0], nxt[:, 1] - pts[:, 1])
        # how often each point occurs as a ring vertex (``+ 0.0``: -0.0 and 0.0 are one point)
        if nv:
            _, inv, counts = np.unique(pts + 0.0, axis=0, return_inverse=True,
                                       return_counts=True)
            repeated = counts[inv.reshape(-1)] > 1
        else:
            repeated = np.zeros(0, dtype=bool)
        b = self.bounds
        inside = (np.ones(nv, dtype=bool) if b is None else
                  (b.xmin <= pts[:, 0]) & (pts[:, 0] <= b.xmax) & (b.ymin <= pts[:, 1])
                  & (pts[:, 1] <= b.ymax))
        plain = np.flatnonzero(~repeated & (turn > 0) & inside)  # convex, not a pinch
        e_in, e_out = prev_i, np.arange(nv, dtype=np.intp)  # edge k runs from vertex k
        corner_xy: list[FloatArray] = [pts[plain]]
        corner_prev: list[FloatArray] = [prev[plain]]
        corner_next: list[FloatArray] = [nxt[plain]]
        corner_comp: list[IntArray] = [comp_of_vertex[plain]]
        corner_edges: list[IntArray] = [np.stack([e_in[plain], e_out[plain]], axis=1)]
        # pinches: their corners come per free wedge (in order of first occurrence)
        pinch_occ: dict[XY, list[tuple[int, FloatArray, FloatArray, int, int]]] = {}
        for k in np.flatnonzero(repeated).tolist():
            xy = (float(pts[k, 0]), float(pts[k, 1]))
            pinch_occ.setdefault(xy, []).append(
                (int(comp_of_vertex[k]), prev[k], nxt[k], int(e_in[k]), int(e_out[k])))
        pinch_owner: list[list[int]] = []
        for xy, occ in pinch_occ.items():
            if self.bounds is not None and not self.bounds.covers(xy):
                continue
            for prv, nxt_pt, w_in, w_out, owner in _free_wedges(xy, occ):
                corner_xy.append(np.asarray(xy).reshape(1, 2))
                corner_prev.append(np.asarray(prv).reshape(1, 2))
                corner_next.append(np.asarray(nxt_pt).reshape(1, 2))
                corner_comp.append(np.array([owner], dtype=np.intp))
                corner_edges.append(np.array([[w_in, w_out]], dtype=np.intp))
                pinch_owner.append(sorted({o[0] for o in occ}))
        scale = max(1.0, float(np.abs(pts).max(initial=0.0)))
        self.edge_a: FloatArray = pts
        self.edge_b: FloatArray = nxt
        self.edge_lo: FloatArray = np.minimum(self.edge_a, self.edge_b)
        self.edge_hi: FloatArray = np.maximum(self.edge_a, self.edge_b)
        self.edge_comp: IntArray = comp_of_vertex
        self.comp_edge_start: IntArray = np.asarray(edge_offset[:-1], dtype=np.intp)
        self.comp_edge_count: IntArray = np.diff(np.asarray(edge_offset, dtype=np.intp)).astype(
            np.intp)
        self.corner_xy: FloatArray = np.concatenate(corner_xy).reshape(-1, 2)
        self.corner_prev: FloatArray = np.concatenate(corner_prev).reshape(-1, 2)
        self.corner_next: FloatArray = np.concatenate(corner_next).reshape(-1, 2)
        self.corner_comp: IntArray = np.concatenate(corner_comp).astype(np.intp)
        self.corner_edges: IntArray = np.concatenate(corner_edges).astype(np.intp).reshape(-1, 2)
        n_plain = len(plain)
        order = np.argsort(self.corner_comp[:n_plain], kind="stable")
        bounds_ = np.searchsorted(self.corner_comp[:n_plain][order],
                                  np.arange(len(self.components) + 1))
        comp_corners = [order[bounds_[c]:bounds_[c + 1]].astype(np.intp).tolist()
                        for c in range(len(self.components))]
        for k, owners_k in enumerate(pinch_owner, start=n_plain):
            for c in owners_k:  # a pinch corner belongs to every component touching there
                comp_corners[c].append(k)
        self.comp_corners = [np.asarray(v, dtype=np.intp) for v in comp_corners]
        pinches = list(pinch_occ)
        self.pinch_set: frozenset[XY] = frozenset(pinches)
        self.pinches: BaseGeometry | None = MultiPoint(pinches) if pinches else None
        # Which components touch at each pinch: the lazy router activates them together.
        self.pinch_neighbours: list[set[int]] = [set() for _ in self.components]
        comp_pinches: list[list[XY]] = [[] for _ in self.components]
        for p, occ in pinch_occ.items():
            cs = {o[0] for o in occ}
            for c in sorted(cs):
                self.pinch_neighbours[c] |= cs - {c}
                comp_pinches[c].append(p)
        self.comp_pinches = np.array([MultiPoint(v) if v else None for v in comp_pinches],
                                     dtype=object)
        self.scale = scale
        self.comp_bounds: FloatArray = (np.array([p.bounds for p in self.components])
                                        if self.components else np.zeros((0, 4)))

    # -- point queries ----------------------------------------------------------------------
    def containing(self, xy: XY) -> int | None:
        """Index of the component whose interior contains ``xy``, or None if it is free."""
        pt = shapely.Point(xy)
        for ci in self.tree.query(pt, predicate="intersects"):
            if shapely.contains_properly(self.components[ci], pt):
                return int(ci)
        return None

    def inside_any(self, xy: FloatArray) -> BoolArray:
        """Per point of ``xy`` (n, 2): is it in the interior of a component (vectorised
        :meth:`containing`)?"""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out = np.zeros(len(pts), dtype=bool)
        if len(pts) == 0 or not self.components:
            return out
        pi, ci = self.tree.query(shapely.points(pts), predicate="intersects")
        if len(pi):
            hit = shapely.contains_properly(self.component_array[ci], shapely.points(pts[pi]))
            out[pi[hit]] = True
        return out

    def regions_of(self, xy: XY) -> frozenset[int]:
        """The connected pieces of free space that hold ``xy`` (closed: boundary included).

        Usually one; two or more at a pinch point; none inside a zone or outside the bounds.
        Two free points are joined by a clear path iff they share a piece.
        """
        if self._regions is None:
            self._build_regions()
        assert self._region_tree is not None and self._region_box is not None
        x, y = xy
        xmin, ymin, xmax, ymax = self._region_box
        if self.bounds is None and not (xmin < x < xmax and ymin < y < ymax):
            # beyond every zone: the unbounded outside
            return frozenset() if self._outer_region is None else frozenset({self._outer_region})
        return frozenset(int(i) for i in self._region_tree.query(shapely.Point(xy),
                                                                 predicate="intersects"))

    def home_region(self, xy: XY) -> int | None:
        """The piece a mission starting at ``xy`` flies in (the lowest, if at a pinch)."""
        got = self.regions_of(xy)
        return min(got) if got else None

    def _build_regions(self) -> None:
        if self.bounds is not None:
            b = self.bounds
            box = (b.xmin, b.ymin, b.xmax, b.ymax)
        elif self.components:
            xmin, ymin = self.comp_bounds[:, 0].min(), self.comp_bounds[:, 1].min()
            xmax, ymax = self.comp_bounds[:, 2].max(), self.comp_bounds[:, 3].max()
            pad = (xmax - xmin) + (ymax - ymin) + 1.0
            box = (xmin - pad, ymin - pad, xmax + pad, ymax + pad)
        else:
            box = (-1.0, -1.0, 1.0, 1.0)
        union = shapely.union_all(self.components) if self.components else Polygon()
        free = shapely.box(*box).difference(union)
        self._regions = [g for g in getattr(free, "geoms", [free]) if not g.is_empty]
        self._region_tree = shapely.STRtree(self._regions)
        self._region_box = box
        corner = shapely.Point(box[0], box[1])
        outer = [i for i, g in enumerate(self._regions) if g.intersects(corner)]
        self._outer_region = outer[0] if outer else None

    def in_bounds(self, xy: XY) -> bool:
        return self.bounds is None or self.bounds.covers(xy)

    # -- segment queries --------------------------------------------------------------------
    def blocking(self, p: FloatArray, q: FloatArray, p_corner: IntArray, q_corner: IntArray,
                 comps: IntArray | None = None) -> tuple[IntArray, IntArray]:
        """Which segments are blocked by which components.

        ``p``/``q`` are (n, 2) endpoints; ``p_corner``/``q_corner`` give the corner index of an
        endpoint that is a corner (else -1). With ``comps`` given, only those components are
        tested. Returns ``(segment_index, component_index)`` arrays of the blocked pairs.
        """
        n = len(p)
        if n == 0 or not self.components:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        seg_i, comp_i = self._candidate_pairs(p, q, comps)
        if len(seg_i) == 0:
            return seg_i, comp_i
        status = self._pair_status(p, q, p_corner, q_corner, seg_i, comp_i)
        amb = np.flatnonzero(status == AMBIGUOUS)
        if len(amb):
            status[amb] = self._exact_status(p, q, seg_i[amb], comp_i[amb])
        keep = status == BLOCKED
        return seg_i[keep], comp_i[keep]

    def clear(self, p: FloatArray, q: FloatArray, p_corner: IntArray | None = None,
              q_corner: IntArray | None = None) -> BoolArray:
        """Per segment: True iff it is clear of every component and pinch point."""
        none = np.full(len(p), -1, dtype=np.intp)
        seg_i, _ = self.blocking(p, q, none if p_corner is None else p_corner,
                                 none if q_corner is None else q_corner)
        ok = np.ones(len(p), dtype=bool)
        ok[seg_i] = False
        return ok

    def _candidate_pairs(self, p: FloatArray, q: FloatArray,
                         comps: IntArray | None) -> tuple[IntArray, IntArray]:
        """(segment, component) pairs whose bounding boxes overlap."""
        if comps is None:
            lines = shapely.linestrings(np.stack([p, q], axis=1))
            pairs = self.tree.query(lines)
            si, ci = pairs[0].astype(np.intp), pairs[1].astype(np.intp)
            return self._line_meets_box(p, q, si, ci)
        if len(comps) == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        lo = np.minimum(p, q)
        hi = np.maximum(p, q)
        cb = self.comp_bounds[comps]
        overlap = ((lo[:, None, 0] <= cb[None, :, 2]) & (hi[:, None, 0] >= cb[None, :, 0])
                   & (lo[:, None, 1] <= cb[None, :, 3]) & (hi[:, None, 1] >= cb[None, :, 1]))
        si, cj = np.nonzero(overlap)
        return self._line_meets_box(p, q, si.astype(np.intp), comps[cj].astype(np.intp))

    def _line_meets_box(self, p: FloatArray, q: FloatArray, si: IntArray,
                        ci: IntArray) -> tuple[IntArray, IntArray]:
        """Drop the pairs whose component's bounding box lies surely on one side of the
        segment's line (a decisive test: a long diagonal segment's box overlaps many
        components' boxes, its line meets few of them)."""
        if len(si) == 0:
            return si, ci
        a, b = p[si], q[si]
        cb = self.comp_bounds[ci]
        dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        big = np.maximum(np.maximum(np.abs(a).max(axis=1), np.abs(b).max(axis=1)),
                         self.scale) + 1.0
        thr = ORIENT_ABS_TOL * big * big
        pos = np.ones(len(si), dtype=bool)
        neg = np.ones(len(si), dtype=bool)
        for cx, cy in ((cb[:, 0], cb[:, 1]), (cb[:, 2], cb[:, 1]), (cb[:, 2], cb[:, 3]),
                       (cb[:, 0], cb[:, 3])):
            o = _cross(dx, dy, cx - a[:, 0], cy - a[:, 1])
            pos &= o > thr
            neg &= o < -thr
        keep = ~(pos | neg)
        return si[keep], ci[keep]

    def _pair_status(self, p: FloatArray, q: FloatArray, p_corner: IntArray,
                     q_corner: IntArray, seg_i: IntArray, comp_i: IntArray) -> IntArray:
        """CLEAR / BLOCKED / AMBIGUOUS for each (segment, component) pair, in numpy."""
        counts = self.comp_edge_count[comp_i]
        pair_of_edge = np.repeat(np.arange(len(seg_i)), counts)
        first = np.repeat(self.comp_edge_start[comp_i] - np.cumsum(counts) + counts, counts)
        edge = first + np.arange(len(pair_of_edge))
        s = seg_i[pair_of_edge]
        # Edge-level bounding-box filter: most edges of a big component are far away.
        lo, hi = np.minimum(p, q), np.maximum(p, q)
        near = ((lo[s, 0] <= self.edge_hi[edge, 0]) & (hi[s, 0] >= self.edge_lo[edge, 0])
                & (lo[s, 1] <= self.edge_hi[edge, 1]) & (hi[s, 1] >= self.edge_lo[edge, 1]))
        pair_of_edge, edge, s = pair_of_edge[near], edge[near], s[near]
        pc, qc = p_corner[s], q_corner[s]
        ce = self.corner_edges
        own = np.zeros(len(edge), dtype=bool)
        for corner in (pc, qc) if len(ce) else ():
            has = corner >= 0
            idx = np.where(has, corner, 0)
            own |= has & ((ce[idx, 0] == edge) | (ce[idx, 1] == edge))
        px, py = p[s, 0], p[s, 1]
        qx, qy = q[s, 0], q[s, 1]
        dx, dy = qx - px, qy - py
        ax, ay = self.edge_a[edge, 0], self.edge_a[edge, 1]
        bx, by = self.edge_b[edge, 0], self.edge_b[edge, 1]
        fx, fy = bx - ax, by - ay
        big = np.maximum(np.maximum(np.abs(p).max(axis=1), np.abs(q).max(axis=1)),
                         self.scale)[s] + 1.0
        thr = ORIENT_ABS_TOL * big * big
        o1 = _cross(dx, dy, ax - px, ay - py)
        o2 = _cross(dx, dy, bx - px, by - py)
        o3 = _cross(fx, fy, px - ax, py - ay)
        o4 = _cross(fx, fy, qx - ax, qy - ay)
        thr2 = thr
        apart = ((o1 > thr) & (o2 > thr)) | ((o1 < -thr) & (o2 < -thr)) | \
                ((o3 > thr2) & (o4 > thr2)) | ((o3 < -thr2) & (o4 < -thr2))
        cross_ = (((o1 > thr) & (o2 < -thr)) | ((o1 < -thr) & (o2 > thr))) & \
                 (((o3 > thr2) & (o4 < -thr2)) | ((o3 < -thr2) & (o4 > thr2)))
        n = len(seg_i)
        blocked = np.bincount(pair_of_edge[cross_ & ~own], minlength=n) > 0
        unsure = np.bincount(pair_of_edge[~apart & ~cross_ & ~own], minlength=n) > 0
        ends = ((p_corner[seg_i], p[seg_i], q[seg_i]), (q_corner[seg_i], q[seg_i], p[seg_i]))
        for corner, here, there in ends if len(self.corner_comp) else ():
            mine = (corner >= 0) & (self.corner_comp[np.where(corner >= 0, corner, 0)] == comp_i)
            if not mine.any():
                continue
            k = corner[mine]
            into, amb = self._cone(k, here[mine], there[mine])
            blocked[np.flatnonzero(mine)[into]] = True
            unsure[np.flatnonzero(mine)[amb]] = True
        # A segment that meets no edge lies in one face of the component: if no endpoint is
        # one of its corners (the cone test decided those), test one point of it.
        free = ~blocked & ~unsure
        if free.any():
            sp, sq = p_corner[seg_i], q_corner[seg_i]
            cc = self.corner_comp
            if len(cc):
                free &= ~((sp >= 0) & (cc[np.where(sp >= 0, sp, 0)] == comp_i))
                free &= ~((sq >= 0) & (cc[np.where(sq >= 0, sq, 0)] == comp_i))
            cb = self.comp_bounds[comp_i]
            lo_s, hi_s = lo[seg_i], hi[seg_i]
            free &= ((lo_s[:, 0] >= cb[:, 0]) & (hi_s[:, 0] <= cb[:, 2])
                     & (lo_s[:, 1] >= cb[:, 1]) & (hi_s[:, 1] <= cb[:, 3]))
            idx = np.flatnonzero(free)
            if len(idx):
                mid = (p[seg_i[idx]] + q[seg_i[idx]]) / 2
                inside = shapely.contains_xy(self.component_array[comp_i[idx]],
                                             mid[:, 0], mid[:, 1])
                blocked[idx[inside]] = True
        status: IntArray = np.where(blocked, BLOCKED, np.where(unsure, AMBIGUOUS, CLEAR)).astype(
            np.intp)
        return status

    def _cone(self, k: IntArray, w: FloatArray, other: FloatArray) -> tuple[BoolArray, BoolArray]:
        """Does the segment leaving corner ``k`` (at ``w``) towards ``other`` enter the zone?

        The interior at a convex corner is the open wedge between the directions to the next
        and the previous vertex. Returns (surely into the interior, undecided).
        """
        nx_, ny_ = self.corner_next[k, 0] - w[:, 0], self.corner_next[k, 1] - w[:, 1]
        vx, vy = self.corner_prev[k, 0] - w[:, 0], self.corner_prev[k, 1] - w[:, 1]
        dx, dy = other[:, 0] - w[:, 0], other[:, 1] - w[:, 1]
        big = np.maximum(np.maximum(np.abs(w).max(axis=1), np.abs(other).max(axis=1)),
                         self.scale) + 1.0
        c1 = _cross(nx_, ny_, dx, dy)
        c2 = _cross(dx, dy, vx, vy)
        t1 = t2 = ORIENT_ABS_TOL * big * big
        into = (c1 > t1) & (c2 > t2)
        out = (c1 < -t1) | (c2 < -t2)
        along_edge = np.all(other == self.corner_next[k], axis=1) | np.all(
            other == self.corner_prev[k], axis=1)
        return into, ~into & ~out & ~along_edge

    def _exact_status(self, p: FloatArray, q: FloatArray, seg_i: IntArray,
                      comp_i: IntArray) -> IntArray:
        """GEOS's robust predicates for the undecided pairs."""
        lines = shapely.linestrings(np.stack([p[seg_i], q[seg_i]], axis=1))
        hit = shapely.relate_pattern(lines, self.component_array[comp_i], "T********")
        if self.pinches is not None:
            pinch = self.comp_pinches[comp_i]
            has = np.array([g is not None for g in pinch], dtype=bool)
            if has.any():
                hit[has] |= shapely.relate_pattern(lines[has], pinch[has], "T********")
        return np.where(hit, BLOCKED, CLEAR).astype(np.intp)

    def pinch_closure(self, comps: set[int]) -> set[int]:
        """``comps`` plus every component joined to them through pinch points."""
        out = set(comps)
        todo = list(comps)
        while todo:
            for nb in self.pinch_neighbours[todo.pop()]:
                if nb not in out:
                    out.add(nb)
                    todo.append(nb)
        return out


def _free_wedges(xy: XY, occ: list[tuple[int, FloatArray, FloatArray, int, int]]
                 ) -> list[tuple[FloatArray, FloatArray, int, int, int]]:
    """The corners of a pinch point: one per free wedge of 180 degrees or more.

    Each occurrence ``(component, prev, next, edge_in, edge_out)`` of the point in a ring
    fills the wedge counter-clockwise from ``next`` to ``prev`` (the obstacle is on the left).
    Between two filled wedges lies a free one. A shortest path can bend at the point only
    inside a free wedge of at least 180 degrees (180: straight past it), and must stay in it
    (passing from one free wedge to another would go between the touching zones). Each such
    wedge becomes a corner whose "interior" for the cone and tangent tests is everything
    outside the wedge: its ``prev`` is the wedge's first bounding vertex, its ``next`` the last.
    """
    x, y = xy

    def angle(p: FloatArray) -> float:
        return math.atan2(float(p[1]) - y, float(p[0]) - x) % (2 * math.pi)

    filled = sorted(occ, key=lambda o: angle(o[2]))  # by the wedge's start (next) direction
    out = []
    for i, (ci, prv, _nxt, e_in, _e_out) in enumerate(filled):
        following = filled[(i + 1) % len(filled)]
        start = angle(prv)  # the free wedge starts where this filled wedge ends...
        end = angle(following[2])  # ...and ends where the next filled one starts
        width = (end - start) % (2 * math.pi)
        if width >= math.pi - 1e-12:  # a straight pass along a half-plane counts too
            out.append((prv, following[2], e_in, following[4], ci))
    return out
