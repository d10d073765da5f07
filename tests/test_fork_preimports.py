"""The fork templates import what their agents run: a forked agent imports nothing heavy.

``fleet up`` forks every planner and sim vehicle from a template that imported
``launcher.FORKED[module]`` (``forkserver``); whatever the agent imports after the fork is paid
once per process, 100 times at 100 UAVs, in CPU at start-up and in private memory. Since the
sim vehicle's entry imports its agent lazily (``--help`` stays light), its template imported
only the entry, and each forked vehicle imported 275 modules after the fork (pydantic, numpy,
shapely, the wire models, the agent: +34 MB private, ~0.5 s of CPU each). Checked here with a
real agent against a real router and map service, run the way a forked child runs (the
template's modules imported, then the agent's module by ``runpy``), until it is ready and
stopped by SIGINT; what it imported after the "fork" is written at its exit.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.operator.launch.launcher import FORKED
from tests.conftest import ORIGIN, REPO, MapServiceRunner, Router, wait_until

#: what a forked agent must not import itself: the project and the heavy libraries
HEAVY = ("fleet", "agents", "sim_agents", "planner_core", "numpy", "shapely", "scipy",
         "pydantic", "pydantic_core", "zenoh")

CHILD = """
import atexit, json, runpy, sys
from importlib import import_module
for name in json.loads(sys.argv[1]):
    import_module(name)
before = set(sys.modules)
out, module = sys.argv[2], sys.argv[3]

def dump():
    with open(out, "w") as f:
        json.dump(sorted(set(sys.modules) - before), f)

atexit.register(dump)
sys.argv = [module, *sys.argv[4:]]
for name in (module, module + ".__main__"):
    sys.modules.pop(name, None)
runpy.run_module(module, run_name="__main__", alter_sys=True)
"""


def imported_after_fork(pre: tuple[str, ...], module: str, args: list[str],
                        tmp_path: Path) -> list[str]:
    """The heavy modules ``module`` (run until ready, then SIGINT) imports beyond ``pre``."""
    out = tmp_path / f"{module}.json"
    out.unlink(missing_ok=True)
    log = tmp_path / f"{module}.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen([sys.executable, "-c", CHILD, json.dumps(pre), str(out),
                                 module, *args], cwd=REPO, stdout=f, stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: b'"ready"' in log.read_bytes() or proc.poll() is not None, 60,
                   f"{module} to be ready")
        assert proc.poll() is None, log.read_text()[-2000:]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, log.read_text()[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return [m for m in json.loads(out.read_text()) if m.split(".")[0] in HEAVY]


def _args(module: str, router: Router, fleet: str) -> list[str]:
    start = ["--start", f"{ORIGIN[0]},{ORIGIN[1]}"] if module == "sim_agents.vehicle" else []
    return ["--uav", "u1", *start, *router.bus_flags(fleet)]


@pytest.mark.parametrize("module", ["sim_agents.vehicle", "agents.planner"])
def test_a_forked_agent_imports_nothing_heavy_after_the_fork(
        module: str, router: Router, fleet_name: str, map_service: MapServiceRunner,
        tmp_path: Path) -> None:
    late = imported_after_fork(FORKED[module], module, _args(module, router, fleet_name),
                               tmp_path)
    assert late == [], late


def test_the_check_sees_an_agent_that_imports_after_the_fork(
        router: Router, fleet_name: str, map_service: MapServiceRunner, tmp_path: Path) -> None:
    # the twin: a template of the entry alone (the vehicle's until this session) leaves the
    # agent, the wire models and pydantic to every forked vehicle
    module = "sim_agents.vehicle"
    late = imported_after_fork((f"{module}.__main__",), module,
                               _args(module, router, fleet_name), tmp_path)
    assert {"fleet.vehicle.agent", "fleet.contract.messages", "pydantic"} <= set(late), late
