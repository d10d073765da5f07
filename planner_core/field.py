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
from typing import Any, NamedTuple

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPoint, Polygon
from shapely.geometry.base import BaseGeometry

from planner_core.box_grid import BoxGrid
from planner_core.zones import XY, Zone

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

#: An orientation (2-D cross product of coordinate differences, all coordinates <= M in
#: magnitude) is trusted only if its magnitude exceeds ``ORIENT_ABS_TOL * M**2``. Its rounding
#: error is below ``20 * 2**-52 * M**2`` (about 4.4e-15 M^2), thousands of times smaller.
ORIENT_ABS_TOL = 1.6e-11

#: A field updated after a zone change splices the kept components' rings from its base
#: (:meth:`ObstacleField._splice_vertices`) when the base has at least this many ring
#: vertices, else reads every ring (the same arrays either way; measured, CPU: 0.9 vs 2.4-2.9
#: ms on large and dense, about even at 400 vertices, the fixed cost of the splice ~0.1 ms)
SPLICE_MIN_VERTICES = 1_000
CLEAR, BLOCKED, AMBIGUOUS = 0, 1, 2
#: :meth:`ObstacleField.blocking` drops the (segment, frame) pairs of segments inside the
#: bounds when the frame is alone (``_without_frame_inside``); tests switch it off for the
#: reference
FRAME_CUT = True
_PIECE_0: frozenset[int] = frozenset({0})
#: ``blocking`` finds the (segment, component) pairs whose boxes overlap with one numpy
#: comparison of every box against every segment (in chunks of ``BOX_SCAN_CHUNK`` pairs) up
#: to this many pairs, and beyond from a grid of the components' boxes walked along each
#: segment's line (``planner_core.box_grid``; measured on the sparse large family, seed 1:
#: 0.68 -> 0.33 s CPU for 74,540 segments against the components' STRtree it replaced, and
#: 3x faster than the scan from 8 M pairs (stop to stop on large and dense), even at 0.4 M
#: (dense-medium), slower below 0.2 M (medium); the same pairs in the same order either way)
BOX_SCAN_MAX_PAIRS = 1_000_000
BOX_SCAN_CHUNK = 1_000_000
#: Decide a (segment, component) pair by the cone alone when the component is convex,
#: pinch-free and has exactly one end of the segment as its corner (:meth:`ObstacleField.
#: _statuses`); False: every pair through the edge tests (the tests' reference).
CONVEX_CONE_CUT = True


def _cross(ux: FloatArray, uy: FloatArray, vx: FloatArray, vy: FloatArray) -> FloatArray:
    return ux * vy - uy * vx


def take_rows(a: NDArray[Any], idx: IntArray) -> NDArray[Any]:
    """``a[idx]`` (rows of an (n, ...) array by an index array), by ``np.take``: the same
    rows, several times faster in numpy 2 for (n, 2) arrays."""
    return np.take(a, idx, axis=0)


