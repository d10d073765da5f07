"""Start-up of one agent process, by part (issue 17: ``fleet up --uavs 100`` in ≤ 30 s).

For each per-UAV role (sim vehicle, planner) and for the planner's first plan's modules:

- a fresh interpreter importing the role's modules (``python -c "import M"``): wall and CPU,
  with the project's bytecode present and without it (a copy of the sources without
  ``__pycache__``: what every process paid when ``PYTHONDONTWRITEBYTECODE`` was set and the
  editable install had not compiled them), and its RSS;
- the same child forked from a template that imported them (``Supervisor(forked=...)``, what
  ``fleet up`` does now): request → the child's first line;
- what a forked sim vehicle imported after the fork when its template imported the entry alone
  (lead10): modules, CPU, RSS;
- a Zenoh session opened against a real router on loopback, secure (mutual TLS + the fleet ACL,
  ``fleet up``'s default) and insecure.

Run: ``python -m benchmarks.bench_startup [--repeat 5]``; prints one JSON document.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("planner_core", "fleet", "agents", "sim_agents")
ROLES = {
    # what ``fleet up``'s vehicle template imports (launcher.FORKED): the entry alone imports
    # the agent lazily
    "sim vehicle": ["sim_agents.vehicle.__main__", "fleet.vehicle.agent",
                    "sim_agents.vehicle.driver", "fleet.vehicle.fault_injection",
                    "fleet.vehicle.rules", "fleet.contract.messages"],
    "planner": ["agents.planner.__main__"],
    "planner + first plan's modules": ["agents.planner.__main__", "planner_core.planner",
                                       "planner_core.repair", "planner_core.graph",
                                       "planner_core.router"],
}


def _fresh(modules: list[str], cwd: Path) -> dict[str, float]:
    code = ("import resource, sys\n" + "".join(f"import {m}\n" for m in modules)
            + "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                         check=True).stdout
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "maxrss_mb": int(out.split()[-1]) / 1024}


def _median(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: round(statistics.median(r[k] for r in rows), 3) for k in rows[0]}


def imports(repeat: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with TemporaryDirectory() as tmp:
        bare = Path(tmp)
        for pkg in PACKAGES:  # the sources only: no bytecode
            shutil.copytree(REPO / pkg, bare / pkg,
                            ignore=shutil.ignore_patterns("__pycache__"))
        subprocess.run([sys.executable, "-m", "compileall", "-q", *PACKAGES], cwd=REPO,
                       check=True, capture_output=True)
        for role, modules in ROLES.items():
            out[role] = {
                "bytecode": _median([_fresh(modules, REPO) for _ in range(repeat)]),
                # PYTHONDONTWRITEBYTECODE (this machine's environment) keeps it that way
                "no_bytecode": _median([_fresh(modules, bare) for _ in range(repeat)]),
            }
    out["bare python"] = {"bytecode": _median([_fresh([], REPO) for _ in range(repeat)])}
    return out


def forked(repeat: int) -> dict[str, Any]:
    from fleet.operator.launch.supervisor import Supervisor

    out: dict[str, Any] = {}
    with TemporaryDirectory() as tmp:
        sup = Supervisor(Path(tmp), forked={"json.tool": ROLES["sim vehicle"]})
        try:
            sup.start("warm", sup.python_module("json.tool", "--help"), restart=False)
            rows = []
            for i in range(repeat):
                src = Path(tmp) / f"in{i}.json"
                src.write_text("{}")
                t = time.perf_counter()
                child = sup.start(f"c{i}", sup.python_module("json.tool", str(src)),
                                  restart=False)
                assert child.proc is not None
                child.proc.wait(timeout=60)
                rows.append({"wall_s": time.perf_counter() - t})
            out["sim vehicle's modules preloaded, python -m json.tool"] = _median(rows)
        finally:
            sup.stop_all()
    return out


LATE = """import json, sys, time
from importlib import import_module
for m in json.loads(sys.argv[1]):
    import_module(m)
before, t = set(sys.modules), time.process_time()
page = 4096 / 2**20
rss = int(open("/proc/self/statm").read().split()[1]) * page
for m in json.loads(sys.argv[2]):
    import_module(m)
print(json.dumps({"modules": len(set(sys.modules) - before), "cpu_s": time.process_time() - t,
                  "rss_mb": int(open("/proc/self/statm").read().split()[1]) * page - rss}))
"""


def late_imports(repeat: int) -> dict[str, Any]:
    """What a forked sim vehicle imported after the fork when its template imported the entry
    alone (lead10; the entry imports its agent lazily): modules, CPU and RSS of importing
    ``launcher.FORKED["sim_agents.vehicle"]`` on top of the entry, once per vehicle process
    (100 times at 100 UAVs). With ``FORKED``'s template a running agent imports no project or
    heavy module after the fork (tests/test_fork_preimports.py)."""
    from fleet.operator.launch.launcher import FORKED

    module = "sim_agents.vehicle"
    rows = [json.loads(subprocess.run(
        [sys.executable, "-c", LATE, json.dumps([f"{module}.__main__"]),
         json.dumps(list(FORKED[module]))], cwd=REPO, capture_output=True, check=True).stdout)
        for _ in range(repeat)]
    return {"sim vehicle, template of the entry alone (lead10)": _median(rows)}


def sessions(repeat: int) -> dict[str, Any]:
    from fleet.contract.bus import open_session
    from fleet.operator.launch.supervisor import Supervisor
    from fleet.security.launch import fleet_bus

    out: dict[str, Any] = {}
    for secure in (False, True):
        with TemporaryDirectory() as tmp:
            run_dir = Path(tmp)
            with socket.socket() as sock:
                sock.bind(("127.0.0.1", 0))
                port = sock.getsockname()[1]
            bus = fleet_bus(run_dir, "bench", ["u0"], secure=secure, host="127.0.0.1",
                            port=port)
            sup = Supervisor(run_dir)
            try:
                sup.start("router", sup.python_module("fleet.cli.main", "router",
                                                      *bus.router_args()), restart=False)
                deadline = time.monotonic() + 30
                while time.monotonic() < deadline:
                    try:
                        socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                        break
                    except OSError:
                        time.sleep(0.05)
                rows = []
                for _ in range(repeat + 1):
                    c0 = time.process_time()
                    t = time.perf_counter()
                    s = open_session(bus.settings("planner.u0"))
                    rows.append({"wall_s": time.perf_counter() - t,
                                 "cpu_s": time.process_time() - c0})
                    s.close()
                out["secure" if secure else "insecure"] = _median(rows[1:])
            finally:
                sup.stop_all()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(json.dumps({"load_avg": os.getloadavg(), "imports": imports(args.repeat),
                      "forked": forked(args.repeat), "late_imports": late_imports(args.repeat),
                      "session_open": sessions(args.repeat),
                      "load_avg_end": os.getloadavg()}, indent=1))


if __name__ == "__main__":
    main()
