"""A fleet mission file submitted from the console's page, in a real Chromium: a real router,
map service, coordinator and ``fleet console`` (each its own process). The page's file goes
through ``fleet mission submit``'s own reading and submit path; what the coordinator then holds
is read back from it (``fleet.operator.commands.mission_cmd.status``)."""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from fleet.operator.commands.mission_cmd import status
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, fleet_argv
from tests.fleet_fixtures import wait_ready_line
from tests.test_console_support import browser_page, require_chromium, start_console


def test_a_mission_file_submitted_from_the_page_reaches_the_coordinator(
        router: Router, fleet_name: str, map_service: MapServiceRunner, processes: Processes,
        session: zenoh.Session, tmp_path: Path) -> None:
    require_chromium()
    bus = router.bus_flags(fleet_name)
    coordinator = processes.start(fleet_argv("coordinator", "--search", "greedy",
                                             "--solve-time-s", "0.3", *bus),
                                  tmp_path / "coordinator.log")
    wait_ready_line(coordinator, 30)
    url = start_console(processes, router, fleet_name, tmp_path / "console.log")
    home = list(FRAME.to_wgs84(0.0, 0.0))
    target = list(FRAME.to_wgs84(200.0, 100.0))
    files = {
        "broken.json": '{"uavs": [',
        "no-uavs.json": json.dumps({"targets": [{"id": "A", "position": target}]}),
        "far.json": json.dumps({"uavs": [{"id": "u1", "start": [100.0, 48.0]}]}),
        "survey.json": json.dumps({"uavs": [{"id": "u1", "start": home}],
                                   "targets": [{"id": "A", "position": target}]}),
    }
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    before = status(session, fleet_name)
    with browser_page(tmp_path / "chrome") as page:
        page.goto(url)
        page.wait_for_function("fleetConsole.hello && fleetConsole.stateSeq >= 1",
                               timeout=20_000)

        def submit(name: str, n: int) -> dict[str, object]:
            page.set_input_files("#mission-file", str(tmp_path / name))
            page.wait_for_function(f"fleetConsole.replies.length > {n}", timeout=20_000)
            reply: dict[str, object] = page.evaluate(f"fleetConsole.replies[{n}]")
            return reply

        # files that are not a valid mission: refused at the console, nothing sent
        broken = submit("broken.json", 0)
        assert not broken["accepted"] and broken["rejection"] == {
            "code": "malformed",
            "message": "broken.json: not valid JSON: Expecting value at line 1 column 11"}
        assert "broken.json" in page.inner_text("#reply")
        no_uavs = submit("no-uavs.json", 1)
        assert not no_uavs["accepted"]
        rejection = no_uavs["rejection"]
        assert isinstance(rejection, dict) and rejection["code"] == "malformed"
        assert rejection["message"].startswith("no-uavs.json: ") and "uavs" in rejection["message"]
        # a valid mission the coordinator refuses (outside the operating area): its reason
        far = submit("far.json", 2)
        assert not far["accepted"]
        rejection = far["rejection"]
        assert isinstance(rejection, dict) and rejection["code"] == "rejected"
        assert "uavs[0].start" in rejection["message"]
        assert "uavs[0].start" in page.inner_text("#reply")
        after_refusals = status(session, fleet_name)
        assert (after_refusals.mission_id, after_refusals.revision) == (
            before.mission_id, before.revision)
        # the valid twin: accepted, and the coordinator holds it
        good = submit("survey.json", 3)
        assert good["accepted"], good
        mission = good["mission"]
        assert isinstance(mission, dict) and mission["mission_id"] == "survey"
        held = status(session, fleet_name)
        assert held.mission_id == "survey" and held.revision == good["revision"]
        assert held.revision > before.revision
        assert held.targets_total == 1 and [u.uav_id for u in held.uavs] == ["u1"]
        assert f"mission survey accepted (allocation {held.revision})" in page.inner_text("#reply")
        # the allocation it published reaches the page
        page.wait_for_function("fleetConsole.state.uavs.u1 && "
                               "fleetConsole.state.uavs.u1.allocation !== null", timeout=10_000)
        assert page.console_errors == []
