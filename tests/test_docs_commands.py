"""Every command in README.md and docs/*.md is run here, read from the docs themselves.

The fenced ``sh`` blocks are extracted (continuation lines joined, comments dropped) and run in
order, per file, in a fresh directory, against a fleet or bus the documented commands start
themselves. The one change made to them: endpoints. This machine runs many fleets at once, so
a documented ``fleet router`` gets ``--listen`` on a free port and the clients get it through
``$FLEET_ENDPOINT``; ``fleet up`` gets its port through ``$FLEET_LISTEN`` and its clients find it
through ``out/run/endpoint`` — both documented ways. Long-running commands (router, services,
``fleet up``, ``fleet demo``, ``zones watch``) run in the background until the next commands
have used them, then are stopped by PID and must leave no process. Commands that cannot run
here are listed in ``NOT_RUN`` with the reason, and the list is asserted to match the docs.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.conftest import REPO, free_port, port_open, wait_until
from tests.test_fleet_up import alive, pids

DOC_FILES = ["README.md", *sorted(str(p.relative_to(REPO)) for p in (REPO / "docs").glob("*.md")),
             "deploy/README.md"]
NOT_RUN = {
    ("README.md", "make test"): "it is what runs this test suite",
    ("README.md", "make demo"): "its recipe is `fleet demo --out-dir out/demo` (asserted); "
                                "`fleet demo` itself is run from docs/fleet.md",
}
_MULTI_HOST = ("multi-host deployment: runs on the ground or a UAV host with the credentials "
               "under /etc/fleet/security; the same roles and router mesh run across network "
               "namespaces in tests/test_links_partition.py, the secured mesh and these exact "
               "router configs in tests/test_security_mesh.py")
NOT_RUN.update({("deploy/README.md", command): _MULTI_HOST for command in [
    "fleet security init /etc/fleet/security --fleet demo --uav uav1 --operator alice "
    "--uav-routers --ground-connect tls/ground.fleet.local:7447",
    "fleet router --zenoh-config /etc/fleet/security/router.ground.json5",
    "fleet map-service --db /var/lib/fleet/zones.db --origin 11.0,48.0 --zenoh-config "
    "/etc/fleet/security/map-service.json5 --fleet demo",
    "fleet coordinator --state-db /var/lib/fleet/coordinator.db --zenoh-config "
    "/etc/fleet/security/coordinator.json5 --fleet demo",
    "fleet router --zenoh-config /etc/fleet/security/router.uav1.json5",
    "python -m agents.planner --uav uav1 --zenoh-config "
    "/etc/fleet/security/planner.uav1.json5 --fleet demo",
    "python -m agents.mavsdk_vehicle --uav uav1 --connect udpin://0.0.0.0:14540 "
    "--zenoh-config /etc/fleet/security/vehicle.uav1.json5 --fleet demo",
]})
#: docs/px4.md's PX4 SITL command lines need a PX4 build; its `fleet` commands must run here.
NOT_RUN_FILES = {"docs/px4.md": "PX4 SITL commands need a PX4 build (see docs/px4.md)"}


def documented(name: str) -> list[str]:
    """The commands of one file's ```sh blocks, in order."""
    out: list[str] = []
    in_block, pending = False, ""
    for line in (REPO / name).read_text().splitlines():
        if line.startswith("```"):
            in_block = line.strip() in ("```sh", "```bash", "```shell")
            continue
        if not in_block:
            continue
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        words = shlex.split(pending + line, comments=True)
        pending = ""
        if words:
            out.append(shlex.join(words))
    return out


def json_block(name: str, after: str) -> str:
    """The first ```json block of a doc after the text ``after``."""
    text = (REPO / name).read_text()
    match = re.search(r"```json\n(.*?)```", text[text.index(after):], re.S)
    assert match, f"no json block after {after!r} in {name}"
    return match.group(1)


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("FLEET_ENDPOINT", "FLEET_NAME", "FLEET_RUN_DIR", "FLEET_LISTEN")}
    return {**env, "PYTHONPATH": str(REPO), "RUST_LOG": "error", **extra}


def argv(command: str) -> list[str]:
    words = shlex.split(command)
    assert words[0] in ("fleet", ".venv/bin/fleet"), command
    return [sys.executable, "-m", "fleet.cli.main", *words[1:]]


