"""A small fleet of real processes for the link tests (router restart, long partition).

The routers: :func:`start_router` (on loopback), :func:`ground_router` (also on the veth of a
UAV host, :mod:`tests.netns`) and :func:`start_uav_router` (the UAV host's own, meshed to the
ground router over the veth).

:class:`FleetRecorder` is the test's side: it records every UAV's progress and telemetry and
every allocation the coordinator publishes, on the test's own session. :func:`visits` turns
what was recorded into "which UAV visited which target": a ``target_reached`` event, or a
target in a telemetry sample's ``targets_done`` (a progress event sent while the link was down
is lost; the next telemetry still carries it).
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.operator.commands.mission_cmd import status as coordinator_status
from fleet.operator.commands.mission_cmd import submit as submit_mission
from tests.conftest import FRAME, Processes, Router, fleet_argv, free_port, port_open, wait_until
from tests.fleet_fixtures import wait_ready_line
from tests.netns import UavHost

XY = tuple[float, float]
#: the UAV host's router, inside its namespace: its clients connect here
UAV_ROUTER = "tcp/127.0.0.1:7447"


def start_router(processes: Processes, port: int, log: Path, *more_listen: str) -> Router:
    """``fleet router`` on loopback ``port`` (and on ``more_listen``), once it listens."""
    endpoint = f"tcp/127.0.0.1:{port}"
    listen = [arg for extra in more_listen for arg in ("--listen", extra)]
    proc = processes.start(fleet_argv("router", "--listen", endpoint, *listen), log)
    wait_until(lambda: port_open(port) or proc.poll() is not None, 20, "the router")
    assert proc.poll() is None, log.read_text()[-2000:]
    return Router(endpoint, proc)


def ground_router(uav_host: UavHost, processes: Processes, log: Path) -> tuple[Router, int]:
    """The ground router: on loopback for the ground side, on the veth for the UAV host (the
    port there is returned too)."""
    veth_port = free_port()
    return start_router(processes, free_port(), log,
                        f"tcp/{uav_host.ground_ip}:{veth_port}"), veth_port


def start_uav_router(uav_host: UavHost, processes: Processes, veth_port: int,
                     log: Path) -> None:
    """The UAV host's router on :data:`UAV_ROUTER`, meshed to the ground router's
    ``veth_port``; returns once it is ready."""
    proc = processes.start(uav_host.argv(fleet_argv(
        "router", "--listen", UAV_ROUTER, "--connect", f"tcp/{uav_host.ground_ip}:{veth_port}")),
        log)
    wait_ready_line(proc, 20)


def vm_rss_kb(pid: int) -> int:
    """The process's resident set (``VmRSS`` in ``/proc/<pid>/status``), in kB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


@dataclass
class FleetRecorder:
    """Every progress event, telemetry sample and allocation of ``fleet`` seen by ``session``."""

    session: zenoh.Session
    fleet: str
    progress: list[wire.Progress] = field(default_factory=list)
    telemetry: dict[str, wire.Telemetry] = field(default_factory=dict)  # the latest per UAV
    done_seen: set[tuple[str, str, str]] = field(default_factory=set)  # (uav, mission, target)
    allocations: list[wire.CoordinatorStatus] = field(default_factory=list)
    states_seen: set[tuple[str, str]] = field(default_factory=set)  # (uav, allocation state)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        s, f = self.session, self.fleet
        self._subs = [
            s.declare_subscriber(keys.every_uav(f, "progress"), self._on_progress),
            s.declare_subscriber(keys.every_uav(f, "telemetry"), self._on_telemetry),
            s.declare_subscriber(keys.coordinator_allocation(f), self._on_allocation),
        ]

    def _on_progress(self, sample: zenoh.Sample) -> None:
        p = wire.Progress.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self.progress.append(p)

    def _on_telemetry(self, sample: zenoh.Sample) -> None:
        t = wire.Telemetry.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self.telemetry[t.uav_id] = t
            self.done_seen |= {(t.uav_id, t.mission_id or "", d) for d in t.targets_done}

    def _on_allocation(self, sample: zenoh.Sample) -> None:
        a = wire.CoordinatorStatus.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self.allocations.append(a)
            self.states_seen |= {(u.uav_id, u.state) for u in a.uavs}

    def events(self, name: str) -> list[wire.Progress]:
        with self._lock:
            return [p for p in self.progress if p.event == name]

    def last(self, uav: str) -> wire.Telemetry | None:
        with self._lock:
            return self.telemetry.get(uav)

    def visits(self) -> dict[str, set[str]]:
        """target -> the UAVs that visited it (a set: a replayed event counts once)."""
        out: dict[str, set[str]] = {}
        with self._lock:
            pairs = [(p.uav_id, p.target_id) for p in self.progress
                     if p.event == "target_reached" and p.target_id]
            pairs += [(u, t) for u, _m, t in self.done_seen]
        for uav, target in pairs:
            out.setdefault(str(target), set()).add(uav)
        return out

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()  # type: ignore[no-untyped-call]


