"""Start, watch and stop the fleet's processes; restart the ones that crash.

Every child is its own OS process, started by module name (``python -m agents.planner``), so
``fleet`` never imports the agents; ``<run_dir>/pids.json`` lists their current PIDs. Each
child writes its stdout and stderr to ``<run_dir>/logs/<name>.log`` (appended across restarts;
nothing is piped, so a chatty child can never block on a full pipe). Children are started in
their own process group, so that the launcher decides when they stop: on shutdown each gets
SIGTERM, then SIGKILL after a grace period, by PID. On Linux each child also asks the kernel
(``prctl(PR_SET_PDEATHSIG, SIGKILL)``) to be killed when the launcher dies, however it dies
(SIGKILL, a lost terminal): no orphans.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import json
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("fleet.supervisor")
_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    """Runs in the child between fork and exec: SIGKILL me when my parent dies."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


@dataclass
class Child:
    name: str
    argv: list[str]
    restart: bool = True
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    exits: list[int] = field(default_factory=list)


class Supervisor:
    """Owns the children; :meth:`poll` restarts any that exited while not stopping."""

    def __init__(self, run_dir: Path, env: dict[str, str] | None = None) -> None:
        self.run_dir = run_dir
        self.log_dir = run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, Child] = {}
        self.stopping = False
        self._env = {**os.environ, "RUST_LOG": "error", **(env or {})}

    @staticmethod
    def python_module(module: str, *args: str) -> list[str]:
        return [sys.executable, "-m", module, *args]

    def start(self, name: str, argv: list[str], restart: bool = True) -> Child:
        child = self.children.get(name)
        if child is None:
            child = self.children[name] = Child(name, argv, restart)
        else:  # the same name again (e.g. a new run): the new command line
            child.argv, child.restart = argv, restart
        self._spawn(child)
        return child

    def _spawn(self, child: Child) -> None:
        parent = os.getpid()
        with open(self.log_dir / f"{child.name}.log", "ab") as out:
            child.proc = subprocess.Popen(child.argv, stdin=subprocess.DEVNULL,
                                          stdout=out, stderr=out, env=self._env,
                                          start_new_session=True,
                                          preexec_fn=lambda: _die_with_parent(parent))
        self._write_pids()

    def _write_pids(self) -> None:
        """``<run_dir>/pids.json``: every child's current PID (for operators and tests)."""
        tmp = self.run_dir / "pids.json.tmp"
        tmp.write_text(json.dumps(self.pids(), indent=1))
        os.replace(tmp, self.run_dir / "pids.json")

    def poll(self) -> list[str]:
        """Restart children that died (unless stopping). Returns the names restarted."""
        restarted = []
        for child in self.children.values():
            proc = child.proc
            if proc is None or proc.poll() is None or self.stopping:
                continue
            code = proc.returncode
            child.exits.append(code)
            if child.restart:
                child.restarts += 1
                log.warning("%s exited with %s; restarting (restart %d)", child.name, code,
                            child.restarts)
                self._spawn(child)
                restarted.append(child.name)
        return restarted

    def pids(self) -> dict[str, int]:
        return {c.name: c.proc.pid for c in self.children.values() if c.proc is not None}

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM every child (newest first), then SIGKILL what is left; reap them all."""
        self.stopping = True
        live = [c.proc for c in reversed(list(self.children.values()))
                if c.proc is not None and c.proc.poll() is None]
        for proc in live:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for proc in live:
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
