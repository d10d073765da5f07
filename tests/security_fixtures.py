"""A secured router for tests: a real ``fleet router`` with mutual TLS and the fleet ACL.

:class:`SecureBus` creates the material (a fresh CA, one credential per principal) in a temporary
directory, starts the router process on an ephemeral loopback port and opens sessions as any
principal. Every process is killed by PID at teardown (``Processes``).
"""

from __future__ import annotations

import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from fleet.contract.bus import BusSettings, open_session
from fleet.security import credentials
from tests.conftest import Processes, fleet_argv, free_port, port_open, wait_until

ROUTER = "router.ground"
PRINCIPALS = [ROUTER, "map-service", "coordinator", "operator.alice", "operator.bob",
              "planner.u1", "planner.u2", "vehicle.u1", "vehicle.u2"]


@dataclass
class SecureBus:
    directory: Path
    fleet: str
    processes: Processes
    auth: credentials.Auth = "tls"
    port: int = 0
    configs: dict[str, Path] = field(default_factory=dict)
    router: subprocess.Popen[bytes] | None = None
    sessions: list[zenoh.Session] = field(default_factory=list)

    @property
    def endpoint(self) -> str:
        return f"{'tls' if self.auth == 'tls' else 'tcp'}/127.0.0.1:{self.port}"

    def start(self) -> SecureBus:
        self.port = self.port or free_port()
        material = credentials.create(self.directory, self.fleet, PRINCIPALS, self.auth)
        self.configs = credentials.write_configs(material, PRINCIPALS, router=ROUTER,
                                                 listen=[self.endpoint],
                                                 connect_to=[self.endpoint])
        self.router = self.processes.start(
            fleet_argv("router", "--zenoh-config", str(self.configs[ROUTER])),
            self.directory / "router.log")
        proc = self.router
        wait_until(lambda: port_open(self.port) or proc.poll() is not None, 20, "the router")
        assert proc.poll() is None, (self.directory / "router.log").read_text()[-2000:]
        return self

    def stop_router(self) -> None:
        assert self.router is not None
        self.router.kill()
        self.router.wait(timeout=10)

    def flags(self, principal: str) -> list[str]:
        return ["--zenoh-config", str(self.configs[principal]), "--fleet", self.fleet]

    def settings(self, principal: str) -> BusSettings:
        return BusSettings(config_path=self.configs[principal], fleet=self.fleet)

    def session(self, principal: str) -> zenoh.Session:
        opened = open_session(self.settings(principal))
        self.sessions.append(opened)
        return opened

    def close(self) -> None:
        for opened in self.sessions:
            opened.close()  # type: ignore[no-untyped-call]
        self.sessions.clear()


class Inbox:
    """Samples received by a subscriber callback, with a wait."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.payloads: list[bytes] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.payloads.append(sample.payload.to_bytes())

    def has(self, payload: bytes) -> bool:
        with self._lock:
            return payload in self.payloads

    def wait_for(self, payload: bytes, timeout_s: float = 10.0) -> None:
        wait_until(lambda: self.has(payload), timeout_s, f"{payload!r} to arrive")


def keep_putting(session: zenoh.Session, key: str, payload: bytes, until: Inbox,
                 timeout_s: float = 10.0) -> None:
    """Put ``payload`` every 50 ms until ``until`` has it (declarations take a moment to
    propagate through the router)."""
    deadline = time.monotonic() + timeout_s
    while not until.has(payload):
        assert time.monotonic() < deadline, f"{payload!r} never arrived on {key}"
        session.put(key, payload)
        time.sleep(0.05)