def _abs_max(p: FloatArray, q: FloatArray) -> FloatArray:
    """Per row: the largest absolute coordinate of ``p`` and ``q`` (n, 2) (the same value as
    ``max(abs(p).max(axis=1), abs(q).max(axis=1))``, without numpy's slow reduction over a
    length-2 axis)."""
    return np.maximum(np.maximum(np.abs(p[:, 0]), np.abs(p[:, 1])),
                      np.maximum(np.abs(q[:, 0]), np.abs(q[:, 1])))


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
                 altitude_m: float | None = None, bounds: Bounds | None = None,
                 base: ObstacleField | None = None) -> None:
        """``base``: the field of the same margin, altitude and bounds before a zone change;
        the union is then updated instead of recomputed (:meth:`_components_from`)."""
        self.zones = tuple(z for z in zones if z.applies_at(altitude_m))
        self.margin_m = margin_m
        self.altitude_m = altitude_m
        self.bounds = bounds
        if base is not None and (base.margin_m, base.altitude_m, base.bounds) != (
                margin_m, altitude_m, bounds):
            base = None
        known = {} if base is None else dict(zip(base.zones, base.zone_shapes, strict=True))
        self.zone_shapes: list[Polygon] = [known[z] if z in known else z.inflated(margin_m)
                                           for z in self.zones]
        self.zone_tree = shapely.STRtree(self.zone_shapes)
        self.frame: BaseGeometry | None = None
        if bounds is not None:
            # Outside the bounds is an obstacle too, so a zone touching the bounds' edge
            # leaves no zero-width gap along it (the frame and the zone merge in the union).
            pad = (bounds.xmax - bounds.xmin) + (bounds.ymax - bounds.ymin)
            inner = shapely.box(bounds.xmin, bounds.ymin, bounds.xmax, bounds.ymax)
            outer = shapely.box(bounds.xmin - pad, bounds.ymin - pad, bounds.xmax + pad,
                                bounds.ymax + pad)
            self.frame = base.frame if base is not None else outer.difference(inner)
        #: how many of ``components`` come first unchanged from ``base`` (all: no change)
        self._n_kept = 0
        self._kept_of: IntArray = np.zeros(0, dtype=np.intp)  #: their indices in ``base``
        if base is not None:
            self.components: list[Polygon] = self._components_from(base, known)
        else:
            shapes = list(self.zone_shapes) + ([self.frame] if self.frame is not None else [])
            union = shapely.union_all(shapes) if shapes else Polygon()
            parts = [g for g in getattr(union, "geoms", [union]) if not g.is_empty]
            self.components = _canonical(parts)
        self.component_array = np.array(self.components, dtype=object)
        self.tree = shapely.STRtree(self.components)
        self._regions: list[BaseGeometry] | None = None
        self._region_tree: shapely.STRtree | None = None
        self._region_box: tuple[float, float, float, float] | None = None
        self._outer_region: int | None = None
        self._region_memo: dict[XY, frozenset[int]] = {}  #: ``regions_of``, per point asked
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
        self._edge_cols: tuple[FloatArray, ...] | None = None
        self._box_grid: BoxGrid | None = None  #: the components' boxes in a grid, on first use
        self._convex_alone: BoolArray | None = None  #: per component, on first use
        self._frame_alone: int | None = None  #: :meth:`frame_alone`, on first use
        #: the free space is known to be one piece (:meth:`_one_piece_from`): regions are
        #: then answered by point-in-component tests, without building the piece
        self._one_piece = False
        self._build_rings(base)
        if base is not None:
            self._one_piece = self._one_piece_from(base)

    # -- construction -----------------------------------------------------------------------
    def _components_from(self, base: ObstacleField, known: dict[Zone, Polygon]
                         ) -> list[Polygon]:
        """The union's components, from ``base``'s: a component of ``base`` that meets no
        added or removed zone, nor touches one that does (``pinch_closure``: distinct
        components of a union meet only at pinch points), is a component of the new union
        as it was; the others are the union of the zones (and frame) now inside their
        region, with the added zones, recomputed together."""
        now = set(self.zones)
        added = [sh for z, sh in zip(self.zones, self.zone_shapes, strict=True)
                 if z not in known]
        removed = [sh for z, sh in zip(base.zones, base.zone_shapes, strict=True)
                   if z not in now]
        if not added and not removed:
            self._n_kept = len(base.components)
            self._kept_of = np.arange(len(base.components), dtype=np.intp)
            return list(base.components)
        hit = base.tree.query(np.array(added + removed, dtype=object), predicate="intersects")
        group = sorted(base.pinch_closure({int(c) for c in hit[1]}))
        shapes: list[BaseGeometry] = list(added)
        if group:
            region = np.array([base.components[c] for c in group], dtype=object)
            inside = self.zone_tree.query(region, predicate="intersects")[1]
            in_group = {int(i) for i in inside}
            shapes += [sh for i, (z, sh) in enumerate(zip(self.zones, self.zone_shapes,
                                                           strict=True))
                       if i in in_group and z in known]
            if self.frame is not None and any(
                    shapely.intersects(base.components[c], self.frame) for c in group):
                shapes.append(self.frame)
        drop = set(group)
        kept = [c for k, c in enumerate(base.components) if k not in drop]
        self._n_kept = len(kept)
        self._kept_of = np.asarray([k for k in range(len(base.components)) if k not in drop],
                                   dtype=np.intp)
        union = shapely.union_all(shapes) if shapes else Polygon()
        parts = [g for g in getattr(union, "geoms", [union]) if not g.is_empty]
        return kept + _canonical(parts)

    def _one_piece_from(self, base: ObstacleField) -> bool:
        """Is the free space one piece, known from ``base`` (the field before the change)
        without building it? True iff ``base``'s free space was one piece and every component
        the change made (those after ``_n_kept``) is simply connected (no hole) and has no
        pinch point (so it touches no other component, nor the frame: the components of a
        union meet only at pinch points).

        Why that is exact: let G be the box minus the kept components. The changed
        components, before and after, touch nothing kept, so each lies inside one piece of G
        and cannot fill one (it would touch its boundary). Removing disjoint closed disks
        from a connected open planar set leaves it connected, so the new free space has as
        many pieces as G; the old one had at least as many as G. One piece before, then one
        piece after. (Numbering: a single piece is piece 0 in a fresh build too.)"""
        if not (base._one_piece or (base._regions is not None and len(base._regions) == 1)):
            return False
        if self._n_kept == len(self.components):
            return True  # no component changed
        new = self.component_array[self._n_kept:]
        if np.any(shapely.get_num_interior_rings(new) > 0):
            return False
        return all(g is None for g in self.comp_pinches[self._n_kept:])

    def _build_rings(self, base: ObstacleField | None = None) -> None:
        """Edges, corners and pinches of the components, vectorised over every ring vertex
        (only pinch points, a few, go through Python). With ``base`` (the field before the
        change; :meth:`_splice_vertices`) only the changed components' rings are read; the
        result is the same, array for array, as reading every ring."""
        if (base is not None and base._vertices is not None and self._n_kept > 0
                and len(base._vertices.pts) >= SPLICE_MIN_VERTICES):
            v = self._splice_vertices(base)
        else:
            v = _ring_vertices(self.component_array, self.bounds)
        self._assemble(v)

    def _splice_vertices(self, base: ObstacleField) -> _Vertices:
        """The :func:`_ring_vertices` of ``components`` from ``base``'s and the changed ones'.

        ``components`` are ``base``'s untouched ones, in ``base``'s order, then the changed
        ones (``_components_from``). The vertex arrays run component after component, so the
        kept components' vertices are ``base``'s, in order, with components and edges
        renumbered. Which vertices are pinches (repeated points) is decided per part: a kept
        component shares no point with a changed one (it would be in the change's pinch
        closure), nor with a component that was dropped."""
        bv = base._vertices
        assert bv is not None
        keep_of = self._kept_of
        comp_map = np.full(len(base.components), -1, dtype=np.intp)
        comp_map[keep_of] = np.arange(len(keep_of), dtype=np.intp)
        mask = comp_map.take(bv.comp) >= 0
        vmap = np.cumsum(mask, dtype=np.intp) - 1
        nk = int(mask.sum())
        fresh = _ring_vertices(self.component_array[self._n_kept:], self.bounds)
        occ: dict[XY, list[tuple[int, FloatArray, FloatArray, int, int]]] = {}
        for xy, os_ in bv.pinch_occ.items():
            if comp_map[os_[0][0]] >= 0:  # a pinch's components are all kept or none
                occ[xy] = [(int(comp_map[c]), pv, nx, int(vmap[ei]), int(vmap[eo]))
                           for c, pv, nx, ei, eo in os_]
        for xy, os_ in fresh.pinch_occ.items():
            occ[xy] = [(c + self._n_kept, pv, nx, ei + nk, eo + nk) for c, pv, nx, ei, eo in os_]
        return _Vertices(
            np.concatenate([bv.pts[mask], fresh.pts]).reshape(-1, 2),
            np.concatenate([bv.prev[mask], fresh.prev]).reshape(-1, 2),
            np.concatenate([bv.nxt[mask], fresh.nxt]).reshape(-1, 2),
            np.concatenate([comp_map.take(bv.comp[mask]), fresh.comp + self._n_kept]).astype(
                np.intp),
            np.concatenate([vmap.take(bv.e_in[mask]), fresh.e_in + nk]).astype(np.intp),
            np.concatenate([bv.plain[mask], fresh.plain]).astype(bool),
            np.concatenate([bv.per_comp.take(keep_of), fresh.per_comp]).astype(np.intp),
            occ,
            np.concatenate([base.comp_bounds.take(keep_of, axis=0).reshape(-1, 4),
                            fresh.comp_bounds]).reshape(-1, 4))

    def _assemble(self, v: _Vertices) -> None:
        """The field's ring arrays from its vertices (:func:`_ring_vertices`)."""
        self._vertices: _Vertices | None = v
        pts, prev, nxt, comp_of_vertex = v.pts, v.prev, v.nxt, v.comp
        e_in, e_out = v.e_in, np.arange(len(pts), dtype=np.intp)  # edge k runs from vertex k
        edge_offset = [0, *np.cumsum(v.per_comp).tolist()]
        plain = np.flatnonzero(v.plain)
        corner_xy: list[FloatArray] = [pts[plain]]
        corner_prev: list[FloatArray] = [prev[plain]]
        corner_next: list[FloatArray] = [nxt[plain]]
        corner_comp: list[IntArray] = [comp_of_vertex[plain]]
        corner_edges: list[IntArray] = [np.stack([e_in[plain], e_out[plain]], axis=1)]
        pinch_occ = v.pinch_occ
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
        order = np.argsort(self.corner_comp[:n_plain], kind="stable").astype(np.intp)
        bounds_ = np.searchsorted(self.corner_comp[:n_plain][order],
                                  np.arange(len(self.components) + 1))
        # per component its plain corners in index order (views of one array), then the
        # pinch corners it touches, in order
        comp_corners = (np.split(order, bounds_[1:-1]) if len(self.components) else [])
        extra: dict[int, list[int]] = {}
        for k, owners_k in enumerate(pinch_owner, start=n_plain):
            for c in owners_k:  # a pinch corner belongs to every component touching there
                extra.setdefault(c, []).append(k)
        for c, ks in extra.items():
            comp_corners[c] = np.concatenate([comp_corners[c], np.asarray(ks, dtype=np.intp)])
        self.comp_corners: list[IntArray] = comp_corners
        pinches = list(pinch_occ)
        self.pinch_set: frozenset[XY] = frozenset(pinches)
        self.pinches: BaseGeometry | None = MultiPoint(pinches) if pinches else None
        # Which components touch at each pinch: the lazy router activates them together.
        self.pinch_neighbours: list[set[int]] = [set() for _ in self.components]
        comp_pinches: dict[int, list[XY]] = {}
        for p, occ in pinch_occ.items():
            cs = {o[0] for o in occ}
            for c in sorted(cs):
                self.pinch_neighbours[c] |= cs - {c}
                comp_pinches.setdefault(c, []).append(p)
        self.comp_pinches = np.full(len(self.components), None, dtype=object)
        for c, v_ in comp_pinches.items():
            self.comp_pinches[c] = MultiPoint(v_)
        self.scale = scale
        self.comp_bounds: FloatArray = v.comp_bounds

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
        got = self._region_memo.get(xy)
        if got is None:
            got = self.regions_of_many([xy])[0]
        return got

    def regions_of_many(self, pts: Sequence[XY]) -> list[frozenset[int]]:
        """:meth:`regions_of` of every point: the points not asked before in one tree query
        (the same predicate, point by point), each answer remembered (the pieces of a field
        never change)."""
        memo = self._region_memo
        ask = list(dict.fromkeys(xy for xy in pts if xy not in memo))
        if ask and self._one_piece:
            # one piece, 0, closed: every point in the bounds and in no component's interior
            xy_ask = np.asarray(ask, dtype=np.float64).reshape(-1, 2)
            free = ~self.inside_any(xy_ask)
            for xy, f in zip(ask, free.tolist(), strict=True):
                memo[xy] = _PIECE_0 if f and self.in_bounds(xy) else frozenset()
            ask = []
        if ask and self._regions is None:
            self._build_regions()
        if ask:
            assert self._region_tree is not None and self._region_box is not None
            xmin, ymin, xmax, ymax = self._region_box
            outer = (frozenset() if self._outer_region is None
                     else frozenset({self._outer_region}))
            query: list[XY] = []
            for xy in ask:
                x, y = xy
                if self.bounds is None and not (xmin < x < xmax and ymin < y < ymax):
                    memo[xy] = outer  # beyond every zone: the unbounded outside
                else:
                    query.append(xy)
            if query:
                found: list[set[int]] = [set() for _ in query]
                pi, ri = self._region_tree.query(
                    shapely.points(np.asarray(query, dtype=np.float64).reshape(-1, 2)),
                    predicate="intersects")
                for k, r in zip(pi.tolist(), ri.tolist(), strict=True):
                    found[k].add(r)
                for xy, f in zip(query, found, strict=True):
                    memo[xy] = frozenset(f)
        return [memo[xy] for xy in pts]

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
        # the components are the union already (interior-disjoint, touching at points)
        union = (shapely.multipolygons(self.component_array) if self.components
                 else Polygon())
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
        seg_i, comp_i = self._without_frame_inside(p, q, seg_i, comp_i)
        if len(seg_i) == 0:
            return seg_i, comp_i
        status = self._statuses(p, q, p_corner, q_corner, seg_i, comp_i)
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
        if comps is None and len(p) * len(self.components) > BOX_SCAN_MAX_PAIRS:
            # the components in the grid cells along each segment's line (a superset of those
            # it meets), then the same box-overlap test as the scan below: the same pairs
            if self._box_grid is None:
                self._box_grid = BoxGrid(self.comp_bounds)
            si, ci = self._box_grid.pairs(p, q)
            lo, hi = np.minimum(p, q), np.maximum(p, q)
            cb = take_rows(self.comp_bounds, ci)
            keep = np.flatnonzero((lo[:, 0].take(si) <= cb[:, 2]) & (hi[:, 0].take(si) >= cb[:, 0])
                                  & (lo[:, 1].take(si) <= cb[:, 3])
                                  & (hi[:, 1].take(si) >= cb[:, 1]))
            return self._line_meets_box(p, q, si.take(keep), ci.take(keep))
        if comps is None:  # few segments x components: every box at once, no tree
            comps = np.arange(len(self.components), dtype=np.intp)
        if len(comps) == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        lo = np.minimum(p, q)
        hi = np.maximum(p, q)
        cb = self.comp_bounds[comps]
        out_s: list[IntArray] = []
        out_c: list[IntArray] = []
        step = max(1, BOX_SCAN_CHUNK // len(comps))
        for s in range(0, len(p), step):
            lo_s, hi_s = lo[s:s + step], hi[s:s + step]
            # the closed boxes overlap (as the tree's query: touching counts)
            overlap = ((lo_s[:, None, 0] <= cb[None, :, 2]) & (hi_s[:, None, 0] >= cb[None, :, 0])
                       & (lo_s[:, None, 1] <= cb[None, :, 3])
                       & (hi_s[:, None, 1] >= cb[None, :, 1]))
            si, cj = np.nonzero(overlap)
            out_s.append(si.astype(np.intp) + s)
            out_c.append(comps[cj].astype(np.intp))
        if len(out_s) == 1:
            return self._line_meets_box(p, q, out_s[0], out_c[0])
        return self._line_meets_box(p, q, np.concatenate(out_s), np.concatenate(out_c))

    def _line_meets_box(self, p: FloatArray, q: FloatArray, si: IntArray,
                        ci: IntArray) -> tuple[IntArray, IntArray]:
        """Drop the pairs whose component's bounding box lies surely on one side of the
        segment's line (a decisive test: a long diagonal segment's box overlaps many
        components' boxes, its line meets few of them)."""
        if len(si) == 0:
            return si, ci
        # per segment once (most segments meet several boxes), then gathered per pair
        seg_dx, seg_dy = q[:, 0] - p[:, 0], q[:, 1] - p[:, 1]
        seg_big = np.maximum(_abs_max(p, q), self.scale) + 1.0
        ax, ay = p[:, 0].take(si), p[:, 1].take(si)
        dx, dy = seg_dx.take(si), seg_dy.take(si)
        big = seg_big.take(si)
        thr = ORIENT_ABS_TOL * big * big
        cb = take_rows(self.comp_bounds, ci)
        # the orientation of each box corner (cx, cy): dx * (cy - ay) - dy * (cx - ax), the
        # four products computed once each
        ty0, ty1 = dx * (cb[:, 1] - ay), dx * (cb[:, 3] - ay)
        tx0, tx1 = dy * (cb[:, 0] - ax), dy * (cb[:, 2] - ax)
        pos = np.ones(len(si), dtype=bool)
        neg = np.ones(len(si), dtype=bool)
        for o in (ty0 - tx0, ty0 - tx1, ty1 - tx1, ty1 - tx0):
            pos &= o > thr
            neg &= o < -thr
        keep = np.flatnonzero(~(pos | neg))
        return si.take(keep), ci.take(keep)

    def frame_alone(self) -> int:
        """The component that is the bounds' frame alone (no zone merged into it, no pinch
        point on it), or -1. Cached."""
        if self._frame_alone is None:
            self._frame_alone = -1
            if self.frame is not None and len(self.components):
                fb = np.asarray(self.frame.bounds, dtype=np.float64)
                for c in np.flatnonzero((self.comp_bounds == fb[None, :]).all(axis=1)).tolist():
                    if self.comp_pinches[c] is None and shapely.equals(self.components[c],
                                                                       self.frame):
                        self._frame_alone = int(c)
                        break
        return self._frame_alone

    def _without_frame_inside(self, p: FloatArray, q: FloatArray, seg_i: IntArray,
                              comp_i: IntArray) -> tuple[IntArray, IntArray]:
        """The pairs without those of a segment inside the closed bounds with the frame alone
        (:meth:`frame_alone`): such a segment lies in the closed bounds rectangle (convex),
        the frame's interior lies outside it and the frame has no pinch point, so the pair is
        clear (its status would be CLEAR). The bounds' frame is every segment's candidate
        (its box holds them all): a third of the pairs on the sparse large family."""
        f = self.frame_alone() if FRAME_CUT else -1
        if f < 0 or len(seg_i) == 0:
            return seg_i, comp_i
        b = self.bounds
        assert b is not None
        inside = ((p[:, 0] >= b.xmin) & (p[:, 0] <= b.xmax) & (p[:, 1] >= b.ymin)
                  & (p[:, 1] <= b.ymax) & (q[:, 0] >= b.xmin) & (q[:, 0] <= b.xmax)
                  & (q[:, 1] >= b.ymin) & (q[:, 1] <= b.ymax))
        keep = np.flatnonzero(~((comp_i == f) & inside.take(seg_i)))
        if len(keep) == len(seg_i):
            return seg_i, comp_i
        return seg_i.take(keep), comp_i.take(keep)

    def convex_alone(self) -> BoolArray:
        """Per component: convex (it equals its convex hull: no holes, no reflex vertex) and
        without pinch points (so it is disjoint from every other component). Cached."""
        if self._convex_alone is None:
            comps = self.component_array
            if len(comps):
                conv = np.asarray(shapely.equals(comps, shapely.convex_hull(comps)), dtype=bool)
                conv &= np.array([g is None for g in self.comp_pinches], dtype=bool)
            else:
                conv = np.zeros(0, dtype=bool)
            self._convex_alone = conv
        return self._convex_alone

    def _statuses(self, p: FloatArray, q: FloatArray, p_corner: IntArray, q_corner: IntArray,
                  seg_i: IntArray, comp_i: IntArray) -> IntArray:
        """:meth:`_pair_status` of every pair, the same final answers (after the exact tests of
        the ambiguous ones) with less work: a pair whose component is convex and pinch-free
        (:meth:`convex_alone`) and has exactly one end of the segment as its corner is
        decided by the cone at that corner alone (:meth:`_cone`). A segment from a vertex of
        a convex polygon meets its interior iff it leaves into the open wedge there; along an
        edge it meets only the boundary (the cone says undecided: GEOS decides, as before);
        outside the closed wedge it meets the polygon only at that vertex. The edge tests
        :meth:`_pair_status` adds for such a pair can only confirm the cone (they are
        decisive) or send it to GEOS, which gives the true answer either way."""
        cc = self.corner_comp
        if len(cc) == 0 or not len(self.components):
            return self._pair_status(p, q, p_corner, q_corner, seg_i, comp_i)
        pc, qc = p_corner.take(seg_i), q_corner.take(seg_i)
        own_p = (pc >= 0) & (cc.take(np.maximum(pc, 0)) == comp_i)
        own_q = (qc >= 0) & (cc.take(np.maximum(qc, 0)) == comp_i)
        alone = self.convex_alone().take(comp_i) & (own_p != own_q)
        if not CONVEX_CONE_CUT or not alone.any():
            return self._pair_status(p, q, p_corner, q_corner, seg_i, comp_i)
        k = np.flatnonzero(alone)
        rest = np.flatnonzero(~alone)
        status = np.empty(len(seg_i), dtype=np.intp)
        if len(rest):
            status[rest] = self._pair_status(p, q, p_corner, q_corner, seg_i.take(rest),
                                             comp_i.take(rest))
        at_p = own_p.take(k)
        s = seg_i.take(k)
        corner = np.where(at_p, pc.take(k), qc.take(k))
        ps, qs = take_rows(p, s), take_rows(q, s)
        here = np.where(at_p[:, None], ps, qs)
        there = np.where(at_p[:, None], qs, ps)
        into, amb = self._cone(corner, here, there)
        status[k] = np.where(into, BLOCKED, np.where(amb, AMBIGUOUS, CLEAR))
        return status

    def _pair_status(self, p: FloatArray, q: FloatArray, p_corner: IntArray,
                     q_corner: IntArray, seg_i: IntArray, comp_i: IntArray) -> IntArray:
        """CLEAR / BLOCKED / AMBIGUOUS for each (segment, component) pair, in numpy.

        Gathers go through 1-D columns and ``take`` (several times faster than indexing
        (n, 2) arrays by index arrays or masks); the arithmetic is the same, value by value."""
        counts = self.comp_edge_count.take(comp_i)
        pair_of_edge = np.repeat(np.arange(len(seg_i)), counts)
        first = np.repeat(self.comp_edge_start.take(comp_i) - np.cumsum(counts) + counts, counts)
        edge = first + np.arange(len(pair_of_edge))
        s = seg_i.take(pair_of_edge)
        # per segment once: endpoints as columns, its box, the orientation threshold
        spx, spy = p[:, 0].copy(), p[:, 1].copy()
        sqx, sqy = q[:, 0].copy(), q[:, 1].copy()
        lox, loy = np.minimum(spx, sqx), np.minimum(spy, sqy)
        hix, hiy = np.maximum(spx, sqx), np.maximum(spy, sqy)
        ec = self._edge_columns()
        # Edge-level bounding-box filter: most edges of a big component are far away.
        near = ((lox.take(s) <= ec[6].take(edge)) & (hix.take(s) >= ec[4].take(edge))
                & (loy.take(s) <= ec[7].take(edge)) & (hiy.take(s) >= ec[5].take(edge)))
        sel = np.flatnonzero(near)
        pair_of_edge, edge, s = pair_of_edge.take(sel), edge.take(sel), s.take(sel)
        pc, qc = p_corner.take(s), q_corner.take(s)
        ce = self.corner_edges
        own = np.zeros(len(edge), dtype=bool)
        if len(ce):
            ce0, ce1 = ce[:, 0].copy(), ce[:, 1].copy()
            for corner in (pc, qc):
                has = corner >= 0
                idx = np.where(has, corner, 0)
                own |= has & ((ce0.take(idx) == edge) | (ce1.take(idx) == edge))
        px, py = spx.take(s), spy.take(s)
        qx, qy = sqx.take(s), sqy.take(s)
        dx, dy = qx - px, qy - py
        ax, ay = ec[0].take(edge), ec[1].take(edge)
        bx, by = ec[2].take(edge), ec[3].take(edge)
        fx, fy = bx - ax, by - ay
        big = (np.maximum(_abs_max(p, q), self.scale) + 1.0).take(s)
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
        p_seg, q_seg = take_rows(p, seg_i), take_rows(q, seg_i)
        pc_seg, qc_seg = p_corner.take(seg_i), q_corner.take(seg_i)
        ends = ((pc_seg, p_seg, q_seg), (qc_seg, q_seg, p_seg))
        for corner, here, there in ends if len(self.corner_comp) else ():
            mine = (corner >= 0) & (self.corner_comp.take(np.where(corner >= 0, corner, 0))
                                    == comp_i)
            if not mine.any():
                continue
            at = np.flatnonzero(mine)
            into, amb = self._cone(corner.take(at), take_rows(here, at), take_rows(there, at))
            blocked[at[into]] = True
            unsure[at[amb]] = True
        # A segment that meets no edge lies in one face of the component: if no endpoint is
        # one of its corners (the cone test decided those), test one point of it.
        free = ~blocked & ~unsure
        if free.any():
            sp, sq = pc_seg, qc_seg
            cc = self.corner_comp
            if len(cc):
                free &= ~((sp >= 0) & (cc.take(np.where(sp >= 0, sp, 0)) == comp_i))
                free &= ~((sq >= 0) & (cc.take(np.where(sq >= 0, sq, 0)) == comp_i))
            cb = take_rows(self.comp_bounds, comp_i)
            free &= ((lox.take(seg_i) >= cb[:, 0]) & (hix.take(seg_i) <= cb[:, 2])
                     & (loy.take(seg_i) >= cb[:, 1]) & (hiy.take(seg_i) <= cb[:, 3]))
            idx = np.flatnonzero(free)
            if len(idx):
                mid = (take_rows(p_seg, idx) + take_rows(q_seg, idx)) / 2
                inside = shapely.contains_xy(self.component_array.take(comp_i.take(idx)),
                                             mid[:, 0], mid[:, 1])
                blocked[idx[inside]] = True
        status: IntArray = np.where(blocked, BLOCKED, np.where(unsure, AMBIGUOUS, CLEAR)).astype(
            np.intp)
        return status

    def _edge_columns(self) -> tuple[FloatArray, ...]:
        """The edges as contiguous columns: a x, a y, b x, b y, lo x, lo y, hi x, hi y."""
        if self._edge_cols is None:
            self._edge_cols = tuple(np.ascontiguousarray(arr[:, k]) for arr in (
                self.edge_a, self.edge_b, self.edge_lo, self.edge_hi) for k in (0, 1))
        return self._edge_cols

    def _cone(self, k: IntArray, w: FloatArray, other: FloatArray) -> tuple[BoolArray, BoolArray]:
        """Does the segment leaving corner ``k`` (at ``w``) towards ``other`` enter the zone?

        The interior at a convex corner is the open wedge between the directions to the next
        and the previous vertex. Returns (surely into the interior, undecided).
        """
        nxt, prv = take_rows(self.corner_next, k), take_rows(self.corner_prev, k)
        nx_, ny_ = nxt[:, 0] - w[:, 0], nxt[:, 1] - w[:, 1]
        vx, vy = prv[:, 0] - w[:, 0], prv[:, 1] - w[:, 1]
        dx, dy = other[:, 0] - w[:, 0], other[:, 1] - w[:, 1]
        big = np.maximum(_abs_max(w, other), self.scale) + 1.0
        c1 = _cross(nx_, ny_, dx, dy)
        c2 = _cross(dx, dy, vx, vy)
        t1 = t2 = ORIENT_ABS_TOL * big * big
        into = (c1 > t1) & (c2 > t2)
        out = (c1 < -t1) | (c2 < -t2)
        along_edge = (((other[:, 0] == nxt[:, 0]) & (other[:, 1] == nxt[:, 1]))
                      | ((other[:, 0] == prv[:, 0]) & (other[:, 1] == prv[:, 1])))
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


class _Vertices(NamedTuple):
    """Every ring vertex of a list of components, in order (component, ring, vertex): its
    point, the previous and next vertex of its ring, its component, the edge into it (edge
    k runs from vertex k), whether it is a plain corner (convex, not repeated, in bounds);
    per component its vertex count; the repeated points' occurrences (component, prev, next,
    edge in, edge out), in order of first occurrence; per component its bounds."""

    pts: FloatArray
    prev: FloatArray
    nxt: FloatArray
    comp: IntArray
    e_in: IntArray
    plain: BoolArray
    per_comp: IntArray
    pinch_occ: dict[XY, list[tuple[int, FloatArray, FloatArray, int, int]]]
    comp_bounds: FloatArray


def _ring_vertices(comps: NDArray[Any], bounds: Bounds | None) -> _Vertices:
    """:class:`_Vertices` of the components ``comps``, vectorised over every vertex."""
    comps = np.asarray(comps, dtype=object).reshape(-1)
    rings, ring_comp_arr = (shapely.get_rings(comps, return_index=True) if len(comps)
                            else (np.zeros(0, dtype=object), np.zeros(0, np.intp)))
    n_coords = shapely.get_num_coordinates(rings).astype(np.intp)
    coords = shapely.get_coordinates(rings).reshape(-1, 2)
    lens = np.maximum(n_coords - 1, 0)  # without each ring's closing point
    closing = np.cumsum(n_coords) - 1
    last = np.zeros(len(coords), dtype=bool)
    last[closing[n_coords > 0]] = True
    pts = coords[~last] if len(coords) else np.zeros((0, 2))
    ring_comp = ring_comp_arr.astype(np.intp)
    per_comp = np.bincount(ring_comp, weights=lens, minlength=len(comps)).astype(np.intp)
    nv = len(pts)
    ring_start = np.cumsum(lens) - lens
    ring_of = np.repeat(np.arange(len(lens)), lens)
    k_in_ring = np.arange(nv) - ring_start[ring_of]
    n_ring = lens[ring_of]
    prev_i = ring_start[ring_of] + (k_in_ring - 1) % np.maximum(n_ring, 1)
    next_i = ring_start[ring_of] + (k_in_ring + 1) % np.maximum(n_ring, 1)
    prev, nxt = pts[prev_i], pts[next_i]
    comp_of_vertex = ring_comp[ring_of].astype(np.intp)
    turn = _cross(pts[:, 0] - prev[:, 0], pts[:, 1] - prev[:, 1],
                  nxt[:, 0] - pts[:, 0], nxt[:, 1] - pts[:, 1])
    # which points occur more than once as a ring vertex: equal neighbours in lexicographic
    # order (numbers compare equal as values: -0.0 and 0.0 are one point; several times
    # cheaper than ``np.unique(axis=0)``'s structured view for the few vertices of a change)
    repeated = np.zeros(nv, dtype=bool)
    if nv > 1:
        o = np.lexsort((pts[:, 1], pts[:, 0]))
        xs, ys = pts[o, 0], pts[o, 1]
        same = np.flatnonzero((xs[1:] == xs[:-1]) & (ys[1:] == ys[:-1]))
        repeated[o.take(same)] = True
        repeated[o.take(same + 1)] = True
    b = bounds
    inside = (np.ones(nv, dtype=bool) if b is None else
              (b.xmin <= pts[:, 0]) & (pts[:, 0] <= b.xmax) & (b.ymin <= pts[:, 1])
              & (pts[:, 1] <= b.ymax))
    plain = ~repeated & (turn > 0) & inside  # convex, not a pinch
    e_in = prev_i.astype(np.intp)
    # pinches: their corners come per free wedge (in order of first occurrence)
    pinch_occ: dict[XY, list[tuple[int, FloatArray, FloatArray, int, int]]] = {}
    for k in np.flatnonzero(repeated).tolist():
        xy = (float(pts[k, 0]), float(pts[k, 1]))
        pinch_occ.setdefault(xy, []).append(
            (int(comp_of_vertex[k]), prev[k], nxt[k], int(e_in[k]), k))
    comp_bounds = (shapely.bounds(comps).astype(np.float64).reshape(-1, 4) if len(comps)
                   else np.zeros((0, 4)))
    return _Vertices(pts, prev, nxt, comp_of_vertex, e_in, plain, per_comp, pinch_occ,
                     comp_bounds)


def _canonical(parts: list[Polygon]) -> list[Polygon]:
    """The union's polygons in one form whichever way they were computed (from scratch or
    updated): rings start at the same vertex (GEOS ``normalize``), the obstacle on the left
    of every directed edge. A field updated after a zone change then has the very rings of
    one built from scratch, so that ties (e.g. two nearest exits) break the same way."""
    if not parts:
        return []
    normal = shapely.normalize(np.asarray(parts, dtype=object))
    return list(shapely.orient_polygons(normal))  # every polygon in one GEOS call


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
