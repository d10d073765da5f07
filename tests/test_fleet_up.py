"""``fleet up`` end to end: real router, map service, planner agents and simulated vehicles,
all real processes started by the real launcher."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import shapely
from shapely.geometry import LineString, Point

from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario
from tests.conftest import REPO, free_port, wait_until


def launch(run_dir: Path, *extra: str) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", "fleet.cli.main", "up", "--scenario", "city", "--uavs", "5",
            "--run-dir", str(run_dir), "--json", "--no-live",
            "--listen", f"tcp/127.0.0.1:{free_port()}", *extra]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO,
                            env=env)


def launch_scenario(scenario: Path, run_dir: Path, *extra: str) -> subprocess.Popen[bytes]:
    """``fleet up`` on a scenario file (same flags as :func:`launch`)."""
    argv = [sys.executable, "-m", "fleet.cli.main", "up", "--scenario", str(scenario),
            "--run-dir", str(run_dir), "--json", "--no-live",
            "--listen", f"tcp/127.0.0.1:{free_port()}", *extra]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO,
                            env=env)


def finish(proc: subprocess.Popen[bytes], timeout_s: float) -> tuple[int, dict[str, Any]]:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"fleet up did not finish: {err.decode()[-3000:]}") from None
    assert out, f"no summary; stderr: {err.decode()[-3000:]}"
    return proc.returncode, json.loads(out)


#: router, map service, coordinator, 5 planners, 5 vehicles (and the console if its page's
#: assets are installed; the agents are started in one batch, so count by name)
FLEET = {"router", "map-service", "coordinator",
         *(f"{role}-uav{i}" for role in ("planner", "vehicle") for i in range(1, 6))}


def pids(run_dir: Path) -> dict[str, int]:
    path = run_dir / "pids.json"
    return json.loads(path.read_text()) if path.exists() else {}


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    status = Path(f"/proc/{pid}/stat")
    return not (status.exists() and status.read_text().split(") ")[1].startswith("Z"))


def check_no_incursion(run_dir: Path) -> int:
    """The test's own replay: exact flown tracks against the zone timeline."""
    sc = resolve_fleet_scenario("city")
    shapes = {z.id: z.shape for z in sc.zones if z.applies_at(sc.altitude_m)}
    added = {e.add.id: e.add.shape for e in sc.events if e.add is not None}
    window: dict[str, list[float]] = {zid: [-math.inf, math.inf] for zid in shapes}
    for line in (run_dir / "events.jsonl").read_text().splitlines():
        ev = json.loads(line)
        assert not ev["error"], ev
        if ev["what"] == "add":
            shapes[ev["zone"]] = added[ev["zone"]]
            window[ev["zone"]] = [ev["t"], math.inf]
        else:
            window[ev["zone"]][1] = ev["t"]
    grace_s = 0.5  # to learn of a zone and brake, wall seconds at x20 (10 simulated seconds)
    checked = 0
    for track_file in sorted((run_dir / "vehicles").glob("*.track.jsonl")):
        pts = [json.loads(x) for x in track_file.read_text().splitlines() if x]
        for a, b in itertools.pairwise(pts):
            for zid, poly in shapes.items():
                t_on, t_off = window[zid]
                if not (t_on + grace_s <= a["t"] and b["t"] <= t_off):
                    continue
                if shapely.contains_properly(poly, Point(a["xy"])):
                    continue
                seg = LineString([a["xy"], b["xy"]]) if a["xy"] != b["xy"] else Point(a["xy"])
                assert not shapely.relate_pattern(seg, poly, "T********"), (
                    f"{track_file.name} enters {zid} at {b['xy']}")
                checked += 1
    return checked


def test_five_uavs_fly_the_city_with_zones_changing_and_enter_none(tmp_path: Path) -> None:
    code, summary = finish(launch(tmp_path, "--time-scale", "20"), 240)
    assert summary["missions_completed"] == 5, summary
    assert summary["targets_visited"] == summary["targets_assigned"] == 15
    assert summary["repairs"] >= 1
    assert summary["incursions"] == 0 and code == 0
    assert summary["separation"]["losses_of_separation"] == [], summary["separation"]
    assert check_no_incursion(tmp_path) > 1000  # the replay really looked at the tracks
    for name in ("map-service", "router", "planner-uav1", "vehicle-uav5"):
        assert (tmp_path / "logs" / f"{name}.log").exists()


def test_killed_planner_and_vehicle_are_restarted_and_missions_complete(tmp_path: Path) -> None:
    proc = launch(tmp_path, "--time-scale", "10")
    try:
        wait_until(lambda: {"planner-uav2", "vehicle-uav3"} <= set(pids(tmp_path)), 60,
                   "the fleet to start")

        def flying() -> bool:
            track = tmp_path / "vehicles" / "uav3.track.jsonl"
            # 40 samples of the event-driven loop (>= 5 per wall second): ~80 simulated s
            return track.exists() and len(track.read_bytes().splitlines()) > 40

        wait_until(flying, 60, "uav3 to be well on its way")
        before = pids(tmp_path)
        os.kill(before["planner-uav2"], signal.SIGKILL)
        os.kill(before["vehicle-uav3"], signal.SIGKILL)
        wait_until(lambda: pids(tmp_path).get("vehicle-uav3", before["vehicle-uav3"])
                   != before["vehicle-uav3"], 10,  # not listed while it is down
                   "the vehicle to be restarted")
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    code, summary = finish(proc, 240)
    assert summary["restarts"] == {"planner-uav2": 1, "vehicle-uav3": 1}, summary
    assert summary["missions_completed"] == 5, summary
    assert summary["targets_visited"] == 15
    assert summary["incursions"] == 0 and code == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_signal_writes_the_summary_and_leaves_no_process_behind(
        tmp_path: Path, sig: signal.Signals) -> None:
    proc = launch(tmp_path, "--time-scale", "5", "--plot", str(tmp_path / "fleet.png"))
    try:
        wait_until(lambda: set(pids(tmp_path)) >= FLEET, 60, "all 13 processes")
        time.sleep(1.0)  # let them all get going
        children = pids(tmp_path)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1  # stopped early: missions not complete
    for name, pid in children.items():
        assert not alive(pid), f"{name} (pid {pid}) survived the launcher"
    summary = json.loads(out)
    assert summary["stopped_by"] == sig.name, err.decode()[-2000:]
    assert json.loads((tmp_path / "summary.json").read_text())["stopped_by"] == sig.name
    assert (tmp_path / "fleet.png").stat().st_size > 10_000


def test_children_die_with_a_killed_launcher(tmp_path: Path) -> None:
    """SIGKILL cannot be caught: the children go because the kernel kills them
    (PR_SET_PDEATHSIG), not because the launcher stopped them."""
    proc = launch(tmp_path, "--time-scale", "5")
    try:
        wait_until(lambda: set(pids(tmp_path)) >= FLEET, 60, "all 13 processes")
        children = pids(tmp_path)
        assert all(alive(pid) for pid in children.values())  # the twin: they were running
        proc.kill()
        proc.communicate(timeout=30)
        wait_until(lambda: not any(alive(pid) for pid in children.values()), 10,
                   "every child to die with the launcher")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
