"""The run report is rebuilt from the map service's journal: every zone, whoever made it, at
its commit time; targets are counted per id. Real SQLite journal, exact shapely geometry."""

from __future__ import annotations

import json
import time
from datetime import UTC, datetime
from pathlib import Path

from shapely.geometry import Point

from fleet.contract import messages as wire
from fleet.contract.to_planner import planner_zone
from fleet.operator.figures.fleet_plot import plot_run
from fleet.operator.launch.launcher import FleetRun
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario
from fleet.services.zone_store import ZoneStore

FLEET = "demo"


def _zone(frame: object, zone_id: str, center: tuple[float, float], radius_m: float,
          **extra: object) -> wire.Zone:
    lon, lat = frame.to_wgs84(*center)  # type: ignore[attr-defined]
    return wire.Zone.model_validate({"id": zone_id, "name": zone_id, "geometry": {
        "type": "Circle", "center": [lon, lat], "radius_m": radius_m}, **extra})


class Journal:
    """Writes changes into RUN_DIR/map.db as the map service commits them."""

    def __init__(self, run: FleetRun) -> None:
        self.run, self.revision = run, 0

    def commit(self, wall: float, cause: wire.ChangeCause = wire.ChangeCause.EDIT,
               **fields: object) -> None:
        self.revision += 1
        change = wire.MapChange(fleet=FLEET, revision=self.revision,
                                previous_revision=self.revision - 1,
                                committed_at=datetime.fromtimestamp(wall, UTC), cause=cause,
                                **fields)  # type: ignore[arg-type]
        with ZoneStore(self.run.run_dir / "map.db", FLEET) as store:
            store.commit(change)


def _run(tmp_path: Path) -> tuple[FleetRun, Journal, float]:
    run = FleetRun(resolve_fleet_scenario("city"), tmp_path, fleet=FLEET)
    mono = time.monotonic()
    run.t_agents = run.t0 = mono
    return run, Journal(run), mono + run.wall_minus_mono  # the agents' start, wall clock


def _track(run: FleetRun, uav: str, points: list[tuple[float, float, float]]) -> None:
    path = run.run_dir / "vehicles" / f"{uav}.track.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps({"t": t, "xy": [x, y]}) + "\n" for t, x, y in points))


def test_operator_zones_from_the_journal_count_in_the_incursion_check(tmp_path: Path) -> None:
    run, journal, start = _run(tmp_path)
    frame, t0 = run.frame, run.t0
    stadium = _zone(frame, "stadium", (560, 450), 40)
    low = _zone(frame, "low", (700, 100), 30, upper={"value": 40})  # below the 60 m flight
    advisory = _zone(frame, "note", (300, 600), 30, restriction="NO_RESTRICTION")
    journal.commit(start - 1.0, upserted=[low, advisory], activated=["low", "note"])
    journal.commit(start + 10.0, upserted=[stadium], activated=["stadium"])  # an operator
    journal.commit(start + 20.0, cause=wire.ChangeCause.VALIDITY, deactivated=["stadium"])

    timeline = run.zone_timeline()
    assert [z.zone_id for z in timeline] == ["stadium"]  # the others never applied at 60 m
    (z,) = timeline
    expected = planner_zone(stadium, frame).shape
    assert z.shape.equals_exact(expected, 0.0)
    assert abs(z.active_from - (t0 + 10.0)) < 1e-3 and abs(z.active_to - (t0 + 20.0)) < 1e-3
    assert expected.contains(Point(560, 450)) and not expected.contains(Point(560, 500))

    # Straight through the stadium, active and known for longer than the grace (4 s at x1).
    _track(run, "uav1", [(t0 + 15.0, 460, 450), (t0 + 16.0, 660, 450)])
    incursions = run.incursions()
    assert [(i.uav_id, i.zone_id) for i in incursions] == [("uav1", "stadium")]
    summary = run.summary(1.0)
    assert summary["incursions"] == 1 and summary["operator_zones"] == ["stadium"]
    assert summary["zones"] == [{"zone": "stadium", "by": "operator", "from_s": 10.0,
                                 "to_s": 20.0}]

    # The valid twins: the same crossing after the window closed, and one passing beside it.
    _track(run, "uav1", [(t0 + 21.0, 460, 450), (t0 + 22.0, 660, 450)])
    assert run.incursions() == []
    _track(run, "uav1", [(t0 + 15.0, 460, 500), (t0 + 16.0, 660, 500)])
    assert run.incursions() == []
    plot_run(run, tmp_path / "fleet.png")  # the figure draws the same journal's zones
    assert (tmp_path / "fleet.png").stat().st_size > 10_000


def test_a_replaced_zone_closes_one_interval_and_opens_another(tmp_path: Path) -> None:
    run, journal, start = _run(tmp_path)
    small = _zone(run.frame, "B4", (300, 185), 20)
    big = _zone(run.frame, "B4", (300, 185), 60)
    journal.commit(start - 5.0, upserted=[small], activated=["B4"])
    journal.commit(start + 5.0, upserted=[big])
    journal.commit(start + 8.0, removed=["B4"])
    first, second = run.zone_timeline()
    assert first.active_to == second.active_from
    assert first.active_from == float("-inf") and first.shape.area < second.shape.area
    assert abs(second.active_to - (run.t0 + 8.0)) < 1e-3
    assert run.zone_history()[0]["by"] == "scenario"  # B4 is one of the city's buildings


def test_targets_are_counted_per_id_and_a_double_visit_is_reported(tmp_path: Path) -> None:
    run, _journal, _start = _run(tmp_path)
    run.views["uav1"].assigned = ["T1", "T2"]
    run.views["uav1"].targets_done = {"T1", "T2"}
    run.views["uav2"].assigned = ["T2", "T3"]  # re-shared: T2 given again after uav1 had it
    run.views["uav2"].targets_done = {"T2", "T3"}
    summary = run.summary(1.0)
    assert summary["targets_assigned"] == 3 and summary["targets_visited"] == 3
    assert summary["double_visits"] == {"T2": ["uav1", "uav2"]}
    # The valid twin: every target visited once, no double visit reported.
    run.views["uav2"].targets_done = {"T3"}
    summary = run.summary(1.0)
    assert summary["targets_visited"] == 3 and summary["double_visits"] == {}
