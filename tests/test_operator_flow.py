"""The README's operator loop, end to end, as a new user runs it: ``fleet up`` in one terminal,
``fleet zones add --fleet demo ...`` and ``fleet status`` in another with no endpoint flag,
then a lost terminal (SIGHUP). Real launcher, real router, services, agents and vehicles."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

from tests.conftest import REPO, MapServiceRunner, Router, free_port, wait_until
from tests.test_fleet_up import alive, pids

#: The README's operator zone: a circle across the legs near P1 that covers no target.
STADIUM = "11.58302,48.14145,40"


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("FLEET_ENDPOINT", "FLEET_NAME", "FLEET_RUN_DIR")}
    return {**env, "PYTHONPATH": str(REPO)}


def fleet(cwd: Path, *args: str, env: dict[str, str] | None = None
          ) -> subprocess.CompletedProcess[str]:
    """``fleet ARGS`` from another process in ``cwd``, as a second terminal would."""
    return subprocess.run([sys.executable, "-m", "fleet.cli.main", *args], cwd=cwd,
                          env=env or _env(), capture_output=True, text=True, timeout=60)


def up(cwd: Path, port: int, *extra: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "fleet.cli.main", "up", "--scenario", "city", "--uavs", "5",
            "--time-scale", "3", "--listen", f"tcp/127.0.0.1:{port}", "--json", "--no-live",
            "--plot", "out/run/fleet.png", *extra]
    return subprocess.Popen(argv, cwd=cwd, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen[str], sig: int) -> tuple[dict[str, Any], str]:
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"fleet up did not stop on {sig}: {err[-3000:]}") from None
    assert out, f"no summary on stdout; stderr: {err[-3000:]}"
    return json.loads(out), err


def test_readme_flow_attach_add_a_zone_status_and_sighup(tmp_path: Path) -> None:
    run_dir = tmp_path / "out" / "run"
    proc = up(tmp_path, free_port())
    try:
        wait_until(lambda: (run_dir / "endpoint").exists() or proc.poll() is not None, 60,
                   "fleet up to write its endpoint")
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        # router, map service, coordinator, 5 planners, 5 vehicles (and the console when its
        # page's assets are installed): the agents start in batches, so count "at least"
        wait_until(lambda: len(pids(run_dir)) >= 13, 90, "all 13 processes")

        def status_answers() -> bool:
            return fleet(tmp_path, "status", "--json").returncode == 0

        wait_until(status_answers, 60, "fleet status to answer", poll_s=0.5)
        # The README's line, from another process, with no endpoint flag.
        added = fleet(tmp_path, "zones", "add", "--fleet", "demo", "--id", "stadium",
                      "--circle", STADIUM)
        assert added.returncode == 0, added.stderr
        assert "accepted, revision" in added.stdout

        def everyone_reports() -> bool:
            done = fleet(tmp_path, "status", "--json")
            if done.returncode != 0:
                print("status:", done.returncode, done.stderr)
                return False
            st = json.loads(done.stdout)
            return len(st["uavs"]) == 5 and all(u["state"] and u["mission"]
                                                for u in st["uavs"])

        wait_until(everyone_reports, 60, "every UAV in fleet status", poll_s=0.5)
        status = json.loads(fleet(tmp_path, "status", "--json").stdout)
        assert status["fleet"] == "demo"
        assert status["endpoint"] == (run_dir / "endpoint").read_text().strip()
        assert status["map"]["revision"] >= 2  # the scenario's zones, then the stadium
        assert status["coordinator"]["mission"] == "city"
        assert [u["uav"] for u in status["uavs"]] == [f"uav{i}" for i in range(1, 6)]
        table = fleet(tmp_path, "status")
        assert table.returncode == 0 and "uav5" in table.stdout

        children = pids(run_dir)
        summary, err = stop(proc, signal.SIGHUP)  # the terminal is gone
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, err[-2000:]  # stopped early: missions not complete
    for name, pid in children.items():
        assert not alive(pid), f"{name} (pid {pid}) survived SIGHUP"
    assert summary["stopped_by"] == "SIGHUP"
    assert summary["operator_zones"] == ["stadium"]
    stadium = [z for z in summary["zones"] if z["zone"] == "stadium"]
    assert len(stadium) == 1 and stadium[0]["by"] == "operator" and stadium[0]["to_s"] is None
    assert json.loads((run_dir / "summary.json").read_text())["operator_zones"] == ["stadium"]
    assert (run_dir / "fleet.png").stat().st_size > 10_000
    assert not (run_dir / "endpoint").exists()  # clients no longer find a stopped fleet


def test_clients_say_what_they_tried_when_no_fleet_answers(tmp_path: Path) -> None:
    dead = f"tcp/127.0.0.1:{free_port()}"
    env = {**_env(), "FLEET_ENDPOINT": dead}
    for args in (("status",), ("zones", "list"), ("zones", "watch", "--duration-s", "1")):
        done = fleet(tmp_path, *args, env=env)
        assert done.returncode == 3, (args, done.stderr)
        assert dead in done.stderr and "$FLEET_ENDPOINT" in done.stderr
        assert ".rs:" not in done.stderr and "Traceback" not in done.stderr
    # The run directory's endpoint file is the next candidate, and is named when it fails.
    (tmp_path / "out" / "run").mkdir(parents=True)
    (tmp_path / "out" / "run" / "endpoint").write_text(dead + "\n")
    done = fleet(tmp_path, "status")
    assert done.returncode == 3 and "out/run/endpoint" in done.stderr, done.stderr


def test_clients_find_a_fleet_through_the_env_var(router: Router, map_service: MapServiceRunner,
                                                  fleet_name: str, tmp_path: Path) -> None:
    """The valid twin of the refusals above: the same commands with a live router and map
    service behind ``$FLEET_ENDPOINT`` and ``$FLEET_NAME`` succeed."""
    env = {**_env(), "FLEET_ENDPOINT": router.endpoint, "FLEET_NAME": fleet_name}
    for args in (("status",), ("zones", "list"), ("zones", "watch", "--duration-s", "1")):
        done = fleet(tmp_path, *args, env=env)
        assert done.returncode == 0, (args, done.stderr)
    assert f"fleet {fleet_name} at {router.endpoint}" in fleet(tmp_path, "status",
                                                               env=env).stdout
    # A wrong fleet name on a live router: the map service is named as missing, exit 3.
    done = fleet(tmp_path, "status", env={**env, "FLEET_NAME": "nosuch"})
    assert done.returncode == 3 and "fleet/nosuch/map/status" in done.stderr


def test_a_taken_listen_endpoint_is_refused_and_nothing_starts(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        proc = up(tmp_path, port)
        _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 3, err
    assert f"tcp/127.0.0.1:{port}" in err and "--listen" in err
    assert not (tmp_path / "out" / "run" / "pids.json").exists()  # nothing was started
