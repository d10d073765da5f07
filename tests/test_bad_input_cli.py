"""Bad flags and files to the real command lines: one clean line, a meaningful exit code, no
traceback — each with a valid twin that is accepted."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.contract.errors import ExitCode
from fleet.services.map_client import MapClient
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, circle_zone, fleet_argv
from tests.fleet_fixtures import wait_ready_line

ENV = {**os.environ, "RUST_LOG": "error"}


def run(argv: list[str], timeout_s: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, env=ENV,
                          check=False)


def clean_failure(done: subprocess.CompletedProcess[str], code: int) -> str:
    assert done.returncode == code, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr and "https://" not in done.stderr, done.stderr
    return done.stderr


ENTRY_POINTS = {
    "map-service": fleet_argv("map-service", "--db", "x.db", "--origin", "11,48"),
    "coordinator": fleet_argv("coordinator"),
    "planner": [sys.executable, "-m", "agents.planner", "--uav", "u1"],
    "sim-vehicle": [sys.executable, "-m", "sim_agents.vehicle", "--uav", "u1"],
    "mavsdk-vehicle": [sys.executable, "-m", "agents.mavsdk_vehicle", "--uav", "u1"],
    "autopilot": [sys.executable, "-m", "sim_agents.autopilot", "--uav", "u1",
                  "--connect", "udpout://127.0.0.1:9"],
}


@pytest.mark.parametrize("name", list(ENTRY_POINTS))
def test_a_log_level_typo_is_a_usage_error_in_every_entry_point(name: str) -> None:
    stderr = clean_failure(run([*ENTRY_POINTS[name], "--log-level", "INFOO"]), ExitCode.USAGE)
    assert "--log-level" in stderr and "invalid choice" in stderr


def test_valid_log_levels_parse_in_every_entry_point() -> None:
    """The twin (in process, the same parsers): any case of a real level is accepted."""
    from agents.mavsdk_vehicle.__main__ import build_parser as mavsdk_parser
    from agents.planner.__main__ import build_parser as planner_parser
    from fleet.cli.main import build_parser as fleet_parser
    from sim_agents.autopilot.__main__ import build_parser as autopilot_parser
    from sim_agents.vehicle.__main__ import build_parser as vehicle_parser

    for level in ("debug", "Info", "WARNING"):
        assert planner_parser().parse_args(["--uav", "u", "--log-level", level]
                                           ).log_level == level.upper()
        assert vehicle_parser().parse_args(["--uav", "u", "--log-level", level]
                                           ).log_level == level.upper()
        assert mavsdk_parser().parse_args(["--uav", "u", "--log-level", level]
                                          ).log_level == level.upper()
        assert autopilot_parser().parse_args(["--uav", "u", "--connect", "udpout://h:1",
                                              "--log-level", level]).log_level == level.upper()
        for sub in (["coordinator"], ["map-service", "--db", "x", "--origin", "11,48"]):
            assert fleet_parser().parse_args([*sub, "--log-level", level]
                                             ).log_level == level.upper()


def test_zone_json_of_a_binary_file_is_one_clean_line(router: Router, map_service:
                                                      MapServiceRunner, map_client: MapClient,
                                                      tmp_path: Path) -> None:
    binary = tmp_path / "zone.bin"
    binary.write_bytes(bytes(range(256)) * 4)
    bus = router.bus_flags(map_service.fleet)
    stderr = clean_failure(run(fleet_argv("zones", "add", "--zone-json", str(binary), *bus)),
                           ExitCode.USAGE)
    assert "not a text file" in stderr and len(stderr.strip().splitlines()) == 1
    broken = tmp_path / "zone.json"
    broken.write_text(json.dumps({"id": "z", "geometry": {"type": "Circle"}}))
    stderr = clean_failure(run(fleet_argv("zones", "add", "--zone-json", str(broken), *bus)),
                           ExitCode.USAGE)
    assert "geometry" in stderr and len(stderr.strip().splitlines()) == 1
    assert map_client.snapshot().zones == []
    good = tmp_path / "good.json"
    good.write_text(circle_zone("from-file", 100.0, 100.0).model_dump_json())
    done = run(fleet_argv("zones", "add", "--zone-json", str(good), *bus))
    assert done.returncode == 0, done.stderr
    assert [z.id for z in map_client.snapshot().zones] == ["from-file"]


def test_an_unanswered_edit_says_it_may_have_been_applied_and_how_to_find_out(
        router: Router, map_service: MapServiceRunner, map_client: MapClient) -> None:
    lon, lat = FRAME.to_wgs84(0.0, 0.0)
    edit = ["zones", "add", "--id", "maybe", "--circle", f"{lon},{lat},50",
            "--request-id", "op-42"]
    nobody = router.bus_flags(f"{map_service.fleet}-nobody")  # no map service on this fleet
    stderr = clean_failure(run(fleet_argv(*edit, *nobody, "--timeout", "0.5")),
                           ExitCode.UNREACHABLE)
    assert "may or may not have been applied" in stderr
    assert "--request-id op-42" in stderr and "fleet zones status" in stderr
    # the twin: the same command against a running service is applied, and sent again with the
    # same request id it is answered, not applied twice
    bus = router.bus_flags(map_service.fleet)
    first = run(fleet_argv(*edit, *bus, "--json"))
    assert first.returncode == 0, first.stderr
    again = run(fleet_argv(*edit, *bus, "--json"))
    assert again.returncode == 0, again.stderr
    assert json.loads(first.stdout)["revision"] == json.loads(again.stdout)["revision"]
    assert [z.id for z in map_client.snapshot().zones] == ["maybe"]


def test_a_bad_mission_file_is_one_clean_line(router: Router, map_service: MapServiceRunner,
                                              processes: Processes, tmp_path: Path) -> None:
    bus = router.bus_flags(map_service.fleet)
    coordinator = processes.start(fleet_argv("coordinator", "--search", "greedy",
                                             "--solve-time-s", "0.3", *bus),
                                  tmp_path / "coordinator.log")
    wait_ready_line(coordinator, 30)
    home = list(FRAME.to_wgs84(0.0, 0.0))
    target = list(FRAME.to_wgs84(200.0, 100.0))
    cases = {
        "no-uavs.json": ({"targets": [{"id": "A", "position": target}]}, "uavs"),
        "bad-lat.json": ({"uavs": [{"id": "u1", "start": [home[0], "north"]}]},
                         "uavs.0.start.1"),
        "not-json.json": ("{\"uavs\": [", "not valid JSON"),
        "extra.json": ({"uavs": [{"id": "u1", "start": home}], "colour": "red"}, "colour"),
    }
    for name, (content, fragment) in cases.items():
        path = tmp_path / name
        path.write_text(content if isinstance(content, str) else json.dumps(content))
        stderr = clean_failure(run(fleet_argv("mission", "submit", str(path), *bus)),
                               ExitCode.USAGE)
        lines = stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("fleet mission submit: error: "), stderr
        assert fragment in lines[0], lines[0]
    far = tmp_path / "far.json"  # valid JSON and schema, but outside the operating area
    far.write_text(json.dumps({"uavs": [{"id": "u1", "start": [100.0, 48.0]}]}))
    done = run(fleet_argv("mission", "submit", str(far), *bus))
    assert done.returncode == ExitCode.FAILED and "uavs[0].start" in done.stdout, done.stdout
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"uavs": [{"id": "u1", "start": home}],
                                "targets": [{"id": "A", "position": target}]}))
    done = run(fleet_argv("mission", "submit", str(good), *bus))
    assert done.returncode == 0 and "accepted" in done.stdout, (done.stdout, done.stderr)
