"""``fleet up`` starts the console (its URL on stderr, ``--console-tiles`` its tile layer);
``fleet replay`` shows the recorded run, and its slider put with a mouse click in the middle of
the time the UAVs flew shows every UAV where the recordings say.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

from fleet.console.replay import read_journal
from fleet.contract import messages as wire
from fleet.services.zone_store import replay as replay_journal
from tests.conftest import REPO, Processes, fleet_argv
from tests.fleet_fixtures import read_until
from tests.test_console_support import (
    browser_page,
    read_console_url,
    require_chromium,
    tile_server,
)

URL_ON_STDERR = re.compile(rb"fleet console: (http://\S+)")


def read_stderr_url(proc: subprocess.Popen[bytes], timeout_s: float) -> str:
    assert proc.stderr is not None

    seen = [b""]

    def url(buf: bytes) -> str | None:
        seen[0] = buf
        match = URL_ON_STDERR.search(buf)
        return match.group(1).decode() if match else None

    found = read_until(proc, proc.stderr, timeout_s, url)
    if found is None:
        raise AssertionError(f"fleet up printed no console URL: {seen[0][-2000:]!r}")
    return found


def telemetry(run_dir: Path) -> list[wire.Telemetry]:
    out = []
    for line in (run_dir / "telemetry.jsonl").read_text().splitlines():
        if line.strip():
            out.append(wire.Telemetry.model_validate(json.loads(line)["msg"]))
    return out


def where_at(samples: list[wire.Telemetry], uav: str, t: float) -> list[float]:
    """The newest recorded position of ``uav`` at time ``t`` (the last sample of the newest
    time not after ``t``)."""
    mine = [s for s in samples if s.uav_id == uav and s.time.timestamp() <= t]
    newest = max(s.time.timestamp() for s in mine)
    return list([s for s in mine if s.time.timestamp() == newest][-1].position)


def test_fleet_up_serves_the_console_and_replay_shows_the_recording(
        tmp_path: Path, processes: Processes) -> None:
    require_chromium()
    run_dir = tmp_path / "run"
    with tile_server() as (tiles_url, tiles_asked):
        up = subprocess.Popen(
            [sys.executable, "-m", "fleet.cli.main", "up", "--scenario", "city", "--uavs", "3",
             "--time-scale", "20", "--timeout-s", "25", "--no-live", "--run-dir", str(run_dir),
             "--console-tiles", tiles_url],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
        try:
            live_url = read_stderr_url(up, 60)
            with browser_page(tmp_path / "chrome-live") as page:
                page.goto(live_url)
                page.wait_for_function("Object.values(fleetConsole.state.uavs)"
                                       ".filter((u) => u.path && u.telemetry).length === 3",
                                       timeout=60_000)
                page.wait_for_function("fleetConsole.state.zones.zones.length > 0",
                                       timeout=10_000)
                page.evaluate("fleetConsole.fitFleet()")
                # the tile URL given to `fleet up` is the page's tile layer, fetched from there
                assert page.evaluate("fleetConsole.hello.tiles") == tiles_url
                page.wait_for_function("document.querySelectorAll('img.leaflet-tile-loaded')"
                                       ".length > 0", timeout=10_000)
                sources = page.evaluate("Array.from(document.querySelectorAll("
                                        "'img.leaflet-tile'), (i) => i.src)")
                assert sources and all(src.startswith(tiles_url.split("{z}")[0])
                                       for src in sources)
                assert tiles_asked and all(p.startswith("/tiles/") for p in tiles_asked)
                page.wait_for_timeout(300)
                (REPO / "out").mkdir(exist_ok=True)
                page.screenshot(path=str(REPO / "out" / "console-city.png"))
                assert page.console_errors == []
            up.communicate(timeout=120)
        finally:
            if up.poll() is None:
                up.kill()
                up.communicate(timeout=10)
    assert (run_dir / "summary.json").exists()
    assert (run_dir / "logs" / "console.log").exists()  # a supervised child with its own log

    # a directory that is not a run: a clear error, exit 2 (the run directory is the twin)
    bad = subprocess.run(fleet_argv("replay", str(tmp_path / "nothing"), "--port", "0"),
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert bad.returncode == 2 and bad.stderr.startswith("error: ") and "map.db" in bad.stderr

    replay = processes.start(fleet_argv("replay", str(run_dir), "--port", "0"),
                             tmp_path / "replay.log")
    url = read_console_url(replay, 30)
    samples = telemetry(run_dir)
    uavs = sorted({s.uav_id for s in samples})
    assert len(uavs) == 3
    with browser_page(tmp_path / "chrome-replay") as page:
        page.goto(url)
        page.wait_for_function("fleetConsole.stateSeq >= 1 && fleetConsole.hello", timeout=20_000)
        span: dict[str, float] = page.evaluate("fleetConsole.hello.replay")
        seq = page.evaluate("fleetConsole.stateSeq")
        # the middle of the time every UAV was flying (on a loaded machine the agents start
        # late, and the middle of the whole recording can come before any telemetry)
        flying_from = max(min(s.time.timestamp() for s in samples if s.uav_id == u) for u in uavs)
        flying_to = min(max(s.time.timestamp() for s in samples if s.uav_id == u) for u in uavs)
        middle = (flying_from + flying_to) / 2
        fraction = (middle - span["start"]) / (span["end"] - span["start"])
        box = page.locator("#slider").bounding_box()
        assert box is not None
        page.mouse.click(box["x"] + box["width"] * fraction, box["y"] + box["height"] / 2)
        page.wait_for_function(f"fleetConsole.stateSeq > {seq}", timeout=10_000)
        t: float = page.evaluate("fleetConsole.replayT")
        assert abs(t - middle) < 0.05 * (span["end"] - span["start"])
        shown: dict[str, Any] = page.evaluate(
            "Object.fromEntries(Object.entries(fleetConsole.markers)"
            ".map(([k, m]) => [k, [m.getLatLng().lng, m.getLatLng().lat]]))")
        assert sorted(shown) == uavs
        for uav in uavs:
            assert shown[uav] == where_at(samples, uav, t), uav
        first = {u: list(next(s for s in samples if s.uav_id == u).position) for u in uavs}
        assert any(shown[u] != first[u] for u in uavs), "the middle of the run is its start"
        # the zones shown are the journal's at that moment
        _, changes = read_journal(run_dir / "map.db")
        expected = replay_journal(c for c in changes if c.committed_at.timestamp() <= t)
        page_zones = page.evaluate("fleetConsole.state.zones")
        assert page_zones["revision"] == expected.revision
        assert sorted(z["id"] for z in page_zones["zones"]) == sorted(expected.zones)
        assert page.console_errors == []
