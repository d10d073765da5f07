"""Figures of plans, like the paper's Fig. 7 (matplotlib, Agg canvas: no display needed).

Grey zones, new zones in yellow, cyan targets (labelled), red start, blue final, green corner
waypoints, black path, repaired (recomputed) legs in blue, the escape from a start inside a zone
in orange dashes, unreachable targets crossed in red; for a replan the original path is drawn
thin, dashed and grey underneath.

Both figures (this one and the run figure, :mod:`fleet.operator.figures.fleet_plot`) are drawn
in the local metric frame, or with ``lonlat`` in WGS84 degrees (:class:`MapAxes`): every vertex is
converted by the fleet's geodesy (:class:`~fleet.contract.geodesy.LocalFrame`), the axes read
longitude/latitude and the aspect is ``1 / cos(latitude of the origin)``, so a metre east and a
metre north stay the same length on the page.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.patches import Polygon as PolygonPatch

from fleet.contract.geodesy import LocalFrame
from fleet.operator.scenarios.scenario import Scenario
from planner_core import Plan, Zone

ZONE_FACE, ZONE_EDGE = "#9e9e9e", "#616161"
NEW_FACE, NEW_EDGE = "#ffd600", "#c79a00"
TARGET = "#00bcd4"
START, FINAL = "#e53935", "#1e63d6"
CORNER = "#2e9d3a"
PATH, REPAIRED = "#111111", "#1e63d6"
ESCAPE = "#fb8c00"
ORIGINAL = "#8a8a8a"
INACTIVE = "#b0b0b0"
#: Zone ids are printed inside zones only when there are few enough to stay readable.
MAX_ZONE_LABELS = 16


@dataclass(frozen=True)
class MapAxes:
    """What the figure's data coordinates are: local metres (``frame`` None) or lon/lat degrees
    of ``frame``. Every drawn point goes through :meth:`xy`."""

    frame: LocalFrame | None = None

    def xy(self, x: float, y: float) -> tuple[float, float]:
        return (x, y) if self.frame is None else self.frame.to_wgs84(x, y)

    def xys(self, points: Iterable[tuple[float, float]]) -> tuple[list[float], list[float]]:
        """The points as (xs, ys) lists, for ``ax.plot``/``ax.fill``."""
        pts = [self.xy(x, y) for x, y in points]
        return [p[0] for p in pts], [p[1] for p in pts]

    def ring(self, points: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
        return [self.xy(x, y) for x, y in points]

    def finish(self, ax: Axes) -> None:
        """Axis labels and aspect: equal metres, or 1 / cos(origin latitude) in degrees."""
        if self.frame is None:
            ax.set_aspect("equal", adjustable="box")
            ax.set_xlabel("x east (m)")
            ax.set_ylabel("y north (m)")
            return
        ax.set_aspect(1.0 / math.cos(math.radians(self.frame.origin_lat_deg)), adjustable="box")
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.set_xlabel("longitude (° E, WGS84)")
        ax.set_ylabel("latitude (° N, WGS84)")


def lonlat_axes(origin: tuple[float, float] | None) -> MapAxes:
    """Degrees about ``origin`` (lon, lat) if given, else local metres."""
    return MapAxes(None if origin is None else LocalFrame.at(origin))


def _draw_zones(ax: Axes, m: MapAxes, zones: Sequence[Zone], face: str, edge: str,
                alpha: float, label_ids: bool, altitude_m: float | None, margin_m: float) -> bool:
    """Draw zones; those not applying at the altitude are hatched outlines. True if any."""
    inactive = False
    for z in zones:
        xy = m.ring(z.shape.exterior.coords)
        if z.applies_at(altitude_m):
            ax.add_patch(PolygonPatch(xy, closed=True, facecolor=face, edgecolor=edge,
                                      linewidth=0.8, alpha=alpha, zorder=1))
            if margin_m > 0:
                grown = z.inflated(margin_m)
                ax.add_patch(PolygonPatch(m.ring(grown.exterior.coords), closed=True, fill=False,
                                          edgecolor=edge, linewidth=0.6, linestyle=":",
                                          zorder=1))
        else:
            inactive = True
            ax.add_patch(PolygonPatch(xy, closed=True, facecolor="none", edgecolor=INACTIVE,
                                      hatch="////", linewidth=0.6, zorder=1))
        if label_ids:
            c = z.shape.representative_point()
            ax.annotate(z.id, m.xy(c.x, c.y), ha="center", va="center", fontsize=7,
                        color="#333333", zorder=2)
    return inactive


def plot_plan(path: str | Path, scenario: Scenario, plan: Plan, *,
              original: Plan | None = None, title: str | None = None,
              lonlat: tuple[float, float] | None = None) -> None:
    """Draw ``plan`` of ``scenario`` to ``path`` (PNG). ``original``: the plan before a repair;
    ``lonlat``: the WGS84 (lon, lat) of the scenario's (0, 0), to draw in degrees."""
    fig = plan_figure(scenario, plan, original=original, title=title, lonlat=lonlat)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, format="png", bbox_inches="tight")


