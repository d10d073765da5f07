"""Figures in lon/lat degrees (``--lonlat``) and the run figure's legend.

Everything is read back from the matplotlib Axes (limits, labels, aspect, patch vertices,
legend labels, line styles), never from pixels. Geometry is compared exactly with shapely.
"""

from __future__ import annotations

import json
import math
import time
from datetime import UTC, datetime
from pathlib import Path

import pytest
from matplotlib.axes import Axes
from matplotlib.collections import PathCollection
from matplotlib.patches import Polygon as PolygonPatch
from shapely.geometry import Polygon

from fleet.cli.main import main
from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.operator.commands.plan_cmd import run_plan, run_replan
from fleet.operator.figures.fleet_plot import REPAIR_STYLE, run_figure
from fleet.operator.figures.plot import plan_figure
from fleet.operator.launch.launcher import FleetRun
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario, wire_zone
from fleet.operator.scenarios.scenario import load_bundled
from fleet.services.zone_store import ZoneStore

ORIGIN = (13.404954, 52.520008)  # Berlin: far enough north that 1/cos(lat) is 1.64
FLEET = "demo"
REPO = Path(__file__).resolve().parents[1]


def only_axes(fig: object) -> Axes:
    (ax,) = fig.axes  # type: ignore[attr-defined]
    return ax  # type: ignore[no-any-return]


def zone_patches(ax: Axes) -> list[Polygon]:
    return [Polygon(p.get_xy()) for p in ax.patches if isinstance(p, PolygonPatch)]


def scatter_points(ax: Axes) -> list[tuple[float, float]]:
    return [tuple(map(float, xy)) for c in ax.collections if isinstance(c, PathCollection)
            for xy in c.get_offsets()]


def test_plan_figure_in_lonlat_degrees_about_the_origin() -> None:
    sc = load_bundled("fig7a")
    done = run_replan(sc)
    frame = LocalFrame.at(ORIGIN)
    ax = only_axes(plan_figure(sc, done.final, original=done.first, lonlat=ORIGIN))
    assert ax.get_xlabel() == "longitude (° E, WGS84)"
    assert ax.get_ylabel() == "latitude (° N, WGS84)"
    assert ax.get_aspect() == pytest.approx(1.0 / math.cos(math.radians(ORIGIN[1])), rel=1e-12)
    b = sc.bounds
    assert b is not None and b.xmin <= 0 and b.ymin <= 0  # fig7a's (0, 0) is in its bounds
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 <= ORIGIN[0] <= x1 and y0 <= ORIGIN[1] <= y1
    # The corner of the bounds farthest from (0, 0), in degrees, is inside the limits too,
    # and the whole figure spans well under a degree (metres would be tens of units).
    lon_far, lat_far = frame.to_wgs84(b.xmax, b.ymax)
    assert x0 < lon_far < x1 and y0 < lat_far < y1
    assert x1 - x0 < 0.1 and y1 - y0 < 0.1
    # Every zone patch is the zone's ring converted vertex by vertex (exactly).
    drawn = zone_patches(ax)
    for z in [*sc.zones, *sc.new_zones]:
        ring = Polygon([frame.to_wgs84(x, y) for x, y in z.shape.exterior.coords])
        assert any(p.equals_exact(ring, 0.0) for p in drawn), z.id
    # The start marker sits at the start's lon/lat.
    assert frame.to_wgs84(*sc.start) in scatter_points(ax)
    # The tick labels are plain degrees, no offset.
    assert ax.xaxis.get_major_formatter().get_offset() == ""


def test_plan_figure_in_metres_is_the_default() -> None:
    """The valid twin of the degree figure: the same plan without ``lonlat`` is in metres."""
    sc = load_bundled("fig7a")
    done = run_plan(sc)
    ax = only_axes(plan_figure(sc, done.final))
    assert ax.get_xlabel() == "x east (m)" and ax.get_ylabel() == "y north (m)"
    assert ax.get_aspect() == 1.0
    b = sc.bounds
    assert b is not None
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x0 < b.xmin < b.xmax < x1 and y0 < b.ymin < b.ymax < y1
    drawn = zone_patches(ax)
    for z in sc.zones:
        assert any(p.equals_exact(Polygon(z.shape.exterior.coords), 0.0) for p in drawn), z.id
    assert (float(sc.start[0]), float(sc.start[1])) in scatter_points(ax)


@pytest.mark.parametrize("command", ["plan", "replan"])
def test_lonlat_flag_needs_an_origin_and_a_plot(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str],
                                                command: str) -> None:
    out, fig = tmp_path / "p.json", tmp_path / "p.png"
    assert main([command, "fig7a", "--out", str(out), "--plot", str(fig), "--lonlat"]) == 2
    assert "--lonlat needs --origin LON,LAT" in capsys.readouterr().err
    assert main([command, "fig7a", "--out", str(out), "--origin", "13.4,52.5", "--lonlat"]) == 2
    assert "give --plot FIG.png" in capsys.readouterr().err
    assert not out.exists() and not fig.exists()  # refused before anything was written
    # The valid twin: with --origin and --plot the degree figure is written.
    assert main([command, "fig7a", "--out", str(out), "--plot", str(fig), "--lonlat",
                 "--origin", "13.4,52.5"]) == 0
    assert out.exists() and fig.read_bytes()[:4] == b"\x89PNG"


# -- the run figure ----------------------------------------------------------------------------
def _commit(run: FleetRun, revision: int, wall: float, **fields: object) -> None:
    change = wire.MapChange(fleet=FLEET, revision=revision, previous_revision=revision - 1,
                            committed_at=datetime.fromtimestamp(wall, UTC),
                            cause=wire.ChangeCause.EDIT, **fields)  # type: ignore[arg-type]
    with ZoneStore(run.run_dir / "map.db", FLEET) as store:
        store.commit(change)


