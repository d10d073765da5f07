"""UAV–UAV separation: 4-D trajectories and their exact closest approach (pure, no sampling).

A :class:`Trajectory` is piecewise linear in time: vertices ``(t, x, y, z)`` (seconds, local
metres, metres above ground) with non-decreasing ``t``. The UAV exists only on
``[t_start, t_end]`` (before: on the ground at its start, waiting; after: landed).

Two trajectories **conflict** under :class:`Minima` ``(H, V, T)`` when there are times ``t`` (of
the first) and ``s`` (of the second) with ``|s - t| <= T`` at which the two are closer than
``H`` horizontally *and* closer than ``V`` vertically. On a pair of segments the relative
position ``r(t, s) = A(t) - B(s)`` is affine in ``(t, s)``; the admissible set (both segments'
time spans, the time buffer, and ``|r_z| <= V``) is a convex polygon in the ``(t, s)`` plane and
the squared horizontal distance is a convex quadratic on it, so its minimum is found exactly:
the unconstrained minimiser if it lies inside, else the minimum over the polygon's edges (each a
1-D quadratic, closed form). Nothing is sampled.

:func:`closest_approach` is the ``T = 0`` measure used on flown tracks: over the common time,
the minimum 3-D distance and the minimum horizontal distance while vertically closer than ``V``
(per interval between merged breakpoints the relative motion is linear: a quadratic in ``t``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

XY = tuple[float, float]
_EPS_M = 1e-6  # separations are compared with this tolerance (metres)


@dataclass(frozen=True)
class Minima:
    """Separation minima: horizontal metres, vertical metres, time buffer seconds."""

    horizontal_m: float = 30.0
    vertical_m: float = 15.0
    time_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("horizontal_m", "vertical_m", "time_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"separation minima: {name} must be finite and >= 0, "
                                 f"got {value!r}")


@dataclass(frozen=True)
class Trajectory:
    """A 4-D trajectory: ``points`` is an (n, 4) array of ``(t, x, y, z)``, t non-decreasing."""

    points: NDArray[np.float64]

    def __post_init__(self) -> None:
        p = self.points
        if p.ndim != 2 or p.shape[1] != 4 or len(p) == 0:
            raise ValueError("a trajectory needs an (n >= 1, 4) array of (t, x, y, z)")
        if not np.all(np.isfinite(p)):
            raise ValueError("a trajectory's coordinates must be finite")
        if np.any(np.diff(p[:, 0]) < 0):
            raise ValueError("a trajectory's times must not decrease")

    @classmethod
    def of(cls, vertices: Iterable[Sequence[float]]) -> Trajectory:
        return cls(np.array([tuple(v) for v in vertices], dtype=float).reshape(-1, 4))

    @property
    def t_start(self) -> float:
        return float(self.points[0, 0])

    @property
    def t_end(self) -> float:
        return float(self.points[-1, 0])

    def at(self, t: float) -> tuple[float, float, float] | None:
        """Position at time ``t`` (None outside ``[t_start, t_end]``)."""
        p = self.points
        if t < p[0, 0] or t > p[-1, 0]:
            return None
        k = int(np.searchsorted(p[:, 0], t, side="right")) - 1
        k = min(max(k, 0), len(p) - 1)
        if k == len(p) - 1:
            return float(p[k, 1]), float(p[k, 2]), float(p[k, 3])
        t0, t1 = p[k, 0], p[k + 1, 0]
        w = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        q = p[k, 1:] + w * (p[k + 1, 1:] - p[k, 1:])
        return float(q[0]), float(q[1]), float(q[2])

    @cached_property
    def boxes(self) -> NDArray[np.float64]:
        """Per segment: [t0, t1, xmin, xmax, ymin, ymax, zmin, zmax] (computed once)."""
        return _boxes(_as_segments(self.points), 0.0)

    @cached_property
    def box(self) -> NDArray[np.float64]:
        """The whole trajectory's [t0, t1, xmin, xmax, ymin, ymax, zmin, zmax]."""
        b = self.boxes
        return np.array([b[:, 0].min(), b[:, 1].max(), b[:, 2].min(), b[:, 3].max(),
                         b[:, 4].min(), b[:, 5].max(), b[:, 6].min(), b[:, 7].max()])

    def shifted(self, dt_s: float) -> Trajectory:
        q = self.points.copy()
        q[:, 0] += dt_s
        return Trajectory(q)

    def length_m(self) -> float:
        d = np.diff(self.points[:, 1:], axis=0)
        return float(np.sqrt((d * d).sum(axis=1)).sum())


# --- building a trajectory from a route ---------------------------------------------------


