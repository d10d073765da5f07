"""Pure rules of issue 14: the path-trust rule, the digest chain, the ACL built from the role
table (and docs/security.md showing exactly that table), ``fleet security init``'s output."""

from __future__ import annotations

import json
import re
import subprocess
from datetime import UTC, datetime
from pathlib import Path

import pytest

from fleet.contract import keys, map_digest
from fleet.contract import messages as wire
from fleet.contract.path_trust import judge_path
from fleet.security import acl, pki
from fleet.security.identity import operator_name, principal_of_config
from tests.conftest import REPO, fleet_argv
from tests.fleet_fixtures import mission

FLEET = "f"


def _path(uav: str = "u1", mission_id: str = "m1", mission_revision: int = 0,
          path_revision: int = 10, fleet: str = FLEET) -> wire.Path:
    return wire.Path(
        fleet=fleet, uav_id=uav, mission_id=mission_id, mission_revision=mission_revision,
        path_revision=path_revision, map_revision=0, altitude_m=40, speed_m_s=10,
        legs=[wire.PathLeg(from_target=None, to_target=None,
                           waypoints=[(11.0, 48.0), (11.001, 48.0)], length_m=74.0)],
        targets=[], length_m=74.0,
        repair=wire.RepairInfo(full_plan=True, compute_ms=1.0), planned_at=datetime.now(UTC))


def _judge(path: wire.Path, *, key: str | None = None,
           assigned: wire.Mission | None = None, newest: int = 0,
           no_mission: bool = False) -> tuple[bool, str, bool]:
    assigned = None if no_mission else (assigned or mission(FLEET, "u1", [(0, 0), (100, 0)]))
    verdict = judge_path(path, key_expr=key or keys.uav(FLEET, "u1", "path"), fleet=FLEET,
                         uav_id="u1", mission=assigned, newest_path_revision=newest)
    return verdict.accepted, verdict.reason, verdict.retry_on_mission


def test_path_trust_accepts_the_own_planners_path_for_the_assigned_mission() -> None:
    assert _judge(_path()) == (True, "", False)
    later = mission(FLEET, "u1", [(0, 0), (100, 0)]).model_copy(update={"revision": 3})
    assert _judge(_path(mission_revision=3), assigned=later)[0]
    assert _judge(_path(mission_revision=4), assigned=later)[0]  # planner heard it first


@pytest.mark.parametrize(("path", "key", "why", "retry"), [
    (_path(), keys.uav(FLEET, "u2", "path"), "not on this vehicle's path key", False),
    (_path(uav="u2"), None, "it is for f/u2", False),
    (_path(fleet="g"), None, "it is for g/u1", False),
    (_path(mission_id="attack"), None, "assigned mission is 'm1'", True),
])
def test_path_trust_refuses_a_path_out_of_the_blue(path: wire.Path, key: str | None, why: str,
                                                   retry: bool) -> None:
    accepted, reason, retry_on_mission = _judge(path, key=key)
    assert not accepted and why in reason and retry_on_mission is retry


def test_path_trust_refuses_without_a_mission_stale_revisions_and_old_paths() -> None:
    accepted, reason, retry = _judge(_path(), no_mission=True)
    assert not accepted and "no mission" in reason and retry
    later = mission(FLEET, "u1", [(0, 0), (100, 0)]).model_copy(update={"revision": 3})
    accepted, reason, retry = _judge(_path(mission_revision=2), assigned=later)
    assert not accepted and "assigned revision 3" in reason and not retry
    accepted, reason, _ = _judge(_path(path_revision=10), newest=10)
    assert not accepted and "not above 10" in reason
    assert _judge(_path(path_revision=11), newest=10)[0]  # valid twin


def _change(revision: int, **fields: object) -> wire.MapChange:
    return wire.MapChange(fleet=FLEET, revision=revision, previous_revision=revision - 1,
                          committed_at=datetime(2026, 1, 1, tzinfo=UTC),
                          cause=wire.ChangeCause.EDIT, **fields)  # type: ignore[arg-type]


def test_digest_chain_binds_each_change_to_its_history() -> None:
    first = map_digest.stamp(map_digest.GENESIS, _change(1, removed=["a"]))
    second = map_digest.stamp(first.digest, _change(2, removed=["b"]))
    assert map_digest.chains(first.digest, second)
    parsed = wire.MapChange.model_validate_json(wire.to_json_bytes(second))
    assert map_digest.chains(first.digest, parsed)  # survives the wire
    other = map_digest.stamp(map_digest.GENESIS, _change(1, removed=["x"]))
    assert not map_digest.chains(other.digest, second)  # another history
    tampered = second.model_copy(update={"removed": ["c"]})
    assert not map_digest.chains(first.digest, tampered)  # another change


