"""Every message on the bus says what it is: ``application/json`` with its schema id (the
``$id`` of its published JSON Schema), on puts, on query requests and on query replies, from
real processes (planner, vehicle, map service, coordinator) and the operator's clients."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import jsonschema
import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import json_encoding
from fleet.operator.commands import mission_cmd
from fleet.services.map_client import MapClient
from tests.conftest import (
    REPO,
    MapServiceRunner,
    Processes,
    Router,
    circle_zone,
    fleet_argv,
    wait_until,
)
from tests.fleet_fixtures import UavBus, mission, start_planner, vehicle_argv, wait_ready_line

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
    subs += [session.declare_subscriber(key, on_sample)
             for key in (keys.map_changes(fleet_name), keys.map_heartbeat(fleet_name),
                         keys.intent_all(fleet_name))]
    bus = UavBus(session, fleet_name, "e1")
    try:
        start_planner(processes, router, fleet_name, "e1", tmp_path / "planner.log")
        processes.start(vehicle_argv(router, fleet_name, "e1", "--time-scale", "5"),
                        tmp_path / "vehicle.log")
        bus.send_mission(mission(fleet_name, "e1", [(0, 0), (300, 0), (600, 0)]))
        wait_until(lambda: {"path", "telemetry", "mission", "intent", "map_heartbeat"}
                   <= set(seen), 60, "a path, its intent, telemetry, the mission, heartbeats")
        assert map_client.add(circle_zone("enc", 300, 300, 20)).accepted
        wait_until(lambda: "map_change" in seen, 30, "the map change")
        # An edit sent as the client sends it: the request and the reply say what they are.
        request = wire.EditRequest(request_id="enc-2",
                                   ops=[wire.AddOp(zone=circle_zone("enc2", 0, 300, 20))])
        (reply,) = [r.ok for r in session.get(keys.map_edit(fleet_name), timeout=5.0,
                                              payload=wire.to_json_bytes(request),
                                              encoding=json_encoding("edit_request"))
                    if r.ok is not None]
        assert check(reply.payload.to_bytes(), reply.encoding) == "edit_reply"
        assert wire.EditReply.model_validate_json(reply.payload.to_bytes()).accepted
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
    assert {"path", "telemetry", "mission", "intent", "map_heartbeat",
            "map_change"} <= set(seen), seen


def test_edit_and_mission_requests_carry_their_encoding(
        session: zenoh.Session, fleet_name: str) -> None:
    """What the clients send: :class:`MapClient` edits and ``fleet mission submit``, received
    by this test's own queryables in place of the map service and the coordinator."""
    received: list[tuple[str, bytes, str]] = []
    replies = {keys.map_edit(fleet_name): wire.EditReply(request_id="x", accepted=True,
                                                           revision=1),
               keys.coordinator_submit(fleet_name): wire.FleetMissionReply(
                   mission_id="survey-1", accepted=True, revision=1, message="ok")}

    def answer(query: zenoh.Query) -> None:
        key = str(query.key_expr)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        received.append((key, payload, str(query.encoding)))
        query.reply(key, wire.to_json_bytes(replies[key]),
                    encoding=json_encoding(replies[key].kind))

    queryables = [session.declare_queryable(key, answer) for key in replies]
    try:
        client = MapClient(session, fleet_name, timeout_s=5.0)
        assert client.add(circle_zone("spy", 0, 0, 20)).accepted
        assert client.remove("spy").accepted
        example = json.loads((REPO / "tests/contract_examples/fleet_mission.json").read_text())
        fm = wire.FleetMission.model_validate({**example, "fleet": fleet_name})
        assert mission_cmd.submit(session, fm, timeout_s=5.0).accepted
    finally:
        for q in queryables:
            q.undeclare()
    got = [(key, check(payload, zenoh.Encoding(encoding))) for key, payload, encoding in received]
    edit, submit = keys.map_edit(fleet_name), keys.coordinator_submit(fleet_name)
    assert got == [(edit, "edit_request"), (edit, "edit_request"), (submit, "fleet_mission")]


def test_coordinator_replies_and_status_carry_their_encoding(
        router: Router, fleet_name: str, map_service: MapServiceRunner,
        processes: Processes, session: zenoh.Session, tmp_path: Path) -> None:
    """The real coordinator: its submit reply, its status reply and its allocation put."""
    puts: list[tuple[bytes, zenoh.Encoding]] = []
    sub = session.declare_subscriber(keys.coordinator_allocation(fleet_name),
                                     lambda s: puts.append((s.payload.to_bytes(), s.encoding)))
    try:
        proc = processes.start(fleet_argv("coordinator", "--state-db",
                                          str(tmp_path / "coordinator.db"), "--search", "greedy",
                                          "--solve-time-s", "0.5",
                                          *router.bus_flags(fleet_name)),
                               tmp_path / "coordinator.log")
        wait_ready_line(proc, 30)
        example = json.loads((REPO / "tests/contract_examples/fleet_mission.json").read_text())
        fm = wire.FleetMission.model_validate({**example, "fleet": fleet_name})
        (reply,) = [r.ok for r in session.get(keys.coordinator_submit(fleet_name), timeout=20.0,
                                              payload=wire.to_json_bytes(fm),
                                              encoding=json_encoding("fleet_mission"))
                    if r.ok is not None]
        assert check(reply.payload.to_bytes(), reply.encoding) == "fleet_mission_reply"
        assert wire.FleetMissionReply.model_validate_json(reply.payload.to_bytes()).accepted
        (status,) = [r.ok for r in session.get(keys.coordinator_status(fleet_name), timeout=20.0)
                     if r.ok is not None]
        assert check(status.payload.to_bytes(), status.encoding) == "coordinator_status"
        wait_until(lambda: bool(puts), 30, "an allocation put")
    finally:
        sub.undeclare()
    assert {check(payload, encoding) for payload, encoding in puts} == {"coordinator_status"}


def test_an_error_reply_is_plain_text_and_its_twin_a_message_is_json(
        session: zenoh.Session, fleet_name: str) -> None:
    """``bus.reply_error`` (the coordinator's and the map service's error replies) says
    ``text/plain``; a message reply on the same queryable says its JSON schema."""
    from fleet.contract.bus import ERROR_ENCODING, reply_error

    key = keys.coordinator_status(fleet_name)
    status = wire.CoordinatorStatus(fleet=fleet_name, revision=0,
                                    updated_at="2026-01-01T00:00:00Z")

    def answer(query: zenoh.Query) -> None:
        if query.parameters.get("fail") is not None:
            reply_error(query, "internal error: " + "x" * 5000)
        else:
            query.reply(key, wire.to_json_bytes(status),
                        encoding=json_encoding("coordinator_status"))

    queryable = session.declare_queryable(key, answer)
    try:
        (failed,) = list(session.get(f"{key}?fail=1", timeout=5.0))
        assert failed.err is not None and failed.ok is None
        assert str(failed.err.encoding) == str(ERROR_ENCODING) == "text/plain"
        assert failed.err.payload.to_string().startswith("internal error: x")
        assert len(failed.err.payload.to_bytes()) == 4096  # cut: an error is one short text
        (ok,) = [r.ok for r in session.get(key, timeout=5.0) if r.ok is not None]
        assert check(ok.payload.to_bytes(), ok.encoding) == "coordinator_status"
    finally:
        queryable.undeclare()
