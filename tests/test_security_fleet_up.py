"""``fleet up`` is secure by default (mutual TLS, per-process credentials, the ACL) and the
missions complete with no incursion; ``--insecure`` is the explicit opt-out (its valid twin)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from tests.conftest import fleet_argv
from tests.test_fleet_up import check_no_incursion, finish, launch


def _history(run_dir: Path) -> list[dict[str, object]]:
    done = subprocess.run(fleet_argv("zones", "history", "--db", str(run_dir / "map.db"),
                                     "--json"), capture_output=True, timeout=60, check=True)
    return [json.loads(line) for line in done.stdout.decode().splitlines()]


def test_fleet_up_is_secure_by_default_and_completes_with_no_incursion(tmp_path: Path) -> None:
    code, summary = finish(launch(tmp_path, "--uavs", "3", "--time-scale", "20"), 240)
    assert code == 0, summary
    assert summary["missions_completed"] == 3 and summary["incursions"] == 0
    assert check_no_incursion(tmp_path) > 1000  # the exact replay asserts no track enters
    router = json.loads((tmp_path / "security" / "router.local.json5").read_text())
    assert router["listen"]["endpoints"][0].startswith("tls/127.0.0.1:")
    assert router["transport"]["link"]["protocols"] == ["tls"]
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    assert router["access_control"]["default_permission"] == "deny"
    vehicle = json.loads((tmp_path / "security" / "vehicle.uav1.json5").read_text())
    assert vehicle["transport"]["link"]["tls"]["connect_certificate"].endswith(
        "certs/vehicle.uav1.pem")  # its own credential
    edits = [row for row in _history(tmp_path) if row["cause"] == "edit"]
    assert edits and {row["operator"] for row in edits} == {"launcher"}  # authenticated
    logs = "".join(p.read_text() for p in (tmp_path / "logs").glob("vehicle-*.log"))
    assert "refusing path" not in logs  # every path came from the UAV's own planner


def test_fleet_up_insecure_is_the_explicit_opt_out(tmp_path: Path) -> None:
    code, summary = finish(launch(tmp_path, "--uavs", "2", "--time-scale", "20",
                                  "--insecure"), 240)
    assert code == 0 and summary["incursions"] == 0, summary
    assert not (tmp_path / "security").exists()
    edits = [row for row in _history(tmp_path) if row["cause"] == "edit"]
    assert edits and {row["operator"] for row in edits} == {""}  # nobody authenticated
