"""Scenario files: the bundled ones parse, and every kind of bad input names its field."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from fleet.operator.scenarios.scenario import (
    ScenarioError,
    bundled_names,
    load_bundled,
    load_scenario,
    parse_scenario,
    parse_scenario_text,
    resolve_scenario,
)

BUNDLED = ("city", "fig7a", "fig7b", "fig7c", "maze")


def minimal(**extra: Any) -> dict[str, Any]:
    return {"start": [1, 1], "final": [9, 9], "targets": [[5, 5]], **extra}


def test_every_bundled_scenario_parses() -> None:
    assert set(BUNDLED) <= set(bundled_names())
    for name in bundled_names():
        sc = load_bundled(name)
        assert sc.name == name
        ids = [z.id for z in sc.zones + sc.new_zones]
        assert len(set(ids)) == len(ids)
        assert sc.problem().zones == sc.zones
        assert sc.problem(with_new_zones=True).zones == sc.zones + sc.new_zones


@pytest.mark.parametrize("name", ["fig7a", "fig7b", "fig7c"])
def test_paper_like_scenarios_have_the_paper_shape(name: str) -> None:
    sc = load_bundled(name)
    assert 4 <= len(sc.targets) <= 7
    assert 6 <= len(sc.zones) <= 10
    assert 2 <= len(sc.new_zones) <= 3
    assert sc.bounds is not None and (sc.bounds.xmax - sc.bounds.xmin) == 100
    assert sc.ordering == "paper"


def test_city_has_buildings_a_circle_and_about_ten_targets() -> None:
    sc = load_bundled("city")
    assert len(sc.zones) >= 24
    assert any(z.circle is not None for z in sc.zones)
    assert 8 <= len(sc.targets) <= 14
    assert sc.target_ids is not None and sc.target_label(0) == "T1"


def test_full_format_with_defaults() -> None:
    sc = parse_scenario(minimal(
        name="demo", bounds=[0, 0, 10, 10],
        targets=[[2, 2], {"id": "tower", "xy": [3, 7]}, {"xy": [8, 2]}],
        zones=[{"rect": [4, 4, 6, 6]},
               {"id": "P", "polygon": [[6, 0], [7, 0], [7, 1], [6, 0]], "floor_m": 0,
                "ceiling_m": 120},
               {"circle": {"center": [2, 8], "radius": 0.5}}],
        new_zones=[{"rect": [1, 4, 2, 5]}], margin=0.5, ordering="fixed", altitude_m=50))
    assert [z.id for z in sc.zones] == ["Z0", "P", "Z2"]
    assert [z.id for z in sc.new_zones] == ["N0"]
    assert sc.target_ids == ("T0", "tower", "T2")
    assert sc.zones[1].ceiling_m == 120 and sc.zones[1].floor_m == 0
    assert sc.zones[2].circle == ((2.0, 8.0), 0.5)
    assert math.isinf(sc.zones[0].ceiling_m)
    p = sc.problem()
    assert (p.ordering, p.margin_m, p.altitude_m) == ("fixed", 0.5, 50.0)
    assert sc.problem("best").ordering == "best"
    plain = parse_scenario(minimal(), default_name="x")
    assert plain.name == "x" and plain.target_ids is None and plain.target_label(0) == "T0"


def test_resolve_accepts_a_path_or_a_bundled_name(tmp_path: Path) -> None:
    assert resolve_scenario("fig7a").name == "fig7a"
    f = tmp_path / "mine.json"
    f.write_text(json.dumps(minimal()))
    assert resolve_scenario(str(f)).name == "mine"
    with pytest.raises(ScenarioError, match="not found"):
        resolve_scenario(str(tmp_path / "fig7a.json"))


#: (scenario JSON text, a fragment the one-line message must contain)
BAD: list[tuple[str, str]] = [
    ('{"final": [9, 9], "targets": []}', "scenario.start: missing required field"),
    (json.dumps(minimal(targets=None)), "scenario.targets: expected a list"),
    (json.dumps(minimal(start=[1, "a"])), "scenario.start[1]: expected a number"),
    (json.dumps(minimal(start=[1, 2, 3])), "scenario.start: expected [x, y]"),
    (json.dumps(minimal(start=[1, True])), "scenario.start[1]: expected a number, got a boolean"),
    ('{"start": [NaN, 1], "final": [9, 9], "targets": []}', "scenario.start[0]: must be a finite"),
    ('{"start": [1, 1], "final": [9, Infinity], "targets": []}', "scenario.final[1]: must be a"),
    (json.dumps(minimal(zones=[{"rect": [0, 0, 1, 1]}, {"rect": [2, 2, 3, 3]},
                               {"rect": [5, 0, 4, 1]}])),
     "scenario.zones[2].rect: xmin must be < xmax"),
    (json.dumps(minimal(zones=[{"rect": [0, 3, 1, 2]}])),
     "scenario.zones[0].rect: ymin must be < ymax"),
    (json.dumps(minimal(zones=[{"rect": [0, 0, 1]}])), "scenario.zones[0].rect: expected [xmin"),
    (json.dumps(minimal(zones=[{"polygon": [[0, 0], [2, 2], [2, 0], [0, 2]]}])),
     "scenario.zones[0].polygon: self-intersecting polygon"),
    (json.dumps(minimal(zones=[{"polygon": [[0, 0], [1, 1], [2, 2]]}])),
     "scenario.zones[0].polygon: polygon has no area"),
    (json.dumps(minimal(zones=[{"polygon": [[0, 0], [1, 1]]}])),
     "scenario.zones[0].polygon: a polygon needs at least 3"),
    (json.dumps(minimal(zones=[{"circle": {"center": [3, 3], "radius": 0}}])),
     "scenario.zones[0].circle.radius: must be > 0"),
    (json.dumps(minimal(zones=[{"circle": {"center": [3, 3], "radius": -2}}])),
     "scenario.zones[0].circle.radius: must be > 0"),
    (json.dumps(minimal(zones=[{"circle": {"centre": [3, 3], "radius": 1}}])),
     "scenario.zones[0].circle.centre: unknown key"),
    (json.dumps(minimal(zones=[{"rect": [0, 0, 1, 1], "circle": {"center": [3, 3],
                                                                  "radius": 1}}])),
     "scenario.zones[0]: needs exactly one of rect, polygon, circle"),
    (json.dumps(minimal(zones=[{"id": "A"}])), "scenario.zones[0]: needs exactly one of"),
    (json.dumps(minimal(zones=[{"rect": [0, 0, 1, 1], "floor_m": 50, "ceiling_m": 10}])),
     "scenario.zones[0].floor_m: floor 50 m is above ceiling 10 m"),
    (json.dumps(minimal(zones=[{"rect": [0, 0, 1, 1], "ceiling": 10}])),
     "scenario.zones[0].ceiling: unknown key"),
    (json.dumps(minimal(zones=[{"id": 3, "rect": [0, 0, 1, 1]}])),
     "scenario.zones[0].id: expected a string"),
    (json.dumps(minimal(zones=[{"id": "A", "rect": [0, 0, 1, 1]}],
                        new_zones=[{"id": "A", "rect": [2, 2, 3, 3]}])),
     "scenario.new_zones[0].id: zone id 'A' is already used by scenario.zones[0]"),
    (json.dumps(minimal(zones=[{"id": "N0", "rect": [0, 0, 1, 1]}],
                        new_zones=[{"rect": [2, 2, 3, 3]}])),
     "scenario.new_zones[0]: zone id 'N0' is already used"),
    (json.dumps(minimal(new_zones=[{"rect": [2, 2, 3, 3]}, "oops"])),
     "scenario.new_zones[1]: expected an object, got a string"),
    (json.dumps(minimal(zone=[])), "scenario.zone: unknown key"),
    ('{"start": [1, 1], "final": [9, 9], "targets": [], "start": [2, 2]}',
     "scenario.start: key given more than once"),
    (json.dumps(minimal(margin=-1)), "scenario.margin: must be >= 0"),
    (json.dumps(minimal(final=[1e300, 0])), "scenario.final[0]: must be within +-1e+09 m"),
    (json.dumps(minimal(zones=[{"rect": [0, 0, 1, 1e10]}])), "scenario.zones[0].rect[3]: must"),
    (json.dumps(minimal(margin="1")), "scenario.margin: expected a number, got a string"),
    (json.dumps(minimal(ordering="greedy")), "scenario.ordering: expected one of"),
    (json.dumps(minimal(altitude_m="high")), "scenario.altitude_m: expected a number"),
    (json.dumps(minimal(bounds=[0, 0, 5, 5])), "scenario.final: [9, 9] is outside the bounds"),
    (json.dumps(minimal(bounds=[0, 10, 10, 0])), "scenario.bounds: ymin must be < ymax"),
    (json.dumps(minimal(name="")), "scenario.name: must not be empty"),
    (json.dumps(minimal(targets=[{"id": "A", "xy": [1, 2]}, {"id": "A", "xy": [2, 2]}])),
     "scenario.targets[1].id: duplicate target id 'A'"),
    (json.dumps(minimal(targets=[{"xy": [1, 2], "name": "A"}])),
     "scenario.targets[0].name: unknown key"),
    (json.dumps(minimal(targets=[{"id": "A"}])), "scenario.targets[0].xy: missing required"),
    (json.dumps(minimal(targets=[7])), "scenario.targets[0]: expected [x, y] or"),
    ("[1, 2]", "scenario: expected an object, got a list"),
    ('{"start": [1, 1],', "not valid JSON"),
    ("", "not valid JSON"),
]


@pytest.mark.parametrize(("text", "fragment"), BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_scenarios_name_the_field(text: str, fragment: str) -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario_text(text)
    message = str(info.value)
    assert fragment in message
    assert "\n" not in message


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="scenario file not found"):
        load_scenario(tmp_path / "missing.json")
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)
    binary = tmp_path / "bin.json"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(binary)
    with pytest.raises(ScenarioError, match="no bundled scenario"):
        load_bundled("../pyproject")