def start_coordinator(processes: Processes, bus_flags: list[str], log: Path,
                      *extra: str) -> int:
    """``fleet coordinator`` (greedy search: quick and deterministic); its PID once ready."""
    proc = processes.start(fleet_argv("coordinator", "--search", "greedy", *bus_flags,
                                      "--log-level", "INFO", *extra), log)
    wait_ready_line(proc, 30)
    return proc.pid


def start_uav(processes: Processes, uav: str, start_xy: XY, bus_flags: list[str],
              run_dir: Path, time_scale: float, wrap: list[str] | None = None,
              planner_bus: tuple[list[str], list[str]] | None = None) -> None:
    """A planner agent and a sim vehicle for ``uav`` (inside ``wrap``, e.g. a namespace);
    ``planner_bus`` = (wrap, bus flags) puts the planner elsewhere (e.g. the ground host)."""
    pre = wrap or []
    planner_pre, planner_flags = planner_bus or (pre, bus_flags)
    processes.start([*planner_pre, sys.executable, "-m", "agents.planner", "--uav", uav,
                     *planner_flags, "--log-level", "INFO"], run_dir / f"planner-{uav}.log")
    lon, lat = FRAME.to_wgs84(*start_xy)
    vehicle = processes.start(
        [*pre, sys.executable, "-m", "sim_agents.vehicle", "--uav", uav, *bus_flags,
         "--log-level", "INFO", "--time-scale", str(time_scale), "--start", f"{lon},{lat}",
         "--track-file", str(run_dir / f"{uav}.track.jsonl")], run_dir / f"vehicle-{uav}.log")
    wait_ready_line(vehicle, 30)


def fleet_mission(fleet: str, starts: dict[str, XY], targets: dict[str, XY], *,
                  speed_m_s: float, hover_s: float = 1.0, mission_id: str = "m1",
                  ) -> wire.FleetMission:
    ll = FRAME.to_wgs84
    return wire.FleetMission(
        fleet=fleet, mission_id=mission_id, issued_at=wire.utc_now(), altitude_m=40.0,
        uavs=[wire.FleetUav(id=u, start=ll(*xy), speed_m_s=speed_m_s)
              for u, xy in starts.items()],
        targets=[wire.FleetTarget(id=t, position=ll(*xy),
                                  task=wire.Task(type="hover", duration_s=hover_s))
                 for t, xy in targets.items()])


def submit(session: zenoh.Session, mission: wire.FleetMission) -> None:
    def accepted() -> bool:
        try:
            return submit_mission(session, mission).accepted
        except Exception:  # the coordinator is not answering yet
            return False

    wait_until(accepted, 30, "the coordinator to accept the fleet mission", 0.5)


def allocation(session: zenoh.Session, fleet: str) -> wire.CoordinatorStatus | None:
    try:
        return coordinator_status(session, fleet, 5.0)
    except Exception:  # unreachable for now (a router down)
        return None


def completed(recorder: FleetRecorder, uavs: Iterable[str]) -> bool:
    done = {p.uav_id for p in recorder.events("mission_complete")}
    landed = {u for u in uavs if (t := recorder.last(u)) is not None
              and t.state is wire.VehicleState.LANDED and t.mission_id is not None}
    return set(uavs) <= done | landed
