"""The secured bus, on a real router with mutual TLS and the generated ACL (issue 14).

Each forbidden operation is tried with the wrong role's credential and shown to have no effect;
its valid twin — the same operation by the rightful role — is shown to work in the same test.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from fleet.contract import keys
from fleet.contract.bus import BusError, BusSettings, open_session
from fleet.contract.messages import MapSnapshot, to_json_bytes
from fleet.security import credentials
from fleet.services.map_client import MapClient, MapServiceUnreachable
from tests.conftest import AREA_RADIUS_M, ORIGIN, Processes, circle_zone, fleet_argv, wait_until
from tests.security_fixtures import Inbox, SecureBus, keep_putting

FLEET = "sec"
#: How long a forbidden message is given to arrive after its valid twin did.
SETTLE_S = 0.5


@pytest.fixture
def bus(tmp_path: Path, processes: Processes) -> Iterator[SecureBus]:
    secured = SecureBus(tmp_path / "security", FLEET, processes).start()
    try:
        yield secured
    finally:
        secured.close()


def start_map_service(bus: SecureBus, tmp_path: Path) -> subprocess.Popen[bytes]:
    proc = bus.processes.start(fleet_argv(
        "map-service", "--db", str(tmp_path / "zones.db"), "--origin",
        f"{ORIGIN[0]},{ORIGIN[1]}", "--area-radius-m", str(AREA_RADIUS_M),
        *bus.flags("map-service")), tmp_path / "map-service.log")
    client = MapClient(bus.session("operator.alice"), FLEET, timeout_s=1.0)
    wait_until(lambda: proc.poll() is None and client.answers(), 30, "the map service")
    return proc


def test_unauthenticated_sessions_are_refused_and_a_credential_is_admitted(
        bus: SecureBus, tmp_path: Path) -> None:
    plain_tcp = BusSettings(connect=(f"tcp/127.0.0.1:{bus.port}",), fleet=FLEET)
    with pytest.raises(BusError):
        open_session(plain_tcp)
    # TLS that trusts the fleet CA but shows no client certificate: mutual TLS refuses it.
    no_cert = tmp_path / "no-cert.json5"
    no_cert.write_text(json.dumps({
        "mode": "client", "connect": {"endpoints": [bus.endpoint]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": {"root_ca_certificate": str(bus.directory / "ca.pem")}}}}))
    with pytest.raises(BusError):
        open_session(BusSettings(config_path=no_cert, fleet=FLEET))
    # A certificate with the right name from another CA.
    rogue = credentials.create(tmp_path / "rogue", FLEET, ["map-service"])
    rogue_config = credentials.write_client(rogue, "map-service", [bus.endpoint])
    with pytest.raises(BusError):
        open_session(BusSettings(config_path=rogue_config, fleet=FLEET))
    # Valid twin: the fleet's own credential opens a session that works end to end.
    inbox = Inbox()
    vehicle = bus.session("vehicle.u1")
    vehicle.declare_subscriber(keys.uav(FLEET, "u1", "path"), inbox)
    keep_putting(bus.session("planner.u1"), keys.uav(FLEET, "u1", "path"), b"p1", inbox)


def test_only_the_map_service_publishes_map_changes(bus: SecureBus) -> None:
    inbox = Inbox()
    bus.session("planner.u1").declare_subscriber(keys.map_changes(FLEET), inbox)
    forgers = {name: bus.session(name) for name in ("planner.u2", "operator.alice",
                                                     "coordinator", "vehicle.u2")}
    for name, forger in forgers.items():
        forger.put(keys.map_changes(FLEET), f"forged by {name}".encode())
    keep_putting(bus.session("map-service"), keys.map_changes(FLEET), b"genuine", inbox)
    for name, forger in forgers.items():
        forger.put(keys.map_changes(FLEET), f"forged by {name}".encode())
    time.sleep(SETTLE_S)
    assert inbox.payloads and set(inbox.payloads) == {b"genuine"}


def test_a_planner_cannot_edit_the_map_an_operator_can_and_is_recorded(
        bus: SecureBus, tmp_path: Path) -> None:
    start_map_service(bus, tmp_path)
    zone = circle_zone("z1")
    as_planner = MapClient(bus.session("planner.u1"), FLEET, timeout_s=1.0, operator="alice")
    with pytest.raises(MapServiceUnreachable):
        as_planner.add(zone)
    anonymous = MapClient(bus.session("planner.u2"), FLEET, timeout_s=1.0)
    with pytest.raises(MapServiceUnreachable):
        anonymous.add(zone)
    # alice may not speak as bob, nor anonymously
    alice_session = bus.session("operator.alice")
    with pytest.raises(MapServiceUnreachable):
        MapClient(alice_session, FLEET, timeout_s=1.0, operator="bob").add(zone)
    with pytest.raises(MapServiceUnreachable):
        MapClient(alice_session, FLEET, timeout_s=1.0).add(zone)
    assert MapClient(alice_session, FLEET).status().revision == 0  # nothing changed
    # Valid twins: each operator edits on their own key, through the real CLI.
    add = subprocess.run(fleet_argv("zones", "add", "--id", "z1", "--circle",
                                    f"{ORIGIN[0]},{ORIGIN[1]},100", "--json",
                                    *bus.flags("operator.alice")),
                         capture_output=True, timeout=60)
    assert add.returncode == 0, add.stderr.decode()
    assert json.loads(add.stdout)["revision"] == 1
    assert MapClient(bus.session("operator.bob"), FLEET, operator="bob").remove("z1").accepted
    history = subprocess.run(fleet_argv("zones", "history", "--db", str(tmp_path / "zones.db"),
                                        "--json"), capture_output=True, timeout=60)
    assert history.returncode == 0, history.stderr.decode()
    rows = [json.loads(line) for line in history.stdout.decode().splitlines()]
    assert [(r["revision"], r["operator"], r["upserted"], r["removed"]) for r in rows] == [
        (1, "alice", ["z1"], []), (2, "bob", [], ["z1"])]


def test_a_planner_publishes_only_its_own_uavs_path(bus: SecureBus) -> None:
    inbox = Inbox()
    bus.session("vehicle.u1").declare_subscriber(keys.uav(FLEET, "u1", "path"), inbox)
    intruder = bus.session("planner.u2")
    intruder.put(keys.uav(FLEET, "u1", "path"), b"forged")
    keep_putting(bus.session("planner.u1"), keys.uav(FLEET, "u1", "path"), b"genuine", inbox)
    intruder.put(keys.uav(FLEET, "u1", "path"), b"forged")
    time.sleep(SETTLE_S)
    assert set(inbox.payloads) == {b"genuine"}


def _snapshot_queryable(session: zenoh.Session, revision: int) -> zenoh.Queryable[None]:
    payload = to_json_bytes(MapSnapshot(fleet=FLEET, revision=revision, zones=[],
                                        active_zone_ids=[]))
    return session.declare_queryable(keys.map_snapshot(FLEET),
                                     lambda query: query.reply(keys.map_snapshot(FLEET), payload))


def test_only_the_map_service_serves_the_snapshot(bus: SecureBus) -> None:
    reader = MapClient(bus.session("vehicle.u1"), FLEET, timeout_s=1.0)
    fake = _snapshot_queryable(bus.session("planner.u1"), 666)
    time.sleep(SETTLE_S)
    with pytest.raises(MapServiceUnreachable):
        reader.snapshot()
    fake.undeclare()  # type: ignore[no-untyped-call]
    _snapshot_queryable(bus.session("map-service"), 7)  # valid twin
    wait_until(lambda: _snapshot_revision(reader) == 7, 10, "the genuine snapshot")


def _snapshot_revision(client: MapClient) -> int | None:
    try:
        return client.snapshot().revision
    except MapServiceUnreachable:
        return None


def test_a_vehicle_cannot_read_another_uavs_telemetry_its_planner_can(bus: SecureBus) -> None:
    spy, own_planner = Inbox(), Inbox()
    bus.session("vehicle.u2").declare_subscriber(keys.uav(FLEET, "u1", "telemetry"), spy)
    bus.session("planner.u2").declare_subscriber(keys.uav(FLEET, "u1", "telemetry"), spy)
    bus.session("planner.u1").declare_subscriber(keys.uav(FLEET, "u1", "telemetry"), own_planner)
    keep_putting(bus.session("vehicle.u1"), keys.uav(FLEET, "u1", "telemetry"), b"t1",
                 own_planner)
    time.sleep(SETTLE_S)
    assert spy.payloads == []
    # and nobody may subscribe to everything
    everything = Inbox()
    bus.session("planner.u2").declare_subscriber("**", everything)
    keep_putting(bus.session("vehicle.u1"), keys.uav(FLEET, "u1", "telemetry"), b"t2",
                 own_planner)
    time.sleep(SETTLE_S)
    assert everything.payloads == []


def test_a_restart_with_a_new_ca_refuses_the_old_credentials(bus: SecureBus,
                                                            tmp_path: Path) -> None:
    old_config = tmp_path / "old-vehicle.json5"
    old_config.write_text(bus.configs["vehicle.u1"].read_text().replace(
        str(bus.directory), str(tmp_path / "old")))
    (tmp_path / "old").mkdir()
    for name in ("ca.pem",):
        (tmp_path / "old" / name).write_bytes((bus.directory / name).read_bytes())
    (tmp_path / "old" / "certs").mkdir()
    for suffix in ("pem", "key"):
        src = bus.directory / "certs" / f"vehicle.u1.{suffix}"
        (tmp_path / "old" / "certs" / f"vehicle.u1.{suffix}").write_bytes(src.read_bytes())
    open_session(BusSettings(config_path=old_config, fleet=FLEET)).close()  # type: ignore[no-untyped-call]
    bus.close()
    bus.stop_router()
    bus.start()  # same port, same directory: a new CA and new credentials (rotation)
    with pytest.raises(BusError):
        open_session(BusSettings(config_path=old_config, fleet=FLEET))
    inbox = Inbox()  # valid twin: the new credentials work
    bus.session("vehicle.u1").declare_subscriber(keys.uav(FLEET, "u1", "path"), inbox)
    keep_putting(bus.session("planner.u1"), keys.uav(FLEET, "u1", "path"), b"after", inbox)


def test_user_password_is_the_lighter_alternative_with_the_same_acl(
        tmp_path: Path, processes: Processes) -> None:
    bus = SecureBus(tmp_path / "usrpwd", FLEET, processes, auth="usrpwd").start()
    try:
        assert bus.endpoint.startswith("tcp/")
        with pytest.raises(BusError):  # no credentials
            open_session(BusSettings(connect=(bus.endpoint,), fleet=FLEET))
        wrong = json.loads(bus.configs["vehicle.u1"].read_text())
        wrong["transport"]["auth"]["usrpwd"]["password"] = "guess"
        wrong_path = tmp_path / "wrong.json5"
        wrong_path.write_text(json.dumps(wrong))
        with pytest.raises(BusError):  # a wrong password
            open_session(BusSettings(config_path=wrong_path, fleet=FLEET))
        inbox = Inbox()
        bus.session("vehicle.u1").declare_subscriber(keys.uav(FLEET, "u1", "path"), inbox)
        bus.session("planner.u2").put(keys.uav(FLEET, "u1", "path"), b"forged")  # ACL by user
        keep_putting(bus.session("planner.u1"), keys.uav(FLEET, "u1", "path"), b"ok", inbox)
        time.sleep(SETTLE_S)
        assert set(inbox.payloads) == {b"ok"}
    finally:
        bus.close()


def test_an_expired_certificate_of_the_fleet_ca_is_refused(bus: SecureBus,
                                                          tmp_path: Path) -> None:
    import datetime

    from fleet.security import pki

    expired_dir = tmp_path / "expired"
    expired = pki.issue(pki.Authority(bus.directory / "ca.pem", bus.directory / "ca.key"),
                        "vehicle.u1", expired_dir, validity=datetime.timedelta(days=1),
                        now=datetime.datetime(2020, 1, 1, tzinfo=datetime.UTC))
    config = json.loads(bus.configs["vehicle.u1"].read_text())
    tls = config["transport"]["link"]["tls"]
    tls["connect_certificate"], tls["connect_private_key"] = str(expired.cert), str(expired.key)
    path = tmp_path / "expired.json5"
    path.write_text(json.dumps(config))
    with pytest.raises(BusError):
        open_session(BusSettings(config_path=path, fleet=FLEET))
    open_session(bus.settings("vehicle.u1")).close()  # type: ignore[no-untyped-call]  # twin