@dataclass(frozen=True)
class Kinematics:
    """How the trajectory model flies: cruise speed, vertical speed (climb and descent) and the
    along-track acceleration (``math.inf``: constant speed, the speed changes at once).

    With a finite ``accel_m_s2`` each run between two standstills (the start, a hover target, a
    hold, the last vertex) follows the trapezoidal speed profile of the simulated vehicle
    (``sim_agents/vehicle/kinematics.py``): accelerate at ``accel_m_s2`` to ``speed_m_s``, cruise,
    brake at ``accel_m_s2`` to stand still on the stop (a triangle if the run is too short to
    reach the cruise speed); it keeps its speed through the other vertices (it turns there)."""

    speed_m_s: float
    climb_rate_m_s: float = 3.0
    accel_m_s2: float = math.inf


#: the largest distance (metres) between the piecewise-linear intent and the exact parabola of
#: an acceleration or braking phase: each phase is split into equal-time pieces, whose chord is
#: at most ``a * dt**2 / 8`` from the parabola (the vertices themselves are exact)
ACCEL_CHORD_TOLERANCE_M = 0.5


@dataclass(frozen=True)
class _Run:
    """The along-track motion over one run of ``length`` metres between two standstills (or
    from the start speed ``v0``): accelerate to ``vp``, cruise, brake to 0 at ``length``."""

    length: float
    v: float
    a: float
    v0: float = 0.0

    @cached_property
    def v_start(self) -> float:  # a start speed the run can still brake from, below cruise
        if not math.isfinite(self.a):
            return self.v
        return min(self.v0, self.v, math.sqrt(2.0 * self.a * self.length))

    @cached_property
    def vp(self) -> float:  # the peak speed
        if not math.isfinite(self.a):
            return self.v
        v0 = self.v_start
        return min(self.v, math.sqrt((v0 * v0 + 2.0 * self.a * self.length) / 2.0))

    @cached_property
    def d_up(self) -> float:
        if not math.isfinite(self.a):
            return 0.0
        return (self.vp ** 2 - self.v_start ** 2) / (2.0 * self.a)

    @cached_property
    def d_down(self) -> float:
        return 0.0 if not math.isfinite(self.a) else self.vp ** 2 / (2.0 * self.a)

    @cached_property
    def t_up(self) -> float:
        return 0.0 if not math.isfinite(self.a) else (self.vp - self.v_start) / self.a

    @cached_property
    def duration(self) -> float:
        cruise = max(self.length - self.d_up - self.d_down, 0.0) / self.vp if self.vp > 0 else 0.0
        return self.t_up + cruise + (0.0 if not math.isfinite(self.a) else self.vp / self.a)

    def time_at(self, s: float) -> float:
        """Seconds after the run's start at which it is ``s`` metres along (exact)."""
        a, v0, vp = self.a, self.v_start, self.vp
        s = min(max(s, 0.0), self.length)
        if s <= self.d_up:
            return (math.sqrt(v0 * v0 + 2.0 * a * s) - v0) / a if s > 0 else 0.0
        if s <= self.length - self.d_down:
            return self.t_up + (s - self.d_up) / vp
        return self.duration - math.sqrt(2.0 * (self.length - s) / a)

    def breaks(self, tol_m: float) -> list[float]:
        """Arc lengths where the intent gets a vertex: the ends of the cruise and, inside the
        acceleration and braking phases, equal time pieces (each chord within ``tol_m`` of the
        parabola)."""
        a = self.a
        if not math.isfinite(a) or self.length <= 0:
            return []
        out: list[float] = []
        for t_phase, v_first, sign, s_first, first in (
                (self.t_up, self.v_start, 1.0, 0.0, 1),  # ... and its end
                (self.vp / a, self.vp, -1.0, self.length - self.d_down, 0)):  # its start ...
            n = max(1, math.ceil(t_phase * math.sqrt(a / (8.0 * tol_m)) - 1e-9))
            for k in range(first, n + first):
                tk = t_phase * k / n
                out.append(s_first + v_first * tk + sign * 0.5 * a * tk * tk)
        return out


def build_trajectory(route: Sequence[XY], *, t0: float, alt_m: float, kin: Kinematics,
                     start_alt_m: float = 0.0, lands: bool = True,
                     hovers: Mapping[int, float] | None = None,
                     holds: Mapping[int, float] | None = None,
                     start_speed_m_s: float = 0.0) -> Trajectory:
    """See :func:`timed_trajectory` (without the arrival times)."""
    return timed_trajectory(route, t0=t0, alt_m=alt_m, kin=kin, start_alt_m=start_alt_m,
                            lands=lands, hovers=hovers, holds=holds,
                            start_speed_m_s=start_speed_m_s)[0]


