"""The figure of a fleet run: zones from the map service's journal, flown tracks, the legs
repaired in flight, targets and starts, in the local metric frame or (``lonlat``) in WGS84
degrees. The legend names every colour and line style drawn:

============================================  ================================================
grey, solid edge                              a zone of the scenario, active from the start
yellow                                        a zone added in flight (scenario event or operator)
dashed edge (on grey or yellow)               a zone removed or deactivated during the run
faint grey                                    a scenario zone never applied at the flight altitude
one colour per UAV, solid                     that UAV's flown track (drawn above everything else)
thin translucent black dashes                 a leg a planner recomputed in flight, as planned
cyan dots / red squares                       targets / UAV starts
============================================  ================================================
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from fleet.operator.figures.plot import MapAxes

if TYPE_CHECKING:
    from fleet.operator.launch.launcher import FleetRun

SCENARIO_FACE, SCENARIO_EDGE = "#9e9e9e", "#555555"
ADDED_FACE, ADDED_EDGE = "#ffd21f", "#a07c00"
FAINT_ALPHA = 0.15
TARGET_FACE, TARGET_EDGE = "#17becf", "#0b5f68"
START = "#e53935"
#: Repaired legs are drawn under the tracks, thin and translucent, so no track is hidden.
REPAIR_STYLE = {"color": "black", "lw": 0.9, "ls": (0, (4, 2)), "alpha": 0.55}
Z_ZONES, Z_REPAIRS, Z_TRACKS, Z_TARGETS, Z_STARTS = 1, 3, 4, 5, 6


def plot_run(run: FleetRun, out: Path, *, lonlat: bool = False) -> None:
    """Write :func:`run_figure` to ``out`` (PNG)."""
    fig = run_figure(run, lonlat=lonlat)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")


def run_figure(run: FleetRun, *, lonlat: bool = False) -> Figure:
    """Zones as the map service's journal has them (whoever made them): present from the start
    grey, added during the run yellow, removed or deactivated dashed; scenario zones that never
    applied at the flight altitude faint. ``lonlat``: axes in degrees about the fleet origin."""
    m = MapAxes(run.frame if lonlat else None)
    fig = Figure(figsize=(9, 8), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    seen = {"scenario": False, "added": False, "gone": False, "faint": False}
    drawn = set()
    for z in run.zone_timeline():
        new = math.isfinite(z.active_from)
        gone = math.isfinite(z.active_to)
        seen["added" if new else "scenario"] = True
        seen["gone"] |= gone
        xs, ys = m.xys(z.shape.exterior.coords)
        ax.fill(xs, ys, color=ADDED_FACE if new else SCENARIO_FACE, alpha=0.8,
                ec=ADDED_EDGE if new else SCENARIO_EDGE, lw=1, ls="--" if gone else "-",
                zorder=Z_ZONES)
        if z.zone_id not in drawn:
            c = z.shape.centroid
            ax.annotate(z.zone_id, m.xy(c.x, c.y), ha="center", va="center", fontsize=6,
                        color="#333333", zorder=Z_ZONES)
            drawn.add(z.zone_id)
    for zone in run.sc.zones:  # the scenario's zones below (or above) the flight altitude
        if zone.id not in drawn:
            seen["faint"] = True
            xs, ys = m.xys(zone.shape.exterior.coords)
            ax.fill(xs, ys, color=SCENARIO_FACE, alpha=FAINT_ALPHA, ec=SCENARIO_EDGE, lw=1,
                    zorder=Z_ZONES)
    handles = _zone_handles(seen, run.sc.altitude_m)
    colours = matplotlib.colormaps["tab10"]
    for k, (uid, track) in enumerate(sorted(run.flown_tracks().items())):
        if len(track) > 1:
            xs, ys = m.xys((p.x, p.y) for p in track)
            handles.append(ax.plot(xs, ys, color=colours(k % 10), lw=1.6, zorder=Z_TRACKS,
                                   label=f"{uid} track")[0])
    if _draw_repairs(ax, m, run):
        handles.append(Line2D([], [], **REPAIR_STYLE,  # type: ignore[arg-type]
                              label="leg repaired in flight (as planned)"))
    for t in run.sc.targets:
        ax.scatter(*m.xy(*t.xy), s=40, color=TARGET_FACE, ec=TARGET_EDGE, zorder=Z_TARGETS)
        ax.annotate(t.id, m.xy(*t.xy), xytext=(3, 3), textcoords="offset points", fontsize=6)
    if run.sc.targets:
        handles.append(Line2D([], [], color=TARGET_FACE, marker="o", ls="", markersize=6,
                              markeredgecolor=TARGET_EDGE, label="target"))
    for u in run.uavs:
        ax.scatter(*m.xy(*u.start), marker="s", s=50, color=START, ec="black", zorder=Z_STARTS)
    if run.uavs:
        handles.append(Line2D([], [], color=START, marker="s", ls="", markersize=7,
                              markeredgecolor="black", label="UAV start"))
    m.finish(ax)
    inc = len(run.incursions())
    ax.set_title(f"{run.sc.name}: {len(run.uavs)} UAVs, x{run.time_scale:g}, "
                 f"zone incursions {inc}")
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=7)
    fig.tight_layout()
    return fig


def _zone_handles(seen: dict[str, bool], altitude_m: float) -> list[Artist]:
    """Legend entries for the zone styles that were drawn."""
    out: list[Artist] = []
    if seen["scenario"]:
        out.append(Patch(facecolor=SCENARIO_FACE, edgecolor=SCENARIO_EDGE, alpha=0.8,
                         label="zone of the scenario (from the start)"))
    if seen["added"]:
        out.append(Patch(facecolor=ADDED_FACE, edgecolor=ADDED_EDGE, alpha=0.8,
                         label="zone added in flight (event or operator)"))
    if seen["gone"]:
        out.append(Patch(facecolor="none", edgecolor=SCENARIO_EDGE, ls="--",
                         label="dashed edge: zone removed or deactivated"))
    if seen["faint"]:
        out.append(Patch(facecolor=SCENARIO_FACE, edgecolor=SCENARIO_EDGE, alpha=FAINT_ALPHA,
                         label=f"faint: zone not at the flight altitude ({altitude_m:g} m)"))
    return out


def _draw_repairs(ax: Axes, m: MapAxes, run: FleetRun) -> bool:
    """The legs the planners recomputed in flight (repairs), as they were planned, under the
    tracks. True if any was drawn."""
    any_drawn = False
    for _, path in list(run.paths):
        if path.repair.full_plan:
            continue
        for i in path.repair.recomputed:
            if i >= len(path.legs):
                continue
            lonlat = path.legs[i].waypoints
            xs, ys = (m.xys(run.frame.to_local(*p) for p in lonlat) if m.frame is None
                      else ([p[0] for p in lonlat], [p[1] for p in lonlat]))
            ax.plot(xs, ys, zorder=Z_REPAIRS, **REPAIR_STYLE)  # type: ignore[arg-type]
            any_drawn = True
    return any_drawn
