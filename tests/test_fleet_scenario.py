"""Fleet scenario files, the target-sharing rule, and wire zones from scenario zones."""

from __future__ import annotations

import json
import math

import pytest
import shapely

from fleet.contract.to_planner import planner_zone
from fleet.operator.scenarios.fleet_scenario import (
    parse_fleet_scenario,
    resolve_fleet_scenario,
    split_targets,
    wire_zone,
)
from fleet.operator.scenarios.scenario import ScenarioError, _pairs
from planner_core import Zone

BASE = {"origin": [11.0, 48.0], "uavs": [{"id": "a", "start": [0, 0]}],
        "targets": [[100, 0]]}


def parse(**over: object) -> object:
    data = json.loads(json.dumps({**BASE, **over}), object_pairs_hook=_pairs)
    return parse_fleet_scenario(data)


def test_bundled_city_parses_and_every_target_is_assigned_once() -> None:
    sc = resolve_fleet_scenario("city")
    assert len(sc.uavs) == 5 and len(sc.targets) == 15
    got = split_targets(sc)
    ids = [t.id for run in got.values() for t in run]
    assert sorted(ids) == sorted(t.id for t in sc.targets)
    sizes = sorted(len(run) for run in got.values())
    assert sizes[-1] - sizes[0] <= 1
    assert [e.at_s for e in sc.events] == sorted(e.at_s for e in sc.events)
    assert any(e.remove for e in sc.events) and sum(e.add is not None for e in sc.events) >= 3


@pytest.mark.parametrize(("over", "field"), [
    ({"origin": [200, 48]}, "fleet_scenario.origin"),
    ({"uavs": []}, "fleet_scenario.uavs"),
    ({"uavs": [{"id": "a", "start": [0, 0]}, {"id": "a", "start": [1, 1]}]},
     "fleet_scenario.uavs[1].id"),
    ({"targets": [{"xy": [1, 1], "hover_s": -1}]}, "fleet_scenario.targets[0].hover_s"),
    ({"events": [{"at_s": 5}]}, "fleet_scenario.events[0]"),
    ({"events": [{"at_s": 5, "remove": "nope"}]}, "fleet_scenario.events[0].remove"),
    ({"events": [{"at_s": -1, "remove": "nope"}]}, "fleet_scenario.events[0].at_s"),
    ({"speed_m_s": 0}, "fleet_scenario.speed_m_s"),
    ({"typo": 1}, "fleet_scenario.typo"),
    ({"zones": [{"rect": [5, 0, 1, 1]}]}, "fleet_scenario.zones[0].rect"),
])
def test_bad_fleet_scenarios_name_the_field(over: dict[str, object], field: str) -> None:
    with pytest.raises(ScenarioError) as info:
        parse(**over)
    assert info.value.field == field


def test_split_gives_runs_to_the_nearest_start() -> None:
    sc = parse(uavs=[{"id": "west", "start": [-1000, 0]}, {"id": "east", "start": [1000, 0]}],
               targets=[[-900, 10], [-950, -10], [900, 10], [950, -10]])
    got = split_targets(sc)  # type: ignore[arg-type]
    assert {t.xy[0] < 0 for t in got["west"]} == {True}
    assert {t.xy[0] > 0 for t in got["east"]} == {True}


@pytest.mark.parametrize("zone", [
    Zone.rect("r", 10, 20, 60, 90, ceiling_m=40),
    Zone.polygon("p", [(0, 0), (100, 0), (100, 100), (50, 40), (0, 100)]),
    Zone.disc("c", (300, -200), 35.0),
])
def test_wire_zone_round_trips_to_the_same_planner_zone(zone: Zone) -> None:
    sc = parse()
    frame = sc.frame  # type: ignore[attr-defined]
    back = planner_zone(wire_zone(zone, frame), frame)
    assert back.id == zone.id
    # the same outline within a millimetre (projection round trip), the band kept
    assert shapely.hausdorff_distance(back.shape, zone.shape) < 1e-3
    assert back.ceiling_m == (zone.ceiling_m if math.isfinite(zone.ceiling_m) else 10_000.0)


def test_separation_minima_from_the_scenario_with_defaults_and_clear_errors() -> None:
    sc = parse()
    assert (sc.separation.horizontal_m, sc.separation.vertical_m,  # type: ignore[attr-defined]
            sc.separation.time_s) == (30.0, 15.0, 5.0)  # type: ignore[attr-defined]
    sc = parse(separation={"horizontal_m": 50, "time_s": 10})
    assert sc.separation.horizontal_m == 50.0  # type: ignore[attr-defined]
    assert sc.separation.vertical_m == 15.0 and sc.separation.time_s == 10.0  # type: ignore[attr-defined]
    with pytest.raises(ScenarioError, match=r"separation\.vertical_m"):
        parse(separation={"vertical_m": -1})
    with pytest.raises(ScenarioError, match="separation"):
        parse(separation={"lateral_m": 10})  # an unknown key


def test_pads_closer_than_the_horizontal_minimum_are_refused_and_spread_pads_parse() -> None:
    close = [{"id": "a", "start": [0, 0]}, {"id": "b", "start": [20, 0]}]
    with pytest.raises(ScenarioError) as info:
        parse(uavs=close)
    assert info.value.field == "fleet_scenario.uavs" and "20.0 m apart" in str(info.value)
    # a final beside another UAV's pad counts too
    with pytest.raises(ScenarioError, match="a's final and b's start"):
        parse(uavs=[{"id": "a", "start": [0, 0], "final": [90, 0]}, {"id": "b", "start": [100, 0]}])
    # valid twins: 30 m is the default minimum itself; a lower minimum admits 20 m pads
    assert len(parse(uavs=[close[0], {"id": "b", "start": [30, 0]}]).uavs) == 2  # type: ignore[attr-defined]
    low = parse(uavs=close, separation={"horizontal_m": 15})
    assert [u.start for u in low.uavs] == [(0.0, 0.0), (20.0, 0.0)]  # type: ignore[attr-defined]
    # the same UAV's start and final may be close (it takes off and lands there)
    assert parse(uavs=[{"id": "a", "start": [0, 0], "final": [5, 0]}]).uavs  # type: ignore[attr-defined]


@pytest.mark.parametrize("n", [1, 5, 6, 23, 100])
def test_added_uavs_get_pads_at_least_the_spacing_apart(n: int) -> None:
    from fleet.operator.launch.launcher import _uav_list
    from fleet.operator.scenarios.fleet_scenario import pad_spacing_m

    sc = resolve_fleet_scenario("city")
    uavs = _uav_list(sc, n)
    assert [u.id for u in uavs] == [f"uav{i}" for i in range(1, n + 1)]
    assert uavs[:min(n, 5)] == list(sc.uavs[:n])
    spacing = pad_spacing_m(sc.separation)
    assert spacing > sc.separation.horizontal_m
    pads = [u.start for u in uavs]
    closest = min((math.dist(p, q) for i, p in enumerate(pads) for q in pads[i + 1:]),
                  default=math.inf)
    assert closest >= sc.separation.horizontal_m
    if n > 5:  # the added ones keep the grid spacing between themselves and to the scenario's
        assert min(math.dist(pads[i], pads[j]) for i in range(n) for j in range(max(i + 1, 5), n)
                   ) >= spacing - 1e-9