def timed_trajectory(route: Sequence[XY], *, t0: float, alt_m: float, kin: Kinematics,
                     start_alt_m: float = 0.0, lands: bool = True,
                     hovers: Mapping[int, float] | None = None,
                     holds: Mapping[int, float] | None = None,
                     start_speed_m_s: float = 0.0,
                     ) -> tuple[Trajectory, list[float]]:
    """The 4-D trajectory of flying ``route`` (local metres, consecutive vertices) at ``alt_m``.

    Starts at ``t0`` at ``route[0]`` and ``start_alt_m`` (0: on the ground). ``holds[i]``: wait
    that many seconds at vertex ``i`` (``i == 0`` on the ground: a later take-off, the UAV is
    absent meanwhile); ``hovers[i]``: stop and hover that long at vertex ``i`` (a target's task;
    0: stop and go on). Changes altitude vertically at ``route[0]``; descends vertically at the
    last vertex if ``lands``. With a finite ``kin.accel_m_s2`` the UAV stands still at the start
    (in the air: flies on at ``start_speed_m_s``), at every hover and hold vertex and at the
    last vertex, and each run between them is the trapezoidal profile of :class:`Kinematics`
    (extra vertices inside the acceleration phases, see ``ACCEL_CHORD_TOLERANCE_M``).
    Also returns the time the UAV arrives at (leaves the ground at, for 0) each vertex.
    """
    if not route:
        raise ValueError("an empty route has no trajectory")
    hovers = hovers or {}
    holds = holds or {}
    t = t0
    x, y = route[0]
    z = start_alt_m
    wait0 = holds.get(0, 0.0)
    if z <= 0.0:
        t += wait0  # a ground delay: not in the air before take-off
        wait0 = 0.0
    pts: list[tuple[float, float, float, float]] = [(t, x, y, z)]
    arrivals = [t]

    def add(dt: float, nx: float, ny: float, nz: float) -> None:
        nonlocal t
        t += dt
        pts.append((t, nx, ny, nz))

    if abs(alt_m - z) > 0:
        add(abs(alt_m - z) / kin.climb_rate_m_s, x, y, alt_m)
    z = alt_m
    v0 = start_speed_m_s if start_alt_m > 0.0 else 0.0
    if wait0 > 0:  # in the air: at the flight level first, then the hold (as vehicles do)
        add(wait0, x, y, z)
        v0 = 0.0
    if 0 in hovers:
        v0 = 0.0
        if hovers[0] > 0:
            add(hovers[0], x, y, z)
    stops = {i for i in hovers if i > 0} | {i for i, w in holds.items() if i > 0 and w > 0}
    i = 0
    while i < len(route) - 1:
        j = i + 1  # the run: i .. j, j the next standstill (or the last vertex)
        while j < len(route) - 1 and j not in stops:
            j += 1
        cum = [0.0]
        for k in range(i, j):
            cum.append(cum[-1] + math.hypot(route[k + 1][0] - route[k][0],
                                            route[k + 1][1] - route[k][1]))
        run = _Run(cum[-1], kin.speed_m_s, kin.accel_m_s2, v0)
        t_run = t
        marks = sorted(set(cum[1:]) | set(run.breaks(ACCEL_CHORD_TOLERANCE_M)))
        k = 0  # the segment route[i + k] .. route[i + k + 1] holds the mark
        for s in marks:
            if s <= 0.0:
                continue
            while k < j - i - 1 and s > cum[k + 1]:
                k += 1
            (ax, ay), (bx, by) = route[i + k], route[i + k + 1]
            seg = cum[k + 1] - cum[k]
            w = 1.0 if seg <= 0 or s >= cum[k + 1] else (s - cum[k]) / seg
            t = max(t, t_run + run.time_at(s))
            x, y = ax + w * (bx - ax), ay + w * (by - ay)
            pts.append((t, x, y, z))
        t = max(t, t_run + run.duration)
        for k in range(i + 1, j + 1):
            arrivals.append(min(t_run + run.time_at(cum[k - i]), t) if k < j else t)
        if run.length > 0:  # the last mark is the run's end: exactly on route[j] at its time
            x, y = route[j]
            pts[-1] = (t, x, y, z)
        wait = holds.get(j, 0.0) + hovers.get(j, 0.0)
        if wait > 0:
            add(wait, x, y, z)
        v0 = 0.0
        i = j
    if lands and z > 0:
        add(z / kin.climb_rate_m_s, x, y, 0.0)
    return Trajectory(np.array(pts, dtype=float)), arrivals


# --- conflicts ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Conflict:
    """A loss of separation between trajectories ``a`` and ``b``.

    ``segment``: the first segment of ``a`` (index into its vertices, segment k joins vertex k
    and k + 1) in conflict; ``t_s``: a time of ``a`` within it where the horizontal distance is
    smallest; ``horizontal_m`` / ``vertical_m``: the separation there.
    """

    segment: int
    t_s: float
    horizontal_m: float
    vertical_m: float


