"""The figure of a fleet run: zones from the map service's journal (initial grey, added yellow,
removed dashed), flown tracks, the legs repaired in flight (black dashes), targets and starts,
in the local metric frame."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

if TYPE_CHECKING:
    from fleet.operator.fleet_run import FleetRun


def plot_run(run: FleetRun, out: Path) -> None:
    """Zones as the map service's journal has them (whoever made them): present from the start
    grey, added during the run yellow, removed or deactivated dashed; zones that never applied
    at the flight altitude faint."""
    fig, ax = plt.subplots(figsize=(9, 8), dpi=110)
    timeline = run.zone_timeline()
    drawn = set()
    for z in timeline:
        new = math.isfinite(z.active_from)
        gone = math.isfinite(z.active_to)
        xs, ys = z.shape.exterior.xy
        ax.fill(xs, ys, color="#ffd21f" if new else "#9e9e9e", alpha=0.8,
                ec="#a07c00" if new else "#555555", lw=1, ls="--" if gone else "-")
        if z.zone_id not in drawn:
            cx, cy = z.shape.centroid.x, z.shape.centroid.y
            ax.annotate(z.zone_id, (cx, cy), ha="center", va="center", fontsize=6,
                        color="#333333")
            drawn.add(z.zone_id)
    for zone in run.sc.zones:  # the scenario's zones below (or above) the flight altitude
        if zone.id not in drawn:
            xs, ys = zone.shape.exterior.xy
            ax.fill(xs, ys, color="#9e9e9e", alpha=0.15, ec="#555555", lw=1)
    colours = plt.get_cmap("tab10")
    for k, (uid, track) in enumerate(sorted(run.flown_tracks().items())):
        if len(track) > 1:
            ax.plot([p.x for p in track], [p.y for p in track], color=colours(k % 10), lw=1.6,
                    label=f"{uid} track")
    # The legs the planners recomputed in flight (repairs), as they were planned.
    labelled = False
    for _, path in list(run.paths):
        if path.repair.full_plan:
            continue
        for i in path.repair.recomputed:
            if i >= len(path.legs):
                continue
            xy = [run.frame.to_local(*p) for p in path.legs[i].waypoints]
            ax.plot([p[0] for p in xy], [p[1] for p in xy], color="black", lw=1.0, ls=(0, (4, 2)),
                    zorder=4, label=None if labelled else "repaired leg (as planned)")
            labelled = True
    for t in run.sc.targets:
        ax.scatter(*t.xy, s=40, color="#17becf", ec="#0b5f68", zorder=5)
        ax.annotate(t.id, t.xy, xytext=(3, 3), textcoords="offset points", fontsize=6)
    for u in run.uavs:
        ax.scatter(*u.start, marker="s", s=50, color="#e53935", ec="black", zorder=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    inc = len(run.incursions())
    ax.set_title(f"{run.sc.name}: {len(run.uavs)} UAVs, x{run.time_scale:g}, "
                 f"zone incursions {inc}\nyellow: zones added in flight (scenario or "
                 "operator), dashed: removed")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
