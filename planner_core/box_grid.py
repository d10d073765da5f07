"""A uniform grid of closed boxes, walked along segments: which boxes may a segment meet?

:meth:`BoxGrid.pairs` lists, for every segment, the boxes registered in the grid cells along
the segment's *line* (a thick supercover: per column of the major axis, the rows the segment
spans there, widened by ``eps``), not in every cell of its bounding box. A long diagonal
segment's bounding box overlaps many boxes that its line passes far from; the cells along
the line hold only the few it can meet.

The contract (exact, a superset): every box that a segment meets (closed: touching counts)
is listed for it. Proof sketch: a box is registered in every cell whose index lies between
``floor((lo - origin) / h)`` and ``floor((hi - origin) / h)`` of its sides, and a point of a
segment is looked up in the cell given by the same formula; IEEE subtraction and division are
correctly rounded, hence monotone, so a point inside a box gets a cell index inside the box's
range. The walk visits, per column (widened by ``eps`` at both ends), every row between the
segment's lowest and highest minor coordinate there, widened by ``eps``: ``eps`` (1e-9 of
the largest coordinate of the boxes and the segments) is many orders above the rounding of
the column boundaries and of the linear interpolation (relative 1e-15), so the cell of every
point of the segment is visited. Boxes spanning more than ``max_cells`` cells (the bounds'
frame) are listed for every segment instead.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


class BoxGrid:
    """Boxes ``(xmin, ymin, xmax, ymax)`` (n, 4) in a uniform grid of square cells."""

    def __init__(self, boxes: FloatArray, cell_m: float | None = None,
                 max_cells: int = 4096) -> None:
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        self.n = len(boxes)
        w = boxes[:, 2] - boxes[:, 0]
        ht = boxes[:, 3] - boxes[:, 1]
        finite = np.isfinite(boxes).all(axis=1)
        side = np.maximum(w, ht)
        if cell_m is None:
            typical = float(np.median(side[finite])) if finite.any() else 1.0
            cell_m = 2.0 * typical if typical > 0 else 1.0
        self.h = float(cell_m)
        small = finite.copy()
        if finite.any():
            # boxes far larger than a cell are not registered: listed for every segment
            small &= ((w / self.h) * (ht / self.h) <= max_cells)
        self.big: IntArray = np.flatnonzero(~small).astype(np.intp)
        reg = np.flatnonzero(small).astype(np.intp)
        scale = float(np.abs(boxes[finite]).max(initial=0.0)) if finite.any() else 0.0
        #: the walk's least widening: far above the rounding of the boxes' coordinates (each
        #: walk widens by more for segments of larger coordinates)
        self.eps = 1e-9 * (1.0 + scale)
        if len(reg):
            self.origin = boxes[reg, :2].min(axis=0)
            top = boxes[reg, 2:].max(axis=0)
        else:
            self.origin = np.zeros(2)
            top = np.zeros(2)
        self.shape = (np.floor((top - self.origin) / self.h).astype(np.intp) + 1
                      if len(reg) else np.zeros(2, dtype=np.intp))
        nx, ny = int(self.shape[0]), int(self.shape[1])
        lo = np.floor((boxes[reg, :2] - self.origin) / self.h).astype(np.intp)
        hi = np.floor((boxes[reg, 2:] - self.origin) / self.h).astype(np.intp)
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, np.array([nx - 1, ny - 1], dtype=np.intp))
        cx, cy = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
        count = cx * cy
        total = int(count.sum())
        owner = np.repeat(np.arange(len(reg), dtype=np.intp), count)
        k = np.arange(total, dtype=np.intp) - np.repeat(np.cumsum(count) - count, count)
        ox = lo[owner, 0] + k % cx[owner]
        oy = lo[owner, 1] + k // cx[owner]
        cell = ox * ny + oy
        order = np.argsort(cell, kind="stable")
        #: CSR: the boxes of cell ``c`` are ``items[start[c]:start[c + 1]]`` (ascending)
        self.items: IntArray = reg[owner[order]]
        self.start: IntArray = np.searchsorted(cell[order], np.arange(nx * ny + 1)).astype(
            np.intp)

    def cells(self, p: FloatArray, q: FloatArray) -> tuple[IntArray, IntArray]:
        """(segment index, cell index) of the cells along every segment ``p[k] - q[k]``
        (a superset of the cells holding a point of the segment; repeats possible)."""
        nx, ny = int(self.shape[0]), int(self.shape[1])
        if len(p) == 0 or nx * ny == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        # the widening: far above the rounding of the boxes' and the segments' coordinates
        seg_scale = max(float(np.abs(p).max(initial=0.0)), float(np.abs(q).max(initial=0.0)))
        h, eps = self.h, max(self.eps, 1e-9 * (1.0 + seg_scale))
        d = q - p
        xmajor = np.abs(d[:, 0]) >= np.abs(d[:, 1])
        out_s: list[IntArray] = []
        out_c: list[IntArray] = []
        for axis, sel in ((0, np.flatnonzero(xmajor)), (1, np.flatnonzero(~xmajor))):
            if len(sel) == 0:
                continue
            u, v = axis, 1 - axis
            nu, nv = (nx, ny) if axis == 0 else (ny, nx)
            pu, pv = p[sel, u], p[sel, v]
            du, dv = d[sel, u], d[sel, v]
            slope = np.divide(dv, du, out=np.zeros(len(sel)), where=du != 0)
            umin, umax = np.minimum(pu, pu + du), np.maximum(pu, pu + du)
            u0, v0 = float(self.origin[u]), float(self.origin[v])
            c0 = np.maximum(np.floor((umin - eps - u0) / h), 0).astype(np.intp)
            c1 = np.minimum(np.floor((umax + eps - u0) / h), nu - 1).astype(np.intp)
            ncol = np.maximum(c1 - c0 + 1, 0)
            seg = np.repeat(np.arange(len(sel), dtype=np.intp), ncol)
            col = np.arange(int(ncol.sum()), dtype=np.intp) - np.repeat(
                np.cumsum(ncol) - ncol - c0, ncol)
            # the segment's u-interval inside this column (its ends clamp the outer ones)
            ua = np.clip(u0 + col * h, umin.take(seg), umax.take(seg))
            ub = np.clip(u0 + (col + 1) * h, umin.take(seg), umax.take(seg))
            ps, pvs, sl = pu.take(seg), pv.take(seg), slope.take(seg)
            va, vb = pvs + (ua - ps) * sl, pvs + (ub - ps) * sl
            r0 = np.maximum(np.floor((np.minimum(va, vb) - eps - v0) / h), 0).astype(np.intp)
            r1 = np.minimum(np.floor((np.maximum(va, vb) + eps - v0) / h), nv - 1).astype(
                np.intp)
            nrow = np.maximum(r1 - r0 + 1, 0)
            s2 = np.repeat(seg, nrow)
            row = np.arange(int(nrow.sum()), dtype=np.intp) - np.repeat(
                np.cumsum(nrow) - nrow - r0, nrow)
            c2 = np.repeat(col, nrow)
            cell = c2 * ny + row if axis == 0 else row * ny + c2
            out_s.append(sel.take(s2))
            out_c.append(cell)
        if not out_s:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        return np.concatenate(out_s), np.concatenate(out_c)

    def pairs(self, p: FloatArray, q: FloatArray) -> tuple[IntArray, IntArray]:
        """(segment index, box index) pairs, each once, sorted: every box a segment meets,
        and some it does not (a superset; see the module's contract)."""
        s, c = self.cells(p, q)
        counts = self.start.take(c + 1) - self.start.take(c)
        si = np.repeat(s, counts)
        first = np.repeat(self.start.take(c) - np.cumsum(counts) + counts, counts)
        bi = self.items.take(first + np.arange(len(si), dtype=np.intp))
        if len(self.big):
            si = np.concatenate([si, np.repeat(np.arange(len(p), dtype=np.intp),
                                               len(self.big))])
            bi = np.concatenate([bi, np.tile(self.big, len(p))])
        if len(si) == 0:
            return si, bi
        # each pair once, sorted (a sort and a comparison: ``np.unique`` is many times slower)
        key = np.sort(si.astype(np.int64) * max(self.n, 1) + bi)
        keep = np.ones(len(key), dtype=bool)
        keep[1:] = key[1:] != key[:-1]
        key = key[keep]
        return (key // max(self.n, 1)).astype(np.intp), (key % max(self.n, 1)).astype(np.intp)

