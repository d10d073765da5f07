"""``fleet security init --uav-routers``: a ground router and a UAV-side router that mesh over
mutual TLS, both enforcing the fleet ACL (real router processes), and deploy/'s example configs
being exactly what that command writes."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

from fleet.contract import keys
from fleet.contract.bus import BusSettings, open_session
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
