"""The coordinator end to end: the ``fleet up`` launcher (router, map service, coordinator,
planners, sim vehicles — all real processes), one vehicle killed mid-mission and not restarted:
it was flying, so it is unreachable until silent past its bound, then lost; its remaining
targets are flown by the others, and every target is visited exactly once.

The launcher runs in the test's process (:class:`FleetRun`, what ``fleet up`` runs; its flags
are tested in test_fleet_up.py) so that the coordinator gets a short ``--unreachable-max-s``:
the bound itself is the coordinator's (tests/test_coordinator_unreachable.py), this test is
about what follows it, and the default (120 s) would be waited out for nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
from collections import Counter
from pathlib import Path
from typing import Any

from fleet.operator.commands.up_cmd import exit_code
from fleet.operator.launch.launcher import FleetRun
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario
from fleet.services.map_client import MapClient
from tests.conftest import (
    FRAME,
    MapServiceRunner,
    Processes,
    Router,
    fleet_argv,
    square_zone,
)
from tests.test_fleet_up import pids

UAVS = [f"uav{k}" for k in range(1, 6)]
#: the coordinator's bound for a silent flying UAV of unknown endurance (default 120 s);
#: above its --lost-after-s (5 s) and the Zenoh session lease (10 s): a UAV that is alive
#: never goes silent for this long
UNREACHABLE_MAX_S = 15.0


def jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line)["msg"])
        except (ValueError, KeyError):
            continue  # a line being written
    return out


def reached(run_dir: Path) -> list[tuple[str, str]]:
    return [(m["uav_id"], m["target_id"]) for m in jsonl(run_dir / "progress.jsonl")
            if m["event"] == "target_reached"]


def latest_missions(run_dir: Path) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for m in jsonl(run_dir / "missions.jsonl"):
        out[m["uav_id"]] = [t["id"] for t in m["targets"]]
    return out


def test_a_lost_uav_s_targets_are_flown_by_the_others_each_once(tmp_path: Path) -> None:
    run = FleetRun(resolve_fleet_scenario("city"), tmp_path, n_uavs=len(UAVS), time_scale=10,
                   no_restart=tuple(f"vehicle-{u}" for u in UAVS),
                   coordinator_args=("--unreachable-max-s", str(UNREACHABLE_MAX_S)))
    victim: list[str] = []
    left: list[str] = []

    def one_under_way() -> str | None:
        missions = latest_missions(tmp_path)
        done = Counter(u for u, _ in reached(tmp_path))
        for u, targets in sorted(missions.items(), key=lambda kv: -len(kv[1])):
            if done[u] >= 1 and len(targets) - done[u] >= 2:
                return u
        return None

    def kill_one_under_way(_: FleetRun) -> None:
        """On the launcher's tick: once a UAV has a target done and two more to go, SIGKILL
        its vehicle (no restart) and note the targets it had left."""
        uav = None if victim else one_under_way()
        if uav is None:
            return
        os.kill(pids(tmp_path)[f"vehicle-{uav}"], signal.SIGKILL)
        victim.append(uav)
        visited = {t for u, t in reached(tmp_path) if u == uav}
        left.extend(t for t in latest_missions(tmp_path)[uav] if t not in visited)

    # flying when its vehicle died: unreachable first, lost once silent past the coordinator's
    # --unreachable-max-s (no endurance in the scenario), then re-shared
    summary = run.run(threading.Event(), 240, kill_one_under_way)
    code = exit_code(summary, run.stopped_by)
    assert victim, "no UAV had a target done and two more to go"
    uav = victim[0]
    assert summary["lost"] == [uav], summary
    assert summary["missions_completed"] == 4, summary
    assert summary["unassigned"] == {}
    events = reached(tmp_path)
    counts = Counter(t for _, t in events)
    all_targets = {t.id for t in resolve_fleet_scenario("city").targets}
    assert set(counts) == all_targets, (sorted(all_targets - set(counts)), events)
    assert max(counts.values()) == 1, counts  # each visited exactly once
    flown_by = {t: u for u, t in events}
    assert left and all(flown_by[t] != uav for t in left), (left, flown_by)
    assert summary["targets_visited"] == summary["targets_assigned"] == len(all_targets)
    # The re-share was published: an allocation whose cause is the loss, the victim empty.
    shares = jsonl(tmp_path / "allocation.jsonl")
    lost_share = [s for s in shares if f"{uav} lost" in s["cause"]]
    assert lost_share, [s["cause"] for s in shares]
    mine = next(u for u in lost_share[0]["uavs"] if u["uav_id"] == uav)
    assert mine["state"] == "lost" and mine["targets"] == []
    assert summary["incursions"] == 0 and code == 1  # a lost UAV: the run is not a success


def test_mission_cli_submits_and_reports_unreachable_and_out_of_range(
        router: Router, fleet_name: str, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, tmp_path: Path) -> None:
    assert map_client.add(square_zone("Z", 300.0, 300.0, 100.0)).accepted
    coord = processes.start(fleet_argv("coordinator", "--search", "greedy",
                                       *router.bus_flags(fleet_name)), tmp_path / "coord.log")
    assert coord.stdout is not None
    assert b"ready" in coord.stdout.readline()

    def ll(e: float, n: float) -> list[float]:
        return list(FRAME.to_wgs84(e, n))

    mission = {"uavs": [{"id": "a", "start": ll(0, 0), "range_m": 3000},
                        {"id": "b", "start": ll(50, 0), "range_m": 3000}],
               "targets": [{"id": "in-zone", "position": ll(300, 300)},
                           {"id": "far", "position": ll(5000, 0)},
                           {"id": "T1", "position": ll(200, 500)},
                           {"id": "T2", "position": ll(-200, 400)}]}
    path = tmp_path / "m1.json"
    path.write_text(json.dumps(mission))
    bus = router.bus_flags(fleet_name)
    bad = tmp_path / "bad.json"
    bad.write_text('{"uavs": []}')
    assert subprocess.run(fleet_argv("mission", "submit", str(bad), *bus),
                          capture_output=True).returncode == 2
    done = subprocess.run(fleet_argv("mission", "submit", str(path), "--json", *bus),
                          capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr.decode()
    assert json.loads(done.stdout)["accepted"]
    out = subprocess.run(fleet_argv("mission", "status", "--json", *bus), capture_output=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr.decode()
    status = json.loads(out.stdout)
    assert {t["id"]: t["reason"] for t in status["unassigned"]} == {
        "in-zone": "unreachable", "far": "out_of_range"}
    assigned = [t for u in status["uavs"] for t in u["targets"]]
    assert sorted(assigned) == ["T1", "T2"]
