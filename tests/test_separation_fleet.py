"""Separation end to end: ``fleet up`` with two UAVs whose legs cross at the same time.

Real router, map service, planner agents and simulated vehicles. The planners publish 4-D
intents; the lower-priority one resolves; the flown tracks (exact track logs) keep the minima
(exact closest approach); the higher-priority UAV's path is never changed for the other."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleet.contract import messages as wire
from fleet.operator.launch.separation_report import read_track_log
from planner_core.separation import closest_approach
from tests.test_fleet_up import finish, launch_scenario

CROSSING = {
    "name": "crossing",
    "origin": [11.5755, 48.1374],
    "altitude_m": 60, "speed_m_s": 12, "hover_s": 0,
    "uavs": [{"id": "uav1", "start": [-600, 0], "final": [600, 0]},
             {"id": "uav2", "start": [0, -600], "final": [0, 600]}],
    "targets": [{"id": "T1", "xy": [-500, 0]}, {"id": "T2", "xy": [0, -500]}],
}
#: head-on, each to the other's side (lateral offset |x|/15 m where they meet): undeconflicted
#: they meet within 30 m unless their start times differ by over 60 simulated seconds
HEAD_ON = {
    **CROSSING, "name": "head-on",
    "uavs": [{"id": "uav1", "start": [-600, 0], "final": [600, 40]},
             {"id": "uav2", "start": [600, 0], "final": [-600, 40]}],
    "targets": [{"id": "T1", "xy": [-500, 3]}, {"id": "T2", "xy": [500, 3]}],
}


def _intents(run_dir: Path) -> list[wire.Intent]:
    return [wire.Intent.model_validate(json.loads(line)["msg"])
            for line in (run_dir / "intents.jsonl").read_text().splitlines() if line]


@pytest.mark.parametrize("layout", [CROSSING, HEAD_ON], ids=["crossing", "head-on"])
def test_crossing_pair_is_deconflicted_and_flies_apart(tmp_path: Path,
                                                       layout: dict[str, object]) -> None:
    scenario = tmp_path / "crossing.json"
    scenario.write_text(json.dumps(layout))
    run_dir = tmp_path / "run"
    code, summary = finish(launch_scenario(scenario, run_dir, "--time-scale", "10",
                                           "--no-coordinator"), 240)
    sep = summary["separation"]
    assert summary["missions_completed"] == 2, summary
    assert code == 0, summary
    assert sep["conflicts_found"] >= 1 and sep["conflict_pairs"] == ["uav1/uav2"], sep
    assert sep["unresolved"] == [] and sep["losses_of_separation"] == [], sep
    intents = _intents(run_dir)
    assert {i.uav_id for i in intents} == {"uav1", "uav2"}
    # the higher-priority UAV (same priority, smaller id) never changed its path for uav2
    assert all(i.resolution.method == "none" for i in intents if i.uav_id == "uav1")
    assert any(i.resolution.against == ["uav1"] and i.resolution.method != "unresolved"
               for i in intents if i.uav_id == "uav2")
    paths = [json.loads(line)["msg"] for line in (run_dir / "paths.jsonl").read_text()
             .splitlines() if line]
    assert all(p["holds"] == [] and p["altitude_m"] == 60 for p in paths if p["uav_id"] == "uav1")
    # the test's own check of the flown tracks: exact closest approach of the track logs
    a = read_track_log(run_dir / "vehicles" / "uav1.track.jsonl")
    b = read_track_log(run_dir / "vehicles" / "uav2.track.jsonl")
    assert a is not None and b is not None
    ap = closest_approach(a, b, 15.0)
    assert ap is not None
    assert ap.horizontal_m >= 30.0, ap  # never within 30 m while within 15 m vertically
    # intent conformance: each track vs its last intent, in the report. The sim flies the
    # path's geometry (off the path: rounding only); the intent follows the vehicle's
    # acceleration, climb and landing, so what is left off the schedule is the bus and start
    # latency (x10 time scale): well inside the 5 s buffer. (Constant-speed intents lagged by
    # 4-6 s here, 31-56 m off the 4-D position, 12-18 m vertically.)
    conf = sep["conformance"]
    assert sorted(conf) == ["uav1", "uav2"], conf
    for uav, c in conf.items():
        assert c is not None and c["flown_s"] > 0, (uav, c)
        assert c["horizontal_m"] < 1.0, (uav, c)
        assert c["time_s"] < 2.5 and c["vertical_m"] < 7.5, (uav, c)  # half the T and V minima
        assert c["at_time_m"] < 30.0, (uav, c)  # inside H at the same time
        assert c["path_revision"] == max(i.path_revision for i in intents if i.uav_id == uav)


def test_without_deconfliction_the_crossing_is_a_loss_of_separation_and_fails_the_run(
        tmp_path: Path) -> None:
    """The negative twin of the head-on case above: with the planners told to ignore each other
    the two UAVs meet on the line (whatever their start times), the report counts a loss of
    separation and the run fails (exit 1)."""
    scenario = tmp_path / "head-on.json"
    scenario.write_text(json.dumps(HEAD_ON))
    run_dir = tmp_path / "run"
    code, summary = finish(launch_scenario(scenario, run_dir, "--time-scale", "10",
                                           "--no-coordinator", "--no-deconfliction"), 240)
    sep = summary["separation"]
    assert summary["missions_completed"] == 2 and summary["incursions"] == 0, summary
    assert sep["intents"] == 0 and sep["conflicts_found"] == 0, sep  # nobody deconflicted
    assert sep["losses_of_separation"] == ["uav1/uav2"], sep
    assert sep["min_separation_flown"]["uav1/uav2"]["horizontal_m"] < 30.0, sep
    assert sep["conformance"] == {"uav1": None, "uav2": None}, sep  # no intent to conform to
    assert code == 1, summary