def _circle(frame: LocalFrame, zone_id: str, center: tuple[float, float],
            radius_m: float) -> wire.Zone:
    lon, lat = frame.to_wgs84(*center)
    return wire.Zone.model_validate({"id": zone_id, "name": zone_id, "geometry": {
        "type": "Circle", "center": [lon, lat], "radius_m": radius_m}})


def _city_run(tmp_path: Path, *, in_flight: bool) -> FleetRun:
    """A city run rebuilt from its files: the scenario's zones committed before the start (as
    the launcher does); with ``in_flight``, a zone added then deactivated, uav1's track and a
    repaired path."""
    run = FleetRun(resolve_fleet_scenario("city"), tmp_path, fleet=FLEET)
    run.t_agents = run.t0 = time.monotonic()
    start = run.t0 + run.wall_minus_mono
    frame = run.frame
    scenario = [wire_zone(z, frame) for z in run.sc.zones]
    _commit(run, 1, start - 1.0, upserted=scenario, activated=[z.id for z in scenario])
    track = [(run.t0 + 1.0, 500.0, 40.0), (run.t0 + 30.0, 500.0, 400.0)]
    if in_flight:
        _commit(run, 2, start + 10.0, upserted=[_circle(frame, "stadium", (560, 450), 40)],
                activated=["stadium"])
        _commit(run, 3, start + 20.0, deactivated=["stadium"])
        example = json.loads((REPO / "tests/contract_examples/path.json").read_text())
        for leg, xys in zip(example["legs"], [[(500, 40), (500, 200)],
                                              [(500, 200), (480, 300), (500, 400)],
                                              [(500, 400), (500, 40)]], strict=True):
            leg["waypoints"] = [list(frame.to_wgs84(x, y)) for x, y in xys]
        run.paths.append((run.t0 + 5.0, wire.Path.model_validate(example)))
    path = run.run_dir / "vehicles" / "uav1.track.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps({"t": t, "xy": [x, y]}) + "\n" for t, x, y in track))
    return run


def test_run_figure_legend_explains_every_colour_and_repairs_stay_under_tracks(
        tmp_path: Path) -> None:
    run = _city_run(tmp_path, in_flight=True)
    ax = only_axes(run_figure(run))
    legend = ax.get_legend()
    assert legend is not None
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == [
        "zone of the scenario (from the start)",
        "zone added in flight (event or operator)",
        "dashed edge: zone removed or deactivated",
        "faint: zone not at the flight altitude (60 m)",  # B0, B5, B7, B18 end at 40 m
        "uav1 track",
        "leg repaired in flight (as planned)",
        "target",
        "UAV start",
    ]
    assert "yellow" not in ax.get_title()  # the colours are explained by the legend now
    (track,) = [ln for ln in ax.get_lines() if ln.get_label() == "uav1 track"]
    repairs = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"
               and ln.get_color() == "black"]
    assert len(repairs) == 1  # leg 1, the one recomputed
    (repair,) = repairs
    assert repair.get_zorder() < track.get_zorder()
    assert repair.get_linewidth() < track.get_linewidth()
    assert repair.get_alpha() == REPAIR_STYLE["alpha"] < 1.0
    # The repaired leg is drawn where it was planned (local metres, exactly as converted).
    frame = run.frame
    planned = [frame.to_local(*frame.to_wgs84(x, y)) for x, y in [(500, 200), (480, 300),
                                                                  (500, 400)]]
    assert list(zip(repair.get_xdata(), repair.get_ydata(), strict=True)) == planned


def test_run_figure_legend_lists_only_what_is_drawn(tmp_path: Path) -> None:
    """The twin: no zone was added or removed and nothing was repaired, so the legend does not
    claim those styles."""
    ax = only_axes(run_figure(_city_run(tmp_path, in_flight=False)))
    legend = ax.get_legend()
    assert legend is not None
    assert [t.get_text() for t in legend.get_texts()] == [
        "zone of the scenario (from the start)",
        "faint: zone not at the flight altitude (60 m)",
        "uav1 track", "target", "UAV start"]


def test_run_figure_in_lonlat_degrees_about_the_fleet_origin(tmp_path: Path) -> None:
    run = _city_run(tmp_path, in_flight=True)
    lon0, lat0 = run.sc.origin
    ax = only_axes(run_figure(run, lonlat=True))
    assert ax.get_xlabel() == "longitude (° E, WGS84)"
    assert ax.get_ylabel() == "latitude (° N, WGS84)"
    assert ax.get_aspect() == pytest.approx(1.0 / math.cos(math.radians(lat0)), rel=1e-12)
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    # The city lies within 1.2 km east and north of its origin: the limits are degrees a few
    # hundredths from the origin's, and hold every UAV start, drawn at its lon/lat.
    assert all(abs(v - lon0) < 0.02 for v in (x0, x1)) and x0 < x1
    assert all(abs(v - lat0) < 0.02 for v in (y0, y1)) and y0 < y1
    for u in run.uavs:
        lon, lat = run.frame.to_wgs84(*u.start)
        assert (lon, lat) in scatter_points(ax) and x0 < lon < x1 and y0 < lat < y1
    (repair,) = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    leg = run.paths[0][1].legs[1]
    assert list(zip(repair.get_xdata(), repair.get_ydata(), strict=True)) == \
        [tuple(p) for p in leg.waypoints]
    # The stadium is drawn as its zone's ring converted to degrees (exactly).
    (stadium,) = [z for z in run.zone_timeline() if z.zone_id == "stadium"]
    ring = Polygon([run.frame.to_wgs84(x, y) for x, y in stadium.shape.exterior.coords])
    assert any(p.equals_exact(ring, 0.0) for p in zone_patches(ax))
