"""A secured fleet (``fleet up``'s default) is reachable from any directory: the operator's
other terminals need not ``cd`` to the launcher's. Real launcher, real TLS router, real
services; the clients are real ``fleet`` processes started in another working directory."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from fleet.contract import endpoint
from fleet.security import credentials
from fleet.security.launch import fleet_bus
from tests.conftest import REPO, free_port, wait_until
from tests.test_fleet_up import alive, pids
from tests.test_operator_flow import STADIUM, fleet, stop

#: The one log line layout of every process (fleet.contract.errors.configure_logging).
LOG_LINE = re.compile(r"^(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3})Z "
                      r"(DEBUG|INFO|WARNING|ERROR|CRITICAL) [\w.]+: ")
#: Python's default asctime layout (local time, no zone), which no process may use any more.
LOCAL_STAMP = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} ")


def check_utc_log_lines(log: Path, started: datetime) -> int:
    """Every log record in ``log`` is stamped in UTC ISO 8601, at a time of this run."""
    stamped = 0
    for line in log.read_text().splitlines():
        assert not LOCAL_STAMP.match(line), (log.name, line)
        match = LOG_LINE.match(line)
        if match:
            at = datetime.fromisoformat(match[1]).replace(tzinfo=UTC)
            assert started - timedelta(seconds=5) <= at <= datetime.now(UTC), (log.name, line)
            stamped += 1
    return stamped


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("FLEET_ENDPOINT", "FLEET_NAME", "FLEET_RUN_DIR", "FLEET_ZENOH_CONFIG")}
    return {**env, "PYTHONPATH": str(REPO), **extra}


def test_a_secured_fleet_is_attached_from_another_directory(tmp_path: Path) -> None:
    launcher, elsewhere = tmp_path / "launcher", tmp_path / "elsewhere"
    launcher.mkdir()
    elsewhere.mkdir()
    run_dir = launcher / "out" / "run"  # fleet up's default run directory, relative to its cwd
    port = free_port()
    started = datetime.now(UTC)
    argv = [sys.executable, "-m", "fleet.cli.main", "up", "--scenario", "city", "--uavs", "2",
            "--time-scale", "1", "--listen", f"tcp/127.0.0.1:{port}", "--json", "--no-live",
            "--no-console"]  # secure: the default
    proc = subprocess.Popen(argv, cwd=launcher, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: (run_dir / "zenoh-config").exists() or proc.poll() is not None, 60,
                   "fleet up to write its run files")
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        tls = f"tls/127.0.0.1:{port}"
        assert (run_dir / "endpoint").read_text().strip() == tls
        operator = Path((run_dir / "zenoh-config").read_text().strip())
        config = json.loads(operator.read_text())
        paths = config["transport"]["link"]["tls"]
        for name in ("root_ca_certificate", "connect_certificate", "connect_private_key"):
            assert Path(paths[name]).is_absolute() and Path(paths[name]).is_file(), paths

        attached = _env(FLEET_RUN_DIR=str(run_dir))

        def status_answers() -> bool:
            return fleet(elsewhere, "status", "--json", env=attached).returncode == 0

        wait_until(status_answers, 90, "fleet status from another directory", poll_s=0.5)
        status = json.loads(fleet(elsewhere, "status", "--json", env=attached).stdout)
        assert status["fleet"] == "demo" and status["endpoint"] == tls
        added = fleet(elsewhere, "zones", "add", "--id", "stadium", "--circle", STADIUM,
                      env=attached)
        assert added.returncode == 0, added.stderr
        assert "accepted, revision" in added.stdout
        # Its invalid twin: a zone 70 km away, outside the operating area, is rejected (and
        # the map service logs why).
        far = fleet(elsewhere, "zones", "add", "--id", "far", "--circle", "12.5,48.14,40",
                    env=attached)
        assert far.returncode == 1 and "accepted" not in far.stdout, far.stdout + far.stderr
        # A relative $FLEET_RUN_DIR is read from the client's own directory.
        relative = _env(FLEET_RUN_DIR=os.path.relpath(run_dir, elsewhere))
        listed = fleet(elsewhere, "zones", "list", "--json", env=relative)
        assert listed.returncode == 0 and "stadium" in listed.stdout, listed.stderr

        # The failing twin: the fleet's port over tcp/ (no credential) gets an answer that
        # says what is there and how to reach it.
        refused = fleet(elsewhere, "status",
                        env=_env(FLEET_ENDPOINT=f"tcp/127.0.0.1:{port}"))
        assert refused.returncode == 3, refused.stderr
        assert f"tcp/127.0.0.1:{port} (from $FLEET_ENDPOINT)" in refused.stderr
        assert f"listens on tls/127.0.0.1:{port}" in refused.stderr
        assert "$FLEET_RUN_DIR" in refused.stderr
        assert "Traceback" not in refused.stderr and ".rs:" not in refused.stderr

        children = pids(run_dir)
        summary, err = stop(proc, signal.SIGTERM)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, err[-2000:]  # stopped early
    for name, pid in children.items():
        assert not alive(pid), f"{name} (pid {pid}) survived SIGTERM"
    assert summary["operator_zones"] == ["stadium"]  # the zone added from elsewhere counts
    # Every service's log lines carry UTC ISO 8601 timestamps (one shared logging setup).
    logs = run_dir / "logs"
    for name in ("map-service", "coordinator", "planner-uav1", "vehicle-uav1"):
        assert check_utc_log_lines(logs / f"{name}.log", started) >= 1, name
    assert "outside_area" in (logs / "map-service.log").read_text()  # the rejection
    # The fleet is gone; its credential names the endpoint it really tried (TLS).
    gone = fleet(elsewhere, "status", env=_env(FLEET_ZENOH_CONFIG=str(operator)))
    assert gone.returncode == 3, gone.stderr
    assert f"no Zenoh router answered at tls/127.0.0.1:{port} (from $FLEET_ZENOH_CONFIG)" \
        in gone.stderr


def test_the_explanation_names_what_was_tried_and_where_to_look(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    for var in (endpoint.ENV_ENDPOINT, endpoint.ENV_RUN_DIR, endpoint.ENV_ZENOH_CONFIG):
        monkeypatch.delenv(var, raising=False)
    dead = f"tcp/127.0.0.1:{free_port()}"
    # The default: nothing listens there; where the run files were looked for is named.
    text = endpoint.explain(endpoint.Resolved((dead,), "the default"))
    assert f"{dead} (from the default)" in text
    assert f"no {tmp_path / 'out' / 'run' / 'endpoint'}" in text
    assert "$FLEET_RUN_DIR" in text and "Something listens" not in text
    # A TLS endpoint without a credential: the credential is asked for.
    tls = dead.replace("tcp/", "tls/")
    text = endpoint.explain(endpoint.Resolved((tls,), "$FLEET_ENDPOINT"))
    assert f"{tls} is TLS: it needs the fleet's credential" in text
    # A credential whose certificate paths are relative to another directory says so; its
    # valid twin (the same credential read from its own directory) names no missing file.
    (tmp_path / "mine").mkdir()
    monkeypatch.chdir(tmp_path / "mine")
    material = credentials.create(Path("sec"), "demo", ["operator.local"])
    config = credentials.write_client(material, "operator.local", [tls])
    resolved = endpoint.Resolved((tls,), "--zenoh-config")
    assert "not found" not in endpoint.explain(resolved, config)
    monkeypatch.chdir(tmp_path)
    text = endpoint.explain(resolved, Path("mine") / config)
    assert f"names {Path('sec') / 'ca.pem'}" in text and f"not found from {tmp_path}" in text
    # fleet up's own credentials hold absolute paths, whatever its run directory.
    bus = fleet_bus(Path("out/run"), "demo", ["uav1"])
    operator = json.loads(bus.configs["operator.local"].read_text())
    assert all(Path(operator["transport"]["link"]["tls"][name]).is_absolute()
               for name in ("root_ca_certificate", "connect_certificate",
                            "connect_private_key"))