def plan_figure(scenario: Scenario, plan: Plan, *, original: Plan | None = None,
                title: str | None = None, lonlat: tuple[float, float] | None = None) -> Figure:
    """The figure of :func:`plot_plan` (one Axes), not written anywhere.

    In a repaired plan (``plan.report`` set) the scenario's ``new_zones`` are drawn in yellow
    and the recomputed legs in blue; otherwise only the first plan's zones are drawn.
    """
    m = lonlat_axes(lonlat)
    repaired = plan.report is not None
    fig = Figure(figsize=(8.0, 8.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    n_zones = len(scenario.zones) + (len(scenario.new_zones) if repaired else 0)
    labels = n_zones <= MAX_ZONE_LABELS
    alt, margin = scenario.altitude_m, scenario.margin
    inactive = _draw_zones(ax, m, scenario.zones, ZONE_FACE, ZONE_EDGE, 0.85, labels, alt, margin)
    if repaired:
        inactive |= _draw_zones(ax, m, scenario.new_zones, NEW_FACE, NEW_EDGE, 0.8, labels, alt,
                                margin)
    b = scenario.bounds
    if b is not None:
        corners = [(b.xmin, b.ymin), (b.xmax, b.ymin), (b.xmax, b.ymax), (b.xmin, b.ymax)]
        ax.add_patch(PolygonPatch(m.ring(corners), closed=True, fill=False,
                                  edgecolor="#bdbdbd", linewidth=1.0, zorder=0))

    handles: list[Artist] = [Patch(facecolor=ZONE_FACE, edgecolor=ZONE_EDGE, label="no-fly zone")]
    if repaired and scenario.new_zones:
        handles.append(Patch(facecolor=NEW_FACE, edgecolor=NEW_EDGE, label="new zone"))
    if inactive:
        handles.append(Patch(facecolor="none", edgecolor=INACTIVE, hatch="////",
                             label=f"zone not at flight altitude ({alt:g} m)"))
    if margin > 0:
        handles.append(Line2D([], [], color=ZONE_EDGE, linewidth=0.6, linestyle=":",
                              label=f"safety margin ({margin:g} m)"))

    if original is not None:
        for leg in original.legs:
            xs, ys = m.xys(leg.waypoints)
            ax.plot(xs, ys, color=ORIGINAL, linewidth=1.0, linestyle=(0, (4, 3)), zorder=3)
        handles.append(Line2D([], [], color=ORIGINAL, linewidth=1.0, linestyle=(0, (4, 3)),
                              label=f"original path ({original.length:.1f} m)"))

    recomputed = set(plan.report.recomputed) if plan.report is not None else set()
    for k, leg in enumerate(plan.legs):
        xs, ys = m.xys(leg.waypoints)
        color = REPAIRED if k in recomputed else PATH
        ax.plot(xs, ys, color=color, linewidth=2.0 if k in recomputed else 1.6,
                solid_capstyle="round", zorder=4)
    handles.append(Line2D([], [], color=PATH, linewidth=1.6,
                          label="kept leg" if repaired else "path"))
    if recomputed:
        handles.append(Line2D([], [], color=REPAIRED, linewidth=2.0, label="repaired leg"))
    if plan.escape is not None:
        (sx, sy), (ex, ey) = (m.xy(*p) for p in plan.escape)
        ax.plot([sx, ex], [sy, ey], color=ESCAPE, linewidth=2.2, linestyle=(0, (3, 2)),
                zorder=9)
        ax.scatter([ex], [ey], s=28, color=ESCAPE, edgecolors="black", linewidths=0.5, zorder=9)
        handles.append(Line2D([], [], color=ESCAPE, linewidth=2.2, linestyle=(0, (3, 2)),
                              marker="o", markevery=[1], markersize=4, label="escape from zone"))

    corners = [w for leg in plan.legs for w in leg.waypoints[1:-1]]
    if corners:
        cx, cy = m.xys(corners)
        ax.scatter(cx, cy, s=22, color=CORNER, edgecolors="white", linewidths=0.5, zorder=5)
        handles.append(Line2D([], [], color=CORNER, marker="o", linestyle="", markersize=5,
                              label="corner waypoint"))

    if scenario.targets:
        tx, ty = m.xys(scenario.targets)
        ax.scatter(tx, ty, s=90, color=TARGET, edgecolors="#00838f", linewidths=1.0, zorder=6)
        handles.append(Line2D([], [], color=TARGET, marker="o", linestyle="", markersize=8,
                              markeredgecolor="#00838f", label="target"))
        visit = {t: k + 1 for k, t in enumerate(plan.order)}
        for i, (x, y) in enumerate(scenario.targets):
            text = scenario.target_label(i)
            if i in visit:
                text += f" (#{visit[i]})"
            ax.annotate(text, m.xy(x, y), xytext=(6, 6), textcoords="offset points", fontsize=8,
                        color="#004d57", zorder=8,
                        bbox={"boxstyle": "round,pad=0.15", "facecolor": "white",
                              "edgecolor": "none", "alpha": 0.75})
    if plan.unreachable:
        ux, uy = m.xys(scenario.targets[i] for i in plan.unreachable)
        ax.scatter(ux, uy, s=140, marker="x", color="#d50000", linewidths=2.5, zorder=7)
        handles.append(Line2D([], [], color="#d50000", marker="x", linestyle="", markersize=9,
                              markeredgewidth=2.5, label="unreachable target"))

    (sx0, sy0), (fx0, fy0) = m.xy(*scenario.start), m.xy(*scenario.final)
    ax.scatter([sx0], [sy0], s=120, marker="s", color=START,
               edgecolors="black", linewidths=0.8, zorder=7)
    ax.scatter([fx0], [fy0], s=140, marker="*", color=FINAL,
               edgecolors="black", linewidths=0.6, zorder=7)
    handles.append(Line2D([], [], color=START, marker="s", linestyle="", markersize=8,
                          markeredgecolor="black", label="start"))
    handles.append(Line2D([], [], color=FINAL, marker="*", linestyle="", markersize=11,
                          markeredgecolor="black", label="final"))

    if b is not None:
        pad = 0.03 * max(b.xmax - b.xmin, b.ymax - b.ymin)
        xs, ys = m.xys([(b.xmin - pad, b.ymin - pad), (b.xmax + pad, b.ymin - pad),
                        (b.xmax + pad, b.ymax + pad), (b.xmin - pad, b.ymax + pad)])
        ax.set_xlim(min(xs), max(xs))
        ax.set_ylim(min(ys), max(ys))
    else:
        ax.autoscale_view()
        ax.margins(0.05)
    m.finish(ax)
    ax.grid(True, color="#eeeeee", linewidth=0.6, zorder=0)
    ax.set_axisbelow(True)
    if title is None:
        title = f"{scenario.name}: length {plan.length:.1f} m"
        if plan.report is not None:
            rep = plan.report
            was = f" (was {original.length:.1f} m)" if original is not None else ""
            title = (f"{scenario.name} (replanned): length {plan.length:.1f} m{was}\n"
                     f"{len(rep.kept)} legs kept, {len(rep.recomputed)} recomputed")
    ax.set_title(title, fontsize=11)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              frameon=False, borderaxespad=0.0)
    fig.tight_layout()
    return fig
