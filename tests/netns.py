"""Network namespaces for link tests: a UAV host in its own namespace, joined to the test's
(ground) side by a veth pair; partitions by taking the link down. Made and removed by the test
itself (root needed); :func:`netns_or_skip` skips with the reason when that is impossible.

Every command is ``ip`` (iproute2); no iptables is needed for a partition. Processes started in
the namespace (``ip netns exec``, which execs the command: the PID is the process's own) are
killed by PID before the namespace is deleted.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from tests.conftest import Processes


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check,
                          timeout=10)


@dataclass(frozen=True)
class UavHost:
    """A namespace ``name`` reachable from the ground side at ``uav_ip``; the ground side is
    at ``ground_ip`` on the host's veth ``ground_dev``."""

    name: str
    ground_dev: str
    ground_ip: str
    uav_ip: str

    def argv(self, argv: list[str]) -> list[str]:
        """Run ``argv`` inside the namespace."""
        return ["ip", "netns", "exec", self.name, *argv]

    def partition(self) -> None:
        """Cut the link (both directions): packets are dropped, sockets stay open."""
        _ip("link", "set", self.ground_dev, "down")

    def heal(self) -> None:
        _ip("link", "set", self.ground_dev, "up")


def netns_or_skip(processes: Processes, tag: str) -> Iterator[UavHost]:
    """Make a UAV namespace with a veth to the host; remove it (and its processes) after."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2 (`ip netns`)")
    suffix = f"{os.getpid() % 10_000}{tag}"
    name, ground_dev, uav_dev = f"i15u{suffix}", f"i15g{suffix}", f"i15v{suffix}"
    subnet = 10 + os.getpid() % 200
    ground_ip, uav_ip = f"10.215.{subnet}.1", f"10.215.{subnet}.2"
    made = _ip("netns", "add", name, check=False)
    if made.returncode != 0:
        pytest.skip(f"cannot create a network namespace: {made.stderr.strip()}")
    try:
        _ip("link", "add", ground_dev, "type", "veth", "peer", "name", uav_dev)
        _ip("link", "set", uav_dev, "netns", name)
        _ip("addr", "add", f"{ground_ip}/30", "dev", ground_dev)
        _ip("link", "set", ground_dev, "up")
        _ip("-n", name, "addr", "add", f"{uav_ip}/30", "dev", uav_dev)
        _ip("-n", name, "link", "set", uav_dev, "up")
        _ip("-n", name, "link", "set", "lo", "up")
        yield UavHost(name, ground_dev, ground_ip, uav_ip)
    finally:
        processes.kill_all()  # nothing may outlive the namespace
        _ip("netns", "del", name, check=False)
        _ip("link", "del", ground_dev, check=False)  # gone with its peer, normally