def _clip(poly: list[tuple[float, float]], a: float, b: float,
          c: float) -> list[tuple[float, float]]:
    """Sutherland–Hodgman: keep the part of convex ``poly`` where ``a*t + b*s <= c``
    (relaxed by 1e-9, so that the zero-width band ``s = t`` of ``T = 0`` survives rounding)."""
    c = c + 1e-9 * (1.0 + abs(c))
    out: list[tuple[float, float]] = []
    n = len(poly)
    for k in range(n):
        p, q = poly[k], poly[(k + 1) % n]
        fp = a * p[0] + b * p[1] - c
        fq = a * q[0] + b * q[1] - c
        if fp <= 0:
            out.append(p)
        if (fp < 0 < fq) or (fq < 0 < fp):
            w = fp / (fp - fq)
            out.append((p[0] + w * (q[0] - p[0]), p[1] + w * (q[1] - p[1])))
    return out


def _seg_min(cx: float, cy: float, m: tuple[float, float, float, float],
             p: tuple[float, float], q: tuple[float, float]
             ) -> tuple[float, tuple[float, float]]:
    """Minimum of ``|c + M u|^2`` for ``u`` on the segment ``p``–``q`` (closed form);
    ``m`` = (M00, M01, M10, M11). Plain floats: these are 2-vectors."""
    m00, m01, m10, m11 = m
    r0x = cx + m00 * p[0] + m01 * p[1]
    r0y = cy + m10 * p[0] + m11 * p[1]
    dux, duy = q[0] - p[0], q[1] - p[1]
    drx = m00 * dux + m01 * duy
    dry = m10 * dux + m11 * duy
    den = drx * drx + dry * dry
    w = 0.0 if den <= 0 else min(max(-(r0x * drx + r0y * dry) / den, 0.0), 1.0)
    rx, ry = r0x + w * drx, r0y + w * dry
    return rx * rx + ry * ry, (p[0] + w * dux, p[1] + w * duy)


def _pair_min(pa: NDArray[np.float64], qa: NDArray[np.float64], pb: NDArray[np.float64],
              qb: NDArray[np.float64], minima: Minima,
              ) -> tuple[float, float, float] | None:
    """Min squared horizontal distance of segment ``pa``–``qa`` of A vs ``pb``–``qb`` of B over
    ``|t - s| <= T`` and ``|dz| <= V``; returns (h², t, dz) or None if that set is empty."""
    ta0, xa0, ya0, za0 = (float(c) for c in pa)
    ta1, xa1, ya1, za1 = (float(c) for c in qa)
    tb0, xb0, yb0, zb0 = (float(c) for c in pb)
    tb1, xb1, yb1, zb1 = (float(c) for c in qb)
    da, db = ta1 - ta0, tb1 - tb0
    vax, vay, vaz = ((xa1 - xa0) / da, (ya1 - ya0) / da, (za1 - za0) / da) if da > 0 \
        else (0.0, 0.0, 0.0)
    vbx, vby, vbz = ((xb1 - xb0) / db, (yb1 - yb0) / db, (zb1 - zb0) / db) if db > 0 \
        else (0.0, 0.0, 0.0)
    # r(t, s) = c + va*t - vb*s with c = (pa - va*ta0) - (pb - vb*tb0)
    cx = (xa0 - vax * ta0) - (xb0 - vbx * tb0)
    cy = (ya0 - vay * ta0) - (yb0 - vby * tb0)
    cz = (za0 - vaz * ta0) - (zb0 - vbz * tb0)
    poly: list[tuple[float, float]] = [(ta0, tb0), (ta1, tb0), (ta1, tb1), (ta0, tb1)]
    big_t = minima.time_s
    v = max(minima.vertical_m - _EPS_M, 0.0)
    for a, b, lim in ((-1.0, 1.0, big_t), (1.0, -1.0, big_t),  # s - t <= T, t - s <= T
                      (vaz, -vbz, v - cz), (-vaz, vbz, v + cz)):  # |r_z| <= V
        poly = _clip(poly, a, b, lim)
        if not poly:
            return None
    m = (vax, -vbx, vay, -vby)
    best = math.inf
    arg = poly[0]
    n = len(poly)
    for k in range(n):
        val, u = _seg_min(cx, cy, m, poly[k], poly[(k + 1) % n])
        if val < best:
            best, arg = val, u
    det = vax * (-vby) - (-vbx) * vay
    if n >= 3 and abs(det) > 1e-12 and best > 0:
        # the unconstrained minimiser (r_xy = 0), if it lies in the admissible polygon
        ut = (-cx * (-vby) - (-vbx) * -cy) / det
        us = (vax * -cy - vay * -cx) / det
        t_in = (ta0 <= ut <= ta1 and tb0 <= us <= tb1 and abs(us - ut) <= big_t
                and abs(cz + vaz * ut - vbz * us) <= v)
        if t_in:
            best, arg = 0.0, (ut, us)
    dz = cz + vaz * arg[0] - vbz * arg[1]
    return best, arg[0], dz


