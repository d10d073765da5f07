"""The services first on the CPU (issue 17): ``fleet up --agent-nice K`` starts the per-UAV agents
K steps nicer than the router, map service and coordinator (``Supervisor(nice=...)``, applied in
the child, forked or fresh), and ``fleet router --tx-threads N`` gives the router's Zenoh
transmit runtime N threads. Each is read back from the running process (/proc/PID/stat's
niceness, /proc/PID/task/*/comm's thread names), each with its twin that keeps the default."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
import zenoh

from fleet.contract.bus import BusSettings, open_session
from fleet.operator.commands.up_cmd import EXIT_OK, EXIT_USAGE, check_args
from fleet.operator.launch.launcher import AGENT_MODULES, FleetRun
from fleet.operator.launch.supervisor import ForkedProcess, Supervisor
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario
from tests import test_supervisor_fork
from tests.conftest import Processes, fleet_argv, free_port, port_open, wait_until
from tests.test_fleet_up_sim_driver import parse

CHILD = "tests.fork_child"
sups = test_supervisor_fork.sups  # the fixture: every supervisor a test makes stopped


def niceness(pid: int) -> int:
    """Field 19 of /proc/PID/stat (the fields after the command's closing parenthesis start at
    field 3)."""
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[16])




@pytest.mark.parametrize("forked", [True, False], ids=["forked", "fresh"])
def test_a_niced_module_runs_nicer_and_another_keeps_the_launchers_niceness(
        tmp_path: Path, sups: list[Supervisor], forked: bool) -> None:
    own = os.nice(0)
    niced = Supervisor(tmp_path / "a", forked={CHILD: (CHILD,)} if forked else None,
                       nice={CHILD: 7})
    plain = Supervisor(tmp_path / "b", forked={CHILD: (CHILD,)} if forked else None,
                       nice={"agents.planner": 7})  # the twin: another module is niced
    sups.extend([niced, plain])
    got = {}
    for name, sup in (("niced", niced), ("plain", plain)):
        out = tmp_path / f"{name}.json"
        child = sup.start(name, sup.python_module(CHILD, str(out), "stay"), restart=False)
        assert child.proc is not None and isinstance(child.proc, ForkedProcess) == forked
        wait_until(out.exists, 60, f"{name}'s report")  # it runs: its niceness is set
        assert json.loads(out.read_text())["pid"] == child.proc.pid
        got[name] = niceness(child.proc.pid)
    assert got == {"niced": min(own + 7, 19), "plain": own}


def test_a_negative_or_too_large_niceness_is_refused_with_its_twin(tmp_path: Path) -> None:
    for bad in (-1, 20):
        with pytest.raises(ValueError, match=r"expected 0\.\.19"):
            Supervisor(tmp_path, nice={CHILD: bad})
    assert Supervisor(tmp_path, nice={CHILD: 19}).nice == {CHILD: 19}  # the twin
    assert Supervisor(tmp_path, nice={CHILD: 0}).nice == {}  # 0: nothing to apply


def test_fleet_up_agent_nice_reaches_the_agents_only(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    args = parse("--agent-nice", "5")
    assert check_args(args)[0] == EXIT_OK and args.agent_nice == 5
    run = FleetRun(resolve_fleet_scenario("city"), tmp_path / "a", agent_nice=args.agent_nice)
    assert run.sup.nice == dict.fromkeys(AGENT_MODULES, 5)
    assert "fleet.cli.main" not in run.sup.nice  # the services (router, map, coordinator)
    assert parse().agent_nice == 0  # the default, measured: docs/benchmarks.md (g9s2)
    assert FleetRun(resolve_fleet_scenario("city"), tmp_path / "b").sup.nice == {}
    for bad in ("-1", "20"):
        assert check_args(parse("--agent-nice", bad))[0] == EXIT_USAGE
        assert "--agent-nice must be 0..19" in capsys.readouterr().err


def _router_threads(tmp_path: Path, *flags: str) -> list[str]:
    """The thread names of a ``fleet router FLAGS`` that carried some traffic."""
    procs = Processes()
    try:
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        proc = procs.start(fleet_argv("router", "--listen", endpoint, *flags),
                           tmp_path / "router.log")
        wait_until(lambda: port_open(port) or proc.poll() is not None, 20, "the router")
        assert proc.poll() is None, (tmp_path / "router.log").read_text()
        settings = BusSettings(mode="client", connect=(endpoint,))
        heard: list[zenoh.Sample] = []
        with open_session(settings) as a, open_session(settings) as b:
            sub = b.declare_subscriber("g9s2/**", heard.append)
            wait_until(lambda: (a.put("g9s2/x", b"x"), len(heard) > 0)[1], 20,
                       "a sample through the router", poll_s=0.05)
            sub.undeclare()
        task = Path(f"/proc/{proc.pid}/task")
        return sorted((t / "comm").read_text().strip() for t in task.iterdir())
    finally:
        procs.kill_all()


def test_router_tx_threads_gives_the_transmit_runtime_that_many_threads(
        tmp_path: Path) -> None:
    two = _router_threads(tmp_path, "--tx-threads", "2")
    assert [t for t in two if t.startswith("tx-")] == ["tx-0", "tx-1"]
    default = _router_threads(tmp_path)  # the twin: Zenoh's default, one
    assert [t for t in default if t.startswith("tx-")] == ["tx-0"]


def test_router_tx_threads_out_of_range_is_a_usage_error_with_its_twin(tmp_path: Path) -> None:
    port = free_port()
    bad = subprocess.run(fleet_argv("router", "--listen", f"tcp/127.0.0.1:{port}",
                                    "--tx-threads", "0"), capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2
    assert "--tx-threads 0: expected 1..64" in bad.stderr
    assert not port_open(port)  # it never listened
    assert "tx-1" in _router_threads(tmp_path, "--tx-threads", "2")  # the twin, valid
