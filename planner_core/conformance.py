"""Intent conformance: how far a flown track strayed from its 4-D intent (pure, exact).

Both are :class:`~planner_core.separation.Trajectory` (piecewise linear in time). Only the part
of the track flown while the intent was current counts (from the intent's first vertex on).
Three maxima, each exact (no sampling):

- ``horizontal_m`` — **off the path**: the largest horizontal distance from a point of the
  flown track to the intent's horizontal path (time ignored; the directed Hausdorff distance
  track → path). Along one track segment the distance to one path segment is the square root
  of a piecewise quadratic in the segment parameter (≤ 3 convex pieces: nearest to one end,
  to the interior, to the other end); the distance to the path is the minimum of these.
  Between consecutive *candidates* — the segment's ends, every piece boundary and every
  crossing of two pieces — one convex piece is the minimum, so the maximum is at a candidate.
  Path segments that cannot be nearest anywhere on the track segment (their minimum exceeds
  the smallest maximum) are dropped first.
- ``time_s`` — **off the schedule**: per intent vertex (a waypoint, the start and end of a
  hover or hold, top of climb) the time between when the intent is there and when the track is
  closest to that point horizontally (the set of track times at that least distance is an
  interval; the error is the distance from the intent's time to it, so a hover flown over the
  planned window has error 0). The largest over the intent's vertices inside the track's time.
- ``at_time_m`` / ``vertical_m`` — **off the 4-D position**: the largest horizontal /
  vertical distance between the track and the intent at the same time, over their common time
  (the relative motion is linear between merged breakpoints, the distance convex: maximum at a
  breakpoint). This bounds what deviation does to separation: two UAVs each within ``d`` of
  their intents at every time are at least the intents' separation minus ``2 d`` apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner_core.separation import Trajectory

_EPS = 1e-9


@dataclass(frozen=True)
class Conformance:
    """The maxima above; ``*_at_s``: the track time where the maximum is reached."""

    horizontal_m: float
    horizontal_at_s: float
    time_s: float
    time_at_s: float  # the intent's time of the vertex with the largest timing error
    at_time_m: float
    vertical_m: float
    flown_s: float  # track time compared (seconds)


def clipped(traj: Trajectory, lo: float, hi: float) -> Trajectory | None:
    """The part of ``traj`` over ``[lo, hi]`` (None if they do not overlap)."""
    lo, hi = max(lo, traj.t_start), min(hi, traj.t_end)
    if lo > hi:
        return None
    p = traj.points
    inner = p[(p[:, 0] > lo) & (p[:, 0] < hi)]
    a, b = traj.at(lo), traj.at(hi)
    assert a is not None and b is not None
    rows = [(lo, *a), *[tuple(r) for r in inner], (hi, *b)]
    return Trajectory.of(rows)


def conformance(track: Trajectory, intent: Trajectory) -> Conformance | None:
    """See the module docstring (None: the track has no time from the intent's start on)."""
    flown = clipped(track, intent.t_start, track.t_end)
    if flown is None:
        return None
    h, h_at = off_path(flown.points, intent.points[:, 1:3])
    ts, ts_at = off_schedule(flown, intent)
    at_m, v_m = off_position(flown, intent)
    return Conformance(horizontal_m=h, horizontal_at_s=h_at, time_s=ts, time_at_s=ts_at,
                       at_time_m=at_m, vertical_m=v_m, flown_s=flown.t_end - flown.t_start)


# --- off the path ---------------------------------------------------------------------------


def _pieces(p0: NDArray[np.float64], d: NDArray[np.float64], a: NDArray[np.float64],
            c: NDArray[np.float64]) -> NDArray[np.float64]:
    """For the point ``p0 + u d`` (u in [0, 1]) and path segments ``a[k]``–``c[k]``: rows
    ``[k, u_lo, u_hi, q2, q1, q0]``, the squared distance ``q2 u² + q1 u + q0`` on
    ``[u_lo, u_hi]`` (the pieces: nearest to ``a``, to the interior, to ``c``)."""
    es = c - a
    l2 = (es * es).sum(axis=1)
    rows = []
    for k in range(len(a)):
        e = es[k]
        fa = p0 - a[k]  # P(u) - a = fa + u d
        qa = (float(d @ d), 2.0 * float(fa @ d), float(fa @ fa))
        if l2[k] <= _EPS:
            rows.append((k, 0.0, 1.0, *qa))
            continue
        fc = p0 - c[k]
        qc = (float(d @ d), 2.0 * float(fc @ d), float(fc @ fc))
        # projection parameter w(u) = (fa + u d)·e / |e|² = w0 + u w1
        w0, w1 = float(fa @ e) / l2[k], float(d @ e) / l2[k]
        # interior: |fa + u d|² - ((fa + u d)·e)² / |e|²
        pe0, pe1 = float(fa @ e), float(d @ e)
        qi = (qa[0] - pe1 * pe1 / l2[k], qa[1] - 2.0 * pe0 * pe1 / l2[k],
              qa[2] - pe0 * pe0 / l2[k])
        if abs(w1) <= _EPS:  # moving parallel to the normal: one piece throughout
            rows.append((k, 0.0, 1.0, *(qa if w0 < 0 else qc if w0 > 1 else qi)))
            continue
        u0, u1 = -w0 / w1, (1.0 - w0) / w1  # where w = 0 and w = 1
        lo_w, hi_w = (u0, u1) if w1 > 0 else (u1, u0)
        before, after = (qa, qc) if w1 > 0 else (qc, qa)
        for lo, hi, q in ((-math.inf, lo_w, before), (lo_w, hi_w, qi), (hi_w, math.inf, after)):
            lo, hi = max(lo, 0.0), min(hi, 1.0)
            if lo <= hi:
                rows.append((k, lo, hi, *q))
    return np.array(rows, dtype=float).reshape(-1, 6)


def _qval(q: NDArray[np.float64], u: NDArray[np.float64] | float) -> NDArray[np.float64]:
    out: NDArray[np.float64] = np.maximum(q[..., 0] * u * u + q[..., 1] * u + q[..., 2], 0.0)
    return out


def _piece_min(pc: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each piece's minimum over its interval (a convex quadratic: vertex or an end)."""
    q2, q1 = pc[:, 3], pc[:, 4]
    with np.errstate(divide="ignore", invalid="ignore"):
        vert = np.where(q2 > _EPS, -q1 / (2.0 * q2), pc[:, 1])
    u = np.clip(vert, pc[:, 1], pc[:, 2])
    q = pc[:, 3:]
    return np.minimum(np.minimum(_qval(q, u), _qval(q, pc[:, 1])), _qval(q, pc[:, 2]))


def _dist2_to_path(pts: NDArray[np.float64], a: NDArray[np.float64],
                   c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Squared distance of each point to the polyline of segments ``a[k]``–``c[k]``."""
    e = c - a
    l2 = (e * e).sum(axis=1)
    f = pts[:, None, :] - a[None, :, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(l2 > _EPS, (f * e[None]).sum(axis=2) / l2, 0.0)
    w = np.clip(w, 0.0, 1.0)
    r = f - w[:, :, None] * e[None]
    out: NDArray[np.float64] = (r * r).sum(axis=2).min(axis=1)
    return out


def off_path(track: NDArray[np.float64], path_xy: NDArray[np.float64]) -> tuple[float, float]:
    """Max over the track ``(t, x, y, z)`` rows of the horizontal distance to the polyline
    ``path_xy``; and the track time where it is reached."""
    path = path_xy if len(path_xy) >= 2 else np.vstack([path_xy, path_xy])
    a, c = path[:-1], path[1:]
    xy = track[:, 1:3]
    # squared distance of every track vertex to every path segment
    e = c - a
    l2 = (e * e).sum(axis=1)
    f = xy[:, None, :] - a[None, :, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(l2 > _EPS, (f * e[None]).sum(axis=2) / l2, 0.0)
    r = f - np.clip(w, 0.0, 1.0)[:, :, None] * e[None]
    dv = (r * r).sum(axis=2)  # (n_track, n_path)
    ends = dv.min(axis=1)
    k = int(np.argmax(ends))
    best, best_t = float(ends[k]), float(track[k, 0])
    if len(track) < 2:
        return math.sqrt(best), best_t
    # d_k (the distance to path segment k) is convex along a track segment: its maximum is
    # at an end, so the distance to the path never exceeds cap = min_k max(ends) there.
    caps = np.maximum(dv[:-1], dv[1:]).min(axis=1)
    for i in np.argsort(-caps, kind="stable"):
        cap = float(caps[i])
        if cap <= best:
            break  # no later segment can beat the maximum found so far
        p0, d = xy[i], xy[i + 1] - xy[i]
        if float(d @ d) <= _EPS:
            continue  # a hover or a climb: its ends are the candidates
        pc = _pieces(p0, d, a, c)
        pc = pc[_piece_min(pc) <= cap + 1e-9]  # never the nearest segment on this stretch
        cand = [0.0, 1.0, *pc[:, 1].tolist(), *pc[:, 2].tolist()]
        for m in range(len(pc)):  # crossings of two pieces where both are defined
            for n in range(m + 1, len(pc)):
                lo, hi = max(pc[m, 1], pc[n, 1]), min(pc[m, 2], pc[n, 2])
                if lo > hi:
                    continue
                cand.extend(_roots(pc[m, 3:] - pc[n, 3:], lo, hi))
        us = np.unique(np.clip(np.array(cand), 0.0, 1.0))
        vals = _dist2_to_path(p0[None, :] + us[:, None] * d[None, :], a, c)
        j = int(np.argmax(vals))
        if vals[j] > best:
            best = float(vals[j])
            best_t = float(track[i, 0] + us[j] * (track[i + 1, 0] - track[i, 0]))
    return math.sqrt(best), best_t


def _roots(q: NDArray[np.float64], lo: float, hi: float) -> list[float]:
    """Real roots of ``q[0] u² + q[1] u + q[2]`` in ``[lo, hi]``."""
    q2, q1, q0 = (float(x) for x in q)
    if abs(q2) <= _EPS:
        if abs(q1) <= _EPS:
            return []
        roots = [-q0 / q1]
    else:
        disc = q1 * q1 - 4.0 * q2 * q0
        if disc < 0:
            return []
        s = math.sqrt(disc)
        roots = [(-q1 - s) / (2.0 * q2), (-q1 + s) / (2.0 * q2)]
    return [r for r in roots if lo - 1e-12 <= r <= hi + 1e-12]


# --- off the schedule -----------------------------------------------------------------------


def off_schedule(track: Trajectory, intent: Trajectory) -> tuple[float, float]:
    """Max over the intent's vertices (within the track's time) of the time between the
    intent's time there and the track's times closest to that point; and that vertex's time."""
    p = track.points
    t, xy = p[:, 0], p[:, 1:3]
    worst, worst_at = 0.0, intent.t_start
    for s_v, x, y, _ in intent.points:
        if not (track.t_start - _EPS <= s_v <= track.t_end + _EPS):
            continue
        q = np.array([x, y])
        f = xy[:-1] - q
        d = xy[1:] - xy[:-1]
        a2 = (d * d).sum(axis=1)
        a1 = 2.0 * (f * d).sum(axis=1)
        a0 = (f * f).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            u_min = np.where(a2 > _EPS, np.clip(-a1 / (2.0 * a2), 0.0, 1.0), 0.0)
        m = np.maximum(a2 * u_min ** 2 + a1 * u_min + a0, 0.0)
        if len(m) == 0:
            continue
        least = float(m.min())
        tol = (math.sqrt(least) + 1e-6) ** 2  # within a micrometre of the least: rounding
        err = math.inf
        for i in np.flatnonzero(m <= tol):
            # the sub-interval of segment i where the distance² <= tol: a quadratic inequality
            if a2[i] <= _EPS:
                lo_u, hi_u = 0.0, 1.0
            else:
                roots = _roots(np.array([a2[i], a1[i], a0[i] - tol]), -math.inf, math.inf)
                lo_u, hi_u = (max(min(roots), 0.0), min(max(roots), 1.0)) if roots \
                    else (float(u_min[i]), float(u_min[i]))
            t0, t1 = t[i] + lo_u * (t[i + 1] - t[i]), t[i] + hi_u * (t[i + 1] - t[i])
            err = min(err, 0.0 if t0 <= s_v <= t1 else min(abs(s_v - t0), abs(s_v - t1)))
        if err > worst:
            worst, worst_at = float(err), float(s_v)
    return worst, worst_at


# --- off the 4-D position -------------------------------------------------------------------


def off_position(track: Trajectory, intent: Trajectory) -> tuple[float, float]:
    """Max horizontal and vertical distance at equal times over the common time."""
    lo, hi = max(track.t_start, intent.t_start), min(track.t_end, intent.t_end)
    if lo > hi:
        return 0.0, 0.0
    ts = np.unique(np.concatenate([track.points[:, 0], intent.points[:, 0], [lo, hi]]))
    ts = ts[(ts >= lo) & (ts <= hi)]
    a, b = _at_times(track, ts), _at_times(intent, ts)
    r = a - b
    return float(np.hypot(r[:, 0], r[:, 1]).max()), float(np.abs(r[:, 2]).max())


def _at_times(traj: Trajectory, ts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Positions (x, y, z) at the times ``ts`` (within the trajectory's span), as
    :meth:`Trajectory.at` gives them one by one."""
    p = traj.points
    if len(p) == 1:
        return np.repeat(p[:, 1:], len(ts), axis=0)
    k = np.clip(np.searchsorted(p[:, 0], ts, side="right") - 1, 0, len(p) - 2)
    t0, t1 = p[k, 0], p[k + 1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(t1 > t0, (ts - t0) / (t1 - t0), 1.0)
    w = np.clip(w, 0.0, 1.0)[:, None]
    out: NDArray[np.float64] = p[k, 1:] + w * (p[k + 1, 1:] - p[k, 1:])
    return out