def _boxes(p: NDArray[np.float64], pad_t: float) -> NDArray[np.float64]:
    """Per segment: [t0 - pad, t1 + pad, xmin, xmax, ymin, ymax, zmin, zmax]."""
    a, b = p[:-1], p[1:]
    return np.column_stack([a[:, 0] - pad_t, b[:, 0] + pad_t,
                            np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1]),
                            np.minimum(a[:, 2], b[:, 2]), np.maximum(a[:, 2], b[:, 2]),
                            np.minimum(a[:, 3], b[:, 3]), np.maximum(a[:, 3], b[:, 3])])


def _as_segments(p: NDArray[np.float64]) -> NDArray[np.float64]:
    return p if len(p) >= 2 else np.vstack([p, p])


#: The same-time prefilter (:func:`_same_time_near`) on; off only for a benchmark's baseline
#: (benchmarks/bench_separation.py): the results are the same either way.
SAME_TIME_PREFILTER = True


def _interp(p0: NDArray[np.float64], p1: NDArray[np.float64],
            t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Positions (x, y, z) on segments ``p0``–``p1`` (rows ``(t, x, y, z)``) at times ``t``,
    as the exact kernel takes them (a zero-duration segment: at its start)."""
    dt = p1[:, 0] - p0[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(dt > 0, (t - p0[:, 0]) / dt, 0.0)
    w = np.clip(w, 0.0, 1.0)[:, None]
    out: NDArray[np.float64] = p0[:, 1:] + w * (p1[:, 1:] - p0[:, 1:])
    return out


def _same_time_near(a0: NDArray[np.float64], a1: NDArray[np.float64],
                    b0: NDArray[np.float64], b1: NDArray[np.float64],
                    minima: Minima) -> NDArray[np.bool_]:
    """For segment pairs (rows: A from ``a0`` to ``a1``, B from ``b0`` to ``b1``): False where
    they cannot lose separation. A necessary condition, tighter than the boxes of the whole
    segments: a conflict at (t, s), ``|t - s| <= T``, has t in ``W = [max(a_t0, b_t0 - T),
    min(a_t1, b_t1 + T)]`` and s in ``[W_lo - T, W_hi + T]`` within B's span, so A's box over
    W and B's box over that window must come within H horizontally and V vertically (boxes
    grown by a micrometre against rounding). Two segments that cross the same place at
    different times are dropped here, not in the exact kernel."""
    big_t = minima.time_s
    lo = np.maximum(a0[:, 0], b0[:, 0] - big_t)
    hi = np.minimum(a1[:, 0], b1[:, 0] + big_t)
    blo = np.maximum(b0[:, 0], lo - big_t)
    bhi = np.minimum(b1[:, 0], hi + big_t)
    n = len(lo)
    q = _interp(np.concatenate([a0, a0, b0, b0]), np.concatenate([a1, a1, b1, b1]),
                np.concatenate([lo, hi, blo, bhi]))  # one pass: A at lo, hi; B at blo, bhi
    amin, amax = np.minimum(q[:n], q[n:2 * n]), np.maximum(q[:n], q[n:2 * n])
    bmin, bmax = np.minimum(q[2 * n:3 * n], q[3 * n:]), np.maximum(q[2 * n:3 * n], q[3 * n:])
    grow = np.array([minima.horizontal_m, minima.horizontal_m, minima.vertical_m]) + 1e-6
    ok: NDArray[np.bool_] = np.all((bmax >= amin - grow) & (bmin <= amax + grow), axis=1)
    return ok & (lo <= hi + 1e-9)


def _keep_same_time(pairs: NDArray[np.intp], pa: NDArray[np.float64],
                    p0: NDArray[np.float64], p1: NDArray[np.float64],
                    minima: Minima) -> NDArray[np.intp]:
    """``pairs`` (i: segment of A in ``pa``, j: row of ``p0``/``p1``) that pass
    :func:`_same_time_near`."""
    if not SAME_TIME_PREFILTER or len(pairs) == 0:
        return pairs
    i, j = pairs[:, 0], pairs[:, 1]
    out: NDArray[np.intp] = pairs[_same_time_near(pa[i], pa[i + 1], p0[j], p1[j], minima)]
    return out


def first_conflict(a: Trajectory, b: Trajectory, minima: Minima, *,
                   stop_at_any: bool = False) -> Conflict | None:
    """The earliest segment of ``a`` that loses separation with ``b`` (None: they are clear).

    ``stop_at_any``: return the first conflict found (not necessarily the closest on that
    segment) — for a yes/no answer."""
    h, v, big_t = minima.horizontal_m, minima.vertical_m, minima.time_s
    wa, wb = a.box, b.box
    if (wa[1] + big_t < wb[0] or wb[1] + big_t < wa[0] or wa[3] + h < wb[2]
            or wb[3] + h < wa[2] or wa[5] + h < wb[4] or wb[5] + h < wa[4]
            or wa[7] + v <= wb[6] or wb[7] + v <= wa[6]):
        return None  # the whole trajectories are too far apart in time or space
    pa, pb = _as_segments(a.points), _as_segments(b.points)
    ref = np.array([min(pa[0, 0], pb[0, 0]), 0.0, 0.0, 0.0])  # times near 0: well conditioned
    pa, pb = pa - ref, pb - ref
    ba, bb = a.boxes, b.boxes
    # every pair of segments whose time spans (with the buffer) and boxes (grown by the
    # minima) overlap: a necessary condition, checked for all pairs at once
    near = ((bb[None, :, 1] >= ba[:, None, 0] - big_t) & (bb[None, :, 0] <= ba[:, None, 1] + big_t)
            & (bb[None, :, 3] >= ba[:, None, 2] - h) & (bb[None, :, 2] <= ba[:, None, 3] + h)
            & (bb[None, :, 5] >= ba[:, None, 4] - h) & (bb[None, :, 4] <= ba[:, None, 5] + h)
            & (bb[None, :, 7] > ba[:, None, 6] - v) & (bb[None, :, 6] < ba[:, None, 7] + v))
    pairs = _keep_same_time(np.argwhere(near), pa, pb[:-1], pb[1:], minima)
    if len(pairs) == 0:
        return None
    h2 = (h - _EPS_M) ** 2 if h > _EPS_M else 0.0
    best: tuple[float, float, float] | None = None
    best_i = -1
    for i, j in pairs:
        if best is not None and i != best_i:
            break  # pairs are sorted by segment of a: the earliest conflicting one is done
        got = _pair_min(pa[i], pa[i + 1], pb[j], pb[j + 1], minima)
        if got is not None and got[0] < h2 and (best is None or got[0] < best[0]):
            best, best_i = got, int(i)
            if stop_at_any:
                break
    if best is None:
        return None
    return Conflict(segment=best_i, t_s=best[1] + float(ref[0]),
                    horizontal_m=math.sqrt(best[0]), vertical_m=abs(best[2]))


def conflicts_with(a: Trajectory, others: Mapping[str, Trajectory],
                   minima: Minima) -> dict[str, Conflict]:
    """Every trajectory of ``others`` that ``a`` conflicts with, and where (by key order)."""
    out: dict[str, Conflict] = {}
    for key in sorted(others):
        got = first_conflict(a, others[key], minima)
        if got is not None:
            out[key] = got
    return out


def clear_of(a: Trajectory, others: Mapping[str, Trajectory], minima: Minima) -> bool:
    """True if ``a`` conflicts with none of ``others`` (stops at the first conflict)."""
    return all(first_conflict(a, others[k], minima, stop_at_any=True) is None
               for k in sorted(others))


class TrajectorySet:
    """Many trajectories stacked for repeated checks of candidate trajectories against all of
    them at once (one vectorised prefilter over every segment of every member)."""

    def __init__(self, members: Mapping[str, Trajectory]) -> None:
        self.keys = sorted(members)
        segs = [_as_segments(members[k].points) for k in self.keys]
        self.boxes = np.vstack([members[k].boxes for k in self.keys]) if segs \
            else np.zeros((0, 8))
        self.owner = np.concatenate([np.full(len(p) - 1, n) for n, p in enumerate(segs)]) \
            if segs else np.zeros(0, dtype=int)
        self.p0 = np.vstack([p[:-1] for p in segs]) if segs else np.zeros((0, 4))
        self.p1 = np.vstack([p[1:] for p in segs]) if segs else np.zeros((0, 4))

    def __len__(self) -> int:
        return len(self.keys)

    def _pairs(self, a: Trajectory, minima: Minima) -> NDArray[np.intp]:
        h, v, big_t = minima.horizontal_m, minima.vertical_m, minima.time_s
        ba, bb = a.boxes, self.boxes
        wa = a.box
        keep = np.flatnonzero(
            (bb[:, 1] >= wa[0] - big_t) & (bb[:, 0] <= wa[1] + big_t)
            & (bb[:, 3] >= wa[2] - h) & (bb[:, 2] <= wa[3] + h)
            & (bb[:, 5] >= wa[4] - h) & (bb[:, 4] <= wa[5] + h)
            & (bb[:, 7] > wa[6] - v) & (bb[:, 6] < wa[7] + v))
        if len(keep) == 0:
            return np.zeros((0, 2), dtype=np.intp)
        bk = bb[keep]
        near = ((bk[None, :, 1] >= ba[:, None, 0] - big_t)
                & (bk[None, :, 0] <= ba[:, None, 1] + big_t)
                & (bk[None, :, 3] >= ba[:, None, 2] - h) & (bk[None, :, 2] <= ba[:, None, 3] + h)
                & (bk[None, :, 5] >= ba[:, None, 4] - h) & (bk[None, :, 4] <= ba[:, None, 5] + h)
                & (bk[None, :, 7] > ba[:, None, 6] - v) & (bk[None, :, 6] < ba[:, None, 7] + v))
        pairs = np.argwhere(near)
        pairs[:, 1] = keep[pairs[:, 1]]
        return _keep_same_time(pairs, _as_segments(a.points), self.p0, self.p1, minima)

    def conflicts(self, a: Trajectory, minima: Minima, *,
                  stop_at_any: bool = False) -> dict[str, Conflict]:
        """Like :func:`conflicts_with` over the members (``stop_at_any``: at most one)."""
        pairs = self._pairs(a, minima)
        out: dict[str, Conflict] = {}
        if len(pairs) == 0:
            return out
        pa = _as_segments(a.points)
        ref = np.array([pa[0, 0], 0.0, 0.0, 0.0])
        h = minima.horizontal_m
        h2 = (h - _EPS_M) ** 2 if h > _EPS_M else 0.0
        first: dict[int, tuple[int, float, float, float]] = {}
        for i, j in pairs:
            n = int(self.owner[j])
            got_i = first.get(n)
            if got_i is not None and got_i[0] != i:
                continue  # an earlier segment of ``a`` already conflicts with this member
            got = _pair_min(pa[i] - ref, pa[i + 1] - ref, self.p0[j] - ref, self.p1[j] - ref,
                            minima)
            if got is not None and got[0] < h2 and (got_i is None or got[0] < got_i[1]):
                first[n] = (int(i), got[0], got[1], got[2])
                if stop_at_any:
                    break
        for n, (i, d2, t, dz) in sorted(first.items()):
            out[self.keys[n]] = Conflict(segment=i, t_s=t + float(ref[0]),
                                         horizontal_m=math.sqrt(d2), vertical_m=abs(dz))
        return out


class IntentIndex:
    """Trajectories indexed by their whole (t, x, y, z) bounding boxes, stacked once: a query
    is one vectorised overlap test instead of a loop over the members. :meth:`near` keeps the
    members whose box comes within the minima of a trajectory's box (in the horizontal only,
    ``any_time``: at any time shift or flight level); only those can conflict with it, so
    checking against them gives the same conflicts as checking against all."""

    def __init__(self, members: Mapping[str, Trajectory]) -> None:
        self.members = dict(members)
        self.keys = list(self.members)
        self.boxes = np.array([self.members[k].box for k in self.keys], dtype=float) \
            .reshape(-1, 8)

    def __len__(self) -> int:
        return len(self.keys)

    def near(self, a: Trajectory, minima: Minima, *, any_time: bool = False,
             ) -> dict[str, Trajectory]:
        if not self.keys:
            return {}
        h, v, big_t = minima.horizontal_m, minima.vertical_m, minima.time_s
        w, b = a.box, self.boxes
        ok = ((b[:, 3] >= w[2] - h) & (b[:, 2] <= w[3] + h)
              & (b[:, 5] >= w[4] - h) & (b[:, 4] <= w[5] + h))
        if not any_time:
            ok &= ((b[:, 1] >= w[0] - big_t) & (b[:, 0] <= w[1] + big_t)
                   & (b[:, 7] > w[6] - v) & (b[:, 6] < w[7] + v))
        return {self.keys[k]: self.members[self.keys[k]] for k in np.flatnonzero(ok)}


def near_in_space(a: Trajectory, others: Mapping[str, Trajectory],
                  minima: Minima) -> dict[str, Trajectory]:
    """The trajectories of ``others`` whose horizontal box comes within the horizontal minimum
    of ``a``'s (the others cannot conflict with ``a`` at any time shift or flight level)."""
    return IntentIndex(others).near(a, minima, any_time=True)