def test_the_acl_grants_each_role_only_its_keys() -> None:
    rows = set(acl.table(FLEET, ["planner.u1"]))
    assert ("planner.u1", "publish", keys.uav(FLEET, "u1", "path")) in rows
    assert not any(key.startswith(f"{keys.fleet_prefix(FLEET)}/uav/u2/") for _, _, key in rows)
    assert not any(cap == "publish" and key.startswith(keys.map_changes(FLEET))
                   for _, cap, key in rows)
    assert not any(key == keys.map_edit(FLEET) or key.startswith(keys.map_edit(FLEET) + "/")
                   for _, _, key in rows)
    servers = {p for p, cap, key in acl.table(FLEET, ["map-service", "coordinator",
                                                      "operator.a", "planner.u1", "vehicle.u1"])
               if cap == "serve" and key in (keys.map_snapshot(FLEET), keys.map_edit(FLEET))}
    assert servers == {"map-service"}
    editors = {p for p, cap, key in acl.table(FLEET, ["map-service", "coordinator",
                                                      "operator.a", "planner.u1", "vehicle.u1"])
               if cap == "query" and key.startswith(keys.map_edit(FLEET))}
    assert editors == {"operator.a"}
    with pytest.raises(ValueError, match="not a principal"):
        acl.grants(FLEET, "planner")  # a planner must name its UAV
    with pytest.raises(ValueError, match="not a principal"):
        acl.grants(FLEET, "admin.root")
    config = acl.access_control(FLEET, ["planner.u1", "vehicle.u1"])
    assert config["default_permission"] == "deny"
    ids = {rule["id"] for rule in config["rules"]}
    assert all(set(policy["rules"]) <= ids for policy in config["policies"])
    assert len(ids) == len(config["rules"])


def test_docs_show_the_role_table_generated_from_code() -> None:
    argv = ["security", "table", "--fleet", "demo", "--uav", "uav1", "--operator", "alice"]
    table = subprocess.run(fleet_argv(*argv), capture_output=True, timeout=60, check=True)
    docs = (REPO / "docs" / "security.md").read_text()
    assert f"fleet {' '.join(argv)}" in docs
    assert table.stdout.decode().strip() in docs


def _capability_rows(markdown: str) -> dict[str, dict[str, list[str]]]:
    """The capability table of docs/security.md: capability -> {flow: [messages]}."""
    section = markdown.split("| capability | Zenoh messages allowed |", 1)[1].split("\n\n", 1)[0]
    rows: dict[str, dict[str, list[str]]] = {}
    for line in section.splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        flows: dict[str, list[str]] = {}
        for part in re.sub(r"\([^)]*\)", "", cells[1]).split(";"):
            flow, _, messages = part.strip().partition(" ")
            flows[flow] = re.findall(r"`([a-z_]+)`", messages)
        rows[cells[0]] = flows
    return rows


def test_docs_list_every_capability_with_the_messages_the_acl_allows() -> None:
    """The capability table of docs/security.md is written by hand, so this compares it with
    the router ACL the code generates: every capability any role is granted has its row, with
    exactly the (flow, message) pairs of its rules."""
    principals = ["map-service", "coordinator", "operator.a", "launcher", "planner.u1",
                  "vehicle.u1", "router.g"]
    generated: dict[str, dict[str, list[str]]] = {}
    for rule in acl.access_control(FLEET, principals)["rules"]:
        capability, _, rest = rule["id"].partition(":")
        if capability == "discover":
            continue
        (flow,) = rule["flows"]
        assert rest.startswith(f"{flow}:")
        generated.setdefault(capability, {})[flow] = rule["messages"]
    assert set(generated) == set(acl.CAPABILITIES)  # every capability is used by some role
    documented = _capability_rows((REPO / "docs" / "security.md").read_text())
    assert documented == generated
    # the twin: the parser sees a row that is missing or wrong
    assert "asked" not in _capability_rows(
        "| capability | Zenoh messages allowed |\n|---|---|\n| hear | egress `reply` |\n\n")
    assert _capability_rows("| capability | Zenoh messages allowed |\n|---|---|\n"
                            "| asked | egress `reply` (x `y`) |\n\n") == {
        "asked": {"egress": ["reply"]}}


def test_security_init_writes_a_ground_router_uav_routers_and_credentials(
        tmp_path: Path) -> None:
    out = tmp_path / "sec"
    done = subprocess.run(fleet_argv("security", "init", str(out), "--fleet", "demo", "--uav",
                                     "uav1", "--operator", "alice", "--uav-routers"),
                          capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr.decode()
    configs = json.loads(done.stdout)["configs"]
    assert set(configs) == {"router.ground", "router.uav1", "map-service", "coordinator",
                            "operator.alice", "planner.uav1", "vehicle.uav1"}
    ground = json.loads(Path(configs["router.ground"]).read_text())
    uav_router = json.loads(Path(configs["router.uav1"]).read_text())
    assert ground["transport"]["link"]["tls"]["enable_mtls"] is True
    assert uav_router["connect"]["endpoints"] == ["tls/localhost:7447"]
    assert ground["access_control"] == uav_router["access_control"]
    vehicle = json.loads(Path(configs["vehicle.uav1"]).read_text())
    assert vehicle["connect"]["endpoints"] == ["tls/127.0.0.1:7447"]  # its UAV's router
    assert principal_of_config(Path(configs["vehicle.uav1"])) == "vehicle.uav1"
    assert operator_name(Path(configs["operator.alice"])) == "alice"
    assert pki.common_name(out / "certs" / "router.ground.pem") == "router.ground"
    assert (out / "ca.key").stat().st_mode & 0o077 == 0
    again = subprocess.run(fleet_argv("security", "init", str(out)), capture_output=True,
                           timeout=60)
    assert again.returncode == 2 and b"not empty" in again.stderr  # nothing overwritten
