"""The bus of a locally launched fleet (``fleet up``): secure by default, one call for the launcher.

:func:`fleet_bus` picks a free loopback port and, unless ``secure=False``, creates a throwaway
CA and one credential + Zenoh config per process in ``RUN_DIR/security`` (mutual TLS, the ACL
of :mod:`fleet.security.acl` on the router). The launcher then asks it for each process's bus
arguments by principal (``map-service``, ``coordinator``, ``planner.<uav>``, ``vehicle.<uav>``,
``launcher`` for itself): every process gets only its own credential.
"""

from __future__ import annotations

import shutil
import socket
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from fleet.contract.bus import BusSettings
from fleet.security import credentials


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


ROUTER = "router.local"
#: The credential ``fleet up`` leaves in its run directory for the operator's other terminals
#: (``fleet zones``, ``fleet status``, ``fleet mission``, the console find it there).
OPERATOR = "operator.local"


@dataclass(frozen=True)
class FleetBus:
    fleet: str
    endpoint: str
    port: int
    host: str = "127.0.0.1"
    configs: dict[str, Path] = field(default_factory=dict)  # principal → config (secure only)

    @property
    def secure(self) -> bool:
        return bool(self.configs)

    def router_args(self) -> list[str]:
        """``fleet router`` arguments."""
        config = self.configs.get(ROUTER)
        return ["--listen", self.endpoint, *(["--zenoh-config", str(config)] if config else [])]

    def args(self, principal: str) -> list[str]:
        """The bus flags of the process acting as ``principal``."""
        config = self.configs.get(principal)
        if self.secure and config is None:
            raise KeyError(f"no credential for {principal!r} in this fleet")
        extra = ["--zenoh-config", str(config)] if config else []
        return ["--connect", self.endpoint, "--fleet", self.fleet, *extra]

    def settings(self, principal: str) -> BusSettings:
        config = self.configs.get(principal)
        return BusSettings(connect=(self.endpoint,), fleet=self.fleet, config_path=config)


def principals_for(uav_ids: Iterable[str]) -> list[str]:
    ids = list(uav_ids)
    return [ROUTER, "map-service", "coordinator", "launcher", OPERATOR,
            *[f"planner.{u}" for u in ids], *[f"vehicle.{u}" for u in ids]]


def fleet_bus(run_dir: Path, fleet: str, uav_ids: Iterable[str], *,
              secure: bool = True, host: str = "127.0.0.1", port: int = 0) -> FleetBus:
    """The bus of one run on ``host:port`` (0: a free loopback port), and (secure) fresh
    credentials in ``run_dir/security``. Every path the configs hold is absolute, so the
    operator credential works from any working directory (``$FLEET_RUN_DIR``)."""
    port = port or _free_port()
    if not secure:
        return FleetBus(fleet, f"tcp/{host}:{port}", port, host=host)
    endpoint = f"tls/{host}:{port}"
    directory = (run_dir / "security").resolve()
    shutil.rmtree(directory, ignore_errors=True)  # a new CA each run: old credentials die
    principals = principals_for(uav_ids)
    material = credentials.create(directory, fleet, principals)
    configs = credentials.write_configs(material, principals, router=ROUTER, listen=[endpoint],
                                        connect_to=[endpoint])
    return FleetBus(fleet, endpoint, port, host=host, configs=configs)
