"""The planner node's guard covers publishing too (deconfliction, the path and intent puts):
an exception there is logged and counted in the status, and the planner serves on."""

from __future__ import annotations

import threading
from typing import Any

import zenoh

from agents.planner.node import PlannerNode
from fleet.contract import keys
from fleet.contract import messages as wire
from tests.conftest import MapServiceRunner, wait_until
from tests.fleet_fixtures import mission

FAULT_MISSION = "seeded-publish-fault"


class _FaultyPublishPlanner(PlannerNode):
    """The real planner node with one seeded fault: publishing the path of the mission
    ``FAULT_MISSION`` raises, as a bug in deconfliction or a put would (all else is real)."""

    def _publish(self, path: wire.Path | None, publisher: Any) -> None:
        core = self.core
        if path is not None and core is not None and core.mission is not None \
                and core.mission.mission_id == FAULT_MISSION:
            raise RuntimeError("seeded fault: publishing the path failed")
        super()._publish(path, publisher)


def _status(session: zenoh.Session, fleet: str) -> wire.PlannerStatus:
    replies = list(session.get(keys.uav(fleet, "uav1", "planner_status"), timeout=10.0))
    ok = [r.ok for r in replies if r.ok is not None]
    assert ok, "no planner status"
    return wire.PlannerStatus.model_validate_json(ok[0].payload.to_bytes())


def test_a_failing_publish_is_counted_and_the_planner_publishes_the_valid_twin(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner) -> None:
    node = _FaultyPublishPlanner(session, fleet_name, "uav1", settle_s=0.0)
    paths: list[wire.Path] = []
    sub = session.declare_subscriber(
        keys.uav(fleet_name, "uav1", "path"),
        lambda s: paths.append(wire.Path.model_validate_json(s.payload.to_bytes())))
    stop, ready = threading.Event(), threading.Event()
    worker = threading.Thread(target=node.serve, args=(stop, ready.set), daemon=True)
    worker.start()
    try:
        assert ready.wait(30), "the planner did not start"
        key = keys.mission(fleet_name, "uav1")
        stops = [(-200.0, 0.0), (0.0, 100.0), (200.0, 0.0)]
        bad = mission(fleet_name, "uav1", stops, mission_id=FAULT_MISSION)
        session.put(key, wire.to_json_bytes(bad))
        wait_until(lambda: node.rejections.count == 1, 30, "the guard to count the failure")
        assert worker.is_alive(), "the planner ended"
        status = _status(session, fleet_name)
        assert status.rejected_inputs == 1
        assert "publishing its path" in status.last_rejection
        assert "seeded fault" in status.last_rejection
        assert node.published == 0 and paths == []
        # the valid twin: another mission is planned and its path published
        session.put(key, wire.to_json_bytes(mission(fleet_name, "uav1", stops, mission_id="ok")))
        wait_until(lambda: any(p.mission_id == "ok" for p in paths), 30, "the twin's path")
        assert worker.is_alive() and node.published >= 1 and node.rejections.count == 1
    finally:
        stop.set()
        worker.join(30)
        sub.undeclare()
    assert not worker.is_alive()
