"""Every message on the bus says what it is: ``application/json`` with its schema id (the
``$id`` of its published JSON Schema), on puts and on query replies, from real processes."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import jsonschema
import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import json_encoding
from fleet.services.map_client import MapClient
from tests.conftest import REPO, MapServiceRunner, Processes, Router, circle_zone, wait_until
from tests.fleet_fixtures import UavBus, mission, start_planner, vehicle_argv

SCHEMAS = REPO / "docs" / "schemas"


def check(payload: bytes, encoding: zenoh.Encoding) -> str:
    doc = json.loads(payload)
    kind = doc["kind"]
    assert str(encoding) == str(json_encoding(kind)), (kind, str(encoding))
    schema = json.loads((SCHEMAS / f"{kind}.schema.json").read_text())
    assert str(encoding).endswith(schema["$id"])  # the encoding names the published schema
    jsonschema.Draft202012Validator(schema).validate(doc)
    wire.parse_message(payload)
    return str(kind)


def test_every_put_and_reply_carries_its_json_schema_encoding(
        router: Router, fleet_name: str, map_service: MapServiceRunner, map_client: MapClient,
        processes: Processes, session: zenoh.Session, tmp_path: Path) -> None:
    seen: dict[str, int] = {}
    problems: list[str] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            kind = check(sample.payload.to_bytes(), sample.encoding)
        except (AssertionError, ValueError, jsonschema.ValidationError) as error:
            with lock:
                problems.append(f"{sample.key_expr}: {error}")
            return
        with lock:
            seen[kind] = seen.get(kind, 0) + 1

    prefix = keys.fleet_prefix(fleet_name)
    subs = [session.declare_subscriber(f"{prefix}/uav/*/{topic}", on_sample)
            for topic in ("path", "telemetry", "progress", "mission")]
    subs.append(session.declare_subscriber(keys.map_changes(fleet_name), on_sample))
    bus = UavBus(session, fleet_name, "e1")
    try:
        start_planner(processes, router, fleet_name, "e1", tmp_path / "planner.log")
        processes.start(vehicle_argv(router, fleet_name, "e1", "--time-scale", "5"),
                        tmp_path / "vehicle.log")
        bus.send_mission(mission(fleet_name, "e1", [(0, 0), (300, 0), (600, 0)]))
        wait_until(lambda: {"path", "telemetry", "mission"} <= set(seen), 60,
                   "a path, telemetry and the mission")
        assert map_client.add(circle_zone("enc", 300, 300, 20)).accepted
        wait_until(lambda: "map_change" in seen, 30, "the map change")
        for key in (keys.map_status(fleet_name), keys.map_snapshot(fleet_name),
                    keys.uav(fleet_name, "e1", "planner_status"),
                    keys.uav(fleet_name, "e1", "vehicle_status")):
            replies = list(session.get(key, timeout=5.0))
            oks = [r.ok for r in replies if r.ok is not None]
            assert oks, f"no reply on {key}"
            check(oks[0].payload.to_bytes(), oks[0].encoding)
    finally:
        bus.close()
        for sub in subs:
            sub.undeclare()
    assert not problems, problems[:5]
