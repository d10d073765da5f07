"""``fleet zones`` as its user runs it: real processes against a real map service."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from fleet.contract.messages import EditReply, MapChange, MapSnapshot, MapStatus
from fleet.services.map_client import MapClient
from tests.conftest import (
    FRAME,
    MapServiceRunner,
    Processes,
    Router,
    fleet_argv,
    free_port,
    wait_until,
)

FILES = Path(__file__).parent / "zone_files"


def zones(router: Router, fleet: str, *args: str) -> subprocess.CompletedProcess[str]:
    argv = fleet_argv("zones", args[0], *router.bus_flags(fleet), *args[1:])
    return subprocess.run(argv, capture_output=True, text=True, timeout=60)


def _circle_flag(east_m: float, north_m: float, radius_m: float) -> str:
    lon, lat = FRAME.to_wgs84(east_m, north_m)
    return f"{lon},{lat},{radius_m}"


def test_add_list_remove_with_exit_codes(router: Router, map_service: MapServiceRunner,
                                         map_client: MapClient) -> None:
    fleet = map_client.fleet
    added = zones(router, fleet, "add", "--json", "--id", "a", "--circle",
                  _circle_flag(0, 0, 150), "--upper", "120")
    assert added.returncode == 0, added.stderr
    assert EditReply.model_validate_json(added.stdout).revision == 1
    ring = " ".join(",".join(map(str, FRAME.to_wgs84(e, n)))
                    for e, n in [(500, 0), (700, 0), (700, 200)])
    human = zones(router, fleet, "add", "--id", "tri", "--polygon", ring, "--start",
                  "2026-01-01T00:00:00Z")
    assert human.returncode == 0 and "accepted, revision 2" in human.stdout
    duplicate = zones(router, fleet, "add", "--id", "a", "--circle", _circle_flag(0, 0, 10))
    assert duplicate.returncode == 1 and "duplicate_id" in duplicate.stderr
    bad = zones(router, fleet, "add", "--id", "b", "--circle", _circle_flag(0, 0, 0))
    assert bad.returncode == 1 and "bad_radius" in bad.stderr
    assert "still 2" in bad.stderr
    listed = zones(router, fleet, "list", "--json")
    snapshot = MapSnapshot.model_validate_json(listed.stdout)
    assert [z.id for z in snapshot.zones] == ["a", "tri"] and snapshot.revision == 2
    assert "a" in zones(router, fleet, "list").stdout
    removed = zones(router, fleet, "remove", "ghost")
    assert removed.returncode == 1 and "unknown_id" in removed.stderr
    assert zones(router, fleet, "remove", "a", "tri").returncode == 0
    status = MapStatus.model_validate_json(zones(router, fleet, "status", "--json").stdout)
    assert (status.revision, status.zone_count) == (3, 0)


def test_import_geojson_and_ed269(router: Router, map_service: MapServiceRunner,
                                  map_client: MapClient) -> None:
    fleet = map_client.fleet
    first = zones(router, fleet, "import", "--json", str(FILES / "sample.geojson"))
    assert first.returncode == 0, first.stderr
    assert EditReply.model_validate_json(first.stdout).revision == 1  # one atomic batch
    ed269 = zones(router, fleet, "import", str(FILES / "sample_ed269.json"))
    assert ed269.returncode == 0, ed269.stderr
    assert "schedule" not in ed269.stderr  # schedules are kept now, not warned about
    again = zones(router, fleet, "import", str(FILES / "sample.geojson"))
    assert again.returncode == 1 and "duplicate_id" in again.stderr
    replaced = zones(router, fleet, "import", "--replace-existing", str(FILES / "sample.geojson"))
    assert replaced.returncode == 0
    assert len(map_client.snapshot().zones) == 7
    assert map_client.snapshot().revision == 3


def test_bad_usage_and_bad_files_exit_2(router: Router, map_service: MapServiceRunner,
                                        map_client: MapClient, tmp_path: Path) -> None:
    fleet = map_client.fleet
    assert zones(router, fleet, "add", "--id", "x").returncode == 2  # no shape
    assert zones(router, fleet, "add", "--id", "x", "--circle", "1,2").returncode == 2
    broken = tmp_path / "broken.json"
    broken.write_text("{ not json")
    result = zones(router, fleet, "import", str(broken))
    assert result.returncode == 2 and "not JSON" in result.stderr
    assert zones(router, fleet, "import", str(tmp_path / "missing.json")).returncode == 2
    assert map_client.snapshot().revision == 0


def test_unreachable_service_or_router_exits_3(router: Router) -> None:
    no_service = zones(router, "nobody-home", "list", "--timeout-s", "0.5")
    assert no_service.returncode == 3 and "no map service" in no_service.stderr
    argv = fleet_argv("zones", "list", "--connect", f"tcp/127.0.0.1:{free_port()}")
    no_router = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert no_router.returncode == 3 and "cannot open" in no_router.stderr


@pytest.mark.timeout(60)
def test_watch_prints_changes_with_revisions(router: Router, map_service: MapServiceRunner,
                                             map_client: MapClient,
                                             processes: Processes) -> None:
    fleet = map_client.fleet
    from tests.conftest import circle_zone

    assert map_client.add(circle_zone("before")).accepted
    watch = processes.start(fleet_argv("zones", "watch", *router.bus_flags(fleet), "--json",
                                       "--max-changes", "3", "--duration-s", "30"))
    assert watch.stdout is not None
    first = json.loads(watch.stdout.readline())  # the initial snapshot
    assert first == {"kind": "resync", "revision": 1, "zone_count": 1}
    assert map_client.add(circle_zone("w1", 300)).accepted
    assert map_client.remove("before").accepted
    assert map_client.add(circle_zone("w2", 600)).accepted
    lines = [watch.stdout.readline() for _ in range(3)]
    changes = [MapChange.model_validate_json(line) for line in lines]
    assert [c.revision for c in changes] == [2, 3, 4]
    assert changes[1].removed == ["before"]
    wait_until(lambda: watch.poll() is not None, 10, "watch to exit")
    assert watch.returncode == 0


def test_retry_rides_over_a_map_service_restart(router: Router, map_service: MapServiceRunner,
                                                map_client: MapClient,
                                                processes: Processes) -> None:
    map_service.kill9()
    adding = processes.start(fleet_argv(
        "zones", "add", *router.bus_flags(map_client.fleet), "--json", "--retry-s", "60",
        "--timeout-s", "1", "--id", "patient", "--circle", _circle_flag(0, 0, 50)))
    map_service.start(map_client)
    wait_until(lambda: adding.poll() is not None, 30, "the add to go through")
    assert adding.returncode == 0 and adding.stdout is not None
    assert EditReply.model_validate_json(adding.stdout.read()).revision == 1
    assert [z.id for z in map_client.snapshot().zones] == ["patient"]


def test_the_fleet_entry_point_lists_the_bus_commands() -> None:
    import sys

    result = subprocess.run([sys.executable, "-m", "fleet.cli.main", "--help"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    for command in ("router", "map-service", "zones"):
        assert command in result.stdout
