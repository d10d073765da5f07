"""The emulator's relay for the fault ``fence_busy_once`` (``sim_agents.autopilot.relay``):
the MISSION_COUNT it has to recognise on the wire, the URLs it takes, and the emulator's
command line refusing the fault on a connection the relay cannot sit on. The fault itself is
flown end to end in ``test_mavsdk_px4_regressions.py``."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sim_agents.autopilot.relay import MissionCount, mission_count, udpout_address
from tests.conftest import REPO, Processes
from tests.test_mavsdk_vehicle_e2e import Events, free_udp_port


def v2(msgid: int, payload: bytes, sysid: int = 245, compid: int = 190) -> bytes:
    """A MAVLink 2 frame (the CRC is not checked by the relay: two dummy bytes)."""
    return bytes([0xFD, len(payload), 0, 0, 7, sysid, compid]) + msgid.to_bytes(3, "little") \
        + payload + b"\x00\x00"


def v1(msgid: int, payload: bytes, sysid: int = 245, compid: int = 190) -> bytes:
    return bytes([0xFE, len(payload), 7, sysid, compid, msgid]) + payload + b"\x00\x00"


def test_a_mission_count_is_recognised_with_its_type_and_sender() -> None:
    # count 4, target 1/1, mission_type 1 (fence), opaque_id 0 cut off (trailing zeros)
    assert mission_count(v2(44, bytes([4, 0, 1, 1, 1]))) == MissionCount(245, 190, 4, 1)
    # a mission: mission_type 0 is cut off on the wire too
    assert mission_count(v2(44, bytes([7, 1, 1, 1]), sysid=3, compid=1)) == \
        MissionCount(3, 1, 263, 0)
    assert mission_count(v1(44, bytes([2, 0, 1, 1]))) == MissionCount(245, 190, 2, 0)


@pytest.mark.parametrize("datagram", [
    v2(39, bytes(38)),  # MISSION_ITEM_INT
    v2(47, bytes([1, 1, 1, 1])),  # MISSION_ACK
    v1(0, bytes(9)),  # HEARTBEAT
    bytes([0xFD, 5, 0]),  # cut short
    b"",
    b"not mavlink at all",
])
def test_anything_else_is_not_a_mission_count(datagram: bytes) -> None:
    assert mission_count(datagram) is None


def test_udpout_urls_only() -> None:
    assert udpout_address("udpout://127.0.0.1:14540") == ("127.0.0.1", 14540)
    assert udpout_address("udpout://10.231.1.2:14580") == ("10.231.1.2", 14580)
    for bad in ("udpin://0.0.0.0:14540", "tcpout://127.0.0.1:5760", "udpout://127.0.0.1",
                "udpout://:14540", "udpout://127.0.0.1:0", "udpout://127.0.0.1:70000",
                "serial:///dev/ttyACM0"):
        with pytest.raises(ValueError, match="udpout"):
            udpout_address(bad)


def test_the_fault_needs_a_udpout_connection(processes: Processes) -> None:
    argv = [sys.executable, "-m", "sim_agents.autopilot", "--uav", "ap",
            "--px4-quirks", "brake,fence_busy_once"]
    done = subprocess.run([*argv, "--connect", "udpin://127.0.0.1:14540"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "fence_busy_once needs a udpout:// connection" in done.stderr
    # the valid twin: on udpout it starts (behind its relay) and says so
    ready = Events(processes.start([*argv, "--connect",
                                    f"udpout://127.0.0.1:{free_udp_port()}"]))
    assert ready.wait("ready", 30)["uav"] == "ap"