@dataclass
class Shell:
    """Runs documented commands in ``cwd`` like a user's terminals would."""

    cwd: Path
    env: dict[str, str]
    background: dict[str, subprocess.Popen[str]] = field(default_factory=dict)
    ran: list[str] = field(default_factory=list)

    def run(self, command: str) -> subprocess.CompletedProcess[str]:
        done = subprocess.run(argv(command), cwd=self.cwd, env=self.env, capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == 0, f"{command}: exit {done.returncode}\n{done.stderr[-2000:]}"
        self.ran.append(command)
        return done

    def start(self, name: str, command: str, *extra: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen([*argv(command), *extra], cwd=self.cwd, env=self.env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.background[name] = proc
        self.ran.append(command)
        return proc

    def stop(self, name: str, sig: int = signal.SIGINT) -> tuple[int, str, str]:
        proc = self.background.pop(name)
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            out, err = proc.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(f"{name} did not stop: {err[-2000:]}") from None
        return proc.returncode, out, err

    def close(self) -> None:
        for proc in self.background.values():
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
        self.background.clear()


@pytest.fixture
def shell(tmp_path: Path) -> Iterator[Shell]:
    (tmp_path / "tests").symlink_to(REPO / "tests")  # doc paths are relative to the checkout
    sh = Shell(tmp_path, _env(FLEET_LISTEN=f"tcp/127.0.0.1:{free_port()}"))
    try:
        yield sh
    finally:
        sh.close()


def expected_processes(command: str) -> int:
    """router, map service, coordinator, a planner and a vehicle per UAV, and the console."""
    words = shlex.split(command)
    uavs = int(words[words.index("--uavs") + 1]) if "--uavs" in words else 5
    return 3 + 2 * uavs + (0 if "--no-console" in words else 1)


def _wait_fleet(sh: Shell, run_dir: Path, name: str, expected: int = 14) -> dict[str, int]:
    proc = sh.background[name]
    wait_until(lambda: len(pids(run_dir)) == expected or proc.poll() is not None, 120,
               f"{name}'s {expected} processes")
    assert proc.poll() is None, proc.communicate()[1][-3000:]

    def answers() -> bool:
        return subprocess.run([*argv("fleet status"), "--fleet", pids_fleet(run_dir)],
                              cwd=sh.cwd, env={**sh.env, "FLEET_RUN_DIR": str(run_dir)},
                              capture_output=True, timeout=60).returncode == 0

    if (run_dir / "endpoint").exists():
        wait_until(answers, 60, f"{name} to answer fleet status", poll_s=0.5)
    return pids(run_dir)


def pids_fleet(run_dir: Path) -> str:
    path = run_dir / "fleet"
    return path.read_text().strip() if path.exists() else "demo"


def _stop_fleet(sh: Shell, name: str, children: dict[str, int]) -> tuple[int, str, str]:
    code, out, err = sh.stop(name)
    for child, pid in children.items():
        assert not alive(pid), f"{child} (pid {pid}) survived {name}"
    return code, out, err


def _wait_answers(sh: Shell, check: list[str]) -> None:
    wait_until(lambda: subprocess.run(check, cwd=sh.cwd, env=sh.env,
                                      capture_output=True).returncode == 0,
               60, f"{check[3:5]} to answer", poll_s=0.3)


def test_the_docs_list_matches_what_is_run() -> None:
    """Every documented command is run by one of the tests below or listed in NOT_RUN."""
    runnable = {("README.md", c) for c in documented("README.md") if not c.startswith("make ")}
    for name in DOC_FILES:
        for command in documented(name):
            key = (name, command)
            if key in NOT_RUN or key in runnable:
                continue
            if name in NOT_RUN_FILES and not command.startswith(("fleet", ".venv/bin/fleet")):
                continue
            assert name in RUN_BY_TEST, f"{name}: {command!r} is run by no test"
    assert {k for k in NOT_RUN} <= {(n, c) for n in DOC_FILES for c in documented(n)}, \
        "NOT_RUN lists a command the docs no longer show"
    recipe = re.search(r"^demo:.*\n\t(.+)$", (REPO / "Makefile").read_text(), re.M)
    assert recipe and recipe.group(1) == "$(BIN)/fleet demo --out-dir out/demo"


def test_readme_commands(shell: Shell) -> None:
    (shell.cwd / "my_scenario.json").write_text(json_block("README.md", "A scenario is JSON"))
    run_dir = shell.cwd / "out" / "run"
    children: dict[str, int] = {}
    stopped = False

    def stop_fleet() -> None:
        code, _out, err = _stop_fleet(shell, "up", children)
        assert code == 1, err[-2000:]  # stopped by SIGINT before the missions completed
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["operator_zones"] == ["stadium"] and summary["stopped_by"] == "SIGINT"
        assert (run_dir / "fleet.png").exists()

    for command in documented("README.md"):
        if command.startswith("make "):
            continue
        if " up " in f" {command} ":
            shell.start("up", command)
            children = _wait_fleet(shell, run_dir, "up", expected_processes(command))
        elif " replay " in f" {command} ":  # after the run: its recording in the page
            stop_fleet()
            stopped = True
            _page_served(_first_url(shell.start("replay", command)))
            code, _out, err = shell.stop("replay", signal.SIGTERM)
            assert code == 0, err[-2000:]
        else:
            shell.run(command)
    assert stopped
    assert (shell.cwd / "replan.png").exists()
    assert json.loads((shell.cwd / "replan.json").read_text())["repair"]["recomputed"]


def test_fleet_md_commands(shell: Shell) -> None:
    children: dict[str, int] = {}
    for command in documented("docs/fleet.md"):
        words = shlex.split(command)
        if words[1] == "up":
            shell.start("up", command)
            children = _wait_fleet(shell, shell.cwd / "out" / "run", "up",
                                   expected_processes(command))
        elif words[1] == "demo" and "--offline" not in words:
            code, _out, err = _stop_fleet(shell, "up", children)
            assert code == 1, err[-2000:]
            shell.start("demo", command)
            demo_children = _wait_fleet(shell, shell.cwd / "out" / "demo" / "run", "demo")
            code, out, err = _stop_fleet(shell, "demo", demo_children)
            assert code == 1 and "stopped early by SIGINT" in out, (out, err[-2000:])
        else:
            done = shell.run(command)
            if "--json" in words and words[1] == "status":
                status = json.loads(done.stdout)
                assert status["fleet"] == "demo" and status["map"]["revision"] >= 1
    assert {"up", "demo"}.isdisjoint(shell.background)


def test_mapservice_then_coordinator_commands_in_order(shell: Shell) -> None:
    """Followed in order, the two docs agree: the sample zones leave every target reachable."""
    (shell.cwd / "survey.json").write_text(json_block("docs/coordinator.md", "A mission file"))
    port = free_port()
    shell.env["FLEET_ENDPOINT"] = f"tcp/127.0.0.1:{port}"
    for command in [*documented("docs/mapservice.md"), *documented("docs/coordinator.md")]:
        words = shlex.split(command)
        if words[1] == "router":
            shell.start("router", command, "--listen", f"tcp/127.0.0.1:{port}")
            wait_until(lambda: port_open(port), 30, "the router")
        elif words[1] in ("map-service", "coordinator"):
            shell.start(words[1], command)
            what = "zones status" if words[1] == "map-service" else "mission status"
            _wait_answers(shell, [*argv(f"fleet {what} --fleet demo"), "--timeout-s", "1"])
        elif words[1:3] == ["zones", "watch"]:
            watch = shell.start("watch", command)
            assert watch.stdout is not None
            assert watch.stdout.readline().startswith("snapshot: revision ")
            code, _out, err = shell.stop("watch")
            assert code == 0, err
        else:
            shell.run(command)
    status = subprocess.run([*argv("fleet mission status --fleet demo"), "--json"],
                            cwd=shell.cwd, env=shell.env, capture_output=True, text=True,
                            timeout=60)
    allocation = json.loads(status.stdout)
    assert allocation["unassigned"] == [] and allocation["targets_total"] == 2, allocation
    for name in ("coordinator", "map-service", "router"):
        proc = shell.background[name]
        shell.stop(name, signal.SIGTERM)
        assert not alive(proc.pid)


def _first_url(proc: subprocess.Popen[str]) -> str:
    """The ``fleet console: URL`` line a console or replay prints first (on stdout)."""
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.startswith("fleet console: http://127.0.0.1:"), line
    return line.split(": ", 1)[1].strip()


def _page_served(url: str) -> None:
    import urllib.request

    with urllib.request.urlopen(url, timeout=30) as reply:  # the page, with its token
        assert reply.status == 200 and b"<html" in reply.read().lower()


def test_console_md_commands(shell: Shell) -> None:
    run_dir = shell.cwd / "out" / "run"
    children: dict[str, int] = {}
    for command in documented("docs/console.md"):
        words = shlex.split(command)
        if words[1] == "up":
            shell.start("up", command)
            children = _wait_fleet(shell, run_dir, "up", expected_processes(command))
        elif words[1] == "console":
            _page_served(_first_url(shell.start("console", command)))
            code, _out, err = shell.stop("console", signal.SIGTERM)
            assert code == 0, err[-2000:]
            code, _out, err = _stop_fleet(shell, "up", children)
            assert code == 1, err[-2000:]  # stopped early by SIGINT
        elif words[1] == "replay":
            _page_served(_first_url(shell.start("replay", command)))
            code, _out, err = shell.stop("replay", signal.SIGTERM)
            assert code == 0, err[-2000:]
    assert not shell.background


KML_PARK = """<kml xmlns="http://www.opengis.net/kml/2.2"><Document><Placemark><name>Park</name>
<Polygon><outerBoundaryIs><LinearRing><coordinates>{}</coordinates></LinearRing>
</outerBoundaryIs></Polygon></Placemark></Document></kml>"""


def test_interop_md_commands(shell: Shell) -> None:
    """A fleet (the operator's, started here) to export from and import into."""
    run_dir = shell.cwd / "out" / "run"
    fleet_up = "fleet up --scenario city --uavs 2 --time-scale 2 --no-console"
    shell.start("up", fleet_up)
    children = _wait_fleet(shell, run_dir, "up", expected_processes(fleet_up))
    lon, lat = json.loads((REPO / "fleet/scenarios/fleets/city.json").read_text())["origin"]
    ring = [(lon + dx, lat + dy) for dx, dy in ((-0.02, -0.02), (-0.019, -0.02),
                                                (-0.019, -0.019), (-0.02, -0.02))]
    (shell.cwd / "city.kml").write_text(KML_PARK.format(" ".join(f"{x},{y}" for x, y in ring)))
    for command in documented("docs/interop.md"):
        words = shlex.split(command)
        if words[1:3] == ["zones", "import"] and words[3] == "fences.plan":
            # the operator's QGC plan: the one just exported, its fences become new zones
            (shell.cwd / "fences.plan").write_text((shell.cwd / "uav1.plan").read_text())
        done = shell.run(command)
        if words[1] == "schema" and len(words) == 3:
            assert json.loads(done.stdout)["title"] == "Path"
    for name in ("plan.plan", "plan.waypoints", "plan.kml", "plan-lonlat.png", "uav1.plan",
                 "zones.kml", "zones.ed269.json"):
        assert (shell.cwd / name).stat().st_size > 0, name
    assert "<name>Park</name>" in (shell.cwd / "zones.kml").read_text()
    code, _out, err = _stop_fleet(shell, "up", children)
    assert code == 1, err[-2000:]


def test_security_md_commands(shell: Shell) -> None:
    run_dir = shell.cwd / "out" / "run"
    fleet_up = "fleet up --scenario city --uavs 1 --time-scale 5 --no-console"
    shell.start("up", fleet_up)
    children = _wait_fleet(shell, run_dir, "up", expected_processes(fleet_up))
    shell.run("fleet zones add --id docs-zone --circle 11.58302,48.14145,20")
    for command in documented("docs/security.md"):
        # the one change: `security init` writes into this test's directory, not /etc
        done = shell.run(command.replace("/etc/fleet/security", "fleet-security"))
        if shlex.split(command)[1:3] == ["zones", "history"]:
            assert "docs-zone" in done.stdout and "local" in done.stdout, done.stdout
    assert (shell.cwd / "fleet-security" / "ca.pem").exists()
    code, _out, err = _stop_fleet(shell, "up", children)
    assert code == 1, err[-2000:]


RUN_BY_TEST = {"docs/console.md": test_console_md_commands,
               "docs/interop.md": test_interop_md_commands,
               "docs/security.md": test_security_md_commands,
               "docs/fleet.md": test_fleet_md_commands,
               "docs/mapservice.md": test_mapservice_then_coordinator_commands_in_order,
               "docs/coordinator.md": test_mapservice_then_coordinator_commands_in_order}