# --- measured separation (T = 0) -------------------------------------------------------------


@dataclass(frozen=True)
class Approach:
    """Closest approach of two trajectories over their common time.

    ``distance_m``/``t_s``: minimum 3-D distance and when. ``horizontal_m``: the minimum
    horizontal distance at times the two are vertically closer than ``vertical_m`` (inf if
    never); a loss of separation is ``horizontal_m < H``.
    """

    distance_m: float
    t_s: float
    horizontal_m: float
    vertical_m: float


def _at_many(p: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """:meth:`Trajectory.at` of ``p`` at every time of ``t`` (each within ``p``'s span), as an
    (m, 3) array: the same segment choice and the same arithmetic, value for value."""
    n = len(p)
    if n == 1:
        return np.repeat(p[:1, 1:], len(t), axis=0)
    k = np.clip(np.searchsorted(p[:, 0], t, side="right") - 1, 0, n - 1)
    last = k == n - 1
    j = np.minimum(k, n - 2)
    t0, t1 = p[j, 0], p[j + 1, 0]
    span = t1 - t0
    w = np.zeros(len(t))
    np.divide(t - t0, span, out=w, where=span > 0)
    q: NDArray[np.float64] = p[j, 1:] + w[:, None] * (p[j + 1, 1:] - p[j, 1:])
    q[last] = p[n - 1, 1:]
    return q


def closest_approach(a: Trajectory, b: Trajectory, vertical_m: float = 15.0) -> Approach | None:
    """Exact closest approach over ``[max(starts), min(ends)]`` (None: never both airborne).

    The common time is cut at every vertex time of either track; on each piece both move
    linearly, so the relative position is ``r0 + w dr`` (``w`` in [0, 1]) and each minimum is a
    1-D quadratic's, in closed form: the 3-D distance's, and the horizontal one's on the
    sub-piece where ``|dz| <= V`` (dz is linear there too). All pieces are solved at once as
    arrays (the per-piece arithmetic is the scalar loop's, kept in the tests as the reference);
    the first piece attaining the minimum distance gives ``t_s``.
    """
    lo, hi = max(a.t_start, b.t_start), min(a.t_end, b.t_end)
    if lo > hi:
        return None
    ts = np.unique(np.concatenate([a.points[:, 0], b.points[:, 0], [lo, hi]]))
    ts = ts[(ts >= lo) & (ts <= hi)]
    v = max(vertical_m - _EPS_M, 0.0)

    def rel(t: NDArray[np.float64]) -> NDArray[np.float64]:
        out: NDArray[np.float64] = _at_many(a.points, t) - _at_many(b.points, t)
        return out

    if len(ts) > 1:
        t0, t1 = ts[:-1], ts[1:]
        r0 = rel(t0)
        # Right after a breakpoint the motion is that of the next segment (``at`` picks the
        # segment starting at a breakpoint): the piece's velocity comes from its midpoint, so a
        # zero-duration jump (none in built trajectories) stays out of the piece.
        dt = (t1 - t0)[:, None]
        vel = 2.0 * (rel(0.5 * (t0 + t1)) - r0) / dt
        dr = r0 + vel * dt - r0
    else:
        t0 = t1 = ts
        r0 = rel(ts)
        dr = np.zeros_like(r0)
    # A piece whose relative motion is tiny (a subnormal height change, say) divides to a
    # value beyond the float range: the IEEE +-inf is the exact limit, and every such ratio is
    # clipped to the piece [0, 1] at once, so the overflow is not an error here.
    with np.errstate(over="ignore"):
        den = np.einsum("ij,ij->i", dr, dr)
        w = np.zeros(len(t0))
        np.divide(-np.einsum("ij,ij->i", r0, dr), den, out=w, where=den > 0)
        w = np.minimum(np.maximum(w, 0.0), 1.0)
        r = r0 + w[:, None] * dr
        d = np.sqrt(np.einsum("ij,ij->i", r, r))
        k = int(np.argmin(d))
        best_d, best_t = float(d[k]), float(t0[k] + w[k] * (t1[k] - t0[k]))
        # Horizontal minimum where |dz| <= V: dz is linear on each piece -> a sub-piece [wlo, whi].
        z0, dz = r0[:, 2], dr[:, 2]
        flat = dz == 0
        safe = np.where(flat, 1.0, dz)
        w1, w2 = (-v - z0) / safe, (v - z0) / safe
        inside = np.abs(z0) <= v
        wlo = np.where(flat, np.where(inside, 0.0, 1.0), np.maximum(np.minimum(w1, w2), 0.0))
        whi = np.where(flat, np.where(inside, 1.0, 0.0), np.minimum(np.maximum(w1, w2), 1.0))
        ok = wlo <= whi
        best_h = math.inf
        if np.any(ok):
            q0 = r0[ok, :2] + wlo[ok, None] * dr[ok, :2]
            dq = (whi[ok] - wlo[ok])[:, None] * dr[ok, :2]
            den2 = np.einsum("ij,ij->i", dq, dq)
            w2_ = np.zeros(len(q0))
            np.divide(-np.einsum("ij,ij->i", q0, dq), den2, out=w2_, where=den2 > 0)
            w2_ = np.minimum(np.maximum(w2_, 0.0), 1.0)
            q = q0 + w2_[:, None] * dq
            best_h = float(np.sqrt(np.einsum("ij,ij->i", q, q)).min())
    at_a, at_b = a.at(best_t), b.at(best_t)
    assert at_a is not None and at_b is not None
    return Approach(distance_m=best_d, t_s=best_t, horizontal_m=best_h,
                    vertical_m=abs(at_a[2] - at_b[2]))
