"""``fleet security init --uav-routers``: a ground router and a UAV-side router that mesh over
mutual TLS, both enforcing the fleet ACL (real router processes), deploy/'s example configs
being exactly what that command writes, and deploy/systemd's units starting the secured ground
with the files it writes."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import time
from pathlib import Path

import pytest

from fleet.contract import keys
from fleet.contract.bus import BusError, BusSettings, open_session
from fleet.security.identity import principal_of_config
from fleet.services.map_client import MapClient
from tests.conftest import REPO, Processes, fleet_argv, free_port, port_open, wait_until
from tests.fleet_fixtures import wait_ready_line
from tests.security_fixtures import Inbox, keep_putting

FLEET = "demo"
DEPLOY_DIR = "/etc/fleet/security"
DEPLOY_INIT = ["security", "init", DEPLOY_DIR, "--fleet", FLEET, "--uav", "uav1", "--operator",
               "alice", "--uav-routers", "--ground-connect", "tls/ground.fleet.local:7447"]


def _init(directory: Path, *extra: str) -> dict[str, str]:
    done = subprocess.run(fleet_argv("security", "init", str(directory), "--fleet", FLEET,
                                     "--uav", "uav1", "--operator", "alice", "--uav-routers",
                                     *extra), capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr.decode()
    configs: dict[str, str] = json.loads(done.stdout)["configs"]
    return configs


def test_ground_and_uav_routers_mesh_with_mutual_tls_and_enforce_the_acl(
        tmp_path: Path, processes: Processes) -> None:
    ground, local = free_port(), free_port()
    configs = _init(tmp_path / "sec", "--ground-listen", f"tls/127.0.0.1:{ground}",
                    "--ground-connect", f"tls/127.0.0.1:{ground}",
                    "--uav-listen", f"tls/127.0.0.1:{local}")
    for name, port in (("router.ground", ground), ("router.uav1", local)):
        proc = processes.start(fleet_argv("router", "--zenoh-config", configs[name]),
                               tmp_path / f"{name}.log")
        ready = wait_ready_line(proc, 30)  # the config's listener, reported
        assert ready["listen"] == [f"tls/127.0.0.1:{port}"], ready
        wait_until(lambda p=port: port_open(p), 20, name)  # type: ignore[misc]
        assert proc.poll() is None, (tmp_path / f"{name}.log").read_text()[-2000:]

    def session(principal: str):  # type: ignore[no-untyped-def]
        return open_session(BusSettings(config_path=Path(configs[principal]), fleet=FLEET))

    with session("vehicle.uav1") as vehicle, session("map-service") as service, \
            session("operator.alice") as alice, session("planner.uav1") as planner:
        changes, telemetry = Inbox(), Inbox()
        vehicle.declare_subscriber(keys.map_changes(FLEET), changes)  # on the UAV's router
        alice.declare_subscriber(keys.uav(FLEET, "uav1", "telemetry"), telemetry)  # ground
        planner.put(keys.map_changes(FLEET), b"forged")  # refused by the UAV's router
        alice.put(keys.map_changes(FLEET), b"forged")  # refused by the ground router
        keep_putting(service, keys.map_changes(FLEET), b"genuine", changes)  # ground → UAV
        keep_putting(vehicle, keys.uav(FLEET, "uav1", "telemetry"), b"t", telemetry)  # UAV → ground
        time.sleep(0.5)
        assert set(changes.payloads) == {b"genuine"}


def test_deploy_configs_are_what_security_init_writes(tmp_path: Path) -> None:
    configs = _init(tmp_path / "sec", "--ground-connect", "tls/ground.fleet.local:7447")
    docs = (REPO / "docs" / "security.md").read_text()
    assert f"fleet {' '.join(DEPLOY_INIT)}" in docs
    for name, shipped in (("router.ground", "router-ground.json5"),
                          ("router.uav1", "router-uav.json5")):
        written = Path(configs[name]).read_text().replace(str(tmp_path / "sec"), DEPLOY_DIR)
        assert (REPO / "deploy" / shipped).read_text() == written, f"deploy/{shipped} is stale"


UNITS = REPO / "deploy" / "systemd"
#: the instances the ground host (and one UAV host) enable, as the units' comments say
INSTANCES = {"fleet-router@.service": ["ground", "uav1"],
             "fleet-map-service@.service": [FLEET], "fleet-coordinator@.service": [FLEET]}


def _unit_text(name: str, instance: str) -> str:
    return (UNITS / name).read_text().replace("%i", instance)


def _exec_start(unit_text: str) -> list[str]:
    """The ExecStart= command line of a unit (continuation lines joined), split as systemd does
    for these simple lines."""
    joined = re.sub(r"\\\n\s*", " ", unit_text)
    (line,) = [ln for ln in joined.splitlines() if ln.startswith("ExecStart=")]
    return shlex.split(line.removeprefix("ExecStart="))


def test_systemd_units_name_only_files_security_init_writes(tmp_path: Path) -> None:
    """Every /etc/fleet/security path a unit names (its ExecStart and its install comment) is a
    file ``fleet security init`` (deploy/README.md's command) writes, each unit uses the
    credential of its own principal, and none starts the plain-TCP dev router or connects to
    it without a credential."""
    assert {p.name for p in UNITS.iterdir()} == set(INSTANCES)
    out = tmp_path / "sec"
    _init(out, "--ground-connect", "tls/ground.fleet.local:7447")
    written = {str(p).replace(str(out), DEPLOY_DIR) for p in out.rglob("*") if p.is_file()}
    principal = {"fleet-router@.service": "router.{}", "fleet-map-service@.service":
                 "map-service", "fleet-coordinator@.service": "coordinator"}
    for name, instances in INSTANCES.items():
        for instance in instances:
            text = _unit_text(name, instance)
            named = set(re.findall(re.escape(DEPLOY_DIR) + r"/[\w./-]+", text))
            assert named, name
            assert named <= written, f"{name} ({instance}) names {sorted(named - written)}"
            argv = _exec_start(text)
            assert "--connect" not in argv and "deploy/router.json5" not in " ".join(argv)
            config = Path(argv[argv.index("--zenoh-config") + 1])
            own = principal[name].format(instance)
            assert config == Path(DEPLOY_DIR) / f"{own}.json5", (name, config)
            assert principal_of_config(out / config.relative_to(DEPLOY_DIR)) == own
            if instance != "uav1":  # the ground host's units: the ground router's clients
                assert "fleet-router@ground.service" in text or name.startswith("fleet-router")
    # the check can fail: the old dev unit's config is not a file init writes
    assert "/opt/fleet/deploy/router.json5" not in written
    assert f"{DEPLOY_DIR}/router.json5" not in written


def test_the_ground_units_command_lines_run_the_secured_ground(
        tmp_path: Path, processes: Processes) -> None:
    """The units' own ExecStart lines, run as written (only the install paths moved into
    tmp_path and the listen port made ephemeral): the ground router, the map service and the
    coordinator come up on mutual TLS with the credentials init wrote, and an operator's
    credential reaches both services; a session with no credential is refused."""
    port = free_port()
    out = tmp_path / "etc-fleet-security"
    _init(out, "--ground-listen", f"tls/127.0.0.1:{port}",
          "--ground-connect", f"tls/127.0.0.1:{port}")
    state = tmp_path / "var-lib-fleet"
    for sub in ("map-service", "coordinator"):
        (state / sub).mkdir(parents=True)

    def start(name: str, instance: str) -> subprocess.Popen[bytes]:
        argv = [a.replace(DEPLOY_DIR, str(out)).replace("/var/lib/fleet", str(state))
                for a in _exec_start(_unit_text(name, instance))]
        assert argv[0] == "/opt/fleet/.venv/bin/fleet"
        proc = processes.start(fleet_argv(*argv[1:]), tmp_path / f"{name}.log")
        ready = wait_ready_line(proc, 60)
        assert proc.poll() is None, (tmp_path / f"{name}.log").read_text()[-2000:]
        return ready  # type: ignore[return-value]

    ready = start("fleet-router@.service", "ground")
    assert ready["listen"] == [f"tls/127.0.0.1:{port}"]
    start("fleet-map-service@.service", FLEET)
    start("fleet-coordinator@.service", FLEET)
    alice = BusSettings(config_path=out / "operator.alice.json5", fleet=FLEET)
    with open_session(alice) as session:
        assert MapClient(session, FLEET, operator="alice").status().revision == 0
        replies = list(session.get(keys.coordinator_status(FLEET), timeout=10))
        assert replies and replies[0].ok is not None
    with pytest.raises(BusError):  # the twin: the old units' plain TCP, no credential
        open_session(BusSettings(connect=(f"tcp/127.0.0.1:{port}",), fleet=FLEET))
